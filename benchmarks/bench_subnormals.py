"""Mirror phase with and without the subnormal float32 tails of the Gaussian influence matrix.

Run: ``python benchmarks/bench_subnormals.py``. Interleaved in one process (15 rounds, median),
BLAS on one thread as in the plant; the previous matrix (tails kept) is rebuilt by hand, and
both give bit-identical phases (asserted).
"""

from __future__ import annotations

import time

import numpy as np

from dspgd.optics.deformable_mirror import DeformableMirror
from dspgd.optics.fourier import single_thread_blas
from dspgd.optics.pupil import Pupil


def main() -> None:
    pupil = Pupil(128, 0.8)
    rng = np.random.default_rng(0)
    tiny = np.finfo(np.float32).tiny
    with single_thread_blas():
        for n in (8, 16, 32):
            flushed = DeformableMirror(pupil, n)
            sub = DeformableMirror(pupil, n)
            d = (pupil.coords[:, None] - sub.actuator_coords[None, :]) / sub.pitch
            sub._g = (sub.coupling ** (d**2)).astype(np.float32)  # the old matrix, tails kept
            nsub = int(((sub._g != 0) & (sub._g < tiny)).sum())
            for b in (1, 50):
                u = (0.1 * rng.standard_normal((b, 2, n * n))).astype(np.float32)
                assert np.array_equal(flushed.phase(u), sub.phase(u))
                t: dict[str, list[float]] = {"subnormal": [], "flushed": []}
                for _ in range(15):
                    for k, dm in (("subnormal", sub), ("flushed", flushed)):
                        t0 = time.perf_counter()
                        dm.phase(u)
                        t[k].append(time.perf_counter() - t0)
                with_, without = (np.median(t[k]) * 1e6 for k in ("subnormal", "flushed"))
                print(
                    f"N={n:2d} B={b:2d} ({nsub:3d} subnormals): {with_:9.0f} us with them, "
                    f"{without:9.0f} us flushed, identical phases"
                )


if __name__ == "__main__":
    main()
