"""Hardware-decoupled SPGD: DSPGD2, DSPGD3, DSPGD4 and the mismatched M-DSPGD1/2.

These methods read a vector of ``L`` local metrics ``j`` (one per wavefront-sensor channel:
point-diffraction-interferometer intensity, Shack-Hartmann spot displacement ``S_r`` of Eq. 18,
or per-subaperture ``J2``) besides the global metric ``J``. Each iteration perturbs the
commands, measures ``[u + du, u - du]`` in ONE ``measure`` call (2 frames) and forms
``dj = j+ - j-`` (shape ``(B, L)``) and ``dJ = J+ - J-`` (shape ``(B,)``). The local
differences reach the commands through the registration matrix ``R`` (``(L, n_commands)``,
``plant.local_to_command``; the identity when it is None and ``L == n_commands``)::

    dj_c = dj @ R                                                         (B, n_commands)

Update laws (``s_local`` from ``plant.local_maximize``, ``s`` from ``plant.metric_maximize``,
``+1`` maximise / ``-1`` minimise; products with ``du`` are elementwise):

* DSPGD2 / DSPGD3 (:class:`DecoupledSPGD`, Eq. 19)::

      u <- u + s_local * gamma * dj_c * du

  DSPGD2-PDI (PDI intensity, maximised), DSPGD2-SH (``S_r``, minimised) and DSPGD3
  (per-subaperture ``J2``, maximised) are this one law on different plants' local metrics;
  :func:`dspgd2_pdi`, :func:`dspgd2_sh` and :func:`dspgd3` only set the name.
  For a sensor finer than the mirror (Eq. 28) ``R`` holds the normalised overlap weights
  ``a_nk`` (dense, not 0/1) and ``dj @ R`` is the weighted average of the sub-channels; ``R``
  is used as given (the plant is responsible for normalising it).
* DSPGD4 (:class:`MixedDSPGD`, Eq. 22)::

      u <- u + s_local * gamma * dj_c * du + s * eta * gamma * dJ * du

* M-DSPGD1 (:class:`MismatchedDSPGD1`, §3.2 first case, Eq. 26): a sensor coarser than the
  mirror, ``R`` a 0/1 group matrix (every command in exactly one of the ``L`` groups). One
  perturbation per group ``dg`` (``(B, L)``), applied as ``du = dg @ R``::

      u <- u + s_local * gamma * ((dj * dg) @ R)

* M-DSPGD2 (:class:`MismatchedDSPGD2`, Eq. 27): adds independent per-actuator perturbations
  ``dv`` (``(B, n)``, amplitude ``tau2``), applied ``du = dg @ R + dv``::

      u <- u + s_local * (gamma1 * ((dj * dg) @ R) + gamma2 * (dj @ R) * dv)
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dspgd.control import _kernels
from dspgd.control.base import (
    Controller,
    StepInfo,
    as_matrix,
    check_gain,
    local_sense,
    measure,
    metric_sense,
    require_local,
    rowwise_matmul,
)
from dspgd.control.perturbations import draw_perturbation
from dspgd.plant.protocol import Plant


def _registration(controller: Controller, plant: Plant, override, size: int) -> np.ndarray | None:
    """The ``(L, n)`` registration matrix, or None for the identity (``L == n``)."""
    name = "registration" if override is not None else "plant.local_to_command"
    matrix = override if override is not None else getattr(plant, "local_to_command", None)
    if matrix is None:
        if size != controller.n_commands:
            raise ValueError(
                f"{controller.name}: plant.local_to_command is None but local_size={size} != "
                f"n_commands={controller.n_commands}: a registration matrix (L, n_commands) is "
                "needed (give the plant one or pass registration=)"
            )
        return None
    matrix = as_matrix(name, matrix, (size, controller.n_commands))
    if size == controller.n_commands and np.array_equal(matrix, np.eye(size)):
        return None  # a matched sensor: skip the (exact) product with the identity
    return matrix


class DecoupledSPGD(Controller):
    """DSPGD2 / DSPGD3: SPGD with local metrics, one ``dj`` per command (Eq. 19).

    The plant must have local metrics (``local_size`` not None); its ``local_maximize`` gives
    the sense of the update.

    Parameters
    ----------
    gamma : float
        Update gain (> 0), command units per (local-metric unit * command unit).
    tau : float
        Perturbation amplitude (> 0), command units.
    perturbation : {"bernoulli", "gaussian"}, default "bernoulli"
        ``"bernoulli"`` (default) or ``"gaussian"``.
    registration : numpy.ndarray, shape (L, n_commands), optional
        Optional ``(L, n_commands)`` matrix overriding ``plant.local_to_command``.
    name : str, default "DSPGD2"
        Label (``"DSPGD2"`` by default; see :func:`dspgd2_pdi`, :func:`dspgd2_sh`,
        :func:`dspgd3`).
    """

    frames_per_iteration = 2

    def __init__(
        self,
        gamma: float,
        tau: float,
        perturbation: str = "bernoulli",
        registration: np.ndarray | None = None,
        name: str = "DSPGD2",
    ) -> None:
        super().__init__()
        self._set_gains(gamma, tau, perturbation)
        self._registration_override = registration
        self.registration: np.ndarray | None = None
        self.name = str(name)

    def _setup(self, plant: Plant) -> None:
        self.local_size = require_local(plant, self.name)
        self.registration = _registration(self, plant, self._registration_override, self.local_size)
        self._local_sense = local_sense(plant)
        self._sense = metric_sense(plant)
        self._dj: np.ndarray | None = None
        self._djc = np.zeros((self.batch, self.n_commands))

    def _to_commands(self, dj: np.ndarray) -> np.ndarray:
        """``dj @ R``: local differences ``(B, L)`` -> command space ``(B, n)``."""
        return dj if self.registration is None else rowwise_matmul(dj, self.registration)

    def _measure_pm(self, plant: Plant, du: np.ndarray):
        """Measure ``[u + du, u - du]``; return ``dj (B, L)``, ``dJ (B,)``, seen metric."""
        u = self._u
        reading = measure(plant, np.stack([u + du, u - du], axis=1), self.name, local=True)
        if reading.local.shape[2] != self.local_size:
            raise ValueError(
                f"{self.name}: plant.measure returned {reading.local.shape[2]} local metrics: "
                f"expected local_size={self.local_size}"
            )
        dj = reading.local[:, 0] - reading.local[:, 1]
        j_plus, j_minus = reading.metric[:, 0], reading.metric[:, 1]
        return dj, j_plus - j_minus, 0.5 * (j_plus + j_minus)

    def _update(self, du: np.ndarray, dj: np.ndarray, d_global: np.ndarray) -> np.ndarray:
        return (self._local_sense * self.gamma) * self._to_commands(dj) * du

    def step(self, plant: Plant) -> StepInfo:
        if self._fast and type(self)._update in _COMPILED_LAWS:
            return self._step_compiled(plant)
        self._check_plant(plant)
        du = draw_perturbation(self.rng, self.n_commands, self.tau, self.perturbation)
        dj, d_global, seen = self._measure_pm(plant, du)
        self._u = self._u + self._update(du, dj, d_global)
        self.iteration += 1
        return StepInfo(metric=seen, perturbation=du, frames=self.frames_per_iteration)

    #: Whether the update has DSPGD4's global term.
    _mixed = False

    def _global_gain(self) -> float:
        """Weight of the global term in the compiled update (``s * eta * gamma``)."""
        return 0.0

    def _step_compiled(self, plant: Plant) -> StepInfo:
        """:meth:`step` in preallocated buffers (:mod:`dspgd.control._kernels`)."""
        self._check_plant(plant)
        u = self._u
        du = self._perturb()
        reading = measure(plant, self._plus_minus(u, du), self.name, local=True)
        loc = reading.local
        if loc.shape[2] != self.local_size:
            raise ValueError(
                f"{self.name}: plant.measure returned {loc.shape[2]} local metrics: "
                f"expected local_size={self.local_size}"
            )
        if self._dj is None or self._dj.shape != loc[:, 0].shape:
            self._dj = np.empty(loc[:, 0].shape)
        dj = np.subtract(loc[:, 0], loc[:, 1], out=self._dj)
        if self.registration is not None:
            np.matmul(dj[:, None, :], self.registration, out=self._djc[:, None, :])
            dj = self._djc
        j_plus, j_minus = reading.metric[:, 0], reading.metric[:, 1]
        lim = self._limits
        _kernels.local_into(
            u, du, dj, self._local_sense * self.gamma, j_plus - j_minus, self._global_gain(),
            self._mixed,
            lim.lo, lim.hi, lim.max_step, self.held,
        )  # fmt: skip
        self.iteration += 1
        seen = 0.5 * (j_plus + j_minus)
        return StepInfo(metric=seen, perturbation=du, frames=self.frames_per_iteration)


class MixedDSPGD(DecoupledSPGD):
    """DSPGD4: local and global metric differences combined (Eq. 22).

    ``u <- u + s_local * gamma * dj_c * du + s * eta * gamma * dJ * du``.

    Parameters
    ----------
    gamma : float
        Update gain (> 0), as :class:`DecoupledSPGD`.
    tau : float
        Perturbation amplitude (> 0), command units.
    eta : float
        Relative weight of the global term (>= 0; the paper suggests < 1). ``eta = 0`` is
        DSPGD2.
    perturbation : {"bernoulli", "gaussian"}, default "bernoulli"
        As :class:`DecoupledSPGD`.
    registration : numpy.ndarray, shape (L, n_commands), optional
        As :class:`DecoupledSPGD`.
    name : str, default "DSPGD4"
        Label.
    """

    def __init__(
        self,
        gamma: float,
        tau: float,
        eta: float,
        perturbation: str = "bernoulli",
        registration: np.ndarray | None = None,
        name: str = "DSPGD4",
    ) -> None:
        super().__init__(gamma, tau, perturbation, registration, name)
        self.eta = check_gain("eta", eta, allow_zero=True)

    def _update(self, du: np.ndarray, dj: np.ndarray, d_global: np.ndarray) -> np.ndarray:
        local = (self._local_sense * self.gamma) * self._to_commands(dj) * du
        return local + (self._sense * self.eta * self.gamma) * d_global[:, None] * du

    _mixed = True

    def _global_gain(self) -> float:
        return self._sense * self.eta * self.gamma


#: The update laws the compiled step implements (a subclass with its own law runs its numpy).
_COMPILED_LAWS = (DecoupledSPGD._update, MixedDSPGD._update)


def dspgd2_pdi(gamma: float, tau: float, **kwargs: Any) -> DecoupledSPGD:
    """DSPGD2 on point-diffraction-interferometer intensities (maximised): Eq. 19.

    Parameters
    ----------
    gamma : float
        Update gain (> 0).
    tau : float
        Perturbation amplitude (> 0), command units.
    **kwargs : Any
        Further arguments of :class:`DecoupledSPGD` (``perturbation``, ``registration``).

    Returns
    -------
    DecoupledSPGD
        The controller, named ``"DSPGD2-PDI"``.
    """
    return DecoupledSPGD(gamma, tau, name="DSPGD2-PDI", **kwargs)


def dspgd2_sh(gamma: float, tau: float, **kwargs: Any) -> DecoupledSPGD:
    """DSPGD2 on Shack-Hartmann spot displacements ``S_r`` (Eq. 18, minimised): Eq. 19.

    Parameters
    ----------
    gamma : float
        Update gain (> 0).
    tau : float
        Perturbation amplitude (> 0), command units.
    **kwargs : Any
        Further arguments of :class:`DecoupledSPGD` (``perturbation``, ``registration``).

    Returns
    -------
    DecoupledSPGD
        The controller, named ``"DSPGD2-SH"``.
    """
    return DecoupledSPGD(gamma, tau, name="DSPGD2-SH", **kwargs)


def dspgd3(gamma: float, tau: float, **kwargs: Any) -> DecoupledSPGD:
    """DSPGD3: the Eq. 19 law on per-subaperture ``J2`` (Eq. 3, maximised).

    Parameters
    ----------
    gamma : float
        Update gain (> 0).
    tau : float
        Perturbation amplitude (> 0), command units.
    **kwargs : Any
        Further arguments of :class:`DecoupledSPGD` (``perturbation``, ``registration``).

    Returns
    -------
    DecoupledSPGD
        The controller, named ``"DSPGD3"``.
    """
    return DecoupledSPGD(gamma, tau, name="DSPGD3", **kwargs)


def group_index(groups: np.ndarray, name: str = "groups", atol: float = 1e-9) -> np.ndarray:
    """Group of each command from a 0/1 group matrix ``(L, n)``: shape ``(n,)`` ints.

    Entries within ``atol`` of 0 or 1 count as 0 or 1 (a registration computed from overlap
    fractions may carry rounding). Raises ``ValueError`` unless every entry is 0 or 1 and
    every column (command) has exactly one 1 (each command belongs to one group).
    """
    ones = np.abs(groups - 1.0) <= atol
    if not np.all(ones | (np.abs(groups) <= atol)):
        raise ValueError(
            f"{name}: must be a 0/1 group matrix (L, n_commands), each command in one group; "
            "got entries other than 0 and 1 (a dense registration needs DecoupledSPGD)"
        )
    per_command = ones.sum(axis=0)
    bad = np.flatnonzero(per_command != 1)
    if bad.size:
        raise ValueError(
            f"{name}: every command must belong to exactly one group; commands {bad[:8].tolist()}"
            f" belong to {per_command[bad[:8]].tolist()} groups"
        )
    return np.argmax(ones, axis=0)


class MismatchedDSPGD1(Controller):
    """M-DSPGD1: grouped actuators, one perturbation per sensor channel (§3.2, Eq. 26).

    A sensor coarser than the mirror: ``L`` local metrics, ``n > L`` commands, and a 0/1
    group matrix ``R`` (``(L, n)``, each command in exactly one group), from
    ``plant.local_to_command`` or ``groups=``. Perturbation ``dg`` ``(B, L)``, applied as
    ``du = dg @ R``; update ``u <- u + s_local * gamma * ((dj * dg) @ R)``: the mirror acts as
    an ``L``-channel corrector, completely decoupled.

    Parameters
    ----------
    gamma : float
        Update gain (> 0): ``gamma1`` of Eq. 27.
    tau : float
        Group perturbation amplitude (> 0), command units.
    perturbation : {"bernoulli", "gaussian"}, default "bernoulli"
        ``"bernoulli"`` (default) or ``"gaussian"``.
    groups : numpy.ndarray, shape (L, n), optional
        Optional ``(L, n)`` 0/1 matrix overriding ``plant.local_to_command``.
    """

    name = "M-DSPGD1"
    frames_per_iteration = 2

    def __init__(
        self,
        gamma: float,
        tau: float,
        perturbation: str = "bernoulli",
        groups: np.ndarray | None = None,
    ) -> None:
        super().__init__()
        self._set_gains(gamma, tau, perturbation)
        self._groups_override = groups
        self.groups: np.ndarray | None = None

    def _setup(self, plant: Plant) -> None:
        self.local_size = require_local(plant, self.name)
        override = self._groups_override
        matrix = override if override is not None else getattr(plant, "local_to_command", None)
        name = "groups" if override is not None else "plant.local_to_command"
        if matrix is None:
            raise ValueError(
                f"{self.name}: needs a 0/1 group matrix (local_size, n_commands): "
                "plant.local_to_command is None and no groups= given"
            )
        self.groups = as_matrix(name, matrix, (self.local_size, self.n_commands))
        self._index = group_index(self.groups, name)
        self._local_sense = local_sense(plant)

    def _draw(self) -> tuple[np.ndarray, np.ndarray]:
        dg = draw_perturbation(self.rng, self.local_size, self.tau, self.perturbation)
        return dg, dg[:, self._index]

    def _measure_dj(self, plant: Plant, du: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u = self._u
        reading = measure(plant, np.stack([u + du, u - du], axis=1), self.name, local=True)
        if reading.local.shape[2] != self.local_size:
            raise ValueError(
                f"{self.name}: plant.measure returned {reading.local.shape[2]} local metrics: "
                f"expected local_size={self.local_size}"
            )
        seen = 0.5 * (reading.metric[:, 0] + reading.metric[:, 1])
        return reading.local[:, 0] - reading.local[:, 1], seen

    def step(self, plant: Plant) -> StepInfo:
        self._check_plant(plant)
        dg, du = self._draw()
        dj, seen = self._measure_dj(plant, du)
        self._u = self._u + (self._local_sense * self.gamma) * (dj * dg)[:, self._index]
        self.iteration += 1
        return StepInfo(metric=seen, perturbation=du, frames=self.frames_per_iteration)


class MismatchedDSPGD2(MismatchedDSPGD1):
    """M-DSPGD2: grouped plus per-actuator perturbations (§3.2, Eq. 27).

    Applied perturbation ``du = dg @ R + dv`` with ``dg`` ``(B, L)`` (amplitude ``tau1``) and
    independent ``dv`` ``(B, n)`` (amplitude ``tau2``); update::

        u <- u + s_local * (gamma1 * ((dj * dg) @ R) + gamma2 * (dj @ R) * dv)

    The second term is an SPGD inside each group driven by that group's local metric; it
    resolves the structure within a group that M-DSPGD1 cannot correct.

    Parameters
    ----------
    gamma1 : float
        Gain of the group term (> 0).
    tau1 : float
        Amplitude of the group perturbation (> 0), command units.
    gamma2 : float
        Gain of the per-actuator term (> 0).
    tau2 : float, optional
        Amplitude of the per-actuator perturbation (> 0), command units; defaults to
        ``tau1``.
    perturbation : {"bernoulli", "gaussian"}, default "bernoulli"
        As :class:`MismatchedDSPGD1` (one kind for both perturbations).
    groups : numpy.ndarray, shape (L, n), optional
        As :class:`MismatchedDSPGD1`.
    """

    name = "M-DSPGD2"

    def __init__(
        self,
        gamma1: float,
        tau1: float,
        gamma2: float,
        tau2: float | None = None,
        perturbation: str = "bernoulli",
        groups: np.ndarray | None = None,
    ) -> None:
        check_gain("gamma1", gamma1)  # errors name the Eq. 27 gains
        check_gain("tau1", tau1)
        super().__init__(gamma1, tau1, perturbation, groups)
        self.gamma1, self.tau1 = self.gamma, self.tau
        self.gamma2 = check_gain("gamma2", gamma2)
        self.tau2 = self.tau1 if tau2 is None else check_gain("tau2", tau2)

    def step(self, plant: Plant) -> StepInfo:
        self._check_plant(plant)
        dg, group_du = self._draw()
        dv = draw_perturbation(self.rng, self.n_commands, self.tau2, self.perturbation)
        du = group_du + dv
        dj, seen = self._measure_dj(plant, du)
        grouped = self.gamma1 * (dj * dg)[:, self._index]
        individual = self.gamma2 * dj[:, self._index] * dv
        self._u = self._u + self._local_sense * (grouped + individual)
        self.iteration += 1
        return StepInfo(metric=seen, perturbation=du, frames=self.frames_per_iteration)
