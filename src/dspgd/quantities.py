"""The recorded quantities: one table, with dims, dtype, units and long names.

Every store (the NetCDF results of an experiment, the Zarr store of a sweep) and every task
result is laid out from :data:`TABLE`: a new recorded quantity is one more entry here (and,
for a ``history`` quantity, the attribute of :class:`dspgd.loop.History` it reads). Dims are
those of one task's result; a store prepends its own axes (``method_name``,
``configuration`` or the sweep axes). :data:`COORDINATES` gives the coordinate variables their
CF attributes (``cf_xarray`` finds ``x``/``y`` as the X/Y axes and ``realization`` by its CF
standard name).

Final mirror commands
---------------------
``final_commands`` ``(realization, actuator)`` holds the actuator commands the mirror holds
after the last iteration (rad: the mirror's phase at an actuator per unit command; the
controller's commands mapped onto the actuators where a method commands through a matrix,
the stroke limit applied), so that ``mirror.phase(final_commands)`` plus the screen is the
final residual. The methods of one experiment drive mirrors of different sizes (an ``N x N``
centred mirror, the WFC's ``(N+1) x (N+1)`` Fried mirror; ``N`` may change between
configurations), so the ``actuator`` dim of a results file is as long as the largest of them
and a shorter mirror's entries are NaN past its ``N*N`` actuators. ``actuator_x`` and
``actuator_y`` ``(actuator,)`` give each actuator's centre in metres on the pupil (from the
optical axis; NaN where padded): every mirror is a square grid flattened row-major (actuator
``n = i*N + j``, row ``i`` along y), so ``final_commands[..., :N*N].reshape(..., N, N)`` is the
command map on the mirror's grid, with ``N*N`` the count of finite ``actuator_x``. They are
not in a sweep's Zarr store (``swept = False``): its arrays are created whole before any task
runs, when the actuator count of each point (method and swept ``mirror.n_actuators``) is not
known yet, and a sweep is read for its statistics; a sweep's point is rerun as an experiment
(``dspgd run``) to get its commands.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Quantity:
    """One recorded variable.

    Parameters
    ----------
    name : str
        Variable name in every store.
    dims : tuple of str
        Dims of one task's result: ``("realization", "iteration")``, ``("realization",)``,
        ``("iteration",)``, ``("map_realization", "y", "x")``, ``("realization",
        "actuator")`` or ``("actuator",)`` (the final mirror commands and the actuator
        positions: ``actuator`` is padded with NaN to the experiment's largest mirror, see
        "Final mirror commands" in the module docstring).
    units : str
        CF units string (``"1"``: dimensionless).
    long_name : str
        CF long name.
    source : {"history", "point"}, default "history"
        ``"history"``: read from the :class:`~dspgd.loop.History` attribute of the same name;
        ``"point"``: computed by :func:`dspgd.study.compute.run_point`.
    dtype : str, default "float64"
        Stored dtype (``float64``, ``float32``, ``int64`` or ``bool``).
    swept : bool, default True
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
        """float or bool or int: value of a not yet written element in a store (NaN, False
        or 0 by dtype)."""
        kind = np.dtype(self.dtype).kind
        return np.nan if kind == "f" else (False if kind == "b" else 0)

    @property
    def attrs(self) -> dict[str, str]:
        """dict of str to str: the CF ``units`` and ``long_name`` of the variable."""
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
    Quantity("final_commands", ("realization", "actuator"), "rad",
             "mirror commands after the last iteration (NaN: past this mirror's actuators)",
             source="point", swept=False),
    Quantity("actuator_x", ("actuator",), "m",
             "actuator centre x on the pupil, from the optical axis (NaN: padding)",
             source="point", swept=False),
    Quantity("actuator_y", ("actuator",), "m",
             "actuator centre y on the pupil, from the optical axis (NaN: padding)",
             source="point", swept=False),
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
    "peak_rss": {
        "units": "byte",
        "long_name": "peak resident memory of the process running the point",
    },
    "point_seconds": {"units": "s", "long_name": "wall time of the point"},
}


#: CF attributes of the coordinate variables of every store (string coordinates get no
#: ``units``). ``realization`` has the CF standard name of an ensemble member's index; ``x``
#: and ``y`` (pupil pixel indices, ``D / n_pix`` apart, the optical axis between the middle
#: pixels) are the X and Y axes.
COORDINATES: dict[str, dict[str, str]] = {
    "method_name": {"long_name": "method (controller id, as in `dspgd list`)"},
    "configuration": {"long_name": "configuration label"},
    "realization": {
        "standard_name": "realization",
        "long_name": "realization index (phase screen and random streams)",
        "units": "1",
    },
    "iteration": {"long_name": "controller iteration (0: before the first)", "units": "1"},
    "map_realization": {"long_name": "realization of the saved residual map", "units": "1"},
    "y": {"long_name": "pupil pixel row (y)", "units": "1", "axis": "Y"},
    "x": {"long_name": "pupil pixel column (x)", "units": "1", "axis": "X"},
    "actuator": {
        "long_name": "mirror actuator index (row-major on the mirror's N x N grid)",
        "units": "1",
    },
    "chunk": {"long_name": "realization chunk of a sweep task", "units": "1"},
}


def annotate(ds) -> None:
    """Set ``units`` and ``long_name`` on every known variable of ``ds``, the
    :data:`COORDINATES` attributes on its known coordinates (in place), and
    ``Conventions = "CF-1.10"`` on the dataset."""
    for name in ds.data_vars:
        attrs = BY_NAME[name].attrs if name in BY_NAME else BOOKKEEPING.get(name)
        if attrs:
            ds[name].attrs.update(attrs)
    for name in ds.coords:
        if name in COORDINATES:
            ds[name].attrs.update(COORDINATES[name])
    ds.attrs["Conventions"] = "CF-1.10"
