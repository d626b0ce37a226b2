"""Optics: the pupil, Zernike modes and mode bases, turbulence, the deformable mirror, the
Fourier seam and the far field (each a module; nothing is imported here).

=======================  ================================================================
module                   what
=======================  ================================================================
``pupil``                the aperture grid (``n_pix`` samples across ``D`` metres)
``zernike``              Noll-indexed orthonormal Zernike modes on a pupil
``modes``                :class:`~dspgd.optics.modes.ModeBasis`: any set of modes, fit
                         and projection
``turbulence``           Kolmogorov / von Karman screens, Zernike statistics, AR(1),
                         frozen flow
``deformable_mirror``    the continuous face-sheet mirror: commands to phase
``fourier``              FFT plans, the matrix Fourier transform and the planner
``far_field``            the PSF, true Strehl ratios and the metrics J1-J4
=======================  ================================================================
"""
