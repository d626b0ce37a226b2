"""What a worker runs: one grid point on one chunk of realizations.

Kept small and import-light: Dask ships a reference to :func:`run_task` to the workers, which
import it from the installed ``dspgd`` (workers need the same dspgd version as the client).
"""

from __future__ import annotations

from collections.abc import Sequence

import xarray as xr

from dspgd.quantities import PER_REALIZATION, QUANTITIES, SWEPT
from dspgd.study.compute import run_point

#: Every stored variable of a task's result (``frames`` is per point and iteration).
VARIABLES = SWEPT

__all__ = ["PER_REALIZATION", "QUANTITIES", "VARIABLES", "run_task"]


def run_task(method: str, config: dict, realizations: Sequence[int]) -> xr.Dataset:
    """Run ``method`` with the point ``config`` on ``realizations``.

    Seeding: the task uses the study's ``experiment.seed`` unchanged; realization ``r`` draws
    from its own streams keyed by ``(seed, r, stream)`` (:mod:`dspgd.random`), so a result does
    not depend on which task, chunk or worker computed it.

    Parameters
    ----------
    method : str
        A registered method.
    config : dict
        The checked point config.
    realizations : sequence of int
        The realizations to run.

    Returns
    -------
    xarray.Dataset
        The Dataset of :func:`dspgd.study.compute.run_point` without the residual maps: the
        variables of :data:`dspgd.quantities.SWEPT`.
    """
    ds = run_point(method, config, list(realizations))
    return ds[list(VARIABLES)].drop_vars(["map_realization", "y", "x", "actuator"], errors="ignore")
