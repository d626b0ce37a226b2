"""What a worker runs: one grid point on one chunk of realizations.

Kept small and import-light: Dask ships a reference to :func:`run_task` to the workers, which
import it from the installed ``dspgd`` (workers need the same dspgd version as the client).
"""

from __future__ import annotations

from collections.abc import Sequence

import xarray as xr

from dspgd.experiments.runner import QUANTITIES, run_point

#: Per-realization variables of a task's result, besides the :data:`QUANTITIES`.
PER_REALIZATION = ("fitting_limit", "final_wrapped_rms", "final_step_fraction")

#: Every stored variable of a task's result (``frames`` is per point and iteration).
VARIABLES = (*QUANTITIES, *PER_REALIZATION, "frames")


def run_task(method: str, config: dict, realizations: Sequence[int]) -> xr.Dataset:
    """Run ``method`` with the point ``config`` on ``realizations``.

    Seeding: the task uses the study's ``experiment.seed`` unchanged; realization ``r`` draws
    from its own streams keyed by ``(seed, r, stream)`` (:mod:`dspgd.random`), so a result does
    not depend on which task, chunk or worker computed it.

    Returns the Dataset of :func:`dspgd.experiments.runner.run_point` without the residual
    maps: :data:`QUANTITIES` ``(realization, iteration)``, ``fitting_limit``,
    ``final_wrapped_rms`` and ``final_step_fraction`` ``(realization,)``, ``frames``
    ``(iteration,)``.
    """
    ds = run_point(method, config, list(realizations))
    return ds[list(VARIABLES)].drop_vars(["map_realization", "y", "x"], errors="ignore")
