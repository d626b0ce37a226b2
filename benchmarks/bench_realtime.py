"""Software overhead per frame of a bench loop, on replay devices (stored frames, no optics).

Usage::

    PYTHONPATH=src python benchmarks/bench_realtime.py [--iterations 2000] [--json OUT.json]

What is timed: one controller iteration after another (``Controller.step``: the perturbation,
the update law, the frames' bookkeeping, the commands -> device pattern with the range check,
the frame grab from a replay camera and the metrics of the frame), wall clock per iteration
divided by its frames; median and 99th percentile over ``--iterations`` iterations after a
warm-up, BLAS on one thread. Frames: uint16 camera frames computed once (a focal-plane ROI of
64 x 64 px; a Shack-Hartmann image of N x N lenslets of 8 px, 256 x 256 at N = 32; a PDI
interferogram of 8 px per region), replayed in a cycle of 8.

Three paths:

``bench``
    :class:`dspgd.bench.plant.BenchPlant` itself, on the replay frames through
    :class:`~dspgd.bench.devices.CallableCamera` (no device layer): the compiled kernels
    (:mod:`dspgd._jit`) unless ``DSPGD_KERNELS=numpy`` is set, with a background, a
    saturation level and the frozen-frame check, as on a bench.
``kernels``
    The kernels alone in :class:`KernelFramePlant`: what ``bench`` does per frame without
    its bookkeeping (watchdog, latency record, the reading's checks): the floor the Python
    layer leaves.
``microscope``
    ``bench`` with the replay devices as python-microscope devices
    (:class:`dspgd.bench.replay.ReplayCamera`, :class:`~dspgd.bench.replay.ReplayMirror`):
    the device layer's hand-over (its fetch and dispatch threads) included. SPGD only.

Run it once more with ``DSPGD_KERNELS=numpy`` for the numpy reference of ``bench``.

It also reports the kernels' start-up: the first call of every kernel in a fresh process with
an empty numba cache (compile) and with the cache written by the first (load), and, with
``wfc``, the memory-read bandwidth that bounds it (:func:`read_bandwidth`).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
from threadpoolctl import threadpool_limits

from dspgd import _jit
from dspgd.bench import methods as bench_methods
from dspgd.bench.devices import CallableCamera, CallableMirror, MicroscopeCamera, MicroscopeMirror
from dspgd.bench.images import (
    FocalMetric,
    ImagePipeline,
    LensletGrid,
    PDIImage,
    ShackHartmannImage,
)
from dspgd.bench.plant import BenchPlant, PDILocal, ShackHartmannLocal
from dspgd.bench.replay import ReplayCamera, ReplayFrames, ReplayMirror
from dspgd.bench.safety import CommandUnits, Watchdog
from dspgd.errors import SafetyError
from dspgd.optics._kernels import device_pattern_into
from dspgd.plant.protocol import Reading
from dspgd.sensors import _kernels as sk

METHODS = ("spgd", "dspgd2-pdi", "dspgd2-sh", "dspgd3", "dspgd4", "wfc")
LENSLET_PX = 8
PDI_PX = 8
ROI = 64


class KernelFramePlant:
    """One mirror, one focal camera and optionally a wavefront-sensor camera, frames turned
    into metrics by the compiled kernels (``batch = 1``; see the module notes).

    Parameters
    ----------
    units : CommandUnits
        The mirror's units and range.
    mirror : callable
        ``apply(pattern)``.
    focal : callable
        ``grab() -> (raw frame, timestamp)`` of the focal-plane camera.
    background : numpy.ndarray, shape (64, 64), float32
        Its dark frame (ROI).
    wfs : callable, optional
        ``grab()`` of the wavefront-sensor camera.
    local : {"sr", "j2", "pdi"}, optional
        The local metric.
    n : int
        Lenslets / PDI regions across.
    """

    batch = 1

    def __init__(self, units, mirror, focal, background, wfs=None, local=None, n=8):
        self.units, self._apply, self._focal, self._wfs = units, mirror, focal, wfs
        self.n_commands = units.n
        self.command_range = units.range
        self.max_step = None
        self.metric_maximize = True
        self.local_kind = local
        self.local_size = None if local is None else n * n
        self.local_maximize = local in ("j2", "pdi")
        self.local_to_command = None
        self._bg = np.ascontiguousarray(background, np.float32)
        x = np.arange(ROI) - (ROI - 1) / 2
        self._x = x
        self._inside = np.ones((ROI, ROI))
        self._focal_geom = np.array([ROI, 0, 0, ROI, ROI, 0, 0], np.int64)
        self._lanes = np.zeros((sk.SH_LANES, max(ROI, n * LENSLET_PX, n * PDI_PX)))
        self._level = np.uint16(65000)
        self._applied = np.zeros(units.n)
        self._pattern = np.zeros(units.n)
        self._n = n
        self._valid = np.arange(n * n, dtype=np.int64)
        self._work = np.zeros((6, n * n))
        self._refs = np.ones((3, n * n))
        self._refs[:2] = 0.0
        self._sh_out = np.zeros((4, n * n))
        side = n * (PDI_PX if local == "pdi" else LENSLET_PX)
        self._wfs_geom = np.array([side, 0, 0, side, side, 0, 0], np.int64)
        self._pdi_w = None
        if local == "pdi":
            pdi = PDIImage(n * PDI_PX, n)
            self._pdi_w = sk.block_map(pdi.regions.matrix, n * PDI_PX)
        self._readings: dict[int, Reading] = {}
        self.frames = 0

    def _reading(self, k: int) -> Reading:
        r = self._readings.get(k)
        if r is None:
            r = Reading(metric=np.zeros((1, k)))
            if self.local_kind is not None:
                r.local = np.zeros((1, k, self.local_size))
                if self.local_kind != "pdi":
                    r.slopes = np.zeros((1, k, 2, self.local_size))
            self._readings[k] = r
        return r

    def reset(self) -> None:
        pass

    def measure(self, commands: np.ndarray) -> Reading:
        k = commands.shape[1]
        r = self._reading(k)
        u = self.units
        lo, hi = u.range
        for f in range(k):
            n_out = device_pattern_into(
                commands[0, f], lo, hi, u.gain, u.offset, *u.device_range, self._applied,
                self._pattern,
            )  # fmt: skip
            if n_out < 0:
                raise SafetyError("commands contain NaN or inf: not applied")
            self._apply(self._pattern)
            raw, _ = self._focal()
            j, _ = sk.focal_metric(
                raw, self._focal_geom, self._bg, 4, self._x, self._x, self._inside, 1.0,
                self._level, self._lanes[0],
            )  # fmt: skip
            if not np.isfinite(j):
                raise SafetyError(f"focal metric {j}")
            r.metric[0, f] = j
            if self.local_kind is not None:
                self._local(r, f)
            self.frames += 1
        return r

    def _local(self, r: Reading, f: int) -> None:
        raw, _ = self._wfs()
        flat = raw.reshape(-1)
        if self.local_kind == "pdi":
            sk.block_means_into(
                flat, None, self._wfs_geom, self._n, PDI_PX, self._pdi_w, self._level,
                self._lanes[0], r.local[0, f],
            )  # fmt: skip
            return
        out = self._sh_out
        sk.shack_hartmann_into(
            flat, None, self._wfs_geom, self._n, LENSLET_PX, 0.1, self._level, self._lanes,
            self._work, self._valid, self._refs, out,
        )  # fmt: skip
        r.slopes[0, f] = out[:2]
        r.local[0, f] = out[2] if self.local_kind == "sr" else out[3]


def _spots(n: int, frames: int, rng) -> np.ndarray:
    """Shack-Hartmann frames: a Gaussian spot near the centre of every lenslet cell."""
    size = LENSLET_PX
    a = np.arange(size) - (size - 1) / 2
    out = np.empty((frames, n * size, n * size), np.uint16)
    for f in range(frames):
        dx, dy = rng.normal(0, 0.7, (2, n, n))
        gx = np.exp(-((a[None, None, :] - dx[..., None]) ** 2) / 2)  # (n, n, L)
        gy = np.exp(-((a[None, None, :] - dy[..., None]) ** 2) / 2)
        cells = 3000 * gy[..., :, None] * gx[..., None, :] + 100  # (n, n, L, L)
        out[f] = cells.transpose(0, 2, 1, 3).reshape(n * size, n * size)
    return out


def _frames(method: str, n: int, rng) -> tuple[ReplayFrames, ReplayFrames | None]:
    focal = ReplayFrames((rng.random((8, ROI, ROI)) * 4000 + 200).astype(np.uint16))
    kind = bench_methods.local_kind(method)
    if kind is None:
        return focal, None
    if kind == "pdi":
        p = n * PDI_PX
        return focal, ReplayFrames((rng.random((8, p, p)) * 4000).astype(np.uint16))
    return focal, ReplayFrames(_spots(n, 8, rng))


def compiled_plant(method: str, n: int, rng) -> KernelFramePlant:
    """The :class:`KernelFramePlant` of ``method`` at ``N = n`` on replay frames."""
    focal, wfs = _frames(method, n, rng)
    units = CommandUnits(n * n, 0.1, 0.5)
    bg = np.full((ROI, ROI), 150.0, np.float32)
    return KernelFramePlant(
        units, lambda p: None, focal.grabber(), bg,
        None if wfs is None else wfs.grabber(), bench_methods.local_kind(method), n,
    )  # fmt: skip


def bench_plant(method: str, n: int, rng, microscope: bool = False) -> BenchPlant:
    """:class:`BenchPlant` of ``method`` at ``N = n`` on the same replay frames."""
    focal, wfs = _frames(method, n, rng)
    kind = bench_methods.local_kind(method)
    n_act = n * n
    local = reg = wcam = None
    if kind == "pdi":
        local, reg = PDILocal(PDIImage(n * PDI_PX, n)), np.eye(n_act)
    elif kind is not None:
        grid = LensletGrid(n, LENSLET_PX, (0, 0), (LENSLET_PX,) * 2, np.ones(n_act, bool))
        local = ShackHartmannLocal(ShackHartmannImage(grid, 0.1), kind, None)
    if microscope:
        mirror = MicroscopeMirror(ReplayMirror(n_act))
        camera = MicroscopeCamera(ReplayCamera(focal))
    else:
        mirror, camera = CallableMirror(lambda p: None, n_act), CallableCamera(focal.grabber())
    if wfs is not None:
        wcam = CallableCamera(wfs.grabber(), "wfs")
    bg = np.full((ROI, ROI), 150.0, np.float32)
    return BenchPlant(
        mirror, camera, CommandUnits(n_act, 0.1, 0.5), FocalMetric("strehl"),
        camera_pipeline=ImagePipeline(None, bg, 65000), wfs=wcam,
        wfs_pipeline=ImagePipeline(None, None, 65000), local=local, local_to_command=reg,
        watchdog=Watchdog(),
    )  # fmt: skip


def time_loop(plant, method: str, iterations: int) -> dict[str, float]:
    """Median and p99 wall time per frame (us) and the loop rate (frames/s)."""
    ctrl = bench_methods.build(method, plant, {})
    ctrl.start(plant, 0)
    for _ in range(20):
        ctrl.step(plant)
    per = np.empty(iterations)
    frames = 0
    with threadpool_limits(1):
        start = time.perf_counter()
        for i in range(iterations):
            t = time.perf_counter_ns()
            f = ctrl.step(plant).frames
            per[i] = (time.perf_counter_ns() - t) / 1e3 / f
            frames += f
        wall = time.perf_counter() - start
    return {
        "median_us": float(np.median(per)),
        "p99_us": float(np.percentile(per, 99)),
        "rate_hz": frames / wall,
    }


STARTUP = """
import time
t = time.perf_counter()
import numpy as np
from dspgd.control import _kernels as ck
from dspgd.sensors import _kernels as sk
from dspgd.optics import _kernels as ok
t_import = time.perf_counter() - t
u = np.zeros((1, 4)); held = np.zeros((1, 4), bool); e = np.zeros(0)
ck.spgd_into(u, u, np.zeros(1), 1.0, e, e, 0.0, held)
ck.local_into(u, u, u, 1.0, np.zeros(1), 0.0, False, e, e, 0.0, held)
ck.momentum_into(u, u.copy(), u, np.zeros(1), 0.5, 1.0, e, e, 0.0, held)
ck.adam_into(u, u.copy(), u.copy(), u, np.zeros(1), 1.0, .9, .99, .1, .01, 1., 0., 1., False,
             e, e, 0.0, held)
ck.integrate_into(u, u, 1.0, e, e, 0.0, held)
ck.pm_into(u, u, np.zeros((1, 2, 4)))
ck.pz_into(u, u, np.zeros((1, 2, 4)))
g = np.random.default_rng(0)
ck.bernoulli_into(*ck.generator_pointers([g]), 1.0, u)
raw = np.ones((16, 16), np.uint16); x = np.arange(16.0); lv = np.uint16(9)
geom = np.array([16, 0, 0, 16, 16, 0, 0], np.int64); lanes = np.zeros((sk.SH_LANES, 16))
sk.focal_metric(raw, geom, np.zeros((16, 16), np.float32), 4, x, x, np.ones((16, 16)), 1.0,
                lv, lanes[0])
sk.shack_hartmann_into(raw.reshape(-1), None, geom, 2, 8, 0.1, lv, lanes, np.zeros((6, 4)),
                       np.arange(4), np.ones((3, 4)), np.zeros((4, 4)))
sk.block_means_into(raw.reshape(-1), None, geom, 2, 8, (np.ones(256, np.uint8), np.ones(4)),
                    lv, lanes[0], np.zeros(4))
sk.count_at_or_above(raw, lv)
ok.device_pattern_into(np.zeros(4), -np.ones(4), np.ones(4), np.ones(4), np.zeros(4),
                       -1.0, 1.0, np.zeros(4), np.zeros(4))
print(t_import, time.perf_counter() - t)
"""


def startup() -> dict[str, float]:
    """Seconds to import and first-call every kernel: empty cache (compile), then cached."""
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for label in ("compile", "cached"):
            res = subprocess.run(
                [sys.executable, "-c", STARTUP], env=env, capture_output=True, text=True
            )
            if res.returncode:
                raise RuntimeError(res.stderr)
            t_import, total = (float(v) for v in res.stdout.split())
            out[f"{label}_s"] = total
            out[f"{label}_import_s"] = t_import
    return out


def read_bandwidth(repeats: int = 200) -> dict[str, float]:
    """What bounds WFC: one read of its reconstructor's size, timed (median, one thread).

    ``r @ s`` is the reconstructor (``1024 x 2048`` float64, 16.8 MB, N = 32) times a slope
    vector, ``r.sum()`` a plain read of the same array; bandwidth = bytes / median time.
    """
    rng = np.random.default_rng(0)
    r = rng.standard_normal((1024, 2048))
    s = rng.standard_normal(2048)
    out = {"bytes": float(r.nbytes)}
    with threadpool_limits(1):
        for label, fn in (("matvec", lambda: r @ s), ("sum", r.sum)):
            fn()
            times = np.empty(repeats)
            for i in range(repeats):
                t = time.perf_counter_ns()
                fn()
                times[i] = (time.perf_counter_ns() - t) / 1e3
            med = float(np.median(times))
            out[f"{label}_us"] = med
            out[f"{label}_gb_s"] = r.nbytes / med / 1e3
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=2000)
    ap.add_argument("--sizes", type=int, nargs="+", default=[8, 16, 32])
    ap.add_argument("--methods", nargs="+", default=list(METHODS))
    ap.add_argument("--kernels-only", action="store_true", help="only the kernels path")
    ap.add_argument("--json", help="write the numbers here")
    args = ap.parse_args()
    results: dict = {"load": os.getloadavg(), "kernels": _jit.backend(), "loops": []}
    print(f"kernels: {_jit.backend()}")
    if _jit.ENABLED:
        s = results["startup"] = startup()
        print(
            f"kernels' start-up (import + first calls): {s['compile_s']:.2f} s compiling, "
            f"{s['cached_s']:.2f} s from the cache (import alone {s['cached_import_s']:.2f} s)"
        )
    print(f"{'method':12s}{'N':>4s}{'path':>12s}{'median us':>11s}{'p99 us':>9s}{'rate Hz':>10s}")
    for method in args.methods:
        for n in args.sizes:
            paths = [("bench", bench_plant)]
            if _jit.ENABLED and not args.kernels_only:
                paths.append(("kernels", compiled_plant))
            elif _jit.ENABLED:
                paths = [("kernels", compiled_plant)]
            if not args.kernels_only and method == "spgd" and n == args.sizes[0]:
                paths.append(("microscope", lambda m, n, r: bench_plant(m, n, r, True)))
            for label, make in paths:
                plant = make(method, n, np.random.default_rng(n))
                iters = args.iterations if label != "microscope" else max(args.iterations // 10, 50)
                row = time_loop(plant, method, iters)
                if label == "microscope":
                    plant.camera.close()
                results["loops"].append({"method": method, "n": n, "path": label, **row})
                print(
                    f"{method:12s}{n:4d}{label:>12s}{row['median_us']:11.1f}{row['p99_us']:9.1f}"
                    f"{row['rate_hz']:10.0f}"
                )
    if "wfc" in args.methods:
        b = results["bandwidth"] = read_bandwidth()
        print(
            f"wfc's bound: a {b['bytes'] / 1e6:.1f} MB float64 array read in "
            f"{b['sum_us']:.0f} us (sum, {b['sum_gb_s']:.1f} GB/s), times a vector in "
            f"{b['matvec_us']:.0f} us ({b['matvec_gb_s']:.1f} GB/s)"
        )
    results["load_after"] = os.getloadavg()
    print(f"load average: {results['load']} before, {results['load_after']} after")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
