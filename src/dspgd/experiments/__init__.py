"""The paper's experiments as config files, and the machinery to run, store, plot and judge
them (``dspgd run`` / ``dspgd paper``). The names below are imported on first use (the
study engine, :mod:`dspgd.study`, imports :mod:`dspgd.experiments.build` without them)."""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "config_to_toml": "io",
    "load_config": "io",
    "open_results": "io",
    "parse_config": "io",
    "QUANTITIES": "runner",
    "Point": "runner",
    "points": "runner",
    "run_experiment": "runner",
    "run_experiments": "runner",
    "run_point": "runner",
    "SCHEMA": "schema",
    "ConfigError": "schema",
    "resolve": "schema",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"dspgd.experiments.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'dspgd.experiments' has no attribute {name!r}")
