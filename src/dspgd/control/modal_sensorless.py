"""Modal wavefront-sensorless correction by quadratic fits of the metric (Booth's method).

References: M. J. Booth, "Wavefront sensorless adaptive optics for large aberrations",
Opt. Lett. 32, 5 (2007); M. J. Booth, M. A. A. Neil, R. Juskaitis & T. Wilson, "Adaptive
aberration correction in a confocal microscope", PNAS 99, 5788 (2002); D. Debarre et al.,
Opt. Express 15, 8176 (2007) (N + 1 measurements with known curvature).

The state is a vector of modal coefficients ``a`` (``(B, M_modes)``), commands ``u = M a`` with
the modal matrix ``M`` (``(n_commands, M_modes)``, passed in: Zernike modes through the mirror,
or the mirror's own modes). Near its optimum ``a*`` a metric of modes that are orthogonal for
it (Zernike modes for the Strehl ratio) is, after the transform ``f`` of the fit,

    f(J(a)) = q - kappa * sum_i (a_i - a*_i)^2,

with ``f(J) = J`` for ``fit="quadratic"`` (Booth's parabola) and ``f(J) = ln J`` for
``fit="gaussian"`` (exact for the Marechal / extended-Marechal law ``J = exp(-sigma^2)``, with
``kappa = 1`` per rad^2 for orthonormal phase modes in rad RMS). One iteration is one sweep over
all modes, every frame of it in ONE ``measure`` call, and then all coefficients move at once:

* ``scheme="2n+1"`` (2 M + 1 frames): ``f0 = f(J(a))``, ``f_i^+- = f(J(a +- b e_i))``; the
  parabola through the three points of mode ``i`` has its vertex at ``a_i + c_i``::

      c_i = b (f_i^+ - f_i^-) / (2 (2 f0 - f_i^+ - f_i^-))      (so c_i = a*_i - a_i)

  exact for the quadratic model whatever ``q`` and the curvature of each mode;
* ``scheme="n+1"`` (M + 1 frames): one biased frame per mode, ``f_i = f(J(a + b e_i))``, and
  the known curvature ``kappa_i``::

      c_i = (f_i - f0) / (2 b kappa_i) + b / 2

  exact for the quadratic model with that curvature.

(The metric sense ``s`` is applied first: a minimised metric is fitted as ``-J``.) The step is
``a <- a + gain * clip(c, -max_step, max_step)``; where the three points of a mode are not
concave (no maximum: far from the optimum, or noise) the mode moves by ``max_step`` towards
its better side (not at all when both sides are equal, e.g. tilt under a tilt-blind
metric). ``gain = 1`` is one-shot correction of the quadratic model; repeated sweeps
(iterations) correct what the model leaves (non-orthogonal modes, higher orders of ``J``).

Every operation is elementwise or row by row, so a realization's trajectory is bit-identical
alone or in a batch.
"""

from __future__ import annotations

import numpy as np

from dspgd._validation import check_choice, check_real
from dspgd.control.base import (
    StepInfo,
    as_weights,
    check_gain,
    measure,
    rowwise_matmul,
)
from dspgd.control.modal import ModalController, _modal_matrix
from dspgd.plant.protocol import Plant

#: Accepted values of ``ModalSensorless(scheme=...)``.
SCHEMES = ("2n+1", "n+1")
#: Accepted values of ``ModalSensorless(fit=...)``.
FITS = ("quadratic", "gaussian")


def bias_pattern(n_modes: int, bias: float, scheme: str) -> np.ndarray:
    """The modal biases of one sweep, shape ``(K, n_modes)``: row 0 is the unbiased frame,
    then ``+b e_i`` (and, for ``"2n+1"``, ``-b e_i``) for ``i = 0 .. n_modes - 1``."""
    check_choice("scheme", scheme, SCHEMES)
    eye = np.eye(n_modes) * bias
    rows = [np.zeros((1, n_modes)), eye] + ([-eye] if scheme == "2n+1" else [])
    return np.concatenate(rows)


class ModalSensorless(ModalController):
    """Booth-style modal sensorless correction: biased frames and a fit per mode.

    Parameters
    ----------
    modal_matrix : numpy.ndarray, shape (n_commands, M_modes)
        ``M``, shape ``(n_commands, M_modes)``: column ``i`` is the command vector of a unit
        coefficient of mode ``i``.
    bias : float
        Bias amplitude ``b`` (> 0), coefficient units (rad RMS for Zernike modes). The
        parabola's error grows with ``b^2`` times the quartic term of ``J`` and its noise
        amplification falls with ``b``: Booth uses ``b`` about 1 rad for the Strehl ratio.
    scheme : {"2n+1", "n+1"}, default "2n+1"
        ``"2n+1"`` (default; curvature fitted per mode) or ``"n+1"`` (known ``curvature``).
    fit : {"gaussian", "quadratic"}, default "gaussian"
        ``"quadratic"`` (parabola on ``J``) or ``"gaussian"`` (default; parabola on ``ln J``,
        needs ``s J > 0``; a frame with ``s J <= 0`` makes the mode take the clipped step).
    curvature : float or numpy.ndarray, shape (M_modes,), optional
        ``kappa``: scalar or ``(M_modes,)``, > 0, in transformed-metric units per coefficient
        unit squared (``"n+1"`` only; default 1, the Marechal value for ``ln`` of the Strehl
        ratio of orthonormal modes in rad RMS).
    gain : float, default 1.0
        Fraction of the fitted correction applied per sweep, in (0, 2] (default 1).
    max_step : float, optional
        Largest correction of one mode per sweep (> 0; default ``2 * bias``); stored as
        :attr:`modal_max_step` (``max_step`` is the plant's per-command limit, as for every
        controller).

    Attributes
    ----------
    coefficients : numpy.ndarray, shape (B, M_modes), float64
        Current modal coefficients ``a``, shape ``(B, M_modes)``.
    frames_per_iteration : int
        ``2 M_modes + 1`` or ``M_modes + 1``.
    """

    name = "Modal-sensorless"

    def __init__(
        self,
        modal_matrix: np.ndarray,
        bias: float,
        scheme: str = "2n+1",
        fit: str = "gaussian",
        curvature: float | np.ndarray | None = None,
        gain: float = 1.0,
        max_step: float | None = None,
    ) -> None:
        super().__init__()
        self.modal_matrix = _modal_matrix(modal_matrix)
        self.n_modes = self.modal_matrix.shape[1]
        self.bias = check_gain("bias", bias)
        self.scheme = check_choice("scheme", scheme, SCHEMES)
        self.fit = check_choice("fit", fit, FITS)
        if curvature is not None and scheme != "n+1":
            raise ValueError(
                f"curvature: only used with scheme='n+1' (got scheme={scheme!r}); the 2n+1 "
                "scheme fits the curvature of every mode"
            )
        kappa = 1.0 if curvature is None else curvature
        if np.ndim(kappa) == 0:
            kappa = np.full(self.n_modes, check_gain("curvature", float(kappa)))
        self.curvature = as_weights("curvature", kappa, self.n_modes, positive=True)
        self.gain = check_real(
            "gain", gain, minimum=0.0, maximum=2.0, inclusive=False, inclusive_max=True
        )
        # not ``self.max_step``: that is the base class's per-command step limit, read from the
        # plant by ``start`` (it would overwrite this one)
        self.modal_max_step = (
            2.0 * self.bias if max_step is None else check_gain("max_step", max_step)
        )
        self.pattern = bias_pattern(self.n_modes, self.bias, self.scheme)  # (K, M_modes)
        self.pattern.setflags(write=False)
        self.frames_per_iteration = self.pattern.shape[0]
        self._modes_to_commands = np.ascontiguousarray(self.modal_matrix.T)  # (M_modes, n)
        self._bias_commands = rowwise_matmul(self.pattern, self._modes_to_commands)  # (K, n)
        self._a: np.ndarray | None = None

    def estimate(self, metric: np.ndarray) -> np.ndarray:
        """Fitted corrections ``c`` ``(B, M_modes)`` from one sweep's metrics ``(B, K)``
        (row order of :func:`bias_pattern`), clipped to ``+-max_step``."""
        m = self._sense * np.asarray(metric, dtype=np.float64)
        b, mm = self.bias, self.n_modes
        with np.errstate(divide="ignore", invalid="ignore"):
            f = np.log(m) if self.fit == "gaussian" else m
            f0, f_plus = f[:, :1], f[:, 1 : mm + 1]
            if self.scheme == "2n+1":
                f_minus = f[:, mm + 1 :]
                curv = f_plus + f_minus - 2.0 * f0
                c = -b * (f_plus - f_minus) / (2.0 * curv)
                valid = (curv < 0) & np.isfinite(c)
                # not concave: one max_step towards the better side (none if level)
                slope = np.sign(f_plus - f_minus)
                fallback = np.where(np.isfinite(slope), slope, 0.0) * self.modal_max_step
            else:
                c = (f_plus - f0) / (2.0 * b * self.curvature) + 0.5 * b
                valid = np.isfinite(c)
                fallback = np.zeros_like(c)
        c = np.where(valid, c, fallback)
        return np.clip(c, -self.modal_max_step, self.modal_max_step)

    def step(self, plant: Plant) -> StepInfo:
        self._check_plant(plant)
        u = self._u
        reading = measure(plant, u[:, None, :] + self._bias_commands[None], self.name)
        c = self.estimate(reading.metric)
        self._a = self._a + self.gain * c
        self._u = rowwise_matmul(self._a, self._modes_to_commands)
        self.iteration += 1
        return StepInfo(
            metric=reading.metric[:, 0], perturbation=None, frames=self.frames_per_iteration
        )
