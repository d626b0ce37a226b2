"""Spec of the classical wavefront-conjugation baseline (WFC), and the priors of its MAP
reconstructor (:func:`wfc_map_priors`)."""

from __future__ import annotations

import inspect
import math

import numpy as np

from dspgd.control import WFC
from dspgd.methods.parts import fried_mirror, mirror, shack_hartmann, simulated_plant
from dspgd.methods.registry import GainSpec, MethodSpec
from dspgd.simulation import SimulatedPlant

#: The reconstructor's SVD threshold has one default: :class:`~dspgd.control.WFC`'s own.
RCOND = inspect.signature(WFC).parameters["rcond"].default


def _plant(aberration, system, seed, realizations):
    dm = fried_mirror(system) if system.wfc.geometry == "fried" else mirror(system)
    slopes = shack_hartmann(system, system.channels, model="geometric")
    return simulated_plant(aberration, system, dm, seed, realizations, slopes=slopes)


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
                help="reconstructor SVD threshold (relative)",
            ),
        ),  # fmt: skip
        plant=_plant,
        controller=lambda plant, system, g: WFC(g["gain"], g["poke"], rcond=g["rcond"]),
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
