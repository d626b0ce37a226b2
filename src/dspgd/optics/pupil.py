"""Pupil grid: the P x P sampling of the telescope (or beam) aperture.

Every other optical model samples its fields on this grid. Coordinates are in metres,
centred on the optical axis; pixel ``(i, j)`` sits at ``y[i], x[j]``. Arrays that live on
the grid have shape ``(..., P, P)`` (row = y, column = x); any leading axes are batch axes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dspgd.parameters import check_parameters, parameter


@dataclass(frozen=True)
class Pupil:
    """A circular aperture sampled on a square grid.

    The grid spans exactly ``D``: the pixel pitch is ``D / P`` and pixel centres lie at
    ``(k - (P - 1) / 2) * D / P``. A pixel belongs to the aperture when its centre lies within
    ``D / 2`` of the axis (and outside the obstruction).

    Parameters
    ----------
    n_pix : int, optional
        Samples across the grid, ``P`` (>= 8; default 128, as in the paper's §5.1).
    diameter : float, optional
        Aperture diameter ``D`` in metres (> 0; default 0.8 m, the paper's §5.3 telescope).
    obstruction : float, optional
        Central obstruction as a fraction of ``D``, in ``[0, 1)`` (0 for a clear aperture).

    Examples
    --------
    >>> pupil = Pupil(n_pix=64, diameter=0.8)
    >>> pupil.pixel_scale, pupil.mask.shape
    (0.0125, (64, 64))
    """

    n_pix: int = parameter(128, kind="int", minimum=8, help="pupil grid samples across (P)")
    diameter: float = parameter(
        0.8, kind="float", minimum=0.0, exclusive_min=True, units="m", help="aperture D"
    )
    obstruction: float = parameter(
        0.0, kind="float", minimum=0.0, maximum=1.0, exclusive_max=True,
        help="central obstruction (fraction of D)",
    )  # fmt: skip
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        check_parameters(self)

    @property
    def pixel_scale(self) -> float:
        """float: pixel pitch in metres, ``D / P``."""
        return self.diameter / self.n_pix

    @property
    def coords(self) -> np.ndarray:
        """numpy.ndarray, shape (P,), float64: 1-D pixel-centre coordinates in metres."""
        return (np.arange(self.n_pix) - (self.n_pix - 1) / 2) * self.pixel_scale

    @property
    def xy(self) -> tuple[np.ndarray, np.ndarray]:
        """tuple of numpy.ndarray: ``(x, y)`` coordinate maps in metres, each ``(P, P)``
        float64 (row = y)."""
        if "xy" not in self._cache:
            y, x = np.meshgrid(self.coords, self.coords, indexing="ij")
            self._cache["xy"] = (x, y)
        return self._cache["xy"]

    @property
    def rho_theta(self) -> tuple[np.ndarray, np.ndarray]:
        """tuple of numpy.ndarray: normalised radius ``r / (D/2)`` and azimuth (rad), each
        ``(P, P)`` float64."""
        x, y = self.xy
        return np.hypot(x, y) / (self.diameter / 2), np.arctan2(y, x)

    @property
    def mask(self) -> np.ndarray:
        """numpy.ndarray, shape (P, P), bool: the aperture mask."""
        if "mask" not in self._cache:
            rho, _ = self.rho_theta
            self._cache["mask"] = (rho <= 1.0) & (rho >= self.obstruction)
        return self._cache["mask"]

    @property
    def amplitude(self) -> np.ndarray:
        """numpy.ndarray, shape (P, P), float32: aperture transmission (1 inside, 0
        outside)."""
        return self.mask.astype(np.float32)

    @property
    def aperture_indices(self) -> np.ndarray:
        """numpy.ndarray, shape (n_valid,), int64: flat (row-major) indices of the aperture
        pixels, in the order of ``values[..., mask]``."""
        if "indices" not in self._cache:
            self._cache["indices"] = np.flatnonzero(self.mask)
        return self._cache["indices"]

    def aperture_values(self, values: np.ndarray) -> np.ndarray:
        """The aperture pixels of ``values``: ``values[..., mask]``, the same values in the same
        order, gathered by flat index (``numpy.take``; ~5x faster than the boolean index over a
        ``(50, 128, 128)`` stack).

        Parameters
        ----------
        values : numpy.ndarray, shape (..., P, P)
            Values on the grid; any leading axes (e.g. ``B``).

        Returns
        -------
        numpy.ndarray, shape (..., n_valid)
            The aperture pixels, dtype of ``values``.
        """
        v = np.asarray(values)
        return np.take(v.reshape(v.shape[:-2] + (-1,)), self.aperture_indices, axis=-1)

    @property
    def n_valid(self) -> int:
        """int: number of pixels inside the aperture."""
        return int(self.mask.sum())

    def aperture_mean(self, values: np.ndarray) -> np.ndarray:
        """Mean over the aperture.

        Parameters
        ----------
        values : numpy.ndarray, shape (..., P, P)
            Values on the grid; any leading axes (e.g. ``B``).

        Returns
        -------
        numpy.ndarray, shape (...)
            Mean over the aperture pixels.
        """
        return self.aperture_values(values).mean(axis=-1)

    def rms(self, phase: np.ndarray, remove_piston: bool = True) -> np.ndarray:
        """RMS of a phase over the aperture.

        Parameters
        ----------
        phase : numpy.ndarray, shape (..., P, P)
            Phase in rad; any leading axes (e.g. ``B``).
        remove_piston : bool, default True
            Subtract the aperture mean first.

        Returns
        -------
        numpy.ndarray, shape (...), float64
            RMS in rad.
        """
        v = self.aperture_values(phase).astype(np.float64)
        if remove_piston:
            v = v - v.mean(axis=-1, keepdims=True)
        return np.sqrt((v**2).mean(axis=-1))
