"""The study engine: one way to run the points of any study, resume it and store its results.

An experiment (``dspgd run`` / ``dspgd paper``) and a sweep (``dspgd sweep``) are two kinds of
study (:class:`~dspgd.study.engine.Study`): their points come from :mod:`dspgd.config`, their
tasks run through one executor, and their store says what is done and writes each result as
it arrives. :func:`~dspgd.study.engine.run_study` runs any of them.

=====================  ==================================================================
module                 what
=====================  ==================================================================
``engine``             :class:`Study`, :func:`run_study`, :func:`run_tasks`: resume,
                       progress, failures, Ctrl-C
``executors``          in this process, a process pool, or Dask
``compute``            :func:`run_point`: the unit of work (one point, some realizations)
``experiment``         the experiment as a study: NetCDF parts, combined results
``sweep``              the sweep as a study: one Zarr store
``task``               what a sweep's worker runs
``netcdf_store``       the experiment's store (parts, checksums, results files)
``zarr_store``         the sweep's store (regions, digests, ``done`` flags)
``show``               a sweep store's summary and figure
``integrity``          digests and one-line write errors
``lock``               one writer per store
``console``            the one-line log of a run
=====================  ==================================================================

The names below are imported on first use, so ``import dspgd.study`` stays light.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Failure": "engine",
    "Interrupted": "engine",
    "Study": "engine",
    "StudyRun": "engine",
    "run_study": "engine",
    "combine": "experiment",
    "run_experiment": "experiment",
    "run_experiments": "experiment",
    "run_point": "compute",
    "open_results": "netcdf_store",
    "write_results": "netcdf_store",
    "run_sweep": "sweep",
    "open_store": "zarr_store",
    "realization_mask": "zarr_store",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"dspgd.study.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'dspgd.study' has no attribute {name!r}")
