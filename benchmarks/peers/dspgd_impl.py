"""dspgd: the package's own plant and controllers (``dspgd.methods.build``)."""

from __future__ import annotations

import numpy as np

from dspgd.methods import System, build
from dspgd.plant.aberrations import StaticAberration
from dspgd.random import BatchRNG
from dspgd.sensors.shack_hartmann import ShackHartmann

AVAILABLE = True


class _Method:
    def __init__(self, method: str, screens: np.ndarray, n: int, seed: int, **gains) -> None:
        self.plant, self.ctl = build(
            method, StaticAberration(screens), System().with_(n_actuators=n), **gains
        )
        self.ctl.start(self.plant, BatchRNG(seed, len(screens)))

    def step(self) -> None:
        self.ctl.step(self.plant)

    def strehl(self) -> np.ndarray:
        """Sampled-PSF Strehl of the current commands (the metric SPGD climbs)."""
        pl = self.plant
        phase = pl.residual_phase(self.ctl.commands[:, None], np.array([0]))[:, 0]
        return pl.farfield.strehl_from_phase(phase)


def spgd(screens: np.ndarray, n: int, gamma: float, tau: float, seed: int = 0) -> _Method:
    return _Method("spgd", screens, n, seed, gamma=gamma, tau=tau)


def dspgd(method: str, screens: np.ndarray, n: int, seed: int = 0) -> _Method:
    """The paper's decoupled loops (``dspgd2-pdi``, ``dspgd2-sh``) with the default gains."""
    return _Method(method, screens, n, seed)


def shack_hartmann(screen: np.ndarray):
    from dspgd.methods import System

    sh = ShackHartmann(System().pupil, 32)
    ph = screen[None].astype(np.float32)
    return lambda: sh.measure(ph).slopes
