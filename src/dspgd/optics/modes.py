"""Mode bases: linear sets of phase modes on a pupil, with least-squares fit and projection.

One type, :class:`ModeBasis`, holds any set of modes sampled on the aperture pixels of a
:class:`~dspgd.optics.pupil.Pupil`: Zernike modes (:class:`~dspgd.optics.zernike.ZernikeBasis`
is one), a mirror's influence functions (:func:`influence_basis`), its orthonormal mirror modes
(:func:`mirror_modes`) and any basis as the mirror best reproduces it (:func:`on_mirror`).

Conventions
-----------
* ``matrix`` ``(n_valid, n_modes)`` float64: the phase (rad) of a unit coefficient of each
  mode on the ``n_valid`` aperture pixels (``pupil.mask``, row-major order); a phase is
  ``matrix @ c``.
* ``commands`` ``(n_commands, n_modes)`` float64, for modes a mirror makes: the actuator
  commands of a unit coefficient (``commands @ c`` drives the mirror); None for modes that no
  mirror is tied to, and for influence functions, whose coefficients are the commands.
* :meth:`ModeBasis.fit` is the least-squares solve ``min_c |matrix c - v|`` over the aperture
  pixels by the pseudo-inverse :meth:`ModeBasis.fitting_matrix` (truncated SVD: singular values
  below ``rcond`` times the largest are dropped), batched over any leading axes.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np

from dspgd._linalg import rowwise_matmul
from dspgd._validation import check_real
from dspgd.backend import single_thread_blas
from dspgd.optics.pupil import Pupil

#: Default relative singular-value cut-off of the mirror bases (the corner actuators outside
#: the aperture are otherwise nearly unconstrained).
MIRROR_RCOND = 1e-3


class Mirror(Protocol):
    """What the mirror bases need of a mirror (a
    :class:`~dspgd.optics.deformable_mirror.DeformableMirror` has it).

    Attributes
    ----------
    pupil : Pupil
        The mirror's pupil grid.
    influence_matrix : numpy.ndarray, shape (n_valid, n_commands), float64
        Influence functions on the aperture pixels (rad per unit command).
    """

    pupil: Pupil
    influence_matrix: np.ndarray

    def fitting_matrix(self, rcond: float = ...) -> np.ndarray:
        """Least-squares projector from aperture phase to commands, ``(n_commands, n_valid)``."""
        ...


class ModeBasis:
    """A set of phase modes on the aperture pixels of a pupil.

    Parameters
    ----------
    pupil : Pupil
        The sampling grid.
    matrix : numpy.ndarray, shape (n_valid, n_modes), or callable
        Phase (rad) of a unit coefficient of each mode on the aperture pixels (stored as
        float64), or a function of no argument returning it, called on first use.
    commands : numpy.ndarray, shape (n_commands, n_modes), optional
        Actuator commands of a unit coefficient of each mode, for modes a mirror makes.

    Attributes
    ----------
    pupil : Pupil
        The sampling grid.
    commands : numpy.ndarray, shape (n_commands, n_modes), float64, or None
        Commands per unit coefficient (None: no mirror, or the coefficients are commands).
    """

    def __init__(
        self,
        pupil: Pupil,
        matrix: np.ndarray | Callable[[], np.ndarray],
        commands: np.ndarray | None = None,
    ) -> None:
        if not isinstance(pupil, Pupil):
            raise TypeError(f"pupil={pupil!r}: expected a dspgd.optics.pupil.Pupil")
        self.pupil = pupil
        self._matrix: np.ndarray | None = None
        self._make_matrix = matrix if callable(matrix) else None
        if self._make_matrix is None:
            self._matrix = self._checked(matrix)
        if commands is not None:
            commands = np.asarray(commands, dtype=np.float64)
            matched = self._matrix is None or commands.shape[-1] == self._matrix.shape[1]
            if commands.ndim != 2 or not matched:
                raise ValueError(
                    f"commands has shape {commands.shape}: expected (n_commands, n_modes)"
                )
        self.commands = commands
        self._matrix32: np.ndarray | None = None
        self._fitting: dict[float | None, np.ndarray] = {}

    def _checked(self, matrix: np.ndarray) -> np.ndarray:
        m = np.asarray(matrix, dtype=np.float64)
        if m.ndim != 2 or m.shape[0] != self.pupil.n_valid or m.shape[1] < 1:
            raise ValueError(
                f"matrix has shape {m.shape}: expected (n_valid, n_modes) = "
                f"({self.pupil.n_valid}, >= 1) for the pupil's aperture pixels"
            )
        return m

    @property
    def matrix(self) -> np.ndarray:
        """numpy.ndarray, shape (n_valid, n_modes), float64: the modes on the aperture pixels
        (a basis given a function for it forms it on first use)."""
        if self._matrix is None:
            self._matrix = self._checked(self._make_matrix())
        return self._matrix

    @property
    def n_modes(self) -> int:
        """int: number of modes."""
        if self._matrix is None and self.commands is not None:
            return self.commands.shape[1]
        return self.matrix.shape[1]

    @property
    def modes(self) -> np.ndarray:
        """numpy.ndarray, shape (n_modes, P, P), float64: the modes on the whole grid, zero
        outside the aperture."""
        p = self.pupil.n_pix
        out = np.zeros((self.n_modes, p, p))
        out[:, self.pupil.mask] = self.matrix.T
        return out

    def gram(self) -> np.ndarray:
        """Aperture mean of the products of the modes, ``matrix^T matrix / n_valid``.

        Returns
        -------
        numpy.ndarray, shape (n_modes, n_modes), float64
            The identity for modes orthonormal on the pupil (rad^2 per unit coefficients).
        """
        return self.matrix.T @ self.matrix / self.pupil.n_valid

    def fitting_matrix(self, rcond: float | None = None) -> np.ndarray:
        """Least-squares projector from aperture phase to coefficients (the pseudo-inverse of
        :attr:`matrix`), cached per ``rcond``.

        Parameters
        ----------
        rcond : float, optional
            Relative singular-value cut-off in [0, 1] (None: ``numpy.linalg.pinv``'s default,
            machine precision times the larger dimension).

        Returns
        -------
        numpy.ndarray, shape (n_modes, n_valid), float64
            Coefficients per rad of phase on each aperture pixel.
        """
        if rcond is not None:
            rcond = check_real("rcond", rcond, minimum=0.0, maximum=1.0)
        if rcond not in self._fitting:
            with single_thread_blas():  # built once, the same bits whatever the cores
                if rcond is None:
                    self._fitting[rcond] = np.linalg.pinv(self.matrix)
                else:
                    self._fitting[rcond] = np.linalg.pinv(self.matrix, rcond=rcond)
        return self._fitting[rcond]

    def phase(self, coefficients: np.ndarray) -> np.ndarray:
        """Phase from modal coefficients (float32 products, rounded row by row).

        Parameters
        ----------
        coefficients : numpy.ndarray, shape (..., n_modes)
            Coefficients; any leading axes (e.g. ``B``).

        Returns
        -------
        numpy.ndarray, shape (..., P, P), float32
            Phase in rad, zero outside the aperture.
        """
        c = np.asarray(coefficients, dtype=np.float32)
        if c.shape[-1] != self.n_modes:
            raise ValueError(f"coefficients has shape {c.shape}: expected (..., {self.n_modes})")
        out = np.zeros(c.shape[:-1] + self.pupil.mask.shape, dtype=np.float32)
        if self._matrix32 is None:
            self._matrix32 = self.matrix.astype(np.float32)
        out[..., self.pupil.mask] = rowwise_matmul(c, self._matrix32.T)
        return out

    def fit(self, phase: np.ndarray, rcond: float | None = None) -> np.ndarray:
        """Least-squares coefficients of a phase over the aperture pixels.

        Parameters
        ----------
        phase : numpy.ndarray, shape (..., P, P)
            Phase in rad; any leading axes (e.g. ``B``). Only aperture pixels count.
        rcond : float, optional
            Relative singular-value cut-off of :meth:`fitting_matrix`.

        Returns
        -------
        numpy.ndarray, shape (..., n_modes), float64
            The coefficients (exact for a phase in the span of the modes).
        """
        v = self.pupil.aperture_values(phase).astype(np.float64)
        return v @ self.fitting_matrix(rcond).T

    def project(self, phase: np.ndarray, rcond: float | None = None) -> np.ndarray:
        """The least-squares projection of a phase on the span of the modes.

        Parameters
        ----------
        phase : numpy.ndarray, shape (..., P, P)
            Phase in rad; any leading axes.
        rcond : float, optional
            Relative singular-value cut-off of :meth:`fitting_matrix`.

        Returns
        -------
        numpy.ndarray, shape (..., P, P), float64
            ``matrix @ fit(phase)`` on the aperture, zero outside (idempotent).
        """
        c = self.fit(phase, rcond)
        out = np.zeros(c.shape[:-1] + self.pupil.mask.shape)
        out[..., self.pupil.mask] = c @ self.matrix.T
        return out

    def __len__(self) -> int:
        return self.n_modes

    def __repr__(self) -> str:
        mirror = "" if self.commands is None else f", n_commands={self.commands.shape[0]}"
        return f"{type(self).__name__}(n_pix={self.pupil.n_pix}, n_modes={self.n_modes}{mirror})"


def influence_basis(mirror: Mirror) -> ModeBasis:
    """A mirror's influence functions as a basis: one mode per actuator, coefficients are the
    commands (``commands`` None).

    Parameters
    ----------
    mirror : Mirror
        The mirror (its ``pupil`` and ``influence_matrix``), e.g. a ``DeformableMirror``.

    Returns
    -------
    ModeBasis
        ``n_commands`` modes, ``matrix = mirror.influence_matrix`` (rad per unit command).
    """
    return ModeBasis(mirror.pupil, mirror.influence_matrix)


def on_mirror(mirror: Mirror, basis: ModeBasis, rcond: float = MIRROR_RCOND) -> ModeBasis:
    """``basis`` as the mirror best reproduces it: each mode replaced by the mirror phase of
    its least-squares commands.

    Parameters
    ----------
    mirror : Mirror
        The mirror (``fitting_matrix``, ``influence_matrix``, ``pupil``).
    basis : ModeBasis
        Modes sampled on the mirror's pupil.
    rcond : float, default 1e-3
        Relative singular-value cut-off of ``mirror.fitting_matrix``, in [0, 1].

    Returns
    -------
    ModeBasis
        ``commands = mirror.fitting_matrix(rcond) @ basis.matrix`` ``(n_commands, n_modes)``
        (the modal command matrix: commands per unit coefficient) and ``matrix`` the mirror
        phase of those commands, ``influence_matrix @ commands`` (formed on first use).
    """
    if not isinstance(basis, ModeBasis):
        raise TypeError(f"basis={basis!r}: expected a dspgd.optics.modes.ModeBasis")
    if basis.pupil is not mirror.pupil and basis.pupil != mirror.pupil:
        raise ValueError("basis is sampled on a different pupil than the mirror")
    commands = mirror.fitting_matrix(rcond) @ basis.matrix
    return ModeBasis(mirror.pupil, lambda: mirror.influence_matrix @ commands, commands)


def mirror_modes(mirror: Mirror, rcond: float = MIRROR_RCOND) -> ModeBasis:
    """The mirror's orthonormal modes: the left singular vectors of its influence matrix over
    the aperture, most efficient first, scaled to 1 rad RMS.

    With ``H = U S V^T`` (``H`` the ``(n_valid, n_commands)`` influence matrix, singular values
    below ``rcond`` times the largest dropped), mode ``k`` is ``sqrt(n_valid) U[:, k]`` and its
    commands ``sqrt(n_valid) V[:, k] / s_k``: the modes are orthonormal on the pupil
    (:meth:`ModeBasis.gram` is the identity) and span what the mirror can make.

    Parameters
    ----------
    mirror : Mirror
        The mirror (``influence_matrix``, ``pupil``).
    rcond : float, default 1e-3
        Relative singular-value cut-off, in [0, 1].

    Returns
    -------
    ModeBasis
        ``r`` modes (the kept singular values), with their ``commands`` ``(n_commands, r)``.
    """
    rcond = check_real("rcond", rcond, minimum=0.0, maximum=1.0)
    with single_thread_blas():  # the same bits whatever the cores
        u, s, vt = np.linalg.svd(mirror.influence_matrix, full_matrices=False)
    keep = s >= rcond * s[0]
    scale = np.sqrt(mirror.pupil.n_valid)
    commands = vt[keep].T * (scale / s[keep])
    return ModeBasis(mirror.pupil, u[:, keep] * scale, commands)
