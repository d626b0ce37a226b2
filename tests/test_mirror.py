"""Continuous deformable mirror: influence functions, fitting, modal matrix, grouping."""

import numpy as np
import pytest

from dspgd.optics.deformable_mirror import DeformableMirror
from dspgd.optics.pupil import Pupil
from dspgd.optics.zernike import ZernikeBasis

PUPIL = Pupil(128, 0.8)


def test_coupling_at_neighbour():
    dm = DeformableMirror(PUPIL, 8, coupling=0.15)
    ifs = dm.influence_functions()
    # actuator (3,3) sits at the centre of block (3,3); its neighbour is 16 pixels away
    k = 3 * 8 + 3
    row = ifs[k, 3 * 16 + 7]  # a row crossing the actuator
    peak = row.max()
    # pixel centres are half a pixel from the actuator: compare with the Gaussian there
    d_pix = 0.5 / 16
    assert peak == pytest.approx(0.15 ** (d_pix**2 * 2), rel=1e-5)
    # height one pitch away along x, relative to the on-actuator height
    x = PUPIL.coords
    xa = dm.actuator_coords[3]
    i0 = np.argmin(np.abs(x - xa))
    i1 = np.argmin(np.abs(x - (xa + dm.pitch)))
    ratio = row[i1] / row[i0]
    expected = 0.15 ** (((x[i1] - xa) / dm.pitch) ** 2 - ((x[i0] - xa) / dm.pitch) ** 2)
    assert ratio == pytest.approx(expected, rel=1e-5)


def test_separable_equals_dense():
    dm = DeformableMirror(PUPIL, 8)
    dense = DeformableMirror(PUPIL, 8, influence=dm.influence_functions())
    u = np.random.default_rng(2).normal(size=(4, 64)).astype(np.float32)
    np.testing.assert_allclose(dm.phase(u), dense.phase(u), atol=2e-5)


def test_batched_equals_one_by_one():
    dm = DeformableMirror(PUPIL, 16)
    u = np.random.default_rng(3).normal(size=(7, 256)).astype(np.float32)
    np.testing.assert_array_equal(dm.phase(u), np.stack([dm.phase(x) for x in u]))


def test_fitting_residual_falls_with_actuator_count():
    basis = ZernikeBasis(PUPIL, 12, first=4)  # defocus .. j=15
    res = {}
    for n in (8, 16, 32):
        dm = DeformableMirror(PUPIL, n)
        c = dm.fit(basis.modes)
        res[n] = PUPIL.rms(basis.modes - dm.phase(c))
    # measured (unit-RMS modes, coupling 0.15): worst mode 0.36 / 0.15 / 0.08 rad
    assert np.all(res[16] < 0.6 * res[8])
    assert np.all(res[32] < 0.65 * res[16])
    assert res[8][0] < 0.2  # defocus fitted to better than 20 % RMS with 8x8


def test_modal_matrix_reproduces_modes():
    basis = ZernikeBasis(PUPIL, 9, first=2)
    dm = DeformableMirror(PUPIL, 16)
    m = dm.modal_matrix(basis)
    assert m.shape == (256, 9)
    coeff = basis.coefficients(dm.phase(m.T.astype(np.float32)))
    # the mirror's version of mode k projects mostly on mode k
    np.testing.assert_allclose(np.diag(coeff), 1.0, atol=0.05)
    off = coeff - np.diag(np.diag(coeff))
    assert np.abs(off).max() < 0.05


def test_stroke_limit_clips_and_reports():
    dm = DeformableMirror(PUPIL, 8, stroke=1.0)
    u = np.zeros((2, 64), np.float32)
    u[0, :3] = [2.0, -3.0, 0.5]
    c, n = dm.clip(u)
    assert list(n) == [2, 0]
    assert c[0, 0] == 1.0 and c[0, 1] == -1.0 and c[0, 2] == 0.5
    np.testing.assert_allclose(dm.phase(u), dm.phase(c))


def test_group_matrix():
    dm = DeformableMirror(PUPIL, 16)
    g = dm.group_matrix(2)
    assert g.shape == (256, 64)
    np.testing.assert_array_equal(g.sum(axis=1), 1)
    np.testing.assert_array_equal(g.sum(axis=0), 4)
    v = np.arange(64.0)
    u = (g @ v).reshape(16, 16)
    assert u[0, 0] == u[1, 1] == 0 and u[0, 2] == 1 and u[2, 0] == 8 and u[15, 15] == 63
    with pytest.raises(ValueError, match="k=3"):
        dm.group_matrix(3)


@pytest.mark.parametrize(
    "kw", [{"n_actuators": 0}, {"coupling": 1.5}, {"pitch": -0.1}, {"stroke": 0.0}]
)
def test_rejects_bad_input(kw):
    with pytest.raises((ValueError, TypeError), match=next(iter(kw))):
        DeformableMirror(PUPIL, **({"n_actuators": 8} | kw))


def test_fitting_residual_is_the_least_squares_residual():
    """``fitting_residual`` against an independent least squares (numpy.linalg.lstsq of the
    influence functions over the aperture): the same residual, orthogonal to every influence
    function; a phase the mirror can make leaves (almost) nothing."""
    dm = DeformableMirror(PUPIL, 8)
    rng = np.random.default_rng(3)
    phase = ZernikeBasis(PUPIL, 15).phase(rng.normal(size=(2, 15))).astype(np.float32)
    res = dm.fitting_residual(phase, rcond=0.0)
    a = dm.influence_matrix.astype(np.float64)  # (n_valid, N*N)
    v = phase[:, PUPIL.mask].astype(np.float64).T
    ref = v - a @ np.linalg.lstsq(a, v, rcond=None)[0]
    np.testing.assert_allclose(res[:, PUPIL.mask], ref.T, atol=1e-4 * np.abs(v).max())
    assert np.abs(a.T @ res[:, PUPIL.mask].T).max() < 1e-3 * np.abs(a.T @ v).max()
    made = dm.phase(rng.normal(scale=0.3, size=(2, 64)).astype(np.float32))
    assert np.abs(dm.fitting_residual(made, rcond=0.0)).max() < 1e-3 * np.abs(made).max()


@pytest.mark.parametrize("dense", [False, True])
def test_normal_route_of_large_mirrors_is_the_truncated_svd(monkeypatch, dense):
    """Above ``PINV_MAX_COMMANDS`` the fit comes from the eigenvectors of ``H^T H`` (built
    separably for the Gaussian mirror, as ``H^T H`` for a dense influence cube). Forced on a
    small mirror, it agrees with ``numpy.linalg.pinv``'s truncated SVD: the same kept rank
    (corner actuators cut), the same projector to 1e-6 of its largest entry (``H`` itself is
    float32-rounded on the pinv side), and the same fitting residual to 1e-6 of the phase
    (float32 rounding)."""
    import dspgd.optics.deformable_mirror as dmm

    pupil = Pupil(48)
    n = 12
    gauss = DeformableMirror(pupil, n)
    mirror = (
        (lambda: DeformableMirror(pupil, n, influence=gauss.influence_functions()))
        if (dense)
        else (lambda: DeformableMirror(pupil, n))
    )
    rng = np.random.default_rng(5)
    phase = ZernikeBasis(pupil, 20).phase(rng.normal(size=(3, 20))).astype(np.float32)
    old = mirror()
    f_old, r_old = old.fitting_matrix(), old.fitting_residual(phase)
    s = np.linalg.svd(old.influence_matrix, compute_uv=False)
    rank = int((s >= 1e-3 * s[0]).sum())
    assert 0 < rank < n * n  # the cut matters here (corner actuators)
    monkeypatch.setattr(dmm, "PINV_MAX_COMMANDS", 0)
    new = mirror()
    r_new = new.fitting_residual(phase)  # the factored route, no (N^2, n_valid) matrix
    assert new._normal[1e-3].shape == (n * n, rank) and not new._fitting
    scale = np.abs(phase).max()  # float32 results: a few ulp of the phase
    np.testing.assert_allclose(r_new, r_old, rtol=0, atol=1e-6 * scale)
    np.testing.assert_allclose(new.fitting_matrix(), f_old, rtol=0, atol=1e-6 * np.abs(f_old).max())
    # the residual is orthogonal to every influence function (the least-squares condition)
    h = new.influence_matrix
    assert np.abs(r_new[:, pupil.mask] @ h).max() < 1e-4 * np.abs(phase[:, pupil.mask] @ h).max()


def test_influence_functions_ignore_a_stroke_below_one_radian():
    """The influence functions (and the fits built on them) are the linear response to a
    unit command: a stroke limit of 0.3 rad clips commands, not the unit pokes (it used to
    scale every influence function, and so every fit and fitting limit, by 0.3)."""
    free = DeformableMirror(PUPIL, 8)
    limited = DeformableMirror(PUPIL, 8, stroke=0.3)
    np.testing.assert_array_equal(limited.influence_functions(), free.influence_functions())
    u = np.random.default_rng(2).uniform(-0.25, 0.25, size=(2, 64)).astype(np.float32)
    phase = limited.phase(u)  # inside the stroke: nothing clipped
    np.testing.assert_allclose(limited.fit(phase), u, atol=1e-4)
    assert limited.fitting_residual(phase).std() < 1e-5 * phase.std()
