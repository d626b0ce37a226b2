"""Loop rate of the bench layer and controller + metric overhead per frame.

Usage::

    PYTHONPATH=src python benchmarks/bench_bench.py [--iterations 100] [--skip-pyro]

1. Loop rate (frames/s) of the closed loop against the virtual bench (DSPGD2-PDI, 8 x 8):
   the virtual devices as local python-microscope objects in this process, and over Pyro on
   127.0.0.1 (``dspgd bench serve-virtual`` in a subprocess). Both include the virtual
   bench's own optics (PSF, PDI) per frame.
2. Overhead per frame (us of CPU time of this process, BLAS on one thread, so that other
   load on the machine does not count): a BenchPlant whose devices are free (the camera
   callables return pre-rendered frames), so what is timed is the controller update, the
   frame bookkeeping, the safety checks and the metrics from the images: focal-plane J4 on
   a 64 x 64 ROI and the local metrics (PDI: 16 px per region across; Shack-Hartmann: 8 x 8 px per
   lenslet, an N x N lenslet image of 8N x 8N px), for N = 8, 16, 32.
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from dspgd.bench import methods as bench_methods
from dspgd.bench.devices import CallableCamera, CallableMirror, MicroscopeCamera, MicroscopeMirror
from dspgd.bench.images import FocalMetric, LensletGrid, PDIImage, ShackHartmannImage
from dspgd.bench.plant import BenchPlant, PDILocal, ShackHartmannLocal
from dspgd.bench.safety import CommandUnits, Watchdog

VIRTUAL = """
[virtual]
port = {port}
[wfs]
kind = "pdi"
"""


def loop_rate(plant, iterations: int) -> float:
    ctrl = bench_methods.build("dspgd2-pdi", plant, {})
    ctrl.start(plant, 0)
    t = time.perf_counter()
    for _ in range(iterations):
        ctrl.step(plant)
    return 2 * iterations / (time.perf_counter() - t)


def virtual_plant(mirror, camera, wfs) -> BenchPlant:
    from dspgd.bench.calibration import Calibration  # noqa: F401 - identity for the matched PDI

    units = CommandUnits(64, gain=0.1, offset=0.5)
    return BenchPlant(
        mirror,
        camera,
        units,
        FocalMetric("strehl", 0.1967),
        wfs=wfs,
        local=PDILocal(PDIImage(128, 8)),
        local_to_command=np.eye(64),
    )


def in_process(config: Path, iterations: int) -> float:
    from dspgd.bench.virtual import construct_devices

    d = construct_devices(str(config))
    plant = virtual_plant(
        MicroscopeMirror(d["mirror"]), MicroscopeCamera(d["camera"]), MicroscopeCamera(d["wfs"])
    )
    return loop_rate(plant, iterations)


def over_pyro(config: Path, port: int, iterations: int) -> float:
    from dspgd.bench.devices import connect

    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1] / "src"))
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "dspgd",
            "bench",
            "serve-virtual",
            str(config),
            "--dir",
            str(config.parent),
        ],
        env=env,
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        uri = f"PYRO:%s@127.0.0.1:{port}"
        for _ in range(300):
            try:
                m = connect(uri % "mirror", "mirror")
                break
            except Exception:
                time.sleep(0.3)
        c = connect(uri % "camera", "camera", data=True)
        w = connect(uri % "wfs", "wfs", data=True)
        plant = virtual_plant(MicroscopeMirror(m), MicroscopeCamera(c), MicroscopeCamera(w))
        return loop_rate(plant, iterations)
    finally:
        os.killpg(proc.pid, 15)
        proc.wait(timeout=20)


def overhead(method: str, n: int, iterations: int) -> float:
    """Microseconds per frame of controller + metrics + plant bookkeeping (free devices)."""
    rng = np.random.default_rng(0)
    n_act = n * n
    focal = [rng.random((64, 64), dtype=np.float32) for _ in range(4)]
    kind = bench_methods.local_kind(method)
    local = wfs = reg = None
    if kind == "pdi":
        p = 16 * n
        frames = [rng.random((p, p), dtype=np.float32) for _ in range(4)]
        local, reg = PDILocal(PDIImage(p, n)), np.eye(n_act)
    elif kind is not None:
        size = 8
        frames = [rng.random((n * size, n * size), dtype=np.float32) for _ in range(4)]
        grid = LensletGrid(n, size, (0, 0), (size, size), np.ones(n * n, bool))
        local = ShackHartmannLocal(ShackHartmannImage(grid, 0.1), kind, np.eye(n_act))
    it = iter(range(10**9))
    camera = CallableCamera(lambda: (focal[next(it) % 4], time.time()))
    if local is not None:
        jt = iter(range(10**9))
        wfs = CallableCamera(lambda: (frames[next(jt) % 4], time.time()), "wfs")
    plant = BenchPlant(
        CallableMirror(lambda p: None, n_act),
        camera,
        CommandUnits(n_act, 0.1, 0.5),
        FocalMetric("strehl"),
        wfs=wfs,
        local=local,
        local_to_command=reg,
        watchdog=Watchdog(check_frozen=False),
    )
    ctrl = bench_methods.build(method, plant, {})
    ctrl.start(plant, 0)
    for _ in range(5):
        ctrl.step(plant)
    from threadpoolctl import threadpool_limits

    frames_done = 0
    with threadpool_limits(1):  # one core per loop, as a bench process would pin it
        t = time.process_time()
        for _ in range(iterations):
            frames_done += ctrl.step(plant).frames
        return 1e6 * (time.process_time() - t) / frames_done


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--iterations", type=int, default=100)
    ap.add_argument("--skip-pyro", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        config = Path(tmp) / "virtual.toml"
        config.write_text(VIRTUAL.format(port=port))
        print(f"loop rate, in process: {in_process(config, args.iterations):.0f} frames/s")
        if not args.skip_pyro:
            rate = over_pyro(config, port, args.iterations)
            print(f"loop rate, over Pyro on 127.0.0.1: {rate:.0f} frames/s")
    print("overhead per frame (us), controller + metrics + plant, devices free:")
    print(f"{'method':12s}" + "".join(f"{'N=' + str(n):>10s}" for n in (8, 16, 32)))
    for method in ("spgd", "dspgd2-pdi", "dspgd2-sh", "dspgd3", "dspgd4"):
        row = [overhead(method, n, max(args.iterations, 50)) for n in (8, 16, 32)]
        print(f"{method:12s}" + "".join(f"{v:10.0f}" for v in row))
    return 0


if __name__ == "__main__":
    sys.exit(main())
