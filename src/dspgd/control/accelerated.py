"""Accelerated SPGD: momentum, Adam, NAdam and CoolMomentum updates of the SPGD gradient estimate.

Every variant measures exactly what two-sided SPGD measures (``[u + du, u - du]`` in one
``measure`` call, 2 frames per iteration, Bernoulli ``+-tau`` or Gaussian ``du``) and forms the
same stochastic gradient estimate of the global metric ``J``::

    g = s * dJ * du,      dJ = J(u + du) - J(u - du),      E[g] = 2 tau^2 s grad J + O(tau^4)

(``s = +1`` maximise, ``-1`` minimise). They differ only in how ``g`` moves the commands
(``n`` counts iterations from 1):

* :class:`MomentumSPGD` (heavy ball, Polyak 1964; momentum SPGD of Zhao et al., Appl. Opt. 60,
  6858 (2021), doi:10.1364/AO.428465)::

      v <- beta v + gamma g,      u <- u + v

  ``beta = 0`` is basic SPGD (:class:`dspgd.control.SPGD`), bit for bit.

* :class:`AdamSPGD` (Kingma & Ba, ICLR 2015; Adam-SPGD of Zhao et al. 2021)::

      m <- beta1 m + (1 - beta1) g,          v <- beta2 v + (1 - beta2) g^2
      m_hat = m / (1 - beta1^n),             v_hat = v / (1 - beta2^n)
      u <- u + gamma m_hat / (sqrt(v_hat) + eps)

  The step of each channel is about ``gamma`` whatever the metric's scale: ``gamma`` is in
  command units here (not per metric unit as in SPGD). With ``beta1 = beta2 = eps = 0`` the
  update is ``u <- u + gamma sign(g)``: sign-SPGD, bit for bit (``sqrt(g^2) = |g|`` exactly in
  IEEE arithmetic); a channel with ``g = 0`` does not move.

* :class:`NAdamSPGD` (Dozat, ICLR 2016 workshop, "Incorporating Nesterov momentum into Adam";
  NAdam-SPGD of Zhao et al. 2021): Adam with the Nesterov look-ahead in the first moment::

      u <- u + gamma (beta1 m_hat + (1 - beta1) g / (1 - beta1^n)) / (sqrt(v_hat) + eps)

  With ``beta1 = 0`` it is Adam with ``beta1 = 0``.

* :class:`CoolMomentumSPGD` (Borysenko & Byshkin, Sci. Rep. 11, 10705 (2021); CoolMomentum-SPGD
  of Zhang et al., Photonics 10, 102 (2023)): momentum whose coefficient is annealed to zero
  (Langevin dynamics cooled to a stop; the "temperature" is the mean squared step)::

      rho_n = max(0, 1 - (1 - rho0) / alpha^(n - 1)),    alpha = (1 - rho0)^(1 / S)
      v <- rho_n v + gamma (1 + rho_n) / 2 g,             u <- u + v

  so ``rho_1 = rho0`` and ``rho_n = 0`` from ``n = S + 1`` on (``S = cooling_iterations``): a
  heavy ball that becomes SPGD with gain ``gamma / 2``. With ``rho0 = 0`` it is SPGD at
  ``gamma / 2`` from the first iteration.

The state (``v``, ``m``) is per realization and every operation is elementwise, so a
realization's trajectory is bit-identical alone or in a batch.
"""

from __future__ import annotations

import numpy as np

from dspgd._validation import check_int, check_real
from dspgd.control import _kernels
from dspgd.control.base import Controller, StepInfo, measure, metric_sense
from dspgd.control.perturbations import draw_perturbation
from dspgd.plant.protocol import Plant


def _coefficient(name: str, value: float) -> float:
    """A decay coefficient in [0, 1)."""
    return check_real(name, value, minimum=0.0, maximum=1.0, inclusive_max=False)


class _AcceleratedSPGD(Controller):
    """Two-sided SPGD gradient estimate ``g = s dJ du``; subclasses implement :meth:`_update`."""

    frames_per_iteration = 2

    def __init__(self, gamma: float, tau: float, perturbation: str = "bernoulli") -> None:
        super().__init__()
        self._set_gains(gamma, tau, perturbation)

    def _setup(self, plant: Plant) -> None:
        self._sense = metric_sense(plant)
        self._reset_state()

    def _reset_state(self) -> None:
        """Allocate the optimiser state (called by ``start``)."""

    def _update(self, dj: np.ndarray, du: np.ndarray) -> np.ndarray:
        """The command step ``(B, n)`` for metric differences ``dj`` ``(B,)`` and ``du``."""
        raise NotImplementedError

    def _update_into(self, dj: np.ndarray, du: np.ndarray) -> None:
        """The compiled :meth:`_update` applied to ``self._u`` in place, limited."""
        raise NotImplementedError

    def step(self, plant: Plant) -> StepInfo:
        self._check_plant(plant)
        u = self._u
        fast = self._fast and (type(self)._update, type(self)._update_into) in _COMPILED
        if fast:
            du = self._perturb()
            reading = measure(plant, self._plus_minus(u, du), self.name)
        else:
            du = draw_perturbation(self.rng, self.n_commands, self.tau, self.perturbation)
            reading = measure(plant, np.stack([u + du, u - du], axis=1), self.name)
        j_plus, j_minus = reading.metric[:, 0], reading.metric[:, 1]
        self.iteration += 1
        if fast:
            self._update_into(j_plus - j_minus, du)
        else:
            self._u = u + self._update(j_plus - j_minus, du)
        return StepInfo(
            metric=0.5 * (j_plus + j_minus), perturbation=du, frames=self.frames_per_iteration
        )


class MomentumSPGD(_AcceleratedSPGD):
    """Heavy-ball momentum SPGD: ``v <- beta v + s gamma dJ du``, ``u <- u + v``.

    Parameters
    ----------
    gamma : float
        Gain (> 0), command units per (metric unit * command unit), as in SPGD.
    tau : float
        Perturbation amplitude (> 0), command units.
    beta : float, default 0.5
        Momentum coefficient in [0, 1) (default 0.5); 0 is basic two-sided SPGD.
    perturbation : {"bernoulli", "gaussian"}, default "bernoulli"
        ``"bernoulli"`` (default) or ``"gaussian"``.
    """

    name = "Momentum-SPGD"

    def __init__(
        self, gamma: float, tau: float, beta: float = 0.5, perturbation: str = "bernoulli"
    ) -> None:
        super().__init__(gamma, tau, perturbation)
        self.beta = _coefficient("beta", beta)

    def _reset_state(self) -> None:
        self._v = np.zeros((self.batch, self.n_commands))

    def _update(self, dj: np.ndarray, du: np.ndarray) -> np.ndarray:
        # the SPGD step computed exactly as SPGD computes it, so that beta = 0 is bit-identical
        self._v = self.beta * self._v + (self._sense * self.gamma) * dj[:, None] * du
        return self._v

    def _update_into(self, dj: np.ndarray, du: np.ndarray) -> None:
        lim = self._limits
        gain = self._sense * self.gamma
        args = (lim.lo, lim.hi, lim.max_step, self.held)
        _kernels.momentum_into(self._u, self._v, du, dj, self.beta, gain, *args)


class AdamSPGD(_AcceleratedSPGD):
    """Adam on the SPGD gradient estimate (bias-corrected first and second moments).

    Parameters
    ----------
    gamma : float
        Step size (> 0), command units: each channel moves by about ``gamma`` per iteration.
    tau : float
        Perturbation amplitude (> 0), command units.
    beta1, beta2 : float
        Decay of the first and second moments, each in [0, 1) (defaults 0.9, 0.999).
    eps : float, default 1e-8
        Regulariser of the denominator (>= 0), in units of ``g`` (metric * command units);
        default 1e-8. A channel whose denominator is 0 does not move.
    perturbation : {"bernoulli", "gaussian"}, default "bernoulli"
        ``"bernoulli"`` (default) or ``"gaussian"``.
    """

    name = "Adam-SPGD"

    def __init__(
        self,
        gamma: float,
        tau: float,
        beta1: float = 0.9,
        beta2: float = 0.999,
        eps: float = 1e-8,
        perturbation: str = "bernoulli",
    ) -> None:
        super().__init__(gamma, tau, perturbation)
        self.beta1 = _coefficient("beta1", beta1)
        self.beta2 = _coefficient("beta2", beta2)
        self.eps = check_real("eps", eps, minimum=0.0)

    def _reset_state(self) -> None:
        self._m = np.zeros((self.batch, self.n_commands))
        self._v = np.zeros((self.batch, self.n_commands))

    def _moments(self, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Update the moments with ``g``; return the bias-corrected ``(m_hat, v_hat)``."""
        b1, b2, n = self.beta1, self.beta2, self.iteration
        self._m = b1 * self._m + (1.0 - b1) * g
        self._v = b2 * self._v + (1.0 - b2) * (g * g)
        return self._m / (1.0 - b1**n), self._v / (1.0 - b2**n)

    def _scaled(self, numerator: np.ndarray, v_hat: np.ndarray) -> np.ndarray:
        den = np.sqrt(v_hat) + self.eps
        step = np.divide(numerator, den, out=np.zeros_like(numerator), where=den > 0)
        return self.gamma * step

    def _update(self, dj: np.ndarray, du: np.ndarray) -> np.ndarray:
        m_hat, v_hat = self._moments(self._sense * dj[:, None] * du)
        return self._scaled(m_hat, v_hat)

    def _update_into(self, dj: np.ndarray, du: np.ndarray) -> None:
        b1, b2, n = self.beta1, self.beta2, self.iteration
        c1 = 1.0 - b1**n
        nesterov = isinstance(self, NAdamSPGD)
        lim = self._limits
        _kernels.adam_into(
            self._u, self._m, self._v, du, dj, self._sense, b1, b2, c1, 1.0 - b2**n,
            (1.0 - b1) / c1, self.eps, self.gamma, nesterov,
            lim.lo, lim.hi, lim.max_step, self.held,
        )  # fmt: skip


class NAdamSPGD(AdamSPGD):
    """Nesterov-accelerated Adam (NAdam, Dozat 2016) on the SPGD gradient estimate.

    Parameters as :class:`AdamSPGD`.
    """

    name = "NAdam-SPGD"

    def _update(self, dj: np.ndarray, du: np.ndarray) -> np.ndarray:
        g = self._sense * dj[:, None] * du
        m_hat, v_hat = self._moments(g)
        b1 = self.beta1
        look_ahead = b1 * m_hat + ((1.0 - b1) / (1.0 - b1**self.iteration)) * g
        return self._scaled(look_ahead, v_hat)


def cooling_schedule(rho0: float, cooling_iterations: int, iterations: int) -> np.ndarray:
    """CoolMomentum coefficients ``rho_n`` for ``n = 1 .. iterations``, shape ``(iterations,)``.

    ``rho_n = max(0, 1 - (1 - rho0) / alpha^(n - 1))`` with ``alpha = (1 - rho0)^(1/S)``,
    ``S = cooling_iterations`` (Borysenko & Byshkin 2021): ``rho_1 = rho0``, ``rho_n = 0``
    for ``n > S``. With ``rho0 = 0`` every ``rho_n`` is 0.

    Parameters
    ----------
    rho0 : float
        Initial momentum coefficient in [0, 1).
    cooling_iterations : int
        ``S`` (>= 1).
    iterations : int
        Number of coefficients (>= 0).

    Returns
    -------
    numpy.ndarray, shape (iterations,), float64
        ``rho_1 .. rho_iterations``.
    """
    rho0 = _coefficient("rho0", rho0)
    s = check_int("cooling_iterations", cooling_iterations, minimum=1)
    n = np.arange(1, check_int("iterations", iterations, minimum=0) + 1)
    if rho0 == 0.0:
        return np.zeros(n.size)
    log_alpha = np.log1p(-rho0) / s  # alpha^(n-1) = exp((n-1) log alpha), no overflow
    rho = 1.0 - (1.0 - rho0) * np.exp(-(n - 1) * log_alpha)
    return np.maximum(rho, 0.0)


class CoolMomentumSPGD(_AcceleratedSPGD):
    """CoolMomentum SPGD: momentum annealed from ``rho0`` to 0 over ``cooling_iterations``.

    ``v <- rho_n v + s gamma (1 + rho_n) / 2 dJ du``, ``u <- u + v``, ``rho_n`` from
    :func:`cooling_schedule`.

    Parameters
    ----------
    gamma : float
        Gain (> 0), as in SPGD (the step reaches ``gamma / 2`` of SPGD's once cooled).
    tau : float
        Perturbation amplitude (> 0), command units.
    rho0 : float, default 0.9
        Initial momentum coefficient in [0, 1) (default 0.9).
    cooling_iterations : int, default 100
        ``S`` (>= 1): iterations after which the momentum is 0 (default 100).
    perturbation : {"bernoulli", "gaussian"}, default "bernoulli"
        ``"bernoulli"`` (default) or ``"gaussian"``.
    """

    name = "CoolMomentum-SPGD"

    def __init__(
        self,
        gamma: float,
        tau: float,
        rho0: float = 0.9,
        cooling_iterations: int = 100,
        perturbation: str = "bernoulli",
    ) -> None:
        super().__init__(gamma, tau, perturbation)
        self.rho0 = _coefficient("rho0", rho0)
        self.cooling_iterations = check_int("cooling_iterations", cooling_iterations, minimum=1)

    def _reset_state(self) -> None:
        self._v = np.zeros((self.batch, self.n_commands))

    @property
    def rho(self) -> float:
        """Momentum coefficient ``rho_n`` of the last iteration (``rho0`` before the first)."""
        n = max(self.iteration, 1)
        return float(cooling_schedule(self.rho0, self.cooling_iterations, n)[-1])

    def _update(self, dj: np.ndarray, du: np.ndarray) -> np.ndarray:
        rho = self.rho
        self._v = rho * self._v + (self._sense * self.gamma * 0.5 * (1.0 + rho)) * dj[:, None] * du
        return self._v

    def _update_into(self, dj: np.ndarray, du: np.ndarray) -> None:
        rho = self.rho
        gain = self._sense * self.gamma * 0.5 * (1.0 + rho)
        lim = self._limits
        args = (lim.lo, lim.hi, lim.max_step, self.held)
        _kernels.momentum_into(self._u, self._v, du, dj, rho, gain, *args)


#: The (numpy law, compiled law) pairs implemented: a subclass that overrides ``_update``
#: alone runs its own numpy law.
_COMPILED = {
    (cls._update, cls._update_into) for cls in (MomentumSPGD, AdamSPGD, NAdamSPGD, CoolMomentumSPGD)
}
