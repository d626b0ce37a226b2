"""Configs: the experiment schema, the sweep grid, and what a study's points are.

=====================  ==================================================================
module                 what
=====================  ==================================================================
``schema``             the experiment config's sections and keys, generated from the
                       parameter dataclasses; :func:`resolve` validates and fills defaults
``build``              the system and the aberration a resolved config describes
``io``                 TOML in (bounded, one-line errors), the resolved config out
``resources``          the memory a config needs, checked before any work
``names``              names that can be file names
``points``             a study's points and tasks, chunks of realizations, resume keys
``sweep``              the sweep config: a grid of experiment configs and its tasks
=====================  ==================================================================

The names below are imported on first use, so ``import dspgd.config`` stays light.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "config_to_toml": "io",
    "load_config": "io",
    "parse_config": "io",
    "Point": "points",
    "Task": "points",
    "SCHEMA": "schema",
    "resolve": "schema",
    "Axis": "sweep",
    "GridPoint": "sweep",
    "Sweep": "sweep",
    "load_sweep": "sweep",
    "parse_sweep": "sweep",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"dspgd.config.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'dspgd.config' has no attribute {name!r}")
