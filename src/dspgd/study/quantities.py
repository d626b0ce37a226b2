"""The recorded quantities: one table, with dims, dtype, units and long names.

Every store (the NetCDF results of an experiment, the Zarr store of a sweep) and every task
result is laid out from :data:`TABLE`: a new recorded quantity is one more entry here (and,
for a ``history`` quantity, the attribute of :class:`dspgd.loop.History` it reads). Dims are
those of one task's result; a store prepends its own axes (``method_name``,
``configuration`` or the sweep axes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Quantity:
    """One recorded variable.

    Parameters
    ----------
    name:
        Variable name in every store.
    dims:
        Dims of one task's result: ``("realization", "iteration")``, ``("realization",)``,
        ``("iteration",)`` or ``("map_realization", "y", "x")``.
    units:
        CF units string (``"1"``: dimensionless).
    long_name:
        CF long name.
    source:
        ``"history"``: read from the :class:`~dspgd.loop.History` attribute of the same name;
        ``"point"``: computed by :func:`dspgd.study.compute.run_point`.
    dtype:
        Stored dtype (``float64``, ``float32``, ``int64`` or ``bool``).
    swept:
        Stored in a sweep's Zarr store too (the residual maps are not).
    """

    name: str
    dims: tuple[str, ...]
    units: str
    long_name: str
    source: str = "history"
    dtype: str = "float64"
    swept: bool = True

    @property
    def fill(self):
        """Value of a not yet written element in a store."""
        kind = np.dtype(self.dtype).kind
        return np.nan if kind == "f" else (False if kind == "b" else 0)

    @property
    def attrs(self) -> dict[str, str]:
        return {"units": self.units, "long_name": self.long_name}


RI = ("realization", "iteration")

#: Every recorded variable, in store order.
TABLE: tuple[Quantity, ...] = (
    Quantity("strehl", RI, "1", "Strehl ratio (true image peak of the noiseless residual)"),
    Quantity("strehl_on_axis", RI, "1", "on-axis Strehl ratio (tilt included)"),
    Quantity("metric", RI, "1", "global metric seen by the controller (noise included)"),
    Quantity("residual_rms", RI, "rad", "residual wavefront RMS (piston removed)"),
    Quantity("eta", RI, "1", "correlation eta_E of perturbation and residual (Eq. 15b)"),
    Quantity("eta_step", RI, "1", "correlation of the command step and the residual"),
    Quantity("frames", ("iteration",), "1", "sensor frames consumed (calibration included)",
             dtype="int64"),
    Quantity("fitting_limit", ("realization",), "1",
             "Strehl of the mirror's least-squares fit of the static screen (NaN: dynamic)",
             source="point"),
    Quantity("fitting_limit_now", RI, "1",
             "instantaneous fitting limit: Strehl of the mirror's least-squares fit of the "
             "current incident phase (the static fitting limit for a frozen screen)"),
    Quantity("final_wrapped_rms", ("realization",), "rad",
             "final residual RMS wrapped to (-pi, pi] about its median", source="point"),
    Quantity("final_step_fraction", ("realization",), "1",
             "aperture fraction of the final residual more than pi from its median",
             source="point"),
    Quantity("diverged", ("realization",), "1",
             "realization flagged as diverged (non-finite, or its seen metric collapsed)",
             dtype="bool"),
    Quantity("divergence_iteration", ("realization",), "1",
             "iteration at which the divergence flag was raised (-1: healthy)", dtype="int64"),
    Quantity("residual", ("map_realization", "y", "x"), "rad",
             "final residual phase (piston removed, NaN outside the pupil)", source="point",
             dtype="float32", swept=False),
)  # fmt: skip

BY_NAME: dict[str, Quantity] = {q.name: q for q in TABLE}

#: Per-iteration quantities of every realization, read from the loop's history.
QUANTITIES: tuple[str, ...] = tuple(q.name for q in TABLE if q.dims == RI and q.source == "history")

#: Per-realization variables (one value per realization).
PER_REALIZATION: tuple[str, ...] = tuple(q.name for q in TABLE if q.dims == ("realization",))

#: Variables of a sweep store's task region.
SWEPT: tuple[str, ...] = tuple(q.name for q in TABLE if q.swept)

#: Attributes of extra variables that are not results (store bookkeeping).
BOOKKEEPING = {
    "done": {"units": "1", "long_name": "task (grid point, realization chunk) written"},
    "checksum": {
        "units": "1",
        "long_name": "digest of the task's written data (verified on resume)",
    },
    "configuration_set": {"units": "1", "long_name": "config changes of the configuration (JSON)"},
}


def annotate(ds) -> None:
    """Set ``units`` and ``long_name`` on every known variable of ``ds`` (in place) and
    ``Conventions = "CF-1.10"`` on the dataset."""
    for name in ds.data_vars:
        attrs = BY_NAME[name].attrs if name in BY_NAME else BOOKKEEPING.get(name)
        if attrs:
            ds[name].attrs.update(attrs)
    ds.attrs["Conventions"] = "CF-1.10"
