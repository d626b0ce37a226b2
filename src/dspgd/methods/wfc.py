"""Spec of the classical wavefront-conjugation baseline (WFC), and the priors of its MAP
reconstructor (:func:`wfc_map_priors`, :func:`kolmogorov_prior`).

The method's reconstructor is ``wfc.reconstructor`` (``[wfc]`` section):

* ``"map"`` (default): the minimum-variance reconstructor of
  :func:`dspgd.control.wfc.map_reconstructor`, with the priors of Kolmogorov turbulence
  (:func:`kolmogorov_prior`): the covariance of the least-squares mirror fit and the aliasing
  of the fitting residual into the slopes, from :data:`PRIOR_DRAWS` screens. Both scale as
  ``(D/r0)^(5/3)`` and the reconstructor depends only on their ratio, so it is the same for
  every turbulence strength: nothing is tuned, neither to a metric nor to ``D/r0``. The draws
  come from ``BatchRNG(PRIOR_SEED, PRIOR_DRAWS, stream=Stream.WFC_PRIOR)``, a stream no
  experiment's screens use, so the prior is never built from the screens it corrects.
* ``"tsvd"``: the truncated-SVD inverse with threshold ``gains.wfc.rcond`` (what the paper
  experiments used before; docs/methods.md).

Against what a static, noise-free loop can accumulate (modes the sensor barely sees, e.g.
waffle on a Fried geometry), two gains of the loop, both off by default:
``gains.wfc.min_mode_gain`` removes from the reconstructor the modes of ``R D`` with a gain
below it, and ``gains.wfc.leak`` makes the integrator leaky
(:class:`~dspgd.control.WFC`).
"""

from __future__ import annotations

import inspect
import math

import numpy as np

from dspgd.control import WFC
from dspgd.methods.parts import fried_mirror, mirror, shack_hartmann, simulated_plant
from dspgd.methods.registry import GainSpec, MethodSpec
from dspgd.optics.turbulence import kolmogorov_screens
from dspgd.plant.simulation import SimulatedPlant
from dspgd.random import BatchRNG, Stream

#: The reconstructor's SVD threshold has one default: :class:`~dspgd.control.WFC`'s own.
RCOND = inspect.signature(WFC).parameters["rcond"].default
#: Kolmogorov screens behind the MAP prior, drawn in chunks of :data:`PRIOR_CHUNK`.
PRIOR_DRAWS = 400
PRIOR_CHUNK = 100
#: Master seed of the prior draws (on their own stream, :attr:`Stream.WFC_PRIOR`).
PRIOR_SEED = 0


def _plant(aberration, system, seed, realizations):
    dm = fried_mirror(system) if system.wfc.geometry == "fried" else mirror(system)
    slopes = shack_hartmann(system, system.channels, model="geometric")
    return simulated_plant(aberration, system, dm, seed, realizations, slopes=slopes)


#: The last Kolmogorov prior computed, by the system fields it depends on (a process cache:
#: every WFC point of an experiment with the same mirror and sensor reuses it).
_PRIORS: dict[tuple, tuple[np.ndarray, float]] = {}


def _controller(plant, system, g) -> WFC:
    loop = {"leak": g["leak"], "min_mode_gain": g["min_mode_gain"]}
    if system.wfc.reconstructor == "tsvd":
        return WFC(g["gain"], g["poke"], rcond=g["rcond"], **loop)
    if not hasattr(plant, "slopes_sensor") or not hasattr(plant, "mirror"):
        raise ValueError(
            'wfc.reconstructor="map": the Kolmogorov prior needs the simulated mirror and '
            f'Shack-Hartmann, which {type(plant).__name__} has not (use "tsvd")'
        )
    # the prior depends only on the plant's mirror and sensor, i.e. on these fields
    key = (system.pupil, system.mirror, system.channels, system.wfc.geometry)
    if key not in _PRIORS:
        _PRIORS.clear()  # one geometry at a time: a few MB at most
        _PRIORS[key] = kolmogorov_prior(plant, system)
    cov, sigma2 = _PRIORS[key]
    return WFC(
        g["gain"], g["poke"], reconstructor="map", command_covariance=cov,
        noise_variance=sigma2, **loop,
    )  # fmt: skip


SPECS = (
    MethodSpec(
        name="wfc",
        label="WFC",
        reference="§5 (baseline)",
        summary="wavefront conjugation: Shack-Hartmann, least-squares reconstructor, integrator",
        gains=(
            GainSpec(
                "gain", 0.5, 0.0, 2.0, exclusive_max=True, help="integrator gain (stable in (0, 2))"
            ),
            GainSpec("poke", 0.1, 0.0, math.pi, units="rad", help="calibration poke amplitude"),
            GainSpec(
                "rcond",
                RCOND,
                0.0,
                1.0,
                exclusive_min=False,
                exclusive_max=True,
                help='reconstructor SVD threshold (relative; wfc.reconstructor = "tsvd")',
            ),
            GainSpec(
                "leak",
                0.0,
                0.0,
                1.0,
                exclusive_min=False,
                exclusive_max=True,
                help="integrator leak: u <- u - gain R s - leak u (0: the plain integrator)",
            ),
            GainSpec(
                "min_mode_gain",
                0.0,
                0.0,
                1.0,
                exclusive_min=False,
                exclusive_max=True,
                help="remove from R the modes of R D with a gain below this (0: keep R)",
            ),
        ),  # fmt: skip
        plant=_plant,
        controller=lambda plant, system, g: _controller(plant, system, g),
        sensors=lambda system: ("sh",),
        frames_per_iteration=1,
    ),
)


def wfc_map_priors(plant: SimulatedPlant, screens: np.ndarray) -> tuple[np.ndarray, float]:
    """The two covariances of the WFC's MAP reconstructor, from turbulence draws.

    Parameters
    ----------
    plant : SimulatedPlant
        The WFC plant (``dspgd.methods.build_plant("wfc", ...)``): its mirror and its
        Shack-Hartmann are used, no frame is spent.
    screens : numpy.ndarray, shape (K, P, P)
        Phase screens in rad with the statistics of the turbulence to correct (draws of the
        model with their own seed, never the screens of the run).

    Returns
    -------
    command_covariance : numpy.ndarray, shape (n, n), float64
        Covariance of the least-squares mirror fit of the screens (command units^2, i.e.
        rad^2 of phase per actuator).
    noise_variance : float
        Mean square of the noiseless slopes of the fitting residual (the aliasing the mirror
        cannot correct but the sensor sees), in (rad/m)^2. Add the detector's slope-noise
        variance for a noisy sensor.

    Notes
    -----
    Pass them to ``WFC(reconstructor="map", command_covariance=..., noise_variance=...)``.
    """
    dm = plant.mirror
    c = dm.fit(np.asarray(screens)).astype(np.float64)  # (K, n)
    cov = c.T @ c / c.shape[0]
    residual = np.asarray(screens) - dm.phase(c.astype(np.float32))
    slopes = np.asarray(plant.slopes_sensor.measure(residual, noise=False).slopes, np.float64)
    return cov, float(np.mean(slopes**2))


def kolmogorov_prior(
    plant, system, draws: int = PRIOR_DRAWS, seed: int = PRIOR_SEED
) -> tuple[np.ndarray, float]:
    """The MAP priors of the WFC method (:func:`wfc_map_priors`) for Kolmogorov turbulence.

    Parameters
    ----------
    plant : SimulatedPlant
        The WFC plant (its mirror and Shack-Hartmann; no frame is spent).
    system : System
        Its :class:`~dspgd.methods.System` (the pupil grid).
    draws : int, default PRIOR_DRAWS
        Number of Kolmogorov screens (FFT screens with subharmonics, piston removed, tip/tilt
        kept), drawn :data:`PRIOR_CHUNK` at a time.
    seed : int, default PRIOR_SEED
        Master seed of the draws, on the stream :attr:`~dspgd.random.Stream.WFC_PRIOR`.

    Returns
    -------
    tuple of (numpy.ndarray, float)
        ``(command_covariance, noise_variance)`` at ``D/r0 = 1``: ``(n, n)`` command units^2
        and a scalar in slope units^2. Both scale as ``(D/r0)^(5/3)``, and the reconstructor
        ``C_u D^T (D C_u D^T + C_n)^-1`` is unchanged when both are scaled alike, so these
        serve every ``D/r0``.
    """
    n = plant.mirror.n_commands
    cov = np.zeros((n, n))
    sq = 0.0
    rows = np.arange(draws)
    for b0 in range(0, draws, PRIOR_CHUNK):
        rng = BatchRNG(seed, rows[b0 : b0 + PRIOR_CHUNK], stream=Stream.WFC_PRIOR)
        screens = kolmogorov_screens(system.pupil, 1.0, batch=rng.batch, seed=rng)
        c, s2 = wfc_map_priors(plant, screens)
        cov += c * rng.batch
        sq += s2 * rng.batch
    return cov / draws, sq / draws
