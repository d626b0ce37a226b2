"""The unit of work: one point (a method on a point config) for a set of realizations.

:func:`run_point` is what every executor runs, for experiments (all realizations of a point
at once) and sweeps (one chunk of realizations). Its result holds the variables of
:data:`dspgd.quantities.TABLE`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import xarray as xr

from dspgd.config.build import aberration_from, system_from
from dspgd.loop import run_loop
from dspgd.methods import build, fitting_limit
from dspgd.optics.fourier import single_thread_blas
from dspgd.plant.aberrations import StaticAberration
from dspgd.quantities import TABLE

#: A final residual with more than this fraction of the aperture over pi from its median, while
#: its wrapped RMS stays below :data:`STEP_WRAPPED_RMS` rad, holds 2 pi steps (Fig. 12).
STEP_AREA = 0.01
STEP_WRAPPED_RMS = 1.0


def wrap_statistics(phase: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For residuals ``phase`` ``(B, P, P)`` (rad): the RMS of the phase wrapped into
    (-pi, pi] about its median over the aperture, and the fraction of the aperture more than
    pi from that median. A well-corrected residual (small wrapped RMS) with a sizeable such
    area holds regions a whole wave (2 pi) off: the PDI's ambiguity of §5.2. Both ``(B,)``."""
    x = phase[:, mask].astype(np.float64)
    x = x - np.median(x, axis=1, keepdims=True)
    return np.angle(np.exp(1j * x)).std(axis=1), np.mean(np.abs(x) > np.pi, axis=1)


def has_steps(wrapped_rms: np.ndarray, step_fraction: np.ndarray) -> np.ndarray:
    """Which residuals hold 2 pi steps (see :func:`wrap_statistics`)."""
    return (np.asarray(step_fraction) > STEP_AREA) & (np.asarray(wrapped_rms) < STEP_WRAPPED_RMS)


def run_point(
    method: str,
    cfg: dict,
    realizations: Sequence[int],
    callback: Callable[[int], None] | None = None,
) -> xr.Dataset:
    """Run ``method`` on the point config ``cfg`` for ``realizations``.

    Returns a Dataset with dims ``realization`` (the given indices), ``iteration`` (0 = the
    initial state) and, for the saved residual maps, ``map_realization`` (the realizations
    with index below ``experiment.residual_maps``), ``y``, ``x`` and, for the final mirror
    commands, ``actuator`` (this mirror's ``N*N``); its variables are those of
    :data:`~dspgd.quantities.TABLE`, with their ``units`` and ``long_name``. Strehl is
    the true peak Strehl of the noiseless residual, ``metric`` what the controller saw. The
    honest diagnostics are evaluated every ``diagnostics.every`` iterations (NaN at the
    others; :mod:`dspgd.loop`), recorded as the attribute ``diagnostics_every``.

    ``callback(i)`` is called after every iteration ``i``.
    """
    # BLAS on one thread for the whole point (the plant's own per-frame setting then nests
    # without touching the thread pools again); FFTs keep their workers
    with single_thread_blas():
        return _run_point(method, cfg, [int(r) for r in realizations], callback)


def _run_point(method, cfg, realizations, callback) -> xr.Dataset:
    exp = cfg["experiment"]
    system = system_from(cfg)
    aberration = aberration_from(cfg, system, realizations)
    gains = cfg["gains"].get(method, {})
    plant, controller = build(
        method, aberration, system, seed=exp["seed"], realizations=realizations, **gains
    )
    cb = None if callback is None else (lambda i, _record: callback(i))
    history = run_loop(
        plant, controller, exp["iterations"], seed=exp["seed"], callback=cb,
        diagnostics_every=cfg["diagnostics"]["every"],
    )  # fmt: skip
    mask = system.pupil.mask
    final = plant.residual_phase(history.final_commands[:, None], np.array([plant.frame]))[:, 0]
    wrapped, steps = wrap_statistics(final, mask)
    if isinstance(aberration, StaticAberration):  # the screens already built, not regenerated
        screens = aberration.phase(np.array([0]))[:, 0]
        limit = fitting_limit(screens, plant.mirror, tiptilt=plant.tiptilt is not None)
    else:
        limit = np.full(len(realizations), np.nan)
    keep = [b for b, r in enumerate(realizations) if r < exp["residual_maps"]]
    maps = final[keep].astype(np.float64)
    maps -= maps[:, mask].mean(axis=1)[:, None, None]
    maps = np.where(mask, maps, np.nan).astype(np.float32)
    xy = plant.mirror.actuator_xy  # (N*N, 2) m, row-major
    computed = {
        "fitting_limit": np.asarray(limit, dtype=np.float64),
        "final_wrapped_rms": wrapped,
        "final_step_fraction": steps,
        "residual": maps,
        "final_commands": plant.actuator_commands(history.final_commands),
        "actuator_x": xy[:, 0],
        "actuator_y": xy[:, 1],
    }
    data = {}
    for q in TABLE:
        value = getattr(history, q.name) if q.source == "history" else computed[q.name]
        data[q.name] = (q.dims, np.asarray(value, dtype=q.dtype), q.attrs)
    p = system.n_pix
    coords = {
        "realization": realizations,
        "iteration": np.arange(exp["iterations"] + 1),
        "map_realization": [realizations[b] for b in keep],
        "y": np.arange(p),
        "x": np.arange(p),
        "actuator": np.arange(len(xy)),  # an index: concat pads shorter mirrors with NaN
    }
    attrs = {"diagnostics_every": history.attrs["diagnostics_every"]}
    return xr.Dataset(data, coords=coords, attrs=attrs)
