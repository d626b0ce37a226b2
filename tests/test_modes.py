"""ModeBasis (dspgd.optics.modes) against theory and independent solves: Zernike orthonormality
on the pupil, exact recovery of known combinations, idempotent projection, mirror modes against
numpy.linalg.lstsq, and the mirror's modal command matrix."""

from __future__ import annotations

import numpy as np
import pytest

from dspgd.control.modal import ModalSPGD
from dspgd.optics.deformable_mirror import DeformableMirror
from dspgd.optics.modes import ModeBasis, influence_basis, mirror_modes, on_mirror
from dspgd.optics.pupil import Pupil
from dspgd.optics.zernike import ZernikeBasis

PUPIL = Pupil(64)


def _on_grid(pupil: Pupil, values: np.ndarray) -> np.ndarray:
    """Aperture values ``(..., n_valid)`` placed on the ``(..., P, P)`` grid (zero outside)."""
    out = np.zeros(values.shape[:-1] + pupil.mask.shape)
    out[..., pupil.mask] = values
    return out


@pytest.mark.parametrize("n_pix, tol", [(64, 0.03), (128, 0.012), (256, 0.006)])
def test_zernike_modes_are_orthonormal_on_the_pupil_to_the_sampling_error(n_pix, tol):
    """Noll's normalisation: the aperture mean of Z_i Z_j is delta_ij on the unit disc. On the
    pixelated disc the error is the sampling's, shrinking about as 1/P (measured 0.025, 0.0092,
    0.0045 at P = 64, 128, 256 for modes 1..21); a mode without its sqrt(n + 1) factor would
    be off by a factor n + 1 on the diagonal."""
    basis = ZernikeBasis(Pupil(n_pix), 21, first=1)
    gram = basis.gram()
    assert np.abs(gram - np.eye(21)).max() < tol
    assert np.abs(np.diag(gram) - 1).max() < tol


def test_fit_recovers_the_coefficients_of_a_known_combination_batched():
    basis = ZernikeBasis(PUPIL, 15, first=2)
    rng = np.random.default_rng(3)
    c = rng.normal(size=(3, 2, 15))
    phase = _on_grid(PUPIL, c @ basis.matrix.T)  # (3, 2, P, P) float64
    fitted = basis.fit(phase)
    assert fitted.shape == (3, 2, 15) and fitted.dtype == np.float64
    np.testing.assert_allclose(fitted, c, rtol=0, atol=1e-10)
    # pixels outside the aperture do not count
    noisy = phase + np.where(PUPIL.mask, 0.0, 7.0)
    np.testing.assert_allclose(basis.fit(noisy), c, rtol=0, atol=1e-10)
    # the float32 fast path of ZernikeBasis agrees to float32 rounding
    np.testing.assert_allclose(basis.coefficients(phase), c, rtol=0, atol=2e-5)


def test_projection_is_idempotent_and_leaves_an_orthogonal_residual():
    basis = ZernikeBasis(PUPIL, 10, first=1)
    x = np.random.default_rng(5).normal(size=(4, 64, 64))
    once = basis.project(x)
    twice = basis.project(once)
    np.testing.assert_allclose(twice, once, rtol=0, atol=1e-12 * np.abs(once).max())
    residual = PUPIL.aperture_values(x - once)
    assert np.abs(residual @ basis.matrix).max() < 1e-9 * np.abs(x).sum(axis=(-2, -1)).max()
    assert np.all(once[:, ~PUPIL.mask] == 0)
    # a phase inside the span is its own projection
    inside = _on_grid(PUPIL, np.arange(1.0, 11.0) @ basis.matrix.T)
    np.testing.assert_allclose(basis.project(inside), inside, rtol=0, atol=1e-11)


def test_mirror_modes_are_orthonormal_and_their_fit_is_the_lstsq_solution():
    dm = DeformableMirror(PUPIL, 8, 0.15)
    modes = mirror_modes(dm)
    assert modes.commands.shape == (64, modes.n_modes) and 40 <= modes.n_modes <= 64
    np.testing.assert_allclose(modes.gram(), np.eye(modes.n_modes), rtol=0, atol=1e-12)
    x = np.random.default_rng(9).normal(size=(3, 64, 64))
    v = PUPIL.aperture_values(x)
    ref = np.linalg.lstsq(modes.matrix, v.T, rcond=None)[0].T
    np.testing.assert_allclose(modes.fit(x), ref, rtol=0, atol=1e-10 * np.abs(ref).max())
    # the commands make the modes: the mirror's phase of mode k's commands is mode k
    made = PUPIL.aperture_values(dm.phase(modes.commands.T[:5]))
    np.testing.assert_allclose(made, modes.matrix.T[:5], rtol=0, atol=1e-5)
    # they span what the mirror makes: its influence functions are reproduced
    ifs = dm.influence_functions()[:3].astype(np.float64)
    np.testing.assert_allclose(modes.project(ifs)[:, PUPIL.mask], ifs[:, PUPIL.mask], atol=1e-4)


def test_influence_basis_is_the_mirror_fit():
    dm = DeformableMirror(PUPIL, 8, 0.15)
    basis = dm.influence_basis
    assert basis is dm.influence_basis and basis.commands is None and basis.n_modes == 64
    assert basis.fitting_matrix(1e-3) is dm.fitting_matrix(1e-3)  # one cached projector
    assert influence_basis(dm).matrix is dm.influence_matrix
    x = np.random.default_rng(2).normal(size=(2, 64, 64)).astype(np.float32)
    np.testing.assert_array_equal(basis.fit(x, 1e-3).astype(np.float32), dm.fit(x))


def test_modes_on_a_mirror_give_the_modal_command_matrix():
    dm = DeformableMirror(PUPIL, 8, 0.15)
    zern = ZernikeBasis(PUPIL, 9, first=2)
    projected = on_mirror(dm, zern)
    np.testing.assert_array_equal(projected.commands, dm.fitting_matrix() @ zern.matrix)
    np.testing.assert_array_equal(dm.modal_matrix(zern), projected.commands)
    np.testing.assert_allclose(projected.matrix, dm.influence_matrix @ projected.commands)
    # each mode as the mirror makes it is the least-squares fit: its residual is the one of
    # numpy.linalg.lstsq on the influence matrix (the truncated SVD drops only weak directions)
    err = np.sqrt(np.mean((projected.matrix - zern.matrix) ** 2, axis=0))
    sol = np.linalg.lstsq(dm.influence_matrix, zern.matrix, rcond=None)[0]
    best = np.sqrt(np.mean((dm.influence_matrix @ sol - zern.matrix) ** 2, axis=0))
    assert np.all(err >= best * (1 - 1e-9)) and np.all(err <= best * 1.02), (err, best)
    # and a finer mirror makes them better (the fitting error falls with the pitch)
    fine = on_mirror(DeformableMirror(PUPIL, 16, 0.15), zern)
    assert np.all(np.sqrt(np.mean((fine.matrix - zern.matrix) ** 2, axis=0)) < 0.7 * err)
    # and the projection on the mirror is idempotent (the mirror's fit of its own phase)
    phase = _on_grid(PUPIL, projected.matrix[:, 0])
    np.testing.assert_allclose(
        PUPIL.aperture_values(dm.fitting_residual(phase.astype(np.float32))), 0, atol=1e-4
    )
    with pytest.raises(ValueError, match="different pupil"):
        on_mirror(dm, ZernikeBasis(Pupil(32), 3))
    with pytest.raises(TypeError, match="ModeBasis"):
        on_mirror(dm, zern.matrix)


def test_a_modal_controller_takes_a_basis_with_commands():
    dm = DeformableMirror(PUPIL, 8, 0.15)
    projected = on_mirror(dm, ZernikeBasis(PUPIL, 5, first=2))
    ctl = ModalSPGD(projected, gamma=1.0, tau=0.1)
    np.testing.assert_array_equal(ctl.modal_matrix, projected.commands)
    with pytest.raises(TypeError, match="no commands"):
        ModalSPGD(ZernikeBasis(PUPIL, 5, first=2), gamma=1.0, tau=0.1)


def test_mode_basis_checks_its_arguments():
    with pytest.raises(TypeError, match="pupil"):
        ModeBasis("pupil", np.ones((10, 2)))
    with pytest.raises(ValueError, match="n_valid"):
        ModeBasis(PUPIL, np.ones((10, 2)))
    with pytest.raises(ValueError, match="commands"):
        ModeBasis(PUPIL, np.ones((PUPIL.n_valid, 2)), commands=np.ones((4, 3)))
    basis = ZernikeBasis(PUPIL, 4, first=4)
    assert isinstance(basis, ModeBasis) and basis.last == 7 and len(basis) == 4
    with pytest.raises(ValueError, match="coefficients"):
        basis.phase(np.ones(3))
    with pytest.raises(ValueError, match="rcond"):
        basis.fitting_matrix(2.0)
