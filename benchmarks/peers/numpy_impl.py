"""Plain numpy/scipy: a dense influence matrix, ``exp(1j phase)``, ``scipy.fft.fft2``."""

from __future__ import annotations

import numpy as np
import scipy.fft

from .common import SPGDLoop

AVAILABLE = True
P, D = 128, 0.8


def _grid() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    x = (np.arange(P) - (P - 1) / 2) * D / P
    xx, yy = np.meshgrid(x, x)
    return xx, yy, (xx**2 + yy**2 <= (D / 2) ** 2).astype(float)


def _influence(n: int, coupling: float = 0.15) -> np.ndarray:
    """Dense ``(P*P, n*n)`` Gaussian influence matrix, rad per unit command."""
    xx, yy, _ = _grid()
    pitch = D / n
    c = (np.arange(n) - (n - 1) / 2) * pitch
    ay, ax = np.meshgrid(c, c, indexing="ij")
    r2 = (xx.ravel()[:, None] - ax.ravel()) ** 2 + (yy.ravel()[:, None] - ay.ravel()) ** 2
    return coupling ** (r2 / pitch**2)


def spgd(screens: np.ndarray, n: int, gamma: float, tau: float, seed: int = 0) -> SPGDLoop:
    amp = _grid()[2]
    dl = np.abs(amp.sum()) ** 2
    ifm = _influence(n)
    base = screens.reshape(len(screens), -1)

    def metric(u: np.ndarray) -> np.ndarray:
        phase = base + u @ ifm.T
        field = (amp.ravel() * np.exp(1j * phase)).reshape(-1, P, P)
        psf = np.abs(scipy.fft.fft2(field, s=(2 * P, 2 * P), workers=-1)) ** 2
        return psf.max(axis=(-2, -1)) / dl

    return SPGDLoop(metric, len(screens), n * n, gamma, tau, seed)


def shack_hartmann(screen: np.ndarray, n: int = 32):
    """Per-lenslet 2x padded FFT spots and centres of gravity (pixels from the spot centre)."""
    amp = _grid()[2]
    m = P // n
    blocks = lambda a: a.reshape(n, m, n, m).transpose(0, 2, 1, 3)  # noqa: E731
    valid = blocks(amp).mean(axis=(-2, -1)) >= 0.5
    k = np.fft.fftshift(np.fft.fftfreq(2 * m) * 2 * m)

    def read() -> np.ndarray:
        field = blocks(amp * np.exp(1j * screen))[valid]
        spots = np.abs(np.fft.fftshift(np.fft.fft2(field, s=(2 * m, 2 * m)), axes=(-2, -1))) ** 2
        tot = spots.sum(axis=(-2, -1))
        cx = (spots * k).sum(axis=(-2, -1))
        cy = (spots * k[:, None]).sum(axis=(-2, -1))
        return np.stack([cx, cy]) / tot

    return read
