"""Methods beyond the paper: accelerated SPGD variants and Booth's modal sensorless method.

Each is a sensorless method on the global far-field metric (the plant of ``spgd`` in
:mod:`dspgd.methods`: no wavefront sensor). ``build_plant(method, aberration, system, seed,
realizations)`` and ``build_controller(method, plant, system, **gains)`` mirror
:func:`dspgd.methods.build_plant` / :func:`dspgd.methods.build_controller`.

=====================  ==================  ==================================================
method                 label               update (see docs/methods.md)
=====================  ==================  ==================================================
``momentum-spgd``      Momentum-SPGD       ``v <- beta v + gamma g``, ``u += v``
``adam-spgd``          Adam-SPGD           Adam on ``g`` (step about ``gamma`` per channel)
``nadam-spgd``         NAdam-SPGD          Nesterov-accelerated Adam on ``g``
``coolmomentum-spgd``  CoolMomentum-SPGD   momentum annealed from ``rho0`` to 0 over ``S``
``modal-sensorless``   Modal sensorless    per mode 2 biased frames + parabola on ln J
=====================  ==================  ==================================================

with ``g = s (J(u + du) - J(u - du)) du`` the two-sided SPGD estimate. The modal method works
on the Zernike modes ``System.modal_first ..`` (``System.modal_modes`` of them, as SSPGD),
projected on the mirror by least squares; one iteration is one sweep of ``2 M + 1`` frames.

:data:`DEFAULT_GAINS` were tuned with :func:`dspgd.control.tune_gains` on the Fig. 11(b)
setup (8 x 8 mirror, default System, screens of Noll 4-20 at 1.2 rad, 4 screens of seed 100,
not the test screens), scored by the mean seen metric over the iterations; see
``docs/methods.md`` for grids and scores.
"""

from __future__ import annotations

import numpy as np

from dspgd._validation import check_choice
from dspgd.aberrations import AberrationSource
from dspgd.control import (
    AdamSPGD,
    CoolMomentumSPGD,
    ModalSensorless,
    MomentumSPGD,
    NAdamSPGD,
)
from dspgd.control.base import Controller
from dspgd.methods import System
from dspgd.methods import build_plant as _build_plant
from dspgd.optics.zernike import ZernikeBasis
from dspgd.simulation import SimulatedPlant

METHODS = (
    "momentum-spgd",
    "adam-spgd",
    "nadam-spgd",
    "coolmomentum-spgd",
    "modal-sensorless",
)

#: Paper-style labels for plots and tables.
LABELS = {
    "momentum-spgd": "Momentum-SPGD",
    "adam-spgd": "Adam-SPGD",
    "nadam-spgd": "NAdam-SPGD",
    "coolmomentum-spgd": "CoolMomentum-SPGD",
    "modal-sensorless": "Modal sensorless (Booth)",
}

#: Where each update law comes from.
REFERENCES = {
    "momentum-spgd": "Zhao et al., Appl. Opt. 60, 6858 (2021), doi:10.1364/AO.428465; "
    "Polyak, USSR Comput. Math. Math. Phys. 4, 1 (1964)",
    "adam-spgd": "Zhao et al., Appl. Opt. 60, 6858 (2021), doi:10.1364/AO.428465; "
    "Kingma & Ba, ICLR 2015, arXiv:1412.6980",
    "nadam-spgd": "Zhao et al., Appl. Opt. 60, 6858 (2021), doi:10.1364/AO.428465; "
    "Dozat, ICLR 2016 workshop",
    "coolmomentum-spgd": "Zhang et al., Photonics 10, 102 (2023); Borysenko & Byshkin, "
    "Sci. Rep. 11, 10705 (2021)",
    "modal-sensorless": "Booth, Opt. Lett. 32, 5 (2007); Booth et al., PNAS 99, 5788 (2002)",
}

#: Frames per iteration as a function of the number of controlled modes (2 for the SPGD
#: variants; 2 M + 1 for the modal method).
FRAMES_PER_ITERATION = {m: 2 for m in METHODS[:-1]}

#: Defaults tuned on the Fig. 11(b) setup (module docstring, docs/methods.md).
DEFAULT_GAINS: dict[str, dict[str, float]] = {
    "momentum-spgd": {"gamma": 32.0, "tau": 0.1, "beta": 0.5},
    "adam-spgd": {"gamma": 0.08, "tau": 0.1, "beta1": 0.9, "beta2": 0.999, "eps": 1e-8},
    "nadam-spgd": {"gamma": 0.08, "tau": 0.1, "beta1": 0.9, "beta2": 0.999, "eps": 1e-8},
    "coolmomentum-spgd": {"gamma": 16.0, "tau": 0.1, "rho0": 0.9, "cooling_iterations": 100},
    "modal-sensorless": {"gain": 0.25, "bias": 1.0},
}


def build_plant(
    method: str,
    aberration: AberrationSource,
    system: System,
    seed: int = 0,
    realizations=None,
) -> SimulatedPlant:
    """The sensorless plant of ``method``: the mirror and the global metric of ``spgd``."""
    check_choice("method", method, METHODS)
    return _build_plant("spgd", aberration, system, seed=seed, realizations=realizations)


def modal_matrix(plant: SimulatedPlant, system: System):
    """The Zernike modal matrix of the modal method: ``System.modal_modes`` modes from Noll
    ``System.modal_first``, least-squares on the plant's mirror, ``(n_commands, M)``."""
    basis = ZernikeBasis(system.pupil, system.modal_modes, first=system.modal_first)
    return plant.mirror.modal_matrix(basis)


def build_controller(method: str, plant: SimulatedPlant, system: System, **gains) -> Controller:
    """The controller of ``method`` with :data:`DEFAULT_GAINS` updated by ``gains``."""
    check_choice("method", method, METHODS)
    unknown = set(gains) - set(DEFAULT_GAINS[method])
    if unknown:
        raise ValueError(
            f"gains {sorted(unknown)}: not parameters of {method} "
            f"(allowed: {', '.join(DEFAULT_GAINS[method])})"
        )
    g = DEFAULT_GAINS[method] | gains
    if method == "momentum-spgd":
        return MomentumSPGD(g["gamma"], g["tau"], beta=g["beta"])
    if method in ("adam-spgd", "nadam-spgd"):
        cls = AdamSPGD if method == "adam-spgd" else NAdamSPGD
        return cls(g["gamma"], g["tau"], beta1=g["beta1"], beta2=g["beta2"], eps=g["eps"])
    if method == "coolmomentum-spgd":
        return CoolMomentumSPGD(
            g["gamma"], g["tau"], rho0=g["rho0"], cooling_iterations=int(g["cooling_iterations"])
        )
    return ModalSensorless(modal_matrix(plant, system), g["bias"], gain=g["gain"])


def wfc_map_priors(plant: SimulatedPlant, screens: np.ndarray) -> tuple[np.ndarray, float]:
    """The two covariances of the WFC's MAP reconstructor, from turbulence draws.

    Parameters
    ----------
    plant:
        The WFC plant (``dspgd.methods.build_plant("wfc", ...)``): its mirror and its
        Shack-Hartmann are used, no frame is spent.
    screens:
        Phase screens ``(K, P, P)`` rad with the statistics of the turbulence to correct
        (draws of the model with their own seed, never the screens of the run).

    Returns
    -------
    ``(command_covariance, noise_variance)``: the covariance ``(n, n)`` of the least-squares
    mirror fit of the screens (command units^2), and the mean square of the noiseless slopes of
    the fitting residual (the aliasing the mirror cannot correct but the sensor sees, slope
    units^2). Add the detector's slope-noise variance to the second for a noisy sensor.
    """
    dm = plant.mirror
    c = dm.fit(np.asarray(screens)).astype(np.float64)  # (K, n)
    cov = c.T @ c / c.shape[0]
    residual = np.asarray(screens) - dm.phase(c.astype(np.float32))
    slopes = np.asarray(plant.slopes_sensor.measure(residual, noise=False).slopes, np.float64)
    return cov, float(np.mean(slopes**2))


def build(
    method: str,
    aberration: AberrationSource,
    system: System | None = None,
    seed: int = 0,
    realizations=None,
    **gains,
) -> tuple[SimulatedPlant, Controller]:
    """``(plant, controller)`` for ``method`` on ``aberration``."""
    system = System() if system is None else system
    plant = build_plant(method, aberration, system, seed=seed, realizations=realizations)
    return plant, build_controller(method, plant, system, **gains)
