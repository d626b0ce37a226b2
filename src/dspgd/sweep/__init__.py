"""Parameter studies on Dask: a grid of experiment configs times realizations, split into
independent tasks, run on a local or remote Dask cluster (or in this process) into a Zarr
store that a rerun resumes (``dspgd sweep`` / ``dspgd show``, docs/sweeps.md).

Modules: :mod:`~dspgd.sweep.config` (the sweep config, grid and tasks),
:mod:`~dspgd.sweep.task` (what a worker runs), :mod:`~dspgd.sweep.store` (the Zarr store),
:mod:`~dspgd.sweep.execute` (in-process and Dask executors), :mod:`~dspgd.sweep.run`
(:func:`run_sweep`), :mod:`~dspgd.sweep.show` (summary and figure),
:mod:`~dspgd.sweep.commands` (the command line). The names below are imported on first use,
so ``import dspgd.sweep`` stays light.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Axis": "config",
    "GridPoint": "config",
    "Sweep": "config",
    "Task": "config",
    "load_sweep": "config",
    "parse_sweep": "config",
    "Failure": "run",
    "SweepRun": "run",
    "run_sweep": "run",
    "open_store": "store",
    "realization_mask": "store",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"dspgd.sweep.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'dspgd.sweep' has no attribute {name!r}")
