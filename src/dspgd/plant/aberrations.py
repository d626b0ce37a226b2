"""Time-indexed aberration sources for the simulated plant.

An aberration source gives the incident phase of ``B`` realizations at integer sensor frames:
``phase(frames) -> (B, K, P, P)`` for ``frames`` of shape ``(K,)``, non-decreasing across calls
(frames are the plant clock; time never runs backwards except through ``reset()``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol

import numpy as np

from dspgd._validation import check_finite, finite_outside
from dspgd.optics.modes import ModeBasis
from dspgd.optics.pupil import Pupil
from dspgd.random import BatchRNG, Stream


class AberrationSource(Protocol):
    """What the simulated plant needs of an aberration: ``batch``, ``reset()``, ``phase()``.

    Attributes
    ----------
    batch : int
        Number of realizations ``B``.
    """

    batch: int

    def reset(self) -> None:
        """Back to frame 0 (the same realizations again)."""
        ...

    def phase(self, frames: np.ndarray) -> np.ndarray:
        """Incident phase at sensor frames.

        Parameters
        ----------
        frames : numpy.ndarray, shape (K,), int
            Sensor frame indices, non-decreasing across calls (a scalar is one frame).

        Returns
        -------
        numpy.ndarray, shape (B, K, P, P), float32
            Phase in rad of every realization at every frame.
        """
        ...


class StaticAberration:
    """A frozen phase (the paper's static screens): the same ``(B, P, P)`` at every frame.

    Parameters
    ----------
    phase : numpy.ndarray, shape (B, P, P)
        Real phase in rad (stored as float32).

    Attributes
    ----------
    batch : int
        Number of realizations ``B``.
    """

    def __init__(self, phase: np.ndarray) -> None:
        raw = np.asarray(phase)
        if raw.dtype.kind not in "fiu":
            raise TypeError(f"phase has dtype {raw.dtype}: expected a real phase (rad)")
        self._phase = raw.astype(np.float32)
        if self._phase.ndim != 3:
            raise ValueError(f"phase has shape {self._phase.shape}: expected (B, P, P)")
        self.batch = self._phase.shape[0]

    def on_pupil(self, pupil: Pupil) -> None:
        """Check the screens against the plant's pupil (called by the plant).

        The shape must be ``(B, P, P)``; a NaN or infinity outside the aperture is zeroed by
        rule (no result depends on those pixels), one inside is refused, naming its index.

        Parameters
        ----------
        pupil : Pupil
            The plant's pupil grid (``P = pupil.n_pix``).
        """
        p = pupil.n_pix
        if self._phase.shape[1:] != (p, p):
            raise ValueError(
                f"phase has shape {self._phase.shape}: expected ({self.batch}, {p}, {p}) "
                f"for the pupil of n_pix={p}"
            )
        self._phase = finite_outside(self._phase, pupil.mask)
        check_finite("phase", self._phase)

    def reset(self) -> None:
        """Back to frame 0 (a no-op for a source without state)."""

    def phase(self, frames: np.ndarray) -> np.ndarray:
        """Incident phase at sensor frames.

        Parameters
        ----------
        frames : numpy.ndarray, shape (K,), int
            Sensor frame indices, non-decreasing across calls (a scalar is one frame).

        Returns
        -------
        numpy.ndarray, shape (B, K, P, P), float32
            Phase in rad (a read-only broadcast view) of every realization at every frame.
        """
        return repeated_frames(self._phase, len(np.atleast_1d(frames)))


def repeated_frames(phase: np.ndarray, k: int) -> np.ndarray:
    """``phase`` ``(B, P, P)`` at ``k`` frames: a read-only view ``(B, k, P, P)``.

    Parameters
    ----------
    phase : numpy.ndarray, shape (B, P, P)
        The frozen phase.
    k : int
        Frames ``K``.

    Returns
    -------
    numpy.ndarray, shape (B, K, P, P)
        A view of ``phase`` (no copy; one frame: a plain view, without ``broadcast_to``'s
        cost).
    """
    if k != 1:
        return np.broadcast_to(phase[:, None], (phase.shape[0], k) + phase.shape[1:])
    view = phase[:, None]
    view.flags.writeable = False
    return view


class ModalProcess:
    """Phase from a stepped modal process (e.g. the paper's AR(1) Zernike model, §5.3).

    Parameters
    ----------
    model : ZernikeAR1
        Object with ``initial(batch, rng) -> (B, M)`` and ``step(coeffs, rng) -> (B, M)``
        (see :class:`dspgd.optics.turbulence.ZernikeAR1`).
    basis : ModeBasis
        Basis of the ``M`` modes turning coefficients into phase (e.g. the
        :class:`~dspgd.optics.zernike.ZernikeBasis` of ``model.basis(pupil)``).
    seed : int
        Seed of the process noise.
    realizations : sequence of int
        Realization ids; the process noise of realization ``i`` comes from its own stream
        (``B = len(realizations)``).
    """

    def __init__(
        self, model: object, basis: ModeBasis, seed: int, realizations: Sequence[int]
    ) -> None:
        self.model = model
        self.basis = basis
        self.seed = seed
        self.realizations = list(realizations)
        self.batch = len(self.realizations)
        self.reset()

    def reset(self) -> None:
        """Back to frame 0: re-seeds the process and draws the initial coefficients again."""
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
        """Modal coefficients at sensor frames.

        Parameters
        ----------
        frames : numpy.ndarray, shape (K,), int
            Sensor frame indices, non-decreasing across calls.

        Returns
        -------
        numpy.ndarray, shape (B, K, M)
            Coefficients in rad RMS (Noll-normalised modes).
        """
        out = []
        for f in np.atleast_1d(frames):
            self._advance_to(int(f))
            out.append(self._coeffs)
        return np.stack(out, axis=1)

    def phase(self, frames: np.ndarray) -> np.ndarray:
        """Incident phase at sensor frames.

        Parameters
        ----------
        frames : numpy.ndarray, shape (K,), int
            Sensor frame indices, non-decreasing across calls (a scalar is one frame).

        Returns
        -------
        numpy.ndarray, shape (B, K, P, P), float32
            Phase in rad of every realization at every frame.
        """
        return self.basis.phase(self.coefficients(frames))


class FrameFunction:
    """Phase given by a function of the frame index (frozen flow).

    Parameters
    ----------
    fn : callable
        ``fn(frame) -> (B, P, P)`` phase in rad for an int frame index.
    batch : int
        Number of realizations ``B`` that ``fn`` returns.
    """

    def __init__(self, fn: Callable[[int], np.ndarray], batch: int) -> None:
        self.fn = fn
        self.batch = batch

    def reset(self) -> None:
        """Back to frame 0 (a no-op for a source without state)."""

    def phase(self, frames: np.ndarray) -> np.ndarray:
        """Incident phase at sensor frames.

        Parameters
        ----------
        frames : numpy.ndarray, shape (K,), int
            Sensor frame indices, non-decreasing across calls (a scalar is one frame).

        Returns
        -------
        numpy.ndarray, shape (B, K, P, P)
            Phase in rad of every realization at every frame.
        """
        return np.stack([self.fn(int(f)) for f in np.atleast_1d(frames)], axis=1)
