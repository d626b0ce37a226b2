"""Time the optics core at P = 128 for B = 1 and B = 50 realizations.

Run: ``python benchmarks/bench_optics.py`` (writes benchmarks/results/optics.json).
Measures the mirror phase (N = 8, 16, 32), a batch of PSFs with 2x padding, the pupil field
and the on-axis Strehl ratio (no FFT), a diffractive Shack-Hartmann reading with 32 x 32
lenslets, a PDI reading with 32 x 32 regions, and the
floor: one 256 x 256 complex64 FFT per realization with scipy.fft.
"""

from __future__ import annotations

import numpy as np
import scipy.fft
from _timing import median_time, write_results

from dspgd.optics.deformable_mirror import DeformableMirror
from dspgd.optics.far_field import FarField, get_metric
from dspgd.optics.fourier import default_workers, pupil_field
from dspgd.optics.pupil import Pupil
from dspgd.optics.turbulence import zernike_screens
from dspgd.sensors.point_diffraction import PointDiffractionInterferometer
from dspgd.sensors.regions import block_regions
from dspgd.sensors.shack_hartmann import ShackHartmann


def _row(workload: str, b: int, seconds: float) -> dict:
    return {"workload": workload, "B": b, "ms_per_call": seconds * 1e3,
            "ms_per_realization": seconds * 1e3 / b}  # fmt: skip


def main() -> None:
    pupil = Pupil(128, 0.8)
    rows = []
    screens, _ = zernike_screens(pupil, 6.0, batch=50, seed=1)
    ff = FarField(pupil, padding=2)
    sh = ShackHartmann(pupil, 32, padding=2)
    pdi = PointDiffractionInterferometer(pupil, regions=block_regions(pupil, 32))
    strehl = get_metric("strehl")
    w = default_workers()
    for b in (1, 50):
        ph = screens[:b]
        for n in (8, 16, 32):
            dm = DeformableMirror(pupil, n)
            u = np.random.default_rng(0).normal(size=(b, n * n)).astype(np.float32)
            rows.append(_row(f"mirror phase N={n}", b, median_time(lambda dm=dm, u=u: dm.phase(u))))
        field = np.ones((b, 256, 256), np.complex64)
        workloads = {
            "FFT floor 256^2 c64": lambda f=field: scipy.fft.fft2(f, workers=w),
            "PSF 2x padding": lambda ph=ph: ff.psf(ph),
            "Strehl (metric path: PSF + max)": lambda ph=ph: strehl.evaluate(ff, ph),
            "pupil field A exp(i phi)": lambda ph=ph: pupil_field(ph, ff.amplitude),
            "on-axis Strehl (no FFT)": lambda ph=ph: ff.on_axis_strehl(ph),
            "Shack-Hartmann 32x32 diffractive": lambda ph=ph: sh.measure(ph),
            "PDI 32x32 regions": lambda ph=ph: pdi.measure(ph),
        }
        for name, fn in workloads.items():
            rows.append(_row(name, b, median_time(fn)))
    write_results("optics", rows)


if __name__ == "__main__":
    main()
