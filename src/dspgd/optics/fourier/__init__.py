"""The Fourier seam: every transform of a field in dspgd goes through this package.

The far field (:mod:`dspgd.optics.far_field`), the Shack-Hartmann
(:mod:`dspgd.sensors.shack_hartmann`), the PDI (:mod:`dspgd.sensors.point_diffraction`) and
the turbulence screens (:mod:`dspgd.optics.turbulence`) use only these functions; the array
and FFT libraries come from :mod:`dspgd.backend`.

* :mod:`~dspgd.optics.fourier.fft` -- zero-padded FFTs of pupil fields (:func:`fft2_padded`,
  :func:`ifft2_cropped`, :func:`padded_intensity`, :func:`padded_peak_intensity`,
  :func:`padded_peak_from_phase`, :func:`padded_intensity_argmax`), the field
  :func:`pupil_field`, and the real transforms of the screens (:func:`rfft`, :func:`irfft`,
  :func:`rfft2`, :func:`irfft2`).
* :mod:`~dspgd.optics.fourier.mft` -- :class:`MatrixFourierTransform`, a separable DFT
  ``F = Wy X Wx^T`` onto chosen output samples by two matrix products; an instance holds its
  matrices and is owned by its user (no module-level cache), and :func:`dft_matrix`.
* :mod:`~dspgd.optics.fourier.plan` -- :func:`plan_transform`: FFT or MFT, whichever costs
  less.

Every name is importable from here (``dspgd.optics.fourier.X``). A module constant
(e.g. ``CHUNK_IMAGES``) is read by the functions of its own module: set it there
(``dspgd.optics.fourier.fft.CHUNK_IMAGES``).
"""

from __future__ import annotations

from dspgd.backend import (  # the seam's public names
    BACKENDS,
    default_workers,
    fft_backend,
    fftw_threads,
    single_thread_blas,
)
from dspgd.optics.fourier.fft import (
    CHUNK_IMAGES,
    FFTW_BLOCK_PIXELS,
    MIN_BLOCKS_PER_THREAD,
    fft2_padded,
    fftw_block,
    ifft2_cropped,
    irfft,
    irfft2,
    padded_intensity,
    padded_intensity_argmax,
    padded_peak_from_phase,
    padded_peak_intensity,
    pupil_field,
    rfft,
    rfft2,
    xp,
)
from dspgd.optics.fourier.mft import KRON_MAX_FLOP_RATIO, MatrixFourierTransform, dft_matrix
from dspgd.optics.fourier.plan import MFT_EFFICIENCY, TransformPlan, fft_cost, plan_transform

__all__ = [
    "BACKENDS",
    "CHUNK_IMAGES",
    "FFTW_BLOCK_PIXELS",
    "KRON_MAX_FLOP_RATIO",
    "MFT_EFFICIENCY",
    "MIN_BLOCKS_PER_THREAD",
    "MatrixFourierTransform",
    "TransformPlan",
    "default_workers",
    "dft_matrix",
    "fft2_padded",
    "fft_backend",
    "fft_cost",
    "fftw_block",
    "fftw_threads",
    "ifft2_cropped",
    "irfft",
    "irfft2",
    "padded_intensity",
    "padded_intensity_argmax",
    "padded_peak_from_phase",
    "padded_peak_intensity",
    "plan_transform",
    "pupil_field",
    "rfft",
    "rfft2",
    "single_thread_blas",
    "xp",
]
