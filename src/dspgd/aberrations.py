"""Time-indexed aberration sources for the simulated plant.

An aberration source gives the incident phase of ``B`` realizations at integer sensor frames:
``phase(frames) -> (B, K, P, P)`` for ``frames`` of shape ``(K,)``, non-decreasing across calls
(frames are the plant clock; time never runs backwards except through ``reset()``).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from dspgd._validation import check_finite, finite_outside
from dspgd.optics.zernike import ZernikeBasis
from dspgd.random import BatchRNG, Stream


class AberrationSource(Protocol):
    batch: int

    def reset(self) -> None: ...

    def phase(self, frames: np.ndarray) -> np.ndarray: ...


class StaticAberration:
    """A frozen phase (the paper's static screens): the same ``(B, P, P)`` at every frame."""

    def __init__(self, phase: np.ndarray) -> None:
        raw = np.asarray(phase)
        if raw.dtype.kind not in "fiu":
            raise TypeError(f"phase has dtype {raw.dtype}: expected a real phase (rad)")
        self._phase = raw.astype(np.float32)
        if self._phase.ndim != 3:
            raise ValueError(f"phase has shape {self._phase.shape}: expected (B, P, P)")
        self.batch = self._phase.shape[0]

    def on_pupil(self, pupil) -> None:
        """Check the screens against the plant's pupil (called by the plant): shape
        ``(B, P, P)``; a NaN or infinity outside the aperture is zeroed by rule (no result
        depends on those pixels), one inside is refused, naming its index."""
        p = pupil.n_pix
        if self._phase.shape[1:] != (p, p):
            raise ValueError(
                f"phase has shape {self._phase.shape}: expected ({self.batch}, {p}, {p}) "
                f"for the pupil of n_pix={p}"
            )
        self._phase = finite_outside(self._phase, pupil.mask)
        check_finite("phase", self._phase)

    def reset(self) -> None:
        pass

    def phase(self, frames: np.ndarray) -> np.ndarray:
        k = len(np.atleast_1d(frames))
        return np.broadcast_to(self._phase[:, None], (self.batch, k) + self._phase.shape[1:])


class ModalProcess:
    """Phase from a stepped modal process (e.g. the paper's AR(1) Zernike model, §5.3).

    Parameters
    ----------
    model:
        Object with ``initial(batch, rng) -> (B, M)`` and ``step(coeffs, rng) -> (B, M)``
        (see :class:`dspgd.optics.turbulence.ZernikeAR1`).
    basis:
        Zernike basis of the ``M`` modes, turning coefficients into phase.
    seed, realizations:
        The process noise of realization ``i`` comes from its own stream.
    """

    def __init__(self, model, basis: ZernikeBasis, seed: int, realizations) -> None:
        self.model = model
        self.basis = basis
        self.seed = seed
        self.realizations = list(realizations)
        self.batch = len(self.realizations)
        self.reset()

    def reset(self) -> None:
        self._rng = BatchRNG(self.seed, self.realizations, stream=Stream.AR1)
        self._coeffs = self.model.initial(self.batch, self._rng)
        self._frame = 0

    def _advance_to(self, frame: int) -> None:
        if frame < self._frame:
            raise ValueError(f"frame={frame}: the process is at frame {self._frame} (reset first)")
        while self._frame < frame:
            self._coeffs = self.model.step(self._coeffs, self._rng)
            self._frame += 1

    def coefficients(self, frames: np.ndarray) -> np.ndarray:
        """Modal coefficients at ``frames``: ``(B, K, M)``."""
        out = []
        for f in np.atleast_1d(frames):
            self._advance_to(int(f))
            out.append(self._coeffs)
        return np.stack(out, axis=1)

    def phase(self, frames: np.ndarray) -> np.ndarray:
        return self.basis.phase(self.coefficients(frames))


class FrameFunction:
    """Phase given by a function of the frame index ``fn(frame) -> (B, P, P)`` (frozen flow)."""

    def __init__(self, fn, batch: int) -> None:
        self.fn = fn
        self.batch = batch

    def reset(self) -> None:
        pass

    def phase(self, frames: np.ndarray) -> np.ndarray:
        return np.stack([self.fn(int(f)) for f in np.atleast_1d(frames)], axis=1)
