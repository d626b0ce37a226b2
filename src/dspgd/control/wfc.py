"""Classical wavefront-conjugation baseline (WFC): calibrated slopes -> commands integrator.

At :meth:`WFC.start` the interaction matrix ``D`` (``(2S, n)``, slopes per unit command) is
measured by push-pull pokes of amplitude ``poke`` on every actuator, all ``2n`` frames in one
``measure`` call (``K = 2n``: ``+poke e_0 .. +poke e_{n-1}``, then ``-poke e_0 ..
-poke e_{n-1}``)::

    D[:, c] = (s(+poke e_c) - s(-poke e_c)) / (2 poke)

where a slope vector is ``Reading.slopes`` flattened x then y (``(2, S) -> (2S,)``). The
push-pull difference cancels the static aberration present during calibration and the
second-order response. The reconstructor is

* zonal (default): ``R = pinv(D)``, shape ``(n, 2S)``;
* modal (``modal_matrix=M``, ``(n, M_modes)``): ``R = M pinv(D M)``,

with a truncated SVD: singular values below ``rcond * max(singular value)`` are dropped (this
removes the modes the sensor does not see, e.g. piston and waffle). Each iteration measures
the slopes at the current commands (1 frame) and integrates::

    u <- u - gain * R @ s(u)

On a linear plant ``s(u) = G (u - u*)`` with ``G`` of full column rank, ``D = G`` and the error
decays as ``(1 - gain)^k``. Every realization of the batch gets its own ``D`` and ``R``
(identical for a noise-free static plant; a bench has ``B = 1``).
"""

from __future__ import annotations

import numpy as np

from dspgd._validation import check_real
from dspgd.control.base import Controller, StepInfo, check_gain, measure
from dspgd.control.modal import _modal_matrix
from dspgd.plant import Plant


class WFC(Controller):
    """Wavefront-conjugation integrator with a calibrated least-squares reconstructor.

    Parameters
    ----------
    gain:
        Integrator gain ``g``, in (0, 2) (stable for an exact reconstructor; 1 = deadbeat).
    poke:
        Calibration poke amplitude (> 0), command units.
    rcond:
        Relative singular-value threshold of the truncated pseudo-inverse, in [0, 1)
        (default 1e-2).
    modal_matrix:
        Optional ``M`` (``(n_commands, M_modes)``) for a modal reconstructor ``M pinv(D M)``.

    Attributes (after ``start``)
    ----------------------------
    interaction_matrix:
        ``D``, shape ``(B, 2S, n_commands)``, slope units per command unit.
    reconstructor:
        ``R``, shape ``(B, n_commands, 2S)``.
    calibration_frames:
        ``2 n_commands``.
    """

    name = "WFC"
    frames_per_iteration = 1

    def __init__(
        self,
        gain: float,
        poke: float,
        rcond: float = 1e-3,
        modal_matrix: np.ndarray | None = None,
    ) -> None:
        super().__init__()
        self.gain = check_real(
            "gain", gain, minimum=0.0, maximum=2.0, inclusive=False, inclusive_max=False
        )
        self.poke = check_gain("poke", poke)
        self.rcond = check_real("rcond", rcond, minimum=0.0, maximum=1.0, inclusive_max=False)
        self.modal_matrix = None if modal_matrix is None else _modal_matrix(modal_matrix)
        self.interaction_matrix: np.ndarray | None = None
        self.reconstructor: np.ndarray | None = None

    def _setup(self, plant: Plant) -> None:
        n = self.n_commands
        if self.modal_matrix is not None and self.modal_matrix.shape[0] != n:
            raise ValueError(
                f"modal_matrix has shape {self.modal_matrix.shape}: expected ({n}, n_modes) "
                f"for a plant with n_commands={n}"
            )
        pokes = np.concatenate([np.eye(n), -np.eye(n)]) * self.poke  # (2n, n)
        # pokes around u = 0 (the commands at start), passed as a read-only broadcast view:
        # no B copies of the (2n, n) pattern (B * 2n * n floats for a 32 x 32 mirror)
        commands = np.broadcast_to(pokes, (self.batch, 2 * n, n))
        reading = measure(plant, commands, self.name, slopes=True)
        slopes = reading.slopes.reshape(self.batch, 2 * n, -1)  # (B, 2n, 2S), x then y
        self.n_slopes = slopes.shape[2]
        d = (slopes[:, :n] - slopes[:, n:]) / (2.0 * self.poke)  # (B, n, 2S)
        self.interaction_matrix = np.ascontiguousarray(np.swapaxes(d, 1, 2))  # (B, 2S, n)
        if self.modal_matrix is None:
            self.reconstructor = np.linalg.pinv(self.interaction_matrix, rcond=self.rcond)
        else:
            dm = np.matmul(self.interaction_matrix, self.modal_matrix)  # (B, 2S, M)
            self.reconstructor = np.matmul(
                self.modal_matrix, np.linalg.pinv(dm, rcond=self.rcond)
            )  # (B, n, 2S)
        self.calibration_frames = 2 * n

    def step(self, plant: Plant) -> StepInfo:
        self._check_plant(plant)
        reading = measure(plant, self._u[:, None, :], self.name, slopes=True)
        s = reading.slopes.reshape(self.batch, -1)  # (B, 2S)
        if s.shape[1] != self.n_slopes:
            raise ValueError(
                f"{self.name}: plant.measure returned {s.shape[1]} slopes: calibrated with "
                f"{self.n_slopes}"
            )
        correction = np.matmul(self.reconstructor, s[:, :, None])[:, :, 0]  # (B, n)
        self._u = self._u - self.gain * correction
        self.iteration += 1
        return StepInfo(metric=reading.metric[:, 0], perturbation=None, frames=1)
