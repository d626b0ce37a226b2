"""Run a controller against a plant and record the history, batched over realizations.

Per iteration and realization :func:`run_loop` records

* ``strehl``: the true Strehl of the corrected, noiseless wavefront at the image peak
  (no PSF sampling error; see ``SimulatedPlant.evaluate``),
* ``strehl_on_axis``: the exact on-axis Strehl, tilt included,
* ``strehl_peak``: the PSF-maximum Strehl (J4 on the sampled PSF), if asked,
* ``metric``: the global metric the controller saw (noisy if the plant is noisy),
* ``residual_rms``: RMS residual phase (rad, piston removed),
* ``eta``: the correlation coefficient eta_E (Eq. 15b) between the perturbation and the
  residual wavefront in Zernike space (modes from tip),
* ``eta_step``: the same between the update actually taken and the negative residual
  (positive = a step towards the flat wavefront),
* ``frames``: sensor frames consumed since the start, calibration included.

The honest quantities come from the plant's ``evaluate`` (only simulated plants have it); a
plant without it (a bench) gets only ``metric`` and ``frames``. Index 0 is the state before
the first iteration. The diagnostics cost about one PSF and one small matrix Fourier transform
per realization and iteration (24 ms for B = 50 on 2 cores), beside the controller's own
frames.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from dspgd._validation import check_int
from dspgd.random import BatchRNG, Stream


@dataclass
class History:
    """Recorded run: arrays of shape ``(B, iterations + 1)`` (``frames``: ``(iterations + 1,)``)."""

    strehl: np.ndarray
    strehl_on_axis: np.ndarray
    metric: np.ndarray
    residual_rms: np.ndarray
    eta: np.ndarray
    eta_step: np.ndarray
    frames: np.ndarray
    strehl_peak: np.ndarray | None = None
    final_commands: np.ndarray | None = None
    attrs: dict = field(default_factory=dict)

    @property
    def iterations(self) -> int:
        return self.frames.shape[0] - 1

    def arrays(self) -> dict[str, np.ndarray]:
        """The per-iteration arrays by name (``strehl_peak`` only if recorded)."""
        out = {
            "strehl": self.strehl,
            "strehl_on_axis": self.strehl_on_axis,
            "metric": self.metric,
            "residual_rms": self.residual_rms,
            "eta": self.eta,
            "eta_step": self.eta_step,
        }
        if self.strehl_peak is not None:
            out["strehl_peak"] = self.strehl_peak
        return out


def correlation(b: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Normalised correlation ``sum(b a) / (|b| |a|)`` over the last axis (Eq. 15b); 0 where a
    norm vanishes."""
    num = np.sum(a * b, axis=-1)
    den = np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1)
    return np.divide(num, den, out=np.zeros_like(num), where=den > 0)


def run_loop(
    plant,
    controller,
    iterations: int,
    seed: int = 0,
    peak_strehl: bool = False,
    callback: Callable[[int, dict], None] | None = None,
) -> History:
    """Run ``controller`` on ``plant`` for ``iterations`` iterations.

    Parameters
    ----------
    plant:
        A :class:`dspgd.plant.Plant` (``reset()`` is called first).
    controller:
        A :class:`dspgd.control.base.Controller`.
    seed:
        Seed of the controller's perturbations; realization ``i`` (``plant.realizations[i]``
        if the plant has them) draws from its own stream, so a batch reproduces the same
        realizations run one by one.
    peak_strehl:
        Also record the PSF-maximum Strehl (one extra PSF per iteration).
    callback:
        Called as ``callback(iteration, record)`` after each iteration (progress, logging).
    """
    iterations = check_int("iterations", iterations, minimum=0)
    b = plant.batch
    realizations = getattr(plant, "realizations", range(b))
    rng = BatchRNG(seed, realizations, stream=Stream.LOOP)
    plant.reset()
    controller.start(plant, rng)
    honest = hasattr(plant, "evaluate")
    shape = (b, iterations + 1)
    strehl = np.full(shape, np.nan)
    on_axis = np.full(shape, np.nan)
    resid = np.full(shape, np.nan)
    metric = np.full(shape, np.nan)
    eta = np.full(shape, np.nan)
    eta_step = np.full(shape, np.nan)
    peak = np.full(shape, np.nan) if peak_strehl and honest else None
    frames = np.zeros(iterations + 1, dtype=np.int64)
    frames[0] = getattr(controller, "calibration_frames", 0)

    def record(i: int, u: np.ndarray) -> dict | None:
        if not honest:
            return None
        d = plant.evaluate(u, peak_strehl=peak is not None)
        strehl[:, i] = d["strehl"]
        on_axis[:, i] = d["strehl_on_axis"]
        resid[:, i] = d["residual_rms"]
        if peak is not None:
            peak[:, i] = d["strehl_peak"]
        return d

    state = record(0, controller.commands)
    for i in range(1, iterations + 1):
        u_before = np.array(controller.commands, copy=True)
        info = controller.step(plant)
        u_after = controller.commands
        metric[:, i] = info.metric
        frames[i] = frames[i - 1] + info.frames
        new_state = record(i, u_after)
        if honest:
            res_before = state["residual_modes"]
            if info.perturbation is not None:
                eta[:, i] = correlation(plant.command_modes(info.perturbation), res_before)
            eta_step[:, i] = correlation(plant.command_modes(u_after - u_before), -res_before)
        state = new_state
        if callback is not None:
            callback(i, {"strehl": strehl[:, i], "metric": metric[:, i], "frames": frames[i]})
    return History(
        strehl=strehl,
        strehl_on_axis=on_axis,
        metric=metric,
        residual_rms=resid,
        eta=eta,
        eta_step=eta_step,
        frames=frames,
        strehl_peak=peak,
        final_commands=np.array(controller.commands, copy=True),
        attrs={"controller": getattr(controller, "name", type(controller).__name__), "seed": seed},
    )
