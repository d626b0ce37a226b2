"""Detector model: photon (shot) noise, read noise, saturation and analogue-to-digital conversion.

A :class:`Detector` turns a noiseless intensity image into what a camera reports. The chain, each
stage optional, is

1. **Exposure**: the image is scaled so that each frame holds ``photons`` photo-electrons in
   expectation, or, given ``reference_total`` (fixed exposure, the physical case for a sensor
   whose transmitted light depends on the wavefront, like the PDI), so that a frame whose
   intensity sums to ``reference_total`` holds ``photons`` (``photons=None``: no scaling, the
   input stays in its own units and no photon noise is drawn).
2. **Photon noise**: every pixel is replaced by a Poisson draw of its expected electrons.
3. **Read noise**: Gaussian, ``read_noise`` electrons RMS per pixel.
4. **Saturation**: clipped to ``[0, full_scale]`` electrons (the full well / ADC range).
5. **Quantisation**: ``bit_depth`` bits, ``full_scale`` electrons on the top code
   ``2**bit_depth - 1`` (the paper's 8-bit camera: 256 grey levels, codes 0..255), rounded to
   the nearest code.

Output units are **electrons** (after quantisation: the code times the conversion gain
``full_scale / (2**bit_depth - 1)`` electrons per ADU), so sums over regions and centres of
gravity mean the same thing with or without quantisation; ``counts / gain`` gives the integer
ADU. With ``photons=None`` the "electrons" are the units of the input image.

Randomness comes from :class:`dspgd.random.BatchRNG`: row ``b`` of the batch draws from generator
``b`` only (Poisson first, then read noise), so reading a batch or reading its rows one by one
with ``BatchRNG(seed, [b])`` gives identical frames. Pass the same ``BatchRNG`` every frame: its
generators advance, so consecutive frames get fresh noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dspgd._validation import check_int, check_real
from dspgd.random import BatchRNG, Stream, as_batch_rng

#: Sub-stream used when ``read`` gets an integer seed (keeps detector noise independent of
#: screens and perturbations drawn from the same seed on stream 0).
DETECTOR_STREAM = int(Stream.DETECTOR)


@dataclass(frozen=True)
class Detector:
    """A camera (or photodiode array) with shot noise, read noise, full well and ADC.

    With every option off, :meth:`read` returns its input unchanged (as float32).

    Parameters
    ----------
    photons : float, optional
        Expected photo-electrons per frame (> 0), summed over the frame's pixels (see
        ``read``'s ``frame_ndim``). ``None``: no exposure scaling and no photon noise.
    read_noise : float, default 0.0
        Gaussian read noise, electrons RMS per pixel (>= 0; 0: none). With ``photons=None``
        it is in the input's units.
    bit_depth : int, optional
        ADC resolution in bits (1..32); ``None``: no quantisation. Requires ``full_scale``.
    full_scale : float, optional
        Electrons at saturation (> 0), mapped to the top code ``2**bit_depth - 1``. Without
        ``bit_depth`` it is a pure full-well clip. ``None``: no clipping (read noise may then
        give negative values).
    """

    photons: float | None = None
    read_noise: float = 0.0
    bit_depth: int | None = None
    full_scale: float | None = None

    def __post_init__(self) -> None:
        if self.photons is not None:
            object.__setattr__(
                self, "photons", check_real("photons", self.photons, minimum=0.0, inclusive=False)
            )
        object.__setattr__(self, "read_noise", check_real("read_noise", self.read_noise, 0.0))
        if self.bit_depth is not None:
            check_int("bit_depth", self.bit_depth, minimum=1, maximum=32)
            if self.full_scale is None:
                raise ValueError(
                    f"full_scale=None with bit_depth={self.bit_depth}: a digitising detector "
                    "needs full_scale (electrons on the top code)"
                )
        if self.full_scale is not None:
            object.__setattr__(
                self,
                "full_scale",
                check_real("full_scale", self.full_scale, minimum=0.0, inclusive=False),
            )

    # --- derived quantities ----------------------------------------------------------------

    @property
    def levels(self) -> int | None:
        """int or None: number of ADC codes ``2**bit_depth`` (None without quantisation)."""
        return None if self.bit_depth is None else 2**self.bit_depth

    @property
    def gain(self) -> float | None:
        """float or None: conversion gain in electrons per ADU,
        ``full_scale / (2**bit_depth - 1)`` (None without quantisation)."""
        if self.bit_depth is None:
            return None
        return self.full_scale / (2**self.bit_depth - 1)

    @property
    def has_noise(self) -> bool:
        """bool: whether :meth:`read` draws random numbers (photon or read noise)."""
        return self.photons is not None or self.read_noise > 0.0

    @property
    def is_ideal(self) -> bool:
        """bool: True when :meth:`read` is the identity (every stage off)."""
        return self.photons is None and self.read_noise == 0.0 and self.full_scale is None

    # --- reading ---------------------------------------------------------------------------

    def _frame_axes(self, x: np.ndarray, frame_ndim: int | None) -> tuple[int, ...]:
        if x.ndim < 1:
            raise ValueError(f"intensity has shape {x.shape}: expected (B, ...) with a batch axis")
        if frame_ndim is None:
            return tuple(range(1, x.ndim))
        check_int("frame_ndim", frame_ndim, minimum=0)
        if frame_ndim > x.ndim - 1:
            raise ValueError(
                f"frame_ndim={frame_ndim}: intensity of shape {x.shape} has only "
                f"{x.ndim - 1} axes after the batch axis"
            )
        return tuple(range(x.ndim - frame_ndim, x.ndim))

    def _expose(
        self, x: np.ndarray, frame_ndim: int | None, reference_total: float | None = None
    ) -> np.ndarray:
        """Expected electrons per pixel (float64): frames scaled to ``photons``, or by the fixed
        factor ``photons / reference_total``."""
        axes = self._frame_axes(x, frame_ndim)
        if np.any(x < 0):
            raise ValueError("intensity has negative values: expected a non-negative image")
        if reference_total is not None:
            check_real("reference_total", reference_total, minimum=0.0, inclusive=False)
            return x * (self.photons / reference_total)
        total = x.sum(axis=axes, keepdims=True, dtype=np.float64)
        scale = np.divide(self.photons, total, out=np.zeros_like(total), where=total > 0)
        return x * scale

    def _digitise(self, e: np.ndarray) -> np.ndarray:
        """Saturation and quantisation (in place where possible); float32 electrons."""
        e = np.asarray(e, dtype=np.float32)
        if self.full_scale is not None:
            np.clip(e, 0.0, self.full_scale, out=e)
        if self.bit_depth is not None:
            g = np.float32(self.gain)
            e /= g
            np.rint(e, out=e)
            np.clip(e, 0.0, np.float32(2**self.bit_depth - 1), out=e)
            e *= g
        return e

    def read(
        self,
        intensity: np.ndarray,
        rng: BatchRNG | int | None = None,
        frame_ndim: int | None = None,
        reference_total: float | None = None,
    ) -> np.ndarray:
        """Detector output for a batch of noiseless intensity images.

        Parameters
        ----------
        intensity : numpy.ndarray, shape (B, ..., *frame)
            Non-negative image; axis 0 is the realization axis.
        rng : BatchRNG or int or None, optional
            A :class:`BatchRNG` with ``B`` realizations, or an int seed (realizations
            ``0..B-1`` on :data:`DETECTOR_STREAM`). Required when the detector is noisy.
        frame_ndim : int, optional
            Number of trailing axes that form one frame (the set of pixels that shares
            ``photons``). ``None``: every axis after the batch axis. Axes between the batch
            axis and the frame are successive frames of the same realization.
        reference_total : float, optional
            Fixed exposure: the intensity sum of a frame that holds exactly ``photons``
            photo-electrons (None: every frame is normalised to ``photons``).

        Returns
        -------
        numpy.ndarray, shape of ``intensity``, float32
            Counts in electrons (see the module notes).
        """
        x = np.asarray(intensity)
        self._frame_axes(x, frame_ndim)
        if self.is_ideal:
            return x.astype(np.float32, copy=True)
        gen = None
        if self.has_noise:
            if rng is None:
                raise ValueError(
                    "rng=None: a seed or a BatchRNG is required by a noisy detector "
                    f"(photons={self.photons}, read_noise={self.read_noise})"
                )
            gen = as_batch_rng(rng, x.shape[0], stream=DETECTOR_STREAM)
        if self.photons is not None:
            e = gen.poisson(self._expose(x, frame_ndim, reference_total)).astype(np.float32)
        else:
            e = x.astype(np.float32, copy=True)
        if self.read_noise > 0.0:
            noise = gen.standard_normal(x.shape[1:], dtype=np.float32)
            noise *= np.float32(self.read_noise)
            e += noise
        return self._digitise(e)

    def noiseless(
        self,
        intensity: np.ndarray,
        frame_ndim: int | None = None,
        reference_total: float | None = None,
    ) -> np.ndarray:
        """The deterministic part of :meth:`read`: exposure scaling, saturation, quantisation.

        No random draws (used for calibration frames). Same shapes and units as :meth:`read`.

        Parameters
        ----------
        intensity : numpy.ndarray, shape (B, ..., *frame)
            Non-negative image; axis 0 is the realization axis.
        frame_ndim : int, optional
            Trailing axes that form one frame (see :meth:`read`).
        reference_total : float, optional
            Fixed exposure (see :meth:`read`).

        Returns
        -------
        numpy.ndarray, shape of ``intensity``, float32
            Expected counts in electrons, saturated and quantised.
        """
        x = np.asarray(intensity)
        self._frame_axes(x, frame_ndim)
        e = self._expose(x, frame_ndim, reference_total) if self.photons is not None else x
        return self._digitise(np.array(e, dtype=np.float32, copy=True))
