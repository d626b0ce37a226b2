"""Physical units: phase in radians, optical path difference and mirror surface in metres.

dspgd computes in radians of phase at one wavelength (the paper's convention); nothing in the
simulation needs to know which wavelength. HCIPy and OOPAO users think in metres of optical
path difference (OPD) or of mirror surface, and give turbulence as ``r0`` at 500 nm. This
module converts between the three, for one optional :class:`Wavelength`:

* phase ``phi`` (rad) and OPD ``w`` (m): ``phi = 2 pi w / lambda``;
* mirror surface ``s`` (m) and OPD, in reflection at normal incidence: ``w = 2 s`` (the beam
  travels the surface deformation twice), so ``s = w / 2 = lambda phi / (4 pi)``;
* Fried parameter: ``r0`` scales as ``lambda^(6/5)`` (Kolmogorov: ``r0 ∝ lambda^(6/5)`` because
  the phase structure function scales as ``lambda^-2``), so
  ``r0(lambda) = r0(500 nm) (lambda / 500 nm)^(6/5)`` and ``D / r0`` shrinks as
  ``lambda^(-6/5)``. The phase RMS over the pupil then scales as ``(D/r0)^(5/6) ∝ 1/lambda``:
  the OPD of a turbulence screen does not depend on the wavelength.

Every function takes and returns numpy arrays of any shape (or floats); nothing is copied into
another dtype than numpy's own promotion gives. The defaults of the rest of the package do not
change: without a wavelength, everything stays in radians, and every paper number is as before.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dspgd._validation import check_real

#: Reference wavelength of ``r0`` (m): the astronomers' convention, 500 nm.
R0_WAVELENGTH = 500e-9


@dataclass(frozen=True)
class Wavelength:
    """A wavelength and the conversions of phase, OPD and mirror surface at it.

    Parameters
    ----------
    metres : float
        The wavelength ``lambda`` in metres (``> 0``), e.g. ``1.65e-6`` for the H band.

    Examples
    --------
    >>> wl = Wavelength(1e-6)
    >>> round(float(wl.phase_to_opd(2 * np.pi)), 12)  # one wave of phase is lambda of OPD
    1e-06
    >>> round(float(wl.phase_to_surface(2 * np.pi)), 12)  # and lambda / 2 of mirror surface
    5e-07
    """

    metres: float

    def __post_init__(self) -> None:
        check_real("wavelength", self.metres, minimum=0.0, inclusive=False)

    @property
    def rad_per_metre_opd(self) -> float:
        """Phase per metre of OPD, ``2 pi / lambda`` (rad/m)."""
        return 2.0 * np.pi / self.metres

    def phase_to_opd(self, phase):
        """OPD in metres of the phase ``phase`` (rad): ``lambda phase / (2 pi)``.

        Parameters
        ----------
        phase : float or numpy.ndarray
            Phase in radians, any shape.

        Returns
        -------
        float or numpy.ndarray
            Optical path difference in metres, same shape.
        """
        return np.asarray(phase) / self.rad_per_metre_opd

    def opd_to_phase(self, opd):
        """Phase in radians of the OPD ``opd`` (m): ``2 pi opd / lambda``.

        Parameters
        ----------
        opd : float or numpy.ndarray
            Optical path difference in metres, any shape.

        Returns
        -------
        float or numpy.ndarray
            Phase in radians, same shape.
        """
        return np.asarray(opd) * self.rad_per_metre_opd

    def phase_to_surface(self, phase):
        """Mirror surface in metres that gives the phase ``phase`` (rad) in reflection:
        ``lambda phase / (4 pi)`` (half the OPD).

        Parameters
        ----------
        phase : float or numpy.ndarray
            Phase in radians, any shape (a mirror phase map, or mirror commands in radians).

        Returns
        -------
        float or numpy.ndarray
            Surface deformation in metres, same shape.
        """
        return opd_to_surface(self.phase_to_opd(phase))

    def surface_to_phase(self, surface):
        """Phase in radians of the reflection off a surface deformation ``surface`` (m):
        ``4 pi surface / lambda``.

        Parameters
        ----------
        surface : float or numpy.ndarray
            Surface deformation in metres, any shape (e.g. mirror commands in metres of
            surface, to pass to a controller or :class:`dspgd.DeformableMirror`, which work
            in radians).

        Returns
        -------
        float or numpy.ndarray
            Phase in radians, same shape.
        """
        return self.opd_to_phase(surface_to_opd(surface))

    def r0(self, r0_500nm: float) -> float:
        """Fried parameter at this wavelength from ``r0`` at 500 nm (see :func:`scale_r0`).

        Parameters
        ----------
        r0_500nm : float
            Fried parameter in metres at 500 nm (> 0).

        Returns
        -------
        float
            ``r0`` in metres at this wavelength.
        """
        return scale_r0(r0_500nm, self.metres)

    def d_over_r0(self, diameter: float, r0_500nm: float) -> float:
        """``D / r0`` at this wavelength (the turbulence strength that dspgd's screens take).

        Parameters
        ----------
        diameter : float
            Aperture diameter ``D`` in metres.
        r0_500nm : float
            Fried parameter in metres at 500 nm.

        Returns
        -------
        float
            ``D / r0(lambda)``, dimensionless.
        """
        check_real("diameter", diameter, minimum=0.0, inclusive=False)
        return diameter / self.r0(r0_500nm)


def opd_to_surface(opd: float | np.ndarray) -> np.ndarray:
    """Mirror surface for an OPD in reflection at normal incidence: ``opd / 2``.

    Parameters
    ----------
    opd : float or numpy.ndarray
        Optical path difference in metres, any shape.

    Returns
    -------
    numpy.ndarray
        Surface deformation in metres, same shape (0-d for a scalar).
    """
    return np.asarray(opd) / 2.0


def surface_to_opd(surface: float | np.ndarray) -> np.ndarray:
    """OPD of the reflection off a surface deformation: ``2 surface``.

    Parameters
    ----------
    surface : float or numpy.ndarray
        Surface deformation in metres, any shape.

    Returns
    -------
    numpy.ndarray
        Optical path difference in metres, same shape (0-d for a scalar).
    """
    return np.asarray(surface) * 2.0


def scale_r0(r0_500nm: float, wavelength: float, reference: float = R0_WAVELENGTH) -> float:
    """Fried parameter at ``wavelength`` from its value at ``reference`` (500 nm by default).

    Parameters
    ----------
    r0_500nm : float
        Fried parameter ``r0`` in metres at the reference wavelength (``> 0``).
    wavelength : float
        Wavelength in metres at which ``r0`` is wanted (``> 0``).
    reference : float, optional
        Wavelength in metres at which ``r0_500nm`` is given (default 500 nm).

    Returns
    -------
    float
        ``r0 (wavelength / reference)^(6/5)`` in metres.
    """
    check_real("r0", r0_500nm, minimum=0.0, inclusive=False)
    check_real("wavelength", wavelength, minimum=0.0, inclusive=False)
    check_real("reference", reference, minimum=0.0, inclusive=False)
    return float(r0_500nm) * (float(wavelength) / float(reference)) ** 1.2
