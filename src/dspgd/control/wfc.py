"""Classical wavefront-conjugation baseline (WFC): calibrated slopes -> commands integrator.

At :meth:`WFC.start` the interaction matrix ``D`` (``(2S, n)``, slopes per unit command) is
measured by push-pull pokes of amplitude ``poke`` on every actuator, all ``2n`` frames in one
``measure`` call (``K = 2n``: ``+poke e_0, -poke e_0, +poke e_1, -poke e_1, ...``: the push
and the pull of an actuator in adjacent frames)::

    D[:, c] = (s(+poke e_c) - s(-poke e_c)) / (2 poke)

where a slope vector is ``Reading.slopes`` flattened x then y (``(2, S) -> (2S,)``). The
push-pull difference cancels the static aberration present during calibration and the
second-order response; an aberration that evolves (AR(1) screens) would enter a column through
its change between the push and the pull, so the calibration runs on the plant's calibration
source when it has one (``plant.calibration_source()``, no turbulence, as AO systems calibrate
on an internal source; :class:`~dspgd.plant.simulation.SimulatedPlant` has it, a bench may not).
On the AR(1) setup of ``beyond`` (0.17 rad RMS of change per frame against a 0.1 rad poke) a
calibration on the turbulence made the loop diverge on every screen. The reconstructor is

* zonal (default): ``R = pinv(D)``, shape ``(n, 2S)``;
* modal (``modal_matrix=M``, ``(n, M_modes)``): ``R = M pinv(D M)``,

with a truncated SVD (``reconstructor="tsvd"``, the default and the paper experiments'
reading): singular values below ``rcond * max(singular value)`` are dropped (this removes the
modes the sensor does not see, e.g. piston and waffle). The threshold is a hard cut chosen by
hand: a mode just above it is inverted with gain ``1 / sigma`` however little the sensor sees
it, so slope errors the mirror cannot fit (aliasing of the fitting residual, noise) drive it.

``reconstructor="map"`` is the maximum a posteriori (minimum-variance, Wiener) reconstructor
for commands with prior covariance ``C_u`` (``command_covariance``, e.g. the covariance of the
least-squares mirror fit of the turbulence) and slope errors of covariance ``C_n =
diag(noise_variance)`` (detector noise plus the aliasing of what the mirror cannot fit)::

    R = C_u D^T (D C_u D^T + C_n)^-1 = (D^T C_n^-1 D + C_u^-1)^-1 D^T C_n^-1

In the eigenbasis of the problem each mode is passed with the weight
``sigma_k^2 / (sigma_k^2 + 1)`` where ``sigma_k^2`` is its signal-to-error ratio (the
visibility of the mode to the sensor times its prior variance over the slope error): modes
the sensor sees well are inverted, modes that are expected small or poorly seen are
suppressed smoothly. Nothing is tuned on the metric; both covariances are statistics of the
turbulence and the sensor. With ``C_u = I`` it is Tikhonov regularisation with parameter
``noise_variance``. The modal form uses ``D M`` and the prior ``C_a`` of the modal
coefficients (``command_covariance`` then has shape ``(M_modes, M_modes)``).

Each iteration measures the slopes at the current commands (1 frame) and integrates::

    u <- u - gain * R @ s(u)                    (leak = 0, the default)
    u <- u - gain * R @ s(u) - leak * u         (leak > 0)

An integrator undoes a regularised reconstructor in time: its fixed point is ``R s(u) = 0``,
the weighted least-squares solution, whatever the weights, so a mode the MAP reconstructor
passes with a small weight ``w_k`` is still driven to its least-squares value ``1 / sigma_k``
times the aliased slopes, only slowly (time constant ``1 / (gain w_k)`` iterations). On the
Fried geometry the modes of the pupil's edge (corner actuators, waffle-like patterns) have
``w_k ~ 0.02``: the Strehl peaks within ~10 iterations, then loses a few percent over the next
hundreds as these modes grow. Two options stop them (both off by default):

* ``min_mode_gain`` (the better one): :func:`filter_weak_modes` removes from ``R`` the modes
  of ``R D`` whose gain is below the threshold; they get no correction at all and the others
  keep theirs. 0.5 is the natural threshold: the MAP weight ``sigma_k^2 / (sigma_k^2 + 1)``
  is 0.5 where the data and the prior weigh the same.
* ``leak`` ``l``: stops a mode where ``gain w_k < l``; the fixed point is ``u = -(l I + gain
  R D)^-1 gain R s_0``, which leaves a well-seen mode under-corrected by ``l / (l + gain)``.

On a linear plant ``s(u) = G (u - u*)`` with ``G`` of full column rank, ``D = G`` and the error
decays as ``(1 - gain)^k``. Every realization of the batch gets its own ``D`` and ``R``
(identical for a noise-free static plant; a bench has ``B = 1``).
"""

from __future__ import annotations

import contextlib

import numpy as np

from dspgd._validation import check_choice, check_real
from dspgd.control import _kernels
from dspgd.control.base import Controller, StepInfo, check_gain, measure
from dspgd.control.modal import _modal_matrix
from dspgd.plant.protocol import Plant

#: Accepted values of ``WFC(reconstructor=...)``.
RECONSTRUCTORS = ("tsvd", "map")


def map_reconstructor(
    interaction: np.ndarray,
    command_covariance: np.ndarray | None,
    noise_variance: float | np.ndarray,
) -> np.ndarray:
    """``R = C_u D^T (D C_u D^T + C_n)^-1`` for each ``D`` of a batch.

    Parameters
    ----------
    interaction : numpy.ndarray, shape (B, 2S, n)
        ``D``, shape ``(B, 2S, n)`` (slopes per command unit).
    command_covariance : numpy.ndarray, shape (n, n) or None
        ``C_u``, ``(n, n)``, symmetric positive semi-definite; None for the identity.
    noise_variance : float or numpy.ndarray, shape (2S,)
        Diagonal of ``C_n``: scalar or ``(2S,)``, > 0.

    Returns
    -------
    numpy.ndarray, shape (B, n, 2S)
        The reconstructors ``R``. ``D C_u D^T + C_n`` is symmetric positive definite
        (``C_n > 0``), so the solve is well posed whatever the rank of ``D``.
    """
    d = np.asarray(interaction, dtype=np.float64)
    n_s, n = d.shape[1:]
    cov = np.eye(n) if command_covariance is None else np.asarray(command_covariance)
    if cov.shape != (n, n):
        raise ValueError(
            f"command_covariance has shape {cov.shape}: expected ({n}, {n}) to match the "
            f"interaction matrix of shape {d.shape[1:]}"
        )
    noise = np.broadcast_to(np.asarray(noise_variance, dtype=np.float64), (n_s,))
    dc = np.matmul(d, cov)  # (B, 2S, n) = D C_u
    m = np.matmul(dc, np.swapaxes(d, 1, 2)) + np.diag(noise)  # (B, 2S, 2S)
    # R^T = M^-1 D C_u (M symmetric)
    return np.swapaxes(np.linalg.solve(m, dc), 1, 2)


def filter_weak_modes(
    reconstructor: np.ndarray, interaction: np.ndarray, min_gain: float
) -> np.ndarray:
    """``F R``: the reconstructor with the modes of ``R D`` whose gain is below ``min_gain``
    removed, for each ``(R, D)`` of a batch.

    ``R D = X diag(w) X^-1`` (``w_k`` the fraction of a mode's error that one iteration of
    reconstruction sees: 1 for a mode the least-squares inverse sees, ``sigma_k^2 / (sigma_k^2
    + 1)`` under the MAP reconstructor, 0 for a mode the sensor does not see).
    ``F = X diag(w_k >= min_gain) X^-1`` keeps the others: a removed mode gets no correction
    at all, so an integrator cannot drive it to its least-squares value.

    Parameters
    ----------
    reconstructor : numpy.ndarray, shape (B, n, 2S)
        ``R``, command units per slope unit.
    interaction : numpy.ndarray, shape (B, 2S, n)
        ``D``, slope units per command unit.
    min_gain : float
        The smallest modal gain kept, in (0, 1).

    Returns
    -------
    numpy.ndarray, shape (B, n, 2S)
        ``F R``.
    """
    w, x = np.linalg.eig(reconstructor @ interaction)  # the whole batch at once
    keep = w.real >= min_gain  # (B, n)
    f = ((x * keep[:, None, :]) @ np.linalg.inv(x)).real  # (B, n, n), the oblique projectors
    return f @ reconstructor


class WFC(Controller):
    """Wavefront-conjugation integrator with a calibrated least-squares reconstructor.

    Parameters
    ----------
    gain : float
        Integrator gain ``g``, in (0, 2) (stable for an exact reconstructor; 1 = deadbeat).
    poke : float
        Calibration poke amplitude (> 0), command units.
    rcond : float, default 1e-3
        Relative singular-value threshold of the truncated pseudo-inverse, in [0, 1);
        ``reconstructor="tsvd"`` only.
    reconstructor : {"tsvd", "map"}, default "tsvd"
        ``"tsvd"`` (default) or ``"map"`` (module docstring).
    command_covariance : numpy.ndarray, shape (n_commands, n_commands), optional
        ``"map"``: prior covariance ``C_u`` of the commands, ``(n_commands, n_commands)``
        (of the modal coefficients, ``(M_modes, M_modes)``, with ``modal_matrix``),
        symmetric positive semi-definite, command units^2; default the identity.
    noise_variance : float or numpy.ndarray, shape (2S,), optional
        ``"map"``: slope-error variance, scalar or ``(2S,)`` (x then y), > 0, slope units^2.
    modal_matrix : numpy.ndarray, shape (n_commands, M_modes), optional
        Optional ``M`` (``(n_commands, M_modes)``) for a modal reconstructor ``M pinv(D M)``.
    leak : float, default 0.0
        Integrator leak ``l`` in [0, 1): ``u <- u - gain R s - l u`` (module docstring); 0 is
        the plain integrator.
    min_mode_gain : float, default 0.0
        In [0, 1): remove from ``R`` the modes of ``R D`` with a gain below it
        (:func:`filter_weak_modes`); 0 keeps ``R`` as it is.

    Attributes
    ----------
    interaction_matrix : numpy.ndarray, shape (B, 2S, n_commands)
        ``D`` (after ``start``), slope units per command unit.
    reconstructor : numpy.ndarray, shape (B, n_commands, 2S)
        ``R`` (after ``start``).
    calibration_frames : int
        ``2 n_commands`` (after ``start``).
    """

    name = "WFC"
    frames_per_iteration = 1

    def __init__(
        self,
        gain: float,
        poke: float,
        rcond: float = 1e-3,
        modal_matrix: np.ndarray | None = None,
        reconstructor: str = "tsvd",
        command_covariance: np.ndarray | None = None,
        noise_variance: float | np.ndarray | None = None,
        leak: float = 0.0,
        min_mode_gain: float = 0.0,
    ) -> None:
        super().__init__()
        self.min_mode_gain = check_real(
            "min_mode_gain", min_mode_gain, minimum=0.0, maximum=1.0, inclusive_max=False
        )
        self.leak = check_real("leak", leak, minimum=0.0, maximum=1.0, inclusive_max=False)
        self.gain = check_real(
            "gain", gain, minimum=0.0, maximum=2.0, inclusive=False, inclusive_max=False
        )
        self.poke = check_gain("poke", poke)
        self.rcond = check_real("rcond", rcond, minimum=0.0, maximum=1.0, inclusive_max=False)
        self.modal_matrix = None if modal_matrix is None else _modal_matrix(modal_matrix)
        self.reconstructor_kind = check_choice("reconstructor", reconstructor, RECONSTRUCTORS)
        if reconstructor == "tsvd" and (
            command_covariance is not None or noise_variance is not None
        ):
            raise ValueError(
                "command_covariance / noise_variance: only used with reconstructor='map' "
                f"(got reconstructor={reconstructor!r})"
            )
        if reconstructor == "map":
            if noise_variance is None:
                raise ValueError(
                    "noise_variance: required with reconstructor='map' (the slope-error "
                    "variance, > 0; use reconstructor='tsvd' for a noise-free inverse)"
                )
            nv = np.array(noise_variance, dtype=np.float64)
            if nv.ndim > 1 or not np.all(np.isfinite(nv)) or np.any(nv <= 0):
                raise ValueError(
                    f"noise_variance={noise_variance!r}: expected a scalar or a (2S,) vector, "
                    "every entry finite and > 0"
                )
            self.noise_variance = nv
            if command_covariance is not None:
                cov = np.array(command_covariance, dtype=np.float64)
                if cov.ndim != 2 or cov.shape[0] != cov.shape[1] or not np.all(np.isfinite(cov)):
                    raise ValueError(
                        f"command_covariance has shape {cov.shape}: expected a finite square matrix"
                    )
                if not np.allclose(cov, cov.T, rtol=1e-10, atol=1e-12 * np.abs(cov).max()):
                    raise ValueError("command_covariance: must be symmetric")
                self.command_covariance = cov
            else:
                self.command_covariance = None
        self.interaction_matrix: np.ndarray | None = None
        self.reconstructor: np.ndarray | None = None
        self._correction: np.ndarray | None = None

    def _setup(self, plant: Plant) -> None:
        n = self.n_commands
        self._correction = None
        if self.modal_matrix is not None and self.modal_matrix.shape[0] != n:
            raise ValueError(
                f"modal_matrix has shape {self.modal_matrix.shape}: expected ({n}, n_modes) "
                f"for a plant with n_commands={n}"
            )
        # push and pull of each actuator in adjacent frames (+e_0, -e_0, +e_1, -e_1, ...), so
        # that an aberration that evolves during the calibration (a dynamic screen) enters a
        # column only through its change over one frame, not over n frames
        pokes = np.stack([np.eye(n), -np.eye(n)], axis=1).reshape(2 * n, n) * self.poke
        # pokes around u = 0 (the commands at start), passed as a read-only broadcast view:
        # no B copies of the (2n, n) pattern (B * 2n * n floats for a 32 x 32 mirror)
        commands = np.broadcast_to(pokes, (self.batch, 2 * n, n))
        # on the plant's calibration source when it has one (no turbulence: dspgd.plant.protocol)
        source = getattr(plant, "calibration_source", None)
        with source() if source is not None else contextlib.nullcontext():
            reading = measure(plant, commands, self.name, slopes=True)
        slopes = reading.slopes.reshape(self.batch, 2 * n, -1)  # (B, 2n, 2S), x then y
        self.n_slopes = slopes.shape[2]
        d = (slopes[:, 0::2] - slopes[:, 1::2]) / (2.0 * self.poke)  # (B, n, 2S)
        self.interaction_matrix = np.ascontiguousarray(np.swapaxes(d, 1, 2))  # (B, 2S, n)
        d = self.interaction_matrix
        if self.modal_matrix is not None:
            d = np.matmul(d, self.modal_matrix)  # (B, 2S, M)
        if self.reconstructor_kind == "tsvd":
            r = np.linalg.pinv(d, rcond=self.rcond)
        else:
            r = map_reconstructor(d, self.command_covariance, self.noise_variance)
        # (B, n, 2S)
        r = r if self.modal_matrix is None else np.matmul(self.modal_matrix, r)
        if self.min_mode_gain > 0.0:
            r = filter_weak_modes(r, self.interaction_matrix, self.min_mode_gain)
        self.reconstructor = r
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
        if self._fast:
            # the same BLAS product into a buffer, the integrator and its limits in one pass
            if self._correction is None:
                self._correction = np.zeros((self.batch, self.n_commands, 1))
            np.matmul(self.reconstructor, s[:, :, None], out=self._correction)
            lim = self._limits
            corr = self._correction[:, :, 0]
            if self.leak > 0.0:
                corr += (self.leak / self.gain) * self._u  # -gain corr = -gain R s - leak u
            args = (lim.lo, lim.hi, lim.max_step, self.held)
            _kernels.integrate_into(self._u, corr, self.gain, *args)
        else:
            correction = np.matmul(self.reconstructor, s[:, :, None])[:, :, 0]  # (B, n)
            if self.leak > 0.0:
                correction = correction + (self.leak / self.gain) * self._u
            self._u = self._u - self.gain * correction
        self.iteration += 1
        return StepInfo(metric=reading.metric[:, 0], perturbation=None, frames=1)
