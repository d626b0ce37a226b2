"""Software-decoupled (modal) SPGD: SSPGD and DSPGD1 (the paper's §2.2, Eq. 7-10, 15c).

The controller's state is a vector of modal coefficients ``a`` (e.g. Zernike coefficients,
shape ``(B, M_modes)``), and the commands are ``u = M a`` with the modal matrix ``M`` of shape
``(n_commands, M_modes)`` (coefficient -> commands, the bench's modal calibration; it is passed
in as an array or as the ``commands`` of a :class:`~dspgd.optics.modes.ModeBasis`, the
controller never builds it from the optics). Each iteration perturbs
the coefficients by ``da`` (``+-tau``, optionally scaled per mode by ``rho_u``, Eq. 8), applies
``du = M da`` two-sided in one ``measure`` call (2 frames) and updates

* SSPGD (:class:`ModalSPGD`, Eq. 7)::

      a <- a + s * gamma * dJ * da

* DSPGD1 / SDSPGD (:class:`SoftDecoupledSPGD`, Eq. 10): the scalar ``dJ`` is distributed over
  the modes by the turbulence proportions ``jr``::

      a_i <- a_i + s * gamma * dJ * jr_i * da_i

  Three readings of the weights (``weighting``): ``"variance"`` (``jr = rho_j^2``, the
  paper's Table 1), ``"rms"`` (``jr = rho_j``), and ``"perturbation"``: the metric is not
  split (``jr = 1``) and the perturbation is statistically weighted instead,
  ``da_i = +-tau rho_i / max(rho)`` (Vorontsov's statistically weighted SPGD); its mean step
  ``E[dJ da_i] = 2 tau^2 rho_i^2 dJ/da_i / max(rho)^2`` has the variance weighting in
  expectation, while the perturbation itself follows the turbulence.

with ``dJ = J(u + du) - J(u - du)`` and ``s = +1`` (maximise) / ``-1`` (minimise).
"""

from __future__ import annotations

import numpy as np

from dspgd._validation import check_choice
from dspgd.control.base import (
    Controller,
    StepInfo,
    as_weights,
    measure,
    metric_sense,
    rowwise_matmul,
)
from dspgd.control.perturbations import draw_perturbation
from dspgd.plant.protocol import Plant

#: Accepted values of ``SoftDecoupledSPGD(weighting=...)``.
WEIGHTINGS = ("variance", "rms", "perturbation")


def _modal_matrix(value) -> np.ndarray:
    """The modal command matrix ``(n_commands, n_modes)`` of an array or of the ``commands``
    of a mode basis (an object with a ``commands`` attribute: a
    :class:`~dspgd.optics.modes.ModeBasis` from :func:`~dspgd.optics.modes.on_mirror`; the
    controller sees no optics, so the basis is read by that attribute), as a read-only
    float64 copy."""
    if not isinstance(value, np.ndarray) and hasattr(value, "commands"):
        if value.commands is None:
            raise TypeError(
                "modal_matrix: the ModeBasis has no commands (expected modes a mirror makes, "
                "e.g. dspgd.optics.modes.on_mirror(mirror, basis))"
            )
        value = value.commands
    try:
        matrix = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError("modal_matrix: expected a real array (n_commands, n_modes)") from exc
    if matrix.ndim != 2 or matrix.shape[0] < 1 or matrix.shape[1] < 1:
        raise ValueError(
            f"modal_matrix has shape {matrix.shape}: expected (n_commands, n_modes), both >= 1"
        )
    if not np.all(np.isfinite(matrix)):
        raise ValueError("modal_matrix: must be finite (contains NaN or inf)")
    matrix.setflags(write=False)
    return matrix


def mode_weights(mode_variances: np.ndarray, weighting: str = "variance") -> np.ndarray:
    """DSPGD1 weights ``jr`` from the Kolmogorov variances of the controlled modes.

    Parameters
    ----------
    mode_variances : numpy.ndarray, shape (M_modes,)
        Variance of each controlled modal coefficient, shape ``(M_modes,)``, rad^2 (any common
        unit: only ratios matter), all > 0; e.g. ``dspgd.optics.zernike.noll_variances``.
    weighting : {"variance", "rms", "perturbation"}, default "variance"
        ``"variance"`` (default; the paper's Table 1 ``rho_j^2``): ``jr ∝ variance``;
        ``"rms"`` and ``"perturbation"``: ``jr ∝ sqrt(variance)`` (for ``"perturbation"``
        these are the perturbation amplitudes ``rho_j``, not update weights).

    Returns
    -------
    numpy.ndarray, shape (M_modes,)
        ``jr`` normalised so that ``max(jr) = 1``: the largest mode gets exactly the SSPGD
        gain ``gamma`` and the others a fraction of it, so a ``gamma`` tuned for SSPGD stays
        meaningful (the paper does not say how ``jr`` is scaled).
    """
    check_choice("weighting", weighting, WEIGHTINGS)
    if np.ndim(mode_variances) != 1:
        raise ValueError(
            f"mode_variances has shape {np.shape(mode_variances)}: expected (M_modes,)"
        )
    var = as_weights("mode_variances", mode_variances, len(mode_variances), positive=True)
    w = var if weighting == "variance" else np.sqrt(var)
    return w / np.max(w)


class ModalController(Controller):
    """A controller whose state is the modal coefficients ``a`` ``(B, M_modes)`` of a modal
    matrix ``(n_commands, M_modes)`` (``self.modal_matrix``, ``self.n_modes``); commands are
    ``modal_matrix @ a``. Shared by :class:`ModalSPGD` and
    :class:`~dspgd.control.modal_sensorless.ModalSensorless`."""

    modal_matrix: np.ndarray
    n_modes: int
    _a: np.ndarray | None = None

    @property
    def coefficients(self) -> np.ndarray:
        """Current modal coefficients ``a``, shape ``(B, M_modes)`` (a copy)."""
        self._state()
        return self._a.copy()

    def _setup(self, plant: Plant) -> None:
        if self.modal_matrix.shape[0] != self.n_commands:
            raise ValueError(
                f"modal_matrix has shape {self.modal_matrix.shape}: expected "
                f"({self.n_commands}, n_modes) for a plant with n_commands={self.n_commands}"
            )
        self._sense = metric_sense(plant)
        self._a = np.zeros((self.batch, self.n_modes))


class ModalSPGD(ModalController):
    """SSPGD: two-sided SPGD on modal coefficients, ``u = M a`` (Eq. 7-8).

    Parameters
    ----------
    modal_matrix : numpy.ndarray, shape (n_commands, M_modes), or ModeBasis
        ``M``, shape ``(n_commands, M_modes)``: column ``i`` is the command vector of a unit
        coefficient of mode ``i`` (e.g. a Zernike mode in rad RMS -> actuator commands); or a
        :class:`~dspgd.optics.modes.ModeBasis` with ``commands`` (its ``commands``).
    gamma : float
        Update gain (> 0).
    tau : float
        Perturbation amplitude of every modal coefficient (> 0), coefficient units.
    perturbation_weights : numpy.ndarray, shape (M_modes,), optional
        ``rho_u`` of Eq. 8, shape ``(M_modes,)``, entries >= 0: mode ``i`` is perturbed with
        amplitude ``tau * rho_u[i]`` (default: all 1).
    perturbation : {"bernoulli", "gaussian"}, default "bernoulli"
        ``"bernoulli"`` (default) or ``"gaussian"``.

    Attributes
    ----------
    coefficients : numpy.ndarray, shape (B, M_modes), float64
        Current modal coefficients ``a``, shape ``(B, M_modes)``.
    """

    name = "SSPGD"
    frames_per_iteration = 2

    def __init__(
        self,
        modal_matrix: np.ndarray,
        gamma: float,
        tau: float,
        perturbation_weights: np.ndarray | None = None,
        perturbation: str = "bernoulli",
    ) -> None:
        super().__init__()
        self.modal_matrix = _modal_matrix(modal_matrix)
        self.n_modes = self.modal_matrix.shape[1]
        self._set_gains(gamma, tau, perturbation)
        self.perturbation_weights = (
            None
            if perturbation_weights is None
            else as_weights("perturbation_weights", perturbation_weights, self.n_modes)
        )
        self._modes_to_commands = np.ascontiguousarray(self.modal_matrix.T)  # (M_modes, n)
        self.update_weights = np.ones(self.n_modes)
        self._a: np.ndarray | None = None

    def step(self, plant: Plant) -> StepInfo:
        self._check_plant(plant)
        da = draw_perturbation(
            self.rng, self.n_modes, self.tau, self.perturbation, self.perturbation_weights
        )
        du = rowwise_matmul(da, self._modes_to_commands)
        u = self._u
        reading = measure(plant, np.stack([u + du, u - du], axis=1), self.name)
        j_plus, j_minus = reading.metric[:, 0], reading.metric[:, 1]
        dj = j_plus - j_minus
        self._a = self._a + (self._sense * self.gamma) * dj[:, None] * (self.update_weights * da)
        self._u = rowwise_matmul(self._a, self._modes_to_commands)
        self.iteration += 1
        return StepInfo(
            metric=0.5 * (j_plus + j_minus), perturbation=du, frames=self.frames_per_iteration
        )


class SoftDecoupledSPGD(ModalSPGD):
    """DSPGD1 / SDSPGD: modal SPGD with the scalar ``dJ`` split over modes by ``jr`` (Eq. 10).

    ``a_i <- a_i + s * gamma * dJ * jr_i * da_i``. Give exactly one of ``mode_variances``
    (the weights are then :func:`mode_weights` of them, normalised to ``max(jr) = 1``) or
    ``weights`` (used as given, no normalisation).

    Parameters
    ----------
    modal_matrix : numpy.ndarray, shape (n_commands, M_modes)
        As :class:`ModalSPGD`.
    gamma : float
        Update gain (> 0).
    tau : float
        Perturbation amplitude of every modal coefficient (> 0), coefficient units.
    mode_variances : numpy.ndarray, shape (M_modes,), optional
        Kolmogorov variances of the controlled modes, shape ``(M_modes,)``, all > 0 (the
        caller computes them, e.g. ``dspgd.optics.zernike.noll_variances(M_modes, first=2)``).
    weighting : {"variance", "rms", "perturbation"}, default "variance"
        ``"variance"`` (default; ``jr = rho_j^2`` as in the paper's Table 1), ``"rms"``
        (``jr = rho_j``) or ``"perturbation"`` (``jr = 1``, perturbation amplitudes
        ``tau rho_j / max(rho)``; needs ``mode_variances`` and no ``perturbation_weights``).
        Ignored with ``weights``.
    weights : numpy.ndarray, shape (M_modes,), optional
        Explicit ``jr``, shape ``(M_modes,)``, entries >= 0.
    perturbation_weights : numpy.ndarray, shape (M_modes,), optional
        As :class:`ModalSPGD`.
    perturbation : {"bernoulli", "gaussian"}, default "bernoulli"
        As :class:`ModalSPGD`.
    """

    name = "DSPGD1"

    def __init__(
        self,
        modal_matrix: np.ndarray,
        gamma: float,
        tau: float,
        mode_variances: np.ndarray | None = None,
        weighting: str = "variance",
        weights: np.ndarray | None = None,
        perturbation_weights: np.ndarray | None = None,
        perturbation: str = "bernoulli",
    ) -> None:
        super().__init__(modal_matrix, gamma, tau, perturbation_weights, perturbation)
        self.weighting = check_choice("weighting", weighting, WEIGHTINGS)
        if (mode_variances is None) == (weights is None):
            raise ValueError(
                "mode_variances / weights: give exactly one of them (got "
                f"mode_variances={'None' if mode_variances is None else 'array'}, "
                f"weights={'None' if weights is None else 'array'})"
            )
        if weights is not None:
            jr = as_weights("weights", weights, self.n_modes)
        else:
            if np.shape(mode_variances) != (self.n_modes,):
                raise ValueError(
                    f"mode_variances has shape {np.shape(mode_variances)}: expected "
                    f"({self.n_modes},), one per column of modal_matrix"
                )
            jr = mode_weights(mode_variances, self.weighting)
            if self.weighting == "perturbation":
                if perturbation_weights is not None:
                    raise ValueError(
                        "perturbation_weights: not allowed with weighting='perturbation' "
                        "(the perturbation weights are then rho_j / max(rho))"
                    )
                self.perturbation_weights = jr
                jr = np.ones(self.n_modes)
        jr = np.array(jr)
        jr.setflags(write=False)
        self.update_weights = jr

    @property
    def weights(self) -> np.ndarray:
        """The weights ``jr`` applied to the update, shape ``(M_modes,)``."""
        return self.update_weights
