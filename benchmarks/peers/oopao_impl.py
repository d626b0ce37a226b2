"""OOPAO, written as its tutorials do: Telescope + Source, the static screen as an OPD_map,
a DeformableMirror (Gaussian influence functions; here given the N x N actuator coordinates
and pitch D/N of the shared workload) and the telescope's own PSF (``computePSF``, 2x zero
padding; its PSF is centred on a pixel corner, so its sampled peak is not dspgd's), a
ShackHartmann (diffractive) for the sensor workload. OOPAO prints a lot: its
output is swallowed."""

from __future__ import annotations

import contextlib
import io

import numpy as np

from .common import SPGDLoop

try:
    with contextlib.redirect_stdout(io.StringIO()):
        from OOPAO.DeformableMirror import DeformableMirror
        from OOPAO.OPD_map import OPD_map
        from OOPAO.ShackHartmann import ShackHartmann
        from OOPAO.Source import Source
        from OOPAO.Telescope import Telescope
except ImportError:  # pragma: no cover - optional peer
    Telescope = None

AVAILABLE = Telescope is not None
P, D = 128, 0.8


def _quiet():
    return contextlib.redirect_stdout(io.StringIO())


def _telescope():
    tel = Telescope(resolution=P, diameter=D, samplingTime=1e-3, centralObstruction=0.0)
    ngs = Source(optBand="I", magnitude=0)
    ngs * tel
    return tel, ngs


def spgd(screens: np.ndarray, n: int, gamma: float, tau: float, seed: int = 0) -> SPGDLoop:
    with _quiet():
        tel, ngs = _telescope()
        to_opd = ngs.wavelength / (2 * np.pi)  # transmissive DM: phase = 2 pi OPD / lambda
        c = (np.arange(n) - (n - 1) / 2) * D / n
        xx, yy = np.meshgrid(c, c)
        dm = DeformableMirror(
            telescope=tel, nSubap=n, mechCoupling=0.15, pitch=D / n,
            coordinates=np.stack([xx.ravel(), yy.ravel()], axis=1), print_dm_properties=False,
        )  # fmt: skip
        tel.computePSF(zeroPaddingFactor=2)
        peak = tel.PSF.max()
    screens_opd = [OPD_map(OPD=s * to_opd) for s in screens]

    def metric(u: np.ndarray) -> np.ndarray:
        out = np.empty(len(u))
        with _quiet():
            for b, (opd, ub) in enumerate(zip(screens_opd, u, strict=True)):
                dm.coefs = ub * to_opd
                tel.resetOPD()  # propagation adds to the source's OPD
                ngs * tel * opd * dm
                tel.computePSF(zeroPaddingFactor=2)
                out[b] = tel.PSF.max() / peak
        return out

    return SPGDLoop(metric, len(screens), n * n, gamma, tau, seed)


def shack_hartmann(screen: np.ndarray, n: int = 32):
    with _quiet():
        tel, ngs = _telescope()
        wfs = ShackHartmann(nSubap=n, telescope=tel, lightRatio=0.5)
        opd = OPD_map(OPD=screen * ngs.wavelength / (2 * np.pi))

    def read():
        with _quiet():
            tel.resetOPD()
            ngs * tel * opd * wfs
        return wfs.signal

    return read
