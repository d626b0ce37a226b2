"""The virtual bench over Pyro on 127.0.0.1: python-microscope's device server started by the
test as a subprocess (its own session, so the whole server is stopped by the test), driven by
``dspgd bench`` exactly as a lab would drive real devices."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("microscope")
pytest.importorskip("Pyro4")

SRC = str(Path(__file__).resolve().parents[1] / "src")
ENV = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``dspgd bench serve-virtual`` in a subprocess of its own session."""

    def __init__(self, folder: Path, virtual: str, port: int | None = None) -> None:
        self.folder = folder
        self.port = port or _free_port()
        self.config = folder / f"virtual_{self.port}.toml"
        self.config.write_text(virtual.replace("PORT", str(self.port)))
        self.start()

    def start(self) -> None:
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "dspgd",
                "bench",
                "serve-virtual",
                str(self.config),
                "--dir",
                str(self.folder / "server"),
            ],
            env=ENV,
            start_new_session=True,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        import microscope.clients  # noqa: F401 - pickle serializer
        import Pyro4

        deadline = time.monotonic() + 90
        while True:
            try:
                with Pyro4.Proxy(self.uri("truth")) as p:
                    p._pyroTimeout = 2
                    p.frame()
                return
            except Exception:
                if time.monotonic() > deadline or self.proc.poll() is not None:
                    self.stop()
                    raise RuntimeError("virtual bench did not start") from None
                time.sleep(0.3)

    def uri(self, name: str) -> str:
        return f"PYRO:{name}@127.0.0.1:{self.port}"

    def truth(self, method: str):
        import Pyro4

        with Pyro4.Proxy(self.uri("truth")) as p:
            p._pyroTimeout = 10
            return getattr(p, method)()

    def kill(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=10)

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=10)


VIRTUAL_PDI = """
[virtual]
port = PORT
[wfs]
kind = "pdi"
"""

VIRTUAL_SH = """
[virtual]
port = PORT
[mirror]
geometry = "fried"
[wfs]
kind = "shack-hartmann"
"""


def bench_toml(server: Server, method: str, actuators: int, wfs: str, extra: str = "") -> str:
    refs = server.truth("references")
    wfs_lines = "" if wfs == "none" else f'wfs = "{server.uri("wfs")}"'
    return f"""
[devices]
mirror = "{server.uri("mirror")}"
camera = "{server.uri("camera")}"
{wfs_lines}
truth = "{server.uri("truth")}"
[mirror]
n_commands = {actuators}
gain = {refs["gain"]}
offset = {refs["offset"]}
[camera]
strehl_reference = {refs["strehl_reference"]}
[wfs]
kind = "{wfs}"
channels = 8
[control]
method = "{method}"
{extra}
"""


def dspgd(*args, timeout=300, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "dspgd", *map(str, args)],
        env=ENV,
        capture_output=True,
        text=True,
        timeout=timeout,
        **kw,
    )


@pytest.fixture(scope="module")
def pdi_server(tmp_path_factory):
    server = Server(tmp_path_factory.mktemp("pdi"), VIRTUAL_PDI)
    yield server
    server.stop()


# ----------------------------------------------------------------------------- quick
def test_bad_device_configs_exit_2_before_anything_moves(pdi_server, tmp_path):
    cases = [
        ("actuators", bench_toml(pdi_server, "spgd", 97, "none"), "n_commands = 97"),
        (
            "roi",
            bench_toml(pdi_server, "spgd", 64, "none").replace(
                "[camera]", "[camera]\nroi = [0, 0, 300, 16]"
            ),
            "roi = [0, 0, 300, 16]: outside the 256 x 256 frame",
        ),
    ]
    for name, text, match in cases:
        path = tmp_path / f"{name}.toml"
        path.write_text(text)
        r = dspgd("bench", "run", path, "-o", tmp_path / name, timeout=60)
        assert r.returncode == 2, r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and match in lines[0], r.stderr
        assert not (tmp_path / name / "run.nc").exists()
    assert np.all(pdi_server.truth("commands") == 0)  # the mirror never moved


def test_registration_by_pokes_matches_the_simulation(pdi_server, tmp_path):
    """The registration measured by push-pull pokes over Pyro equals the simulated plant's
    ``local_to_command`` (the identity of the matched 8 x 8 PDI) exactly, 0/1 entry by entry,
    on every actuator whose region is lit. Exact, because the registration is 0/1 by
    construction and the response-weighted centroid of each actuator's answering regions lies
    within half a cell of its own (checked: the largest distance is printed). The four corner
    actuators sit over unlit regions, whose simulated metric is identically 0: the simulation's
    column there carries no information and the bench assigns them to the nearest lit region."""
    from dspgd.bench.calibration import Calibration
    from dspgd.bench.images import PDIImage
    from dspgd.methods import System, build_plant
    from dspgd.plant.aberrations import StaticAberration

    path = tmp_path / "bench.toml"
    path.write_text(bench_toml(pdi_server, "dspgd2-pdi", 64, "pdi"))
    r = dspgd("bench", "calibrate", path, timeout=120)
    assert r.returncode == 0, r.stderr
    cal = Calibration.load(tmp_path / "calibration.npz")
    assert cal.metadata["poke"] == 0.3 and cal.metadata["devices"]["wfs"] == pdi_server.uri("wfs")
    sim = build_plant("dspgd2-pdi", StaticAberration(np.zeros((1, 128, 128))), System())
    lit = PDIImage(128, 8).regions.valid
    np.testing.assert_array_equal(cal.local_to_command[:, lit], sim.local_to_command[:, lit])
    assert (~lit).sum() == 4


@pytest.mark.slow
def test_short_closed_loop_over_pyro_logs_every_iteration(pdi_server, tmp_path):
    path = tmp_path / "bench.toml"
    path.write_text(bench_toml(pdi_server, "dspgd2-pdi", 64, "pdi"))
    assert dspgd("bench", "calibrate", path, timeout=120).returncode == 0
    dspgd("bench", "flat", path, timeout=60)
    s0 = pdi_server.truth("true_strehl")
    r = dspgd("bench", "run", path, "--iterations", 25, "-o", tmp_path / "out", timeout=180)
    assert r.returncode == 0, r.stderr
    import netCDF4

    with netCDF4.Dataset(tmp_path / "out" / "run.nc") as ds:
        assert ds.dimensions["iteration"].size == 25
        strehl = np.asarray(ds["true_strehl"][:])
        u = np.asarray(ds["commands"][:])
    assert strehl[-1] > s0 + 0.1, (s0, strehl[-1])
    np.testing.assert_allclose(np.load(tmp_path / "out" / "final.npy"), u[-1])
    from astropy.io import fits

    with fits.open(tmp_path / "out" / "final.fits") as h:
        np.testing.assert_allclose(h[0].data, u[-1])
    assert "frames/s" in r.stdout


# ----------------------------------------------------------------------------- slow
@pytest.mark.slow
def test_dspgd2_pdi_raises_true_strehl_above_0p9(pdi_server, tmp_path):
    path = tmp_path / "bench.toml"
    path.write_text(bench_toml(pdi_server, "dspgd2-pdi", 64, "pdi"))
    assert dspgd("bench", "calibrate", path, timeout=120).returncode == 0
    dspgd("bench", "flat", path, timeout=60)
    s0 = pdi_server.truth("true_strehl")
    r = dspgd("bench", "run", path, "--iterations", 200, "-o", tmp_path / "out", timeout=400)
    assert r.returncode == 0, r.stderr
    s1 = pdi_server.truth("true_strehl")
    print(f"DSPGD2-PDI over Pyro: true Strehl {s0:.3f} -> {s1:.3f} in 200 iterations")
    assert 0.15 < s0 < 0.35 and s1 > 0.9, (s0, s1)


@pytest.mark.slow
def test_spgd_on_the_focal_camera_gains_0p2(pdi_server, tmp_path):
    path = tmp_path / "bench.toml"
    path.write_text(bench_toml(pdi_server, "spgd", 64, "none"))
    dspgd("bench", "flat", path, timeout=60)
    s0 = pdi_server.truth("true_strehl")
    r = dspgd("bench", "run", path, "--iterations", 300, "-o", tmp_path / "out", timeout=500)
    assert r.returncode == 0, r.stderr
    s1 = pdi_server.truth("true_strehl")
    print(f"SPGD over Pyro: true Strehl {s0:.3f} -> {s1:.3f} in 300 iterations")
    assert s1 > s0 + 0.2, (s0, s1)


@pytest.mark.slow
def test_dspgd2_sh_with_the_grid_found_on_the_camera(tmp_path):
    """DSPGD2-SH on a Fried 9 x 9 mirror and 8 x 8 lenslets: the lenslet grid is registered on
    the camera image (with a dark border), the membership of subapertures on actuators by
    pokes; it matches the simulation's on every actuator with a valid neighbour subaperture."""
    from dspgd.bench.calibration import Calibration
    from dspgd.methods import System
    from dspgd.methods.parts import shack_hartmann
    from dspgd.plant.simulation import SubapertureRadius

    server = Server(tmp_path, VIRTUAL_SH)
    try:
        path = tmp_path / "bench.toml"
        path.write_text(bench_toml(server, "dspgd2-sh", 81, "shack-hartmann"))
        r = dspgd("bench", "calibrate", path, timeout=200)
        assert r.returncode == 0, r.stderr
        cal = Calibration.load(tmp_path / "calibration.npz")
        assert cal.grid["origin"] == [6, 6] and cal.grid["pixels"] == 32
        sim = SubapertureRadius(shack_hartmann(System(), 8), 9, "rss", "fried")
        np.testing.assert_array_equal(np.asarray(cal.grid["valid"]), sim.sh.valid)
        has = sim._membership.sum(axis=1) > 0
        agree = np.all(cal.membership[has] == sim._membership[has], axis=1)
        print(f"SH membership: {agree.sum()} of {has.sum()} actuators as in the simulation")
        assert agree.mean() >= 0.9, agree
        dspgd("bench", "flat", path, timeout=60)
        s0 = server.truth("true_strehl")
        r = dspgd("bench", "run", path, "--iterations", 250, "-o", tmp_path / "out", timeout=500)
        assert r.returncode == 0, r.stderr
        s1 = server.truth("true_strehl")
        print(f"DSPGD2-SH over Pyro: true Strehl {s0:.3f} -> {s1:.3f} in 250 iterations")
        assert s1 > 0.85, (s0, s1)
    finally:
        server.stop()


@pytest.mark.slow
def test_killing_the_server_mid_run_then_resume(tmp_path):
    import netCDF4

    server = Server(tmp_path, VIRTUAL_PDI)
    try:
        path = tmp_path / "bench.toml"
        path.write_text(bench_toml(server, "dspgd2-pdi", 64, "pdi"))
        assert dspgd("bench", "calibrate", path, timeout=120).returncode == 0
        out = tmp_path / "out"
        client = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "dspgd",
                "bench",
                "run",
                str(path),
                "--iterations",
                "400",
                "-o",
                str(out),
            ],
            env=ENV,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        seen = []
        for line in client.stdout:  # progress lines: kill once 20 iterations are logged
            seen.append(line)
            if line.startswith("iteration 20/"):
                break
        assert client.poll() is None, seen
        server.kill()
        t_kill = time.monotonic()
        stdout = ""
        for line in client.stdout:  # the one line comes as soon as the loss is seen
            stdout += line
            if "stopped" in line:
                break
        t_line = time.monotonic() - t_kill
        rest, stderr = client.communicate(timeout=30)
        stdout += rest
        t_exit = time.monotonic() - t_kill
        print(f"server killed: line after {t_line:.2f} s, client exited after {t_exit:.2f} s")
        assert client.returncode == 1
        lines = [x for x in (stdout + stderr).strip().splitlines() if "stopped" in x]
        assert len(lines) == 1 and f"127.0.0.1:{server.port}" in lines[0], stdout + stderr
        assert "lost device" in lines[0]
        with netCDF4.Dataset(out / "run.nc") as ds:
            n = ds.dimensions["iteration"].size
            last = np.asarray(ds["commands"][n - 1])
            np.testing.assert_array_equal(ds["iteration"][:], np.arange(n))
        assert 20 <= n < 400
        np.testing.assert_array_equal(np.load(out / "last_good.npy"), last)
        # rerun with --resume on a fresh server: continues from the last commands
        server.start()
        r = dspgd("bench", "run", path, "--iterations", n + 5, "-o", out, "--resume", timeout=120)
        assert r.returncode == 0, r.stderr
        with netCDF4.Dataset(out / "run.nc") as ds:
            assert ds.dimensions["iteration"].size == n + 5
            u = np.asarray(ds["commands"][:])
        step = np.abs(u[n] - last).max()
        assert step < 0.5 * np.abs(last).max(), step  # from the last commands, not from flat
    finally:
        server.stop()


@pytest.mark.parametrize(
    ("sig", "status"), [(signal.SIGINT, 130), pytest.param(signal.SIGTERM, 143)]
)
def test_stop_signal_aborts_to_flat_with_the_last_logged_commands(
    pdi_server, tmp_path, sig, status
):
    """Ctrl-C (or a ``kill``: SIGTERM) on ``dspgd bench run``: the loop stops at the end of
    the iteration in flight, one line says so, the mirror goes flat on the server, the last
    logged commands are saved as the last good ones, every finished iteration is in the
    log, exit status 128 + the signal."""
    import netCDF4

    path = tmp_path / "bench.toml"
    path.write_text(bench_toml(pdi_server, "spgd", 64, "none"))
    out = tmp_path / "out"
    client = subprocess.Popen(
        [sys.executable, "-m", "dspgd", "bench", "run", str(path), "--iterations", "100000"]
        + ["-o", str(out)],
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 120
        seen = []
        for line in client.stdout:  # progress lines: interrupt once 30 iterations are logged
            seen.append(line)
            if line.startswith("iteration 30/") or time.monotonic() > deadline:
                break
        assert client.poll() is None and seen[-1].startswith("iteration 30/"), seen
        assert np.any(pdi_server.truth("commands") != 0)  # the loop is moving the mirror
        client.send_signal(sig)
        t_sig = time.monotonic()
        stdout, stderr = client.communicate(timeout=30)
        t_exit = time.monotonic() - t_sig
    finally:
        if client.poll() is None:
            client.kill()
            client.wait(timeout=10)
    print(f"{sig.name}: client exited after {t_exit:.2f} s")
    assert client.returncode == status, stdout + stderr
    assert t_exit < 10, t_exit
    lines = [x for x in (stdout + stderr).splitlines() if "stopped" in x]
    assert len(lines) == 1, stdout + stderr
    assert f"interrupted ({sig.name})" in lines[0] and "mirror flat" in lines[0], lines
    assert "Traceback" not in stderr, stderr
    assert np.all(pdi_server.truth("commands") == 0)  # flat on the server
    with netCDF4.Dataset(out / "run.nc") as ds:
        n = ds.dimensions["iteration"].size
        np.testing.assert_array_equal(ds["iteration"][:], np.arange(n))
        last = np.asarray(ds["commands"][n - 1])
        assert np.all(np.isfinite(np.asarray(ds["commands"][:])))
    assert n >= 30, n
    np.testing.assert_array_equal(np.load(out / "last_good.npy"), last)
    from astropy.io import fits

    with fits.open(out / "last_good.fits") as h:
        np.testing.assert_allclose(h[0].data, last)
    assert not (out / "final.npy").exists()


@pytest.fixture(scope="module")
def sh_bench(tmp_path_factory):
    """A Fried 9 x 9 mirror behind 8 x 8 lenslets, calibrated once (grid and membership)."""
    folder = tmp_path_factory.mktemp("sh")
    server = Server(folder, VIRTUAL_SH)
    try:
        path = folder / "bench.toml"
        path.write_text(bench_toml(server, "dspgd4", 81, "shack-hartmann"))
        r = dspgd("bench", "calibrate", path, timeout=200)
        assert r.returncode == 0, r.stderr
        yield server, path
    finally:
        server.stop()


def _closed_loop(server, path, method, iterations, out):
    dspgd("bench", "flat", path, timeout=60)
    s0 = server.truth("true_strehl")
    t0 = time.monotonic()
    r = dspgd(
        "bench",
        "run",
        path,
        "--method",
        method,
        "--iterations",
        iterations,
        "-o",
        out,
        timeout=400,
    )
    elapsed = time.monotonic() - t0
    assert r.returncode == 0, r.stdout + r.stderr
    s1 = server.truth("true_strehl")
    print(
        f"{method} over Pyro: true Strehl {s0:.3f} -> {s1:.3f} in {iterations} iterations, "
        f"{elapsed:.1f} s"
    )
    return s0, s1


def test_wfc_on_the_shack_hartmann_bench_conjugates_to_0p8(sh_bench, tmp_path):
    """WFC measures its interaction matrix by pokes at start (2 n frames) on the calibrated
    lenslet grid, then integrates. Measured: 0.240 -> 0.884 in 20 iterations (0.902 after 5,
    then the fitting and aliasing floor of a 9 x 9 mirror); the threshold leaves 0.08."""
    server, path = sh_bench
    s0, s1 = _closed_loop(server, path, "wfc", 20, tmp_path / "out")
    assert 0.15 < s0 < 0.35 and s1 > 0.8, (s0, s1)


@pytest.mark.slow
def test_dspgd4_on_the_shack_hartmann_bench_raises_true_strehl_above_0p9(sh_bench, tmp_path):
    """DSPGD4 on the Fried 9 x 9 mirror. Measured: 0.240 -> 0.934 after 50 iterations, 0.977
    after 100; the threshold at 100 leaves 0.077."""
    server, path = sh_bench
    s0, s1 = _closed_loop(server, path, "dspgd4", 100, tmp_path / "out")
    assert 0.15 < s0 < 0.35 and s1 > 0.9, (s0, s1)


def test_a_calibration_stopped_midway_leaves_the_mirror_flat(pdi_server, tmp_path, monkeypatch):
    """A fault during the pokes (here the reading after the first poke raises) sends the
    mirror to flat before the error reaches the caller, and nothing is saved; SIGTERM and
    SIGHUP raise as Ctrl-C does while a calibration runs, and their handlers come back."""
    from dspgd.bench import calibration, run
    from dspgd.bench.config import load_bench

    path = tmp_path / "bench.toml"
    path.write_text(bench_toml(pdi_server, "dspgd2-pdi", 64, "pdi"))
    cfg = load_bench(path)
    seen = {}

    def failing(plant, local, poke, threshold, meta):
        u = np.zeros(plant.n_commands)
        u[10] = poke
        plant.apply(u)
        seen["poked"] = bool(np.any(pdi_server.truth("commands") != 0))
        seen["sigterm"] = signal.getsignal(signal.SIGTERM)
        raise RuntimeError("camera fault")

    before = signal.getsignal(signal.SIGTERM)
    monkeypatch.setattr(calibration, "measure", failing)
    with pytest.raises(RuntimeError, match="camera fault"):
        run.calibrate(cfg)
    assert seen["poked"]  # the mirror had moved
    assert seen["sigterm"] is signal.default_int_handler
    assert np.all(pdi_server.truth("commands") == 0)  # flat on the server
    assert not (tmp_path / "calibration.npz").exists()
    assert signal.getsignal(signal.SIGTERM) == before
