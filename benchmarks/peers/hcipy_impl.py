"""HCIPy, written as its tutorials do: a pupil grid, a circular aperture, a DeformableMirror
with Gaussian influence functions and a FraunhoferPropagator to a q = 2 focal grid; a
SquareShackHartmannWavefrontSensorOptics with its estimator for the Shack-Hartmann."""

from __future__ import annotations

import numpy as np

from .common import SPGDLoop

try:
    import hcipy as hp
except ImportError:  # pragma: no cover - optional peer
    hp = None

AVAILABLE = hp is not None
P, D, WL = 128, 0.8, 1.0  # the wavelength only converts phase <-> surface


def _optics():
    grid = hp.make_pupil_grid(P, D)
    aperture = hp.evaluate_supersampled(hp.make_circular_aperture(D), grid, 1)
    focal = hp.make_focal_grid(q=2, num_airy=P // 2, spatial_resolution=WL / D)
    return grid, aperture, hp.FraunhoferPropagator(grid, focal)


def spgd(screens: np.ndarray, n: int, gamma: float, tau: float, seed: int = 0) -> SPGDLoop:
    grid, aperture, prop = _optics()
    dm = hp.DeformableMirror(hp.make_gaussian_influence_functions(grid, n, D / n, crosstalk=0.15))
    peak = prop(hp.Wavefront(aperture, WL)).power.max()
    wfs = [hp.Wavefront(aperture * np.exp(1j * s.ravel()), WL) for s in screens]

    def metric(u: np.ndarray) -> np.ndarray:
        out = np.empty(len(u))
        for b, (wf, ub) in enumerate(zip(wfs, u, strict=True)):
            dm.actuators = ub * WL / (4 * np.pi)  # reflection: phase = 4 pi surface / lambda
            out[b] = prop(dm(wf)).power.max() / peak
        return out

    return SPGDLoop(metric, len(screens), n * n, gamma, tau, seed)


def shack_hartmann(screen: np.ndarray, n: int = 32):
    grid, aperture, _ = _optics()
    optics = hp.SquareShackHartmannWavefrontSensorOptics(grid, 50, n, D)
    estimator = hp.ShackHartmannWavefrontSensorEstimator(
        optics.mla_grid, optics.micro_lens_array.mla_index
    )
    camera = hp.NoiselessDetector(grid)
    wf = hp.Wavefront(aperture * np.exp(1j * screen.ravel()), WL)

    def read():
        camera.integrate(optics(wf), 1)
        return estimator.estimate([camera.read_out()])

    return read
