"""Continuous face-sheet deformable mirror.

Commands are dimensionless actuator strokes scaled so that a unit command raises the mirror
phase by 1 rad at its actuator (the surface-to-phase factor, 4 pi / lambda for a reflection,
is folded in). Command vectors have shape ``(..., N*N)``, flattened row-major (``n = i*N + j``,
row ``i`` = y).

Geometry: ``N x N`` actuators at pitch ``D / N`` by default, actuator ``(i, j)`` at the centre of
the ``(i, j)`` block of a regular ``N x N`` split of the pupil grid, so that actuator ``n`` is
matched with subaperture ``n`` of an ``N x N`` Shack-Hartmann sensor (the paper's matched
configuration, §5.1). Actuators outside the aperture are kept (their skirts reach into it).

Influence functions: Gaussian, ``h(r) = c ** ((r / pitch)**2)`` with ``c`` the coupling (the
surface height at the neighbouring actuator). They are separable, ``h(x, y) = g(x) g(y)``, so
the phase of a batch of commands is two small matrix products, ``Gy @ U @ Gx.T`` with
``Gx, Gy`` of shape ``(P, N)``, instead of one dense ``(P*P, N*N)`` product. A general
(non-separable) influence cube can be given instead and is applied densely.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dspgd._linalg import rowwise_matmul
from dspgd._validation import check_finite, check_int, check_real, check_shape, finite_outside
from dspgd.backend import single_thread_blas
from dspgd.geometry import MIN_PIXELS_PER_PITCH, group_matrix, max_actuators
from dspgd.optics.modes import MIRROR_RCOND, ModeBasis, influence_basis, on_mirror
from dspgd.optics.pupil import Pupil
from dspgd.parameters import check_parameter, check_parameters, default_of, parameter

#: Above this many commands the least-squares fit (:meth:`DeformableMirror.fit`) takes its
#: truncated SVD from the normal matrix ``H^T H`` (``N^2 x N^2``, built from the separable
#: influence functions without forming ``H``) instead of ``numpy.linalg.pinv`` of the
#: ``(n_valid, N^2)`` influence matrix ``H``: the same projector (a singular value
#: ``s >= rcond s_max`` is an eigenvalue ``s^2 >= rcond^2 s_max^2`` of ``H^T H``), within
#: 1e-6 of the largest projector entry and of the phase (``pinv`` works on the float32-rounded
#: ``H``; tests/test_mirror.py), at a fraction of the cost: at N = 64 on a 192 x 192 pupil
#: (29 000 aperture pixels) about a tenth of the time and a quarter of the memory of ``pinv``
#: (docs/scaling.md). Mirrors up to 40 x 40 (every paper figure) keep ``pinv``, so their stored
#: results do not move.
PINV_MAX_COMMANDS = 1600


@dataclass(frozen=True)
class MirrorParameters:
    """The parameters of a :class:`DeformableMirror` that an experiment config sets (its
    ``[mirror]`` section): one place for their defaults and limits."""

    n_actuators: int = parameter(8, kind="int", minimum=2, help="actuators across (N)")
    coupling: float = parameter(
        0.15, kind="float", minimum=0.0, maximum=1.0, exclusive_min=True, exclusive_max=True,
        help="Gaussian influence at the neighbouring actuator",
    )  # fmt: skip
    stroke: float | None = parameter(
        None, kind="float", minimum=0.0, exclusive_min=True, optional=True, units="rad",
        help="actuator stroke limit (of phase); unset: unlimited",
    )  # fmt: skip

    def __post_init__(self) -> None:
        check_parameters(self)


class DeformableMirror:
    """An ``N x N`` continuous deformable mirror on a pupil.

    Parameters
    ----------
    pupil : Pupil
        Pupil grid (``P x P`` pixels).
    n_actuators : int, default 8
        Actuators across the grid, ``N`` (>= 2; the paper uses 8, 16, 32).
    coupling : float, default 0.15
        Inter-actuator coupling ``c`` of the Gaussian influence function, in (0, 1).
    pitch : float, optional
        Actuator pitch in m (> 0, at least 2 pupil pixels; default ``D / N``).
    stroke : float, optional
        Stroke limit in rad of phase, per actuator (> 0): commands are clipped to
        ``[-stroke, stroke]`` and the number of clipped actuators is reported. None:
        unlimited.
    influence : numpy.ndarray, shape (N*N, P, P), optional
        General influence functions (rad per unit command); replaces the Gaussian model and
        is applied as a dense product.

    Attributes
    ----------
    pitch : float
        Actuator pitch in m.
    actuator_coords : numpy.ndarray, shape (N,), float64
        Actuator centre coordinates along one axis, in m.
    separable : bool
        True for the Gaussian model (two small matrix products), False for a dense
        ``influence``.

    Notes
    -----
    ``n_actuators``, ``coupling`` and ``stroke`` take their defaults and limits from
    :class:`MirrorParameters`; the default pitch ``D / N`` must span at least 2 pupil pixels
    (``N <= P / 2``, :func:`dspgd.geometry.max_actuators`).
    """

    def __init__(
        self,
        pupil: Pupil,
        n_actuators: int = default_of(MirrorParameters, "n_actuators"),
        coupling: float = default_of(MirrorParameters, "coupling"),
        pitch: float | None = None,
        stroke: float | None = default_of(MirrorParameters, "stroke"),
        influence: np.ndarray | None = None,
    ) -> None:
        self.pupil = pupil
        self.n_actuators = check_parameter(MirrorParameters, "n_actuators", n_actuators)
        self.coupling = check_parameter(MirrorParameters, "coupling", coupling)
        self.stroke = check_parameter(MirrorParameters, "stroke", stroke)
        n = self.n_actuators
        if pitch is None:
            limit = max_actuators(pupil.n_pix)
            if n > limit:
                raise ValueError(
                    f"n_actuators={n}: must be <= pupil.n_pix / 2 = {limit} "
                    f"({MIN_PIXELS_PER_PITCH} pixels per actuator pitch)"
                )
            self.pitch = pupil.diameter / n
        else:
            self.pitch = check_real("pitch", pitch, minimum=0.0, inclusive=False)
            # the relative tolerance lets pitch = D / N through at N = P / 2 exactly
            if self.pitch < MIN_PIXELS_PER_PITCH * pupil.pixel_scale * (1 - 1e-9):
                raise ValueError(
                    f"pitch={self.pitch!r}: must be >= {MIN_PIXELS_PER_PITCH} pupil pixels "
                    f"({MIN_PIXELS_PER_PITCH * pupil.pixel_scale:g} m)"
                )
        #: Actuator centre coordinates along one axis (m), shape (N,).
        self.actuator_coords = (np.arange(n) - (n - 1) / 2) * self.pitch
        self.separable = influence is None
        if self.separable:
            d = (pupil.coords[:, None] - self.actuator_coords[None, :]) / self.pitch
            g = (self.coupling ** (d**2)).astype(np.float32)  # (P, N)
            # truncate the Gaussian's tails below tiny / eps (~1e-31) to zero: so small a
            # value changes no float32 sum, but it (and its product with any command above
            # eps) would be or make a subnormal float, ~100x slower on some CPUs
            f32 = np.finfo(np.float32)
            g[g < f32.tiny / f32.eps] = 0.0
            self._g = g
            self._dense = None
        else:
            influence = np.asarray(influence, dtype=np.float32)
            check_shape("influence", influence, (n * n, pupil.n_pix, pupil.n_pix))
            if influence.ndim != 3:
                raise ValueError(f"influence has shape {influence.shape}: expected (N*N, P, P)")
            # outside the aperture a non-finite value is zeroed by rule (it reaches no
            # result); inside, the first one is refused
            influence = finite_outside(influence, pupil.mask)
            check_finite("influence", influence)
            self._g = None
            self._dense = influence.reshape(n * n, -1).T.copy()  # (P*P, N*N)
        self._influence_matrix: np.ndarray | None = None
        self._influence_basis: ModeBasis | None = None
        self._fitting: dict[float, np.ndarray] = {}
        self._normal: dict[float, np.ndarray] = {}

    @property
    def n_commands(self) -> int:
        """int: length of the command vector, ``N*N``."""
        return self.n_actuators**2

    @property
    def actuator_xy(self) -> np.ndarray:
        """numpy.ndarray, shape (N*N, 2), float64: actuator positions ``(x, y)`` in m,
        row-major."""
        y, x = np.meshgrid(self.actuator_coords, self.actuator_coords, indexing="ij")
        return np.stack([x.ravel(), y.ravel()], axis=1)

    def clip(self, commands: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Apply the stroke limit.

        Parameters
        ----------
        commands : numpy.ndarray, shape (..., N*N)
            Actuator commands (rad of phase per actuator); any leading axes (e.g. ``B``).

        Returns
        -------
        clipped : numpy.ndarray, shape (..., N*N), float32
            The commands clipped to ``[-stroke, stroke]`` (unchanged without a stroke limit).
        n_clipped : numpy.ndarray, shape (...), int64
            Number of clipped actuators per command vector.
        """
        c = np.asarray(commands, dtype=np.float32)
        if self.stroke is None:
            return c, np.zeros(c.shape[:-1], dtype=np.int64)
        over = np.abs(c) > self.stroke
        return np.clip(c, -self.stroke, self.stroke), over.sum(axis=-1)

    def phase(self, commands: np.ndarray) -> np.ndarray:
        """Mirror phase for a batch of commands.

        The stroke limit, if any, is applied first (use :meth:`clip` to see what it did).

        Parameters
        ----------
        commands : numpy.ndarray, shape (..., N*N)
            Actuator commands (rad of phase per actuator); any leading axes (e.g. ``B``).

        Returns
        -------
        numpy.ndarray, shape (..., P, P), float32
            Mirror phase in rad.
        """
        c = np.asarray(commands, dtype=np.float32)
        if self.stroke is not None:  # clip's values, without counting the clipped
            c = np.clip(c, -self.stroke, self.stroke)
        return self._linear_phase(c)

    def _linear_phase(self, c: np.ndarray) -> np.ndarray:
        """The phase of float32 commands ``(..., N*N)`` without the stroke limit."""
        n, p = self.n_actuators, self.pupil.n_pix
        if c.shape[-1] != n * n:
            raise ValueError(f"commands has shape {c.shape}: expected (..., {n * n})")
        if self.separable:
            u = c.reshape(c.shape[:-1] + (n, n))
            return np.matmul(np.matmul(self._g, u), self._g.T)
        return rowwise_matmul(c, self._dense.T).reshape(c.shape[:-1] + (p, p))

    def influence_functions(self) -> np.ndarray:
        """Influence functions on the whole grid.

        Returns
        -------
        numpy.ndarray, shape (N*N, P, P), float32
            Phase (rad) of a unit command on each actuator (the linear response: a stroke
            limit below 1 rad does not clip it).
        """
        return self._linear_phase(np.eye(self.n_commands, dtype=np.float32))

    @property
    def influence_matrix(self) -> np.ndarray:
        """numpy.ndarray, shape (n_valid, N*N), float64: influence functions on the
        ``n_valid`` aperture pixels (rad per unit command; for fits)."""
        if self._influence_matrix is None:
            ifs = self.influence_functions()
            self._influence_matrix = ifs[:, self.pupil.mask].T.astype(np.float64)
        return self._influence_matrix

    @property
    def influence_basis(self) -> ModeBasis:
        """ModeBasis: the influence functions as modes (one per actuator, the coefficients
        are the commands; :func:`~dspgd.optics.modes.influence_basis`), built once."""
        if self._influence_basis is None:
            self._influence_basis = influence_basis(self)
        return self._influence_basis

    def fitting_matrix(self, rcond: float = MIRROR_RCOND) -> np.ndarray:
        """Least-squares projector from aperture phase to commands, ``(N*N, n_valid)``.

        Truncated SVD: singular values below ``rcond`` times the largest are discarded (the
        corner actuators outside the aperture are otherwise nearly unconstrained). Above
        :data:`PINV_MAX_COMMANDS` commands the same projector comes from the eigenvectors of
        the normal matrix ``H^T H`` (see there).

        Parameters
        ----------
        rcond : float, default 1e-3
            Relative singular-value cut-off, in [0, 1].

        Returns
        -------
        numpy.ndarray, shape (N*N, n_valid), float64
            Commands per rad of phase on each aperture pixel (cached per ``rcond``).
        """
        rcond = check_real("rcond", rcond, minimum=0.0, maximum=1.0)
        if self.n_commands <= PINV_MAX_COMMANDS:  # pinv of H, cached by the basis
            return self.influence_basis.fitting_matrix(rcond)
        if rcond not in self._fitting:
            with single_thread_blas():  # built once, the same bits whatever the cores
                q = self._normal_factor(rcond)
                self._fitting[rcond] = q @ (q.T @ self.influence_matrix.T)
        return self._fitting[rcond]

    def _normal_matrix(self) -> np.ndarray:
        """``H^T H`` ``(N^2, N^2)`` float64 over the aperture pixels.

        Separable mirror: ``(H^T H)[(i, j), (k, l)] = sum_y g_i(y) g_k(y) A_y[j, l]`` with
        ``A_y[j, l] = sum_x m(y, x) g_j(x) g_l(x)`` (``m`` the aperture mask), one
        ``(N^2, P) @ (P, N^2)`` product instead of the ``(N^2, n_valid) @ (n_valid, N^2)``
        one of the dense ``H``."""
        if not self.separable:
            h = self.influence_matrix
            return h.T @ h
        g = self._g.astype(np.float64)  # (P, N)
        m = self.pupil.mask.astype(np.float64)  # (P, P) [y, x]
        n, p = self.n_actuators, self.pupil.n_pix
        a = np.einsum("yx,xj,xl->yjl", m, g, g, optimize=True).reshape(p, n * n)
        b = (g[:, :, None] * g[:, None, :]).reshape(p, n * n)  # [y, (i, k)]
        c = (b.T @ a).reshape(n, n, n, n)  # [i, k, j, l]
        return np.ascontiguousarray(c.transpose(0, 2, 1, 3)).reshape(n * n, n * n)

    def _normal_factor(self, rcond: float) -> np.ndarray:
        """``Q`` ``(N^2, r)`` with ``Q Q^T = V_r S_r^-2 V_r^T``: the kept right singular
        vectors of ``H`` over their squared singular values, from the eigenvectors of
        ``H^T H`` whose eigenvalues are at least ``rcond^2`` times the largest (cached)."""
        if rcond not in self._normal:
            with single_thread_blas():  # built once, the same bits whatever the cores
                lam, v = np.linalg.eigh(self._normal_matrix())
            keep = lam >= (rcond**2) * lam[-1]
            self._normal[rcond] = v[:, keep] / np.sqrt(lam[keep])
        return self._normal[rcond]

    def _adjoint(self, phase: np.ndarray) -> np.ndarray:
        """``H^T v`` ``(..., N^2)`` float64 of phases ``(..., P, P)`` (aperture pixels only)."""
        v = np.where(self.pupil.mask, np.asarray(phase, dtype=np.float64), 0.0)
        if not self.separable:
            return self.pupil.aperture_values(v) @ self.influence_matrix
        g = self._g.astype(np.float64)
        t = np.matmul(np.matmul(g.T, v), g)  # (..., N, N): [i, j] = sum g_i(y) v(y, x) g_j(x)
        return t.reshape(t.shape[:-2] + (self.n_commands,))

    def fit(self, phase: np.ndarray, rcond: float = 1e-3) -> np.ndarray:
        """Least-squares commands reproducing ``phase`` (``(..., P, P)``): ``(..., N*N)``.

        Piston is fitted like any other component; remove it from ``phase`` first if needed.

        Parameters
        ----------
        phase : numpy.ndarray, shape (..., P, P)
            Target phase in rad; any leading axes (e.g. ``B``). Only aperture pixels count.
        rcond : float, default 1e-3
            Relative singular-value cut-off of :meth:`fitting_matrix`, in [0, 1].

        Returns
        -------
        numpy.ndarray, shape (..., N*N), float32
            The least-squares commands.
        """
        if self.n_commands > PINV_MAX_COMMANDS:  # the normal route: H^T v, then Q Q^T
            q = self._normal_factor(check_real("rcond", rcond, minimum=0.0, maximum=1.0))
            return ((self._adjoint(phase) @ q) @ q.T).astype(np.float32)
        v = self.pupil.aperture_values(phase).astype(np.float64)
        return (v @ self.fitting_matrix(rcond).T).astype(np.float32)

    def fitting_residual(self, phase: np.ndarray, rcond: float = 1e-3) -> np.ndarray:
        """What the mirror cannot correct: ``phase - phase_dm(fit(phase))``.

        The residual whose Strehl is the fitting limit (the best any controller can hold with
        this mirror).

        Parameters
        ----------
        phase : numpy.ndarray, shape (..., P, P)
            Incident phase in rad; any leading axes.
        rcond : float, default 1e-3
            Relative singular-value cut-off of :meth:`fitting_matrix`, in [0, 1].

        Returns
        -------
        numpy.ndarray, shape (..., P, P)
            The residual phase in rad.
        """
        return phase - self.phase(self.fit(phase, rcond))

    def modal_matrix(self, basis: ModeBasis, rcond: float = MIRROR_RCOND) -> np.ndarray:
        """Commands for unit coefficient of each mode of ``basis``: ``(N*N, n_modes)`` float64.

        Column ``k`` is the least-squares (truncated-SVD, threshold ``rcond``) command vector
        whose mirror phase best matches mode ``k`` over the aperture; ``commands = M @ a``:
        the ``commands`` of :func:`~dspgd.optics.modes.on_mirror`.

        Parameters
        ----------
        basis : ModeBasis
            Modes sampled on the mirror's pupil (e.g. a
            :class:`~dspgd.optics.zernike.ZernikeBasis`).
        rcond : float, default 1e-3
            Relative singular-value cut-off of :meth:`fitting_matrix`, in [0, 1].

        Returns
        -------
        numpy.ndarray, shape (N*N, n_modes), float64
            The modal command matrix ``M`` (commands per rad RMS of mode coefficient).
        """
        return on_mirror(self, basis, rcond).commands

    def group_matrix(self, k: int) -> np.ndarray:
        """0/1 matrix ``(N*N, (N/k)**2)`` that drives each ``k x k`` block of actuators with one
        command (paper §3.2, Eq. 26): ``commands = G @ group_commands``.

        Parameters
        ----------
        k : int
            Block size (>= 1, dividing ``N``).

        Returns
        -------
        numpy.ndarray, shape (N*N, (N/k)**2), float64
            The grouping matrix (see :func:`dspgd.geometry.group_matrix`).
        """
        k = check_int("k", k, minimum=1)
        if self.n_actuators % k:
            raise ValueError(f"k={k}: must divide n_actuators={self.n_actuators}")
        return group_matrix(self.n_actuators, k)
