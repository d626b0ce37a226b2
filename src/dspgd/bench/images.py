"""Camera frames to metrics: background, ROI, saturation, J1-J4, Shack-Hartmann, PDI.

Everything works on one frame ``(H, W)`` or a stack ``(..., H, W)`` at once (no loops over
pixels or subapertures). Where the computation is the simulation's, the simulation's public
function is used: PDI regions are :func:`dspgd.sensors.regions.block_regions` on a
:class:`dspgd.optics.pupil.Pupil` the size of the ROI, exactly the map the simulated PDI
reduces its interferogram with. The simulation's centre of gravity and per-spot sharpness
(``ShackHartmann._cog`` / ``_sharpness``) and the far-field metrics (``FarField`` methods, tied
to the simulated focal grid and its diffraction-limited normalisation) are private or bound to
the simulated grid, so the same formulas are written here as public functions on camera
pixels (:func:`centre_of_gravity`, :func:`spot_sharpness`, :class:`FocalMetric`); they give
the simulation's numbers on the virtual bench's images (tests/test_bench.py).

Raw frames straight to metrics: :meth:`FocalMetric.evaluate_raw`,
:meth:`ShackHartmannImage.measure_raw` and :meth:`PDIImage.intensities_raw` take the camera's
raw frame and its :class:`ImagePipeline` and do the crop, the background, the saturation count
and the metric in one compiled pass (:mod:`dspgd.bench.raw_frames`), into buffers that the next
frame overwrites: the same numbers as ``pipeline.process`` followed by the numpy metric, to
float32 rounding (the numpy path sums in float32 or pairwise). With ``DSPGD_KERNELS=numpy``
(:mod:`dspgd._jit`) they run the numpy path.

Conventions: images are float32 after :class:`ImagePipeline`; ROI ``(y0, x0, height,
width)`` in sensor pixels; Shack-Hartmann centroids in camera pixels from the centre of the
lenslet cell (``(L - 1) / 2``), axis 0 = x, axis 1 = y, as in
:mod:`dspgd.sensors.shack_hartmann`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dspgd.bench import raw_frames
from dspgd.optics.pupil import Pupil
from dspgd.sensors.centroids import centre_of_gravity, spot_sharpness
from dspgd.sensors.regions import block_regions


# ----------------------------------------------------------------------------- pipeline
class ImagePipeline:
    """Background subtraction, ROI crop and saturation check of raw camera frames.

    Parameters
    ----------
    roi : tuple of int, optional
        ``(y0, x0, height, width)`` in sensor pixels, or None for the whole frame.
    background : numpy.ndarray, shape (H, W), optional
        Dark/background frame of the full sensor (or of the ROI), subtracted first; None: 0.
    saturation : float, optional
        Raw level (camera counts) at or above which a pixel is saturated; None: no check.
    """

    def __init__(
        self,
        roi: tuple[int, int, int, int] | None = None,
        background: np.ndarray | None = None,
        saturation: float | None = None,
    ):
        self.roi = None if roi is None else tuple(int(v) for v in roi)
        self.background = None if background is None else np.asarray(background, np.float32)
        self.saturation = None if saturation is None else float(saturation)

    def crop(self, image: np.ndarray) -> np.ndarray:
        """The ROI of images.

        Parameters
        ----------
        image : numpy.ndarray, shape (..., H, W)
            Full sensor frames.

        Returns
        -------
        numpy.ndarray, shape (..., height, width)
            A view of the ROI (the frame itself without a ROI).
        """
        if self.roi is None:
            return image
        y0, x0, h, w = self.roi
        return image[..., y0 : y0 + h, x0 : x0 + w]

    def process(self, raw: np.ndarray) -> tuple[np.ndarray, float]:
        """Background-subtracted ROI of a raw frame, and its saturation.

        Parameters
        ----------
        raw : numpy.ndarray, shape (..., H, W)
            Raw camera frame(s), camera counts.

        Returns
        -------
        image : numpy.ndarray, shape (..., height, width), float32
            The ROI minus the background.
        saturated : float
            Fraction of ROI pixels at or above the saturation level in the raw frame (0
            without a saturation level).
        """
        raw = np.asarray(raw)
        cut = self.crop(raw)
        sat = 0.0 if self.saturation is None else float(np.mean(cut >= self.saturation))
        img = cut.astype(np.float32)
        if self.background is not None:
            bg = self.background
            if bg.shape[-2:] != cut.shape[-2:]:
                bg = self.crop(bg)
            img = img - bg
        return img, sat

    def window(self, shape: tuple[int, int]) -> tuple[int, int, int, int]:
        """The ROI ``(y0, x0, height, width)`` in a raw frame of ``shape`` (the whole frame
        without a ROI)."""
        return (0, 0, int(shape[0]), int(shape[1])) if self.roi is None else self.roi


# ----------------------------------------------------------------------------- focal plane
FOCAL_METRICS = {
    "strehl": True,
    "sharpness": True,
    "power_in_bucket": True,
    "mean_square_radius": False,
}
ALIASES = {"J1": "mean_square_radius", "J2": "sharpness", "J3": "power_in_bucket", "J4": "strehl"}


@dataclass
class FocalMetric:
    """A far-field metric J1-J4 on focal-plane camera images (the same definitions as
    :mod:`dspgd.optics.far_field`, on camera pixels).

    Attributes
    ----------
    name : str
        ``strehl`` (J4), ``sharpness`` (J2), ``power_in_bucket`` (J3), ``mean_square_radius``
        (J1), or the aliases.
    strehl_reference : float
        Peak over total flux of the diffraction-limited image on this camera (J4 is
        ``(max / sum) / strehl_reference``, i.e. normalised to 1 at the diffraction limit).
    sharpness_reference : float
        ``sum I^2 / (sum I)^2`` of the diffraction-limited image (J2 normalised to 1 there).
    pixel_scale : float
        Camera pixel in lambda/D (J1 in (lambda/D)^2, J3's radius in lambda/D).
    bucket_radius : float
        J3 bucket radius (lambda/D), centred on the optical axis ``axis``.
    axis : tuple of (float, float), optional
        ``(y, x)`` of the optical axis in pixels of the processed image (default the ROI
        centre).
    """

    name: str = "strehl"
    strehl_reference: float = 1.0
    sharpness_reference: float = 1.0
    pixel_scale: float = 1.0
    bucket_radius: float = 1.22
    axis: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        self.name = ALIASES.get(self.name, self.name)
        if self.name not in FOCAL_METRICS:
            raise ValueError(
                f"metric={self.name!r}: allowed {sorted(FOCAL_METRICS) + sorted(ALIASES)}"
            )
        self._grid: tuple | None = None

    @property
    def maximize(self) -> bool:
        """bool: whether the metric is maximised (J2, J3, J4) or minimised (J1)."""
        return FOCAL_METRICS[self.name]

    def _coords(self, shape: tuple[int, int]):
        if self._grid is None or self._grid[0] != shape:
            h, w = shape
            ay, ax = ((h - 1) / 2, (w - 1) / 2) if self.axis is None else self.axis
            y = ((np.arange(h) - ay) * self.pixel_scale).astype(np.float64)
            x = ((np.arange(w) - ax) * self.pixel_scale).astype(np.float64)
            inside = (y[:, None] ** 2 + x[None, :] ** 2) <= self.bucket_radius**2
            self._grid = (shape, x, y, np.ascontiguousarray(inside, dtype=np.float64))
        return self._grid[1:]

    def evaluate_raw(self, raw: np.ndarray, pipeline: ImagePipeline) -> tuple[float, float]:
        """:meth:`evaluate` of ``pipeline.process(raw)`` and its saturation, in one pass
        (:func:`dspgd.bench.raw_frames.focal_metric`)."""
        return raw_frames.focal_metric(self, raw, pipeline)

    def evaluate(self, image: np.ndarray) -> np.ndarray:
        """The metric of processed focal-plane images.

        Parameters
        ----------
        image : numpy.ndarray, shape (..., H, W)
            Images after :class:`ImagePipeline`.

        Returns
        -------
        numpy.ndarray, shape (...), float64
            The metric values.
        """
        p = np.asarray(image, dtype=np.float64)
        tot = p.sum(axis=(-2, -1))
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.name == "strehl":
                return p.max(axis=(-2, -1)) / tot / self.strehl_reference
            if self.name == "sharpness":
                return np.einsum("...ij,...ij->...", p, p) / tot**2 / self.sharpness_reference
            x, y, inside = self._coords(p.shape[-2:])
            if self.name == "power_in_bucket":
                return np.einsum("...ij,ij->...", p, inside) / tot
            px, py = p.sum(axis=-2), p.sum(axis=-1)  # marginals along x and y
            cx, cy = px @ x / tot, py @ y / tot
            return (px @ x**2 + py @ y**2) / tot - cx**2 - cy**2


def diffraction_references(psf: np.ndarray) -> tuple[float, float]:
    """The normalisations of :class:`FocalMetric` from a diffraction-limited image.

    Parameters
    ----------
    psf : numpy.ndarray, shape (H, W)
        Diffraction-limited image on the camera.

    Returns
    -------
    strehl_reference : float
        Peak over total flux.
    sharpness_reference : float
        ``sum I^2 / (sum I)^2``.
    """
    p = np.asarray(psf, dtype=np.float64)
    tot = p.sum()
    return float(p.max() / tot), float((p * p).sum() / tot**2)


# ----------------------------------------------------------------------------- Shack-Hartmann
def _periodic_fit(profile: np.ndarray, n: int) -> tuple[float, float]:
    """Period ``p`` and the position of the first of ``n`` periodic peaks of a 1-D profile."""
    width = profile.size
    x = np.arange(width, dtype=np.float64)
    prof = profile - profile.mean()
    # the n cells fill between 60 % and 100 % of the frame: scan the period finely
    periods = np.linspace(0.6 * width / n, width / n, 4001)
    amp = np.exp(-2j * np.pi * x[None, :] / periods[:, None]) @ prof
    k = int(np.argmax(np.abs(amp)))
    p = float(periods[k])
    centre = (-np.angle(amp[k]) / (2 * np.pi) * p) % p  # a peak position modulo p
    # the n consecutive peaks that hold the most light
    starts = centre + p * np.arange(-1, int(width / p) + 1)
    cum = np.concatenate([[0.0], np.cumsum(profile)])

    def flux(first: float) -> float:
        lo = int(np.clip(np.floor(first - p / 2), 0, width))
        hi = int(np.clip(np.ceil(first + (n - 0.5) * p), 0, width))
        return cum[hi] - cum[lo]

    ok = [s for s in starts if s - p / 2 > -0.5 * p and s + (n - 0.5) * p < width + 0.5 * p]
    first = max(ok, key=flux) if ok else centre
    return p, float(first)


@dataclass
class LensletGrid:
    """The lenslet grid on a Shack-Hartmann camera image.

    Attributes
    ----------
    n_lenslets : int
        Lenslets across.
    pixels : int
        Camera pixels across one lenslet cell, ``L``.
    origin : tuple of (int, int)
        ``(y0, x0)``: top-left pixel of cell (0, 0) in the processed (ROI) image.
    pitch : tuple of (float, float)
        The fitted pitch ``(py, px)`` in pixels (before rounding to ``L``).
    valid : numpy.ndarray, shape (n*n,), bool
        ``(n*n,)`` bool: cells with at least ``min_illumination`` of the brightest cell's flux.
    """

    n_lenslets: int
    pixels: int
    origin: tuple[int, int]
    pitch: tuple[float, float]
    valid: np.ndarray

    @classmethod
    def find(cls, image: np.ndarray, n_lenslets: int, min_illumination: float = 0.5) -> LensletGrid:
        """Register the grid on an image ``(H, W)`` of spots (any wavefront).

        The pitch and phase of the spot rows and columns come from the strongest periodic
        component of the image's row and column sums (one scan over candidate periods), the
        ``n`` cells are the ``n`` consecutive ones holding the most light; the pitch is
        rounded to whole pixels (the cells are cut by reshaping), which is refused when the
        rounding would misplace the last cell by half a pixel or more. A cell is valid when
        it holds at least ``min_illumination`` of the brightest cell's light (spot light is
        proportional to the lit area of the lenslet).

        Parameters
        ----------
        image : numpy.ndarray, shape (H, W)
            A processed Shack-Hartmann frame.
        n_lenslets : int
            Lenslets across.
        min_illumination : float, default 0.5
            Fraction of the brightest cell's flux a valid cell holds.

        Returns
        -------
        LensletGrid
            The registered grid; one-line ``ValueError`` when it cannot be found.
        """
        img = np.asarray(image, dtype=np.float64)
        n = int(n_lenslets)
        h, w = img.shape
        py, y_first = _periodic_fit(img.sum(axis=1), n)
        px, x_first = _periodic_fit(img.sum(axis=0), n)
        size = int(round(0.5 * (px + py)))
        for name, p in (("x", px), ("y", py)):
            if abs(p - size) * n >= 0.5:
                raise ValueError(
                    f"lenslet pitch along {name} is {p:.3f} px: not a whole number of pixels "
                    f"to 0.5 px over {n} lenslets (set the camera ROI/binning so it is)"
                )
        y0 = int(round(y_first - (size - 1) / 2))
        x0 = int(round(x_first - (size - 1) / 2))
        y0 = int(np.clip(y0, 0, h - n * size))
        x0 = int(np.clip(x0, 0, w - n * size))
        if h < n * size or w < n * size:
            raise ValueError(f"image {h} x {w} px is smaller than {n} lenslets of {size} px")
        grid = cls(n, size, (y0, x0), (py, px), np.ones(n * n, bool))
        flux = grid.cells(img.astype(np.float32)).sum(axis=-1)
        grid.valid = flux >= min_illumination * flux.max()
        return grid

    def cells(self, image: np.ndarray) -> np.ndarray:
        """All ``n*n`` cells of images.

        Parameters
        ----------
        image : numpy.ndarray, shape (..., H, W)
            Processed frames.

        Returns
        -------
        numpy.ndarray, shape (..., n*n, L*L)
            The cells, row-major, each flattened.
        """
        n, size = self.n_lenslets, self.pixels
        y0, x0 = self.origin
        crop = image[..., y0 : y0 + n * size, x0 : x0 + n * size]
        lead = crop.shape[:-2]
        c = crop.reshape(lead + (n, size, n, size))
        c = np.swapaxes(c, -3, -2)
        return c.reshape(lead + (n * n, size * size))


class ShackHartmannImage:
    """Shack-Hartmann metrics from camera images: thresholded centres of gravity, ``S_r``,
    per-subaperture ``J2``, slopes in pixels.

    Parameters
    ----------
    grid : LensletGrid
        The registered :class:`LensletGrid`.
    threshold : float, default 0.0
        Centre-of-gravity threshold, a fraction of each spot's maximum in [0, 1).
    reference : numpy.ndarray, shape (2, n_valid), optional
        Reference centroids ``(2, n_valid)`` (pixels) from a flat measurement; default 0 (the
        cell centres, where a flat wavefront puts the spots of an aligned sensor).
    j2_reference : numpy.ndarray, shape (n_valid,), optional
        Per-subaperture ``J2`` of the reference frame ``(n_valid,)``; ``j2`` is divided by it.
    """

    def __init__(
        self,
        grid: LensletGrid,
        threshold: float = 0.0,
        reference: np.ndarray | None = None,
        j2_reference: np.ndarray | None = None,
    ):
        self.grid = grid
        self.threshold = float(threshold)
        self.valid_indices = np.flatnonzero(grid.valid)
        self.n_valid = int(self.valid_indices.size)
        size = grid.pixels
        c = (np.arange(size) - (size - 1) / 2).astype(np.float32)
        uy, ux = np.meshgrid(c, c, indexing="ij")
        self._wx, self._wy = ux.ravel().copy(), uy.ravel().copy()
        n = grid.n_lenslets
        y0, x0 = grid.origin
        # pixel index of every valid cell's pixels into the flattened (ROI) image, built once
        self._shape: tuple[int, int] | None = None
        self._n, self._y0, self._x0 = n, y0, x0
        self._idx: np.ndarray | None = None
        self.reference = (
            np.zeros((2, self.n_valid), np.float32)
            if reference is None
            else (np.asarray(reference, np.float32).reshape(2, self.n_valid))
        )
        self.j2_reference = None if j2_reference is None else np.asarray(j2_reference, np.float32)

    def spots(self, image: np.ndarray) -> np.ndarray:
        """Valid spot images (one gather).

        Parameters
        ----------
        image : numpy.ndarray, shape (..., H, W)
            Processed frames.

        Returns
        -------
        numpy.ndarray, shape (..., n_valid, L*L), float32
            The spots of the valid cells.
        """
        image = np.asarray(image, dtype=np.float32)
        shape = image.shape[-2:]
        if self._idx is None or self._shape != shape:
            n, size = self._n, self.grid.pixels
            rows = self._y0 + np.arange(n * size).reshape(n, size)
            cols = self._x0 + np.arange(n * size).reshape(n, size)
            idx = rows[:, None, :, None] * shape[1] + cols[None, :, None, :]  # (n, n, L, L)
            self._idx = np.ascontiguousarray(idx.reshape(n * n, size * size)[self.valid_indices])
            self._shape = shape
        flat = image.reshape(image.shape[:-2] + (-1,))
        return flat[..., self._idx]

    def measure_raw(
        self, raw: np.ndarray, pipeline: ImagePipeline
    ) -> tuple[dict[str, np.ndarray], float]:
        """:meth:`measure` of ``pipeline.process(raw)`` and its saturation, in one pass, into
        buffers the next call overwrites (:func:`dspgd.bench.raw_frames.shack_hartmann`)."""
        return raw_frames.shack_hartmann(self, raw, pipeline)

    def measure(self, image: np.ndarray) -> dict[str, np.ndarray]:
        """Shack-Hartmann metrics of processed frames.

        Parameters
        ----------
        image : numpy.ndarray, shape (..., H, W)
            Processed frames.

        Returns
        -------
        dict of str to numpy.ndarray
            ``centroids`` ``(..., 2, n_valid)`` (pixels, from the reference), ``sr``
            ``(..., n_valid)`` (Eq. 18, pixels) and ``j2`` ``(..., n_valid)``.
        """
        s = self.spots(image)
        cent = centre_of_gravity(s, self._wx, self._wy, self.threshold) - self.reference
        j2 = spot_sharpness(s)
        if self.j2_reference is not None:
            j2 = j2 / self.j2_reference
        return {"centroids": cent, "sr": np.hypot(cent[..., 0, :], cent[..., 1, :]), "j2": j2}


class PDIImage:
    """PDI region intensities from an interferogram: the ROI is the pupil's ``P x P`` grid,
    split into ``n x n`` blocks by :func:`dspgd.sensors.regions.block_regions` (mean intensity
    over the aperture pixels of each block, the simulated PDI's own reduction).

    Parameters
    ----------
    n_pix : int
        ROI side ``P`` in pixels (the pupil grid).
    channels : int
        Blocks across (must divide ``P``).
    obstruction : float, default 0.0
        Central obstruction (fraction of the diameter).

    Attributes
    ----------
    size : int
        Number of regions, ``channels**2``.
    """

    def __init__(self, n_pix: int, channels: int, obstruction: float = 0.0) -> None:
        self.pupil = Pupil(int(n_pix), 1.0, obstruction)
        self.regions = block_regions(self.pupil, int(channels))
        self.size = self.regions.n_regions

    def intensities(self, image: np.ndarray) -> np.ndarray:
        """Region intensities of interferograms.

        Parameters
        ----------
        image : numpy.ndarray, shape (..., P, P)
            Processed interferograms.

        Returns
        -------
        numpy.ndarray, shape (..., n_regions), float64
            Mean intensity over the aperture pixels of each block.
        """
        return np.asarray(self.regions.apply(np.asarray(image, np.float32)), np.float64)

    def intensities_raw(self, raw: np.ndarray, pipeline: ImagePipeline) -> tuple[np.ndarray, float]:
        """:meth:`intensities` of ``pipeline.process(raw)`` and its saturation, in one pass,
        into a buffer the next call overwrites (:func:`dspgd.bench.raw_frames.pdi`)."""
        return raw_frames.pdi(self, raw, pipeline)
