"""Units: phase (rad), OPD (m) and mirror surface (m) at one wavelength; r0 at 500 nm scaled
as lambda^(6/5). Checked against values computed by hand and against HCIPy's Cn^2 route."""

from __future__ import annotations

import numpy as np
import pytest

from dspgd.optics.deformable_mirror import DeformableMirror
from dspgd.optics.pupil import Pupil
from dspgd.units import R0_WAVELENGTH, Wavelength, opd_to_surface, scale_r0, surface_to_opd


def test_one_wave_of_phase_is_lambda_of_opd_and_half_lambda_of_surface():
    wl = Wavelength(1.0e-6)
    assert wl.phase_to_opd(2 * np.pi) == pytest.approx(1.0e-6, rel=1e-15)
    assert wl.phase_to_surface(2 * np.pi) == pytest.approx(0.5e-6, rel=1e-15)
    # 100 nm of surface at 1.65 um: 4 pi 1e-7 / 1.65e-6 = 0.761598... rad (by hand)
    assert Wavelength(1.65e-6).surface_to_phase(100e-9) == pytest.approx(0.7615989, rel=1e-6)
    assert opd_to_surface(3e-7) == pytest.approx(1.5e-7) and surface_to_opd(1.5e-7) == 3e-7


def test_conversions_invert_each_other_on_arrays():
    wl = Wavelength(2.2e-6)
    phase = np.random.default_rng(0).normal(size=(3, 8, 8))
    np.testing.assert_allclose(wl.opd_to_phase(wl.phase_to_opd(phase)), phase, rtol=1e-14)
    np.testing.assert_allclose(wl.surface_to_phase(wl.phase_to_surface(phase)), phase, rtol=1e-14)
    assert wl.phase_to_opd(phase).shape == phase.shape


def test_r0_scales_as_lambda_to_the_six_fifths():
    # 0.1 m at 500 nm, at 2.2 um: 0.1 * 4.4^1.2 = 0.59176 m (by hand: exp(1.2 ln 4.4))
    assert scale_r0(0.1, 2.2e-6) == pytest.approx(0.591757, rel=1e-5)
    assert scale_r0(0.1, R0_WAVELENGTH) == 0.1
    assert Wavelength(1e-6).d_over_r0(8.0, 0.1) == pytest.approx(80 / 2**1.2, rel=1e-12)


def test_r0_scaling_matches_hcipy_through_cn2():
    hcipy = pytest.importorskip("hcipy")
    cn2 = hcipy.Cn_squared_from_fried_parameter(0.12, 500e-9)
    for wl in (0.8e-6, 1.65e-6, 3.8e-6):
        assert scale_r0(0.12, wl) == pytest.approx(
            hcipy.fried_parameter_from_Cn_squared(cn2, wl), rel=1e-12
        )


def test_turbulence_opd_does_not_depend_on_wavelength():
    """Noll: sigma^2 = 1.0299 (D/r0)^(5/3) rad^2; with r0 ∝ lambda^(6/5) the phase RMS goes as
    1/lambda and the OPD RMS is the same at every wavelength."""
    delta1 = 1.0299  # Noll (1976), Table IV, Delta_1
    opd = []
    for lam in (0.5e-6, 1.0e-6, 2.2e-6):
        wl = Wavelength(lam)
        sigma = np.sqrt(delta1 * wl.d_over_r0(8.0, 0.15) ** (5 / 3))
        opd.append(wl.phase_to_opd(sigma))
    np.testing.assert_allclose(opd, opd[0], rtol=1e-12)
    # by hand at 500 nm: sqrt(1.0299) (8/0.15)^(5/6) * 500e-9 / (2 pi) = 2.2200 um
    assert opd[0] == pytest.approx(2.2200e-6, rel=1e-4)


def test_mirror_commands_in_metres_of_surface():
    """Commands in metres of surface, converted to radians, give the phase of twice the
    surface in reflection."""
    pupil = Pupil(n_pix=32)
    dm = DeformableMirror(pupil, n_actuators=4)
    wl = Wavelength(0.633e-6)
    surface = np.full((1, 16), 50e-9)  # 50 nm piston on every actuator
    phase = dm.phase(wl.surface_to_phase(surface))
    flat = dm.phase(np.ones((1, 16)))  # the mirror's response to unit commands
    np.testing.assert_allclose(phase, flat * 4 * np.pi * 50e-9 / 0.633e-6, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("bad", [0.0, -1e-6, float("nan")])
def test_bad_wavelength_names_the_field(bad):
    with pytest.raises(ValueError, match="wavelength"):
        Wavelength(bad)
