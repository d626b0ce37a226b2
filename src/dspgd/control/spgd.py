"""Basic stochastic parallel gradient descent (Vorontsov 1997; the paper's Eq. 1, 30a, 30b).

All ``n`` actuators are perturbed at once by a random ``du`` and moved along ``du`` in
proportion to the change ``dJ`` of the one global metric::

    u <- u + s * gamma * dJ * du            (s = +1 maximise, -1 minimise; Eq. 1)

``dJ`` comes from one of three schemes:

* ``scheme="two-sided"`` (Eq. 30b, default): ``dJ = J(u + du) - J(u - du)``, both frames in
  one ``measure`` call. ``E[dJ du] = 2 tau^2 grad J + O(tau^4)``. 2 frames per iteration.
* ``scheme="one-sided"``, ``reference="current"``: ``dJ = J(u + du) - J(u)``, both frames
  measured in the same iteration (one call, ``K = 2``). ``E[dJ du] = tau^2 grad J + O(tau^3)``
  (half the two-sided value: use twice the gain for the same mean step). 2 frames.
* ``scheme="one-sided"``, ``reference="previous"``: Eq. 30a read literally,
  ``dJ^n = J^n - J^{n-1}`` with ``J^n = J(u^n + du^n)`` the one frame of iteration ``n``;
  the update uses the current perturbation, ``u^{n+1} = u^n + s gamma dJ^n du^n``. Since
  ``du^{n-1}`` and the step ``u^n - u^{n-1}`` are independent of ``du^n``, again
  ``E[dJ^n du^n] = tau^2 grad J``, with more variance. The first iteration only measures
  ``J^0`` (no update). 1 frame per iteration.
"""

from __future__ import annotations

import numpy as np

from dspgd._validation import check_choice
from dspgd.control import _kernels
from dspgd.control.base import Controller, StepInfo, measure, metric_sense
from dspgd.control.perturbations import draw_perturbation
from dspgd.plant.protocol import Plant

#: Accepted values of ``SPGD(scheme=...)``.
SCHEMES = ("two-sided", "one-sided")
#: Accepted values of ``SPGD(reference=...)`` (one-sided scheme only).
REFERENCES = ("current", "previous")


class SPGD(Controller):
    """Basic SPGD on the actuator commands, driven by the global metric only.

    Parameters
    ----------
    gamma : float
        Update gain (> 0), in command units per (metric unit * command unit).
    tau : float
        Perturbation amplitude (> 0), command units (Bernoulli ``+-tau``, Gaussian std).
    perturbation : {"bernoulli", "gaussian"}, default "bernoulli"
        ``"bernoulli"`` (default) or ``"gaussian"``.
    scheme : {"two-sided", "one-sided"}, default "two-sided"
        ``"two-sided"`` (default, Eq. 30b) or ``"one-sided"``.
    reference : {"current", "previous"}, default "current"
        One-sided reference: ``"current"`` (default; ``J(u)`` measured in the same
        iteration) or ``"previous"`` (Eq. 30a: the previous iteration's perturbed frame).
        Only allowed with ``scheme="one-sided"``.
    """

    name = "SPGD"

    def __init__(
        self,
        gamma: float,
        tau: float,
        perturbation: str = "bernoulli",
        scheme: str = "two-sided",
        reference: str = "current",
    ) -> None:
        super().__init__()
        self._set_gains(gamma, tau, perturbation)
        self.scheme = check_choice("scheme", scheme, SCHEMES)
        self.reference = check_choice("reference", reference, REFERENCES)
        if scheme == "two-sided" and reference != "current":
            raise ValueError(
                f"reference={reference!r}: only 'current' is allowed with scheme='two-sided' "
                "(the previous-frame reference of Eq. 30a needs scheme='one-sided')"
            )
        self.frames_per_iteration = 1 if reference == "previous" else 2
        self._previous: np.ndarray | None = None

    def _setup(self, plant: Plant) -> None:
        self._sense = metric_sense(plant)
        self._previous = None  # J^{n-1} for reference="previous", shape (B,)

    def step(self, plant: Plant) -> StepInfo:
        if self._fast:
            return self._step_compiled(plant)
        self._check_plant(plant)
        u = self._u
        du = draw_perturbation(self.rng, self.n_commands, self.tau, self.perturbation)
        if self.scheme == "two-sided":
            reading = measure(plant, np.stack([u + du, u - du], axis=1), self.name)
            j_plus, j_minus = reading.metric[:, 0], reading.metric[:, 1]
            dj = j_plus - j_minus
            seen = 0.5 * (j_plus + j_minus)
        elif self.reference == "current":
            reading = measure(plant, np.stack([u + du, u], axis=1), self.name)
            dj = reading.metric[:, 0] - reading.metric[:, 1]
            seen = reading.metric[:, 1]
        else:
            reading = measure(plant, (u + du)[:, None, :], self.name)
            seen = reading.metric[:, 0]
            dj = None if self._previous is None else seen - self._previous
            self._previous = seen.copy()
        if dj is not None:
            self._u = u + (self._sense * self.gamma) * dj[:, None] * du
        self.iteration += 1
        return StepInfo(metric=seen, perturbation=du, frames=self.frames_per_iteration)

    def _step_compiled(self, plant: Plant) -> StepInfo:
        """:meth:`step` in preallocated buffers (:mod:`dspgd.control._kernels`)."""
        self._check_plant(plant)
        u = self._u
        du = self._perturb()
        if self.reference == "previous":
            np.add(u, du, out=self._stack[:, 0])
            reading = measure(plant, self._stack[:, :1], self.name)
            seen = reading.metric[:, 0]
            dj = None if self._previous is None else seen - self._previous
            self._previous = seen.copy()
        else:
            two = self.scheme == "two-sided"
            reading = measure(plant, self._plus_minus(u, du, zero=not two), self.name)
            j_plus, j_minus = reading.metric[:, 0], reading.metric[:, 1]
            dj = j_plus - j_minus
            seen = 0.5 * (j_plus + j_minus) if two else j_minus
        if dj is not None:
            lim = self._limits
            gain = self._sense * self.gamma
            _kernels.spgd_into(u, du, dj, gain, lim.lo, lim.hi, lim.max_step, self.held)
        self.iteration += 1
        return StepInfo(metric=seen, perturbation=du, frames=self.frames_per_iteration)
