"""A bench config that cannot hurt the mirror, and what the loop does on each fault: against
real device servers on 127.0.0.1 (the virtual bench, and python-microscope's own simulated
mirror and camera), each started by the test in its own session and stopped even on failure.

Every refusal is checked to come before anything moved: the virtual bench records every
pattern applied (``truth.applied()``), python-microscope's simulated mirror its current one."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("microscope")
pytest.importorskip("Pyro4")

from test_bench_pyro import ENV, VIRTUAL_PDI, Server, _free_port, bench_toml, dspgd  # noqa: E402


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    server = Server(tmp_path_factory.mktemp("faults"), VIRTUAL_PDI)
    yield server
    server.stop()


def _call(server: Server, method: str, *args):
    import Pyro4

    with Pyro4.Proxy(server.uri("truth")) as p:
        p._pyroTimeout = 10
        return getattr(p, method)(*args)


def _one_line(r: subprocess.CompletedProcess, status: int, *parts: str) -> str:
    assert r.returncode == status, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    for part in parts:
        assert part in lines[0], lines[0]
    return lines[0]


def _refused(server, tmp_path, text: str, *parts: str, command: str = "run") -> str:
    """``dspgd bench <command>`` on ``text``: exit 2, one line, nothing applied."""
    path = tmp_path / "bench.toml"
    path.write_text(text)
    _call(server, "reset_applied")
    args = ["bench", command, path] + (["-o", tmp_path / "out"] if command == "run" else [])
    line = _one_line(dspgd(*args, timeout=90), 2, *parts)
    assert _call(server, "applied")["count"] == 0  # the mirror never moved
    assert not (tmp_path / "out").exists()
    return line


def _spgd(server, extra: str = "") -> str:
    return bench_toml(server, "spgd", 64, "none", extra)


def _mirror(text: str, lines: str) -> str:
    return text.replace("[mirror]\n", "[mirror]\n" + lines + "\n", 1)


# ----------------------------------------------------------------------------- D1 units
def test_units_that_would_drive_the_mirror_end_to_end_are_refused(server, tmp_path):
    """``gain = 1e6`` device units per rad on a [0, 1] device: the range is 1e-6 rad wide,
    the SPGD test commands are +-0.1 rad, so every actuator would be clipped every frame. The
    bound is ``|gain| <= (hi - lo) / (2 tau) = 5``: exactly 5 passes this check (it then runs),
    5.01 is refused; a stroke below tau and a step wider than the range likewise."""
    refs = server.truth("references")
    text = _spgd(server).replace(f"gain = {refs['gain']}", "gain = 1e6")
    _refused(server, tmp_path, text, "[mirror] gain = 1000000.0", "need |gain| <= 5 ")
    _refused(server, tmp_path, text.replace("gain = 1e6", "gain = 5.01"), "gain = 5.01", "<= 5 ")
    ok = tmp_path / "ok.toml"
    ok.write_text(text.replace("gain = 1e6", "gain = 5.0"))
    r = dspgd("bench", "run", ok, "--iterations", 1, "-o", tmp_path / "ok", timeout=90)
    assert r.returncode == 0, r.stderr
    base = _spgd(server)
    _refused(
        server, tmp_path, _mirror(base, "stroke = 0.05"), "stroke = 0.05", "need stroke >= 0.1"
    )
    _refused(
        server, tmp_path, _mirror(base, "max_step = 10.0"), "max_step = 10.0", "need max_step < 10"
    )
    # a wide perturbation: gain 0.2 leaves 5 rad, +-3 rad needs 6
    tau = base.replace("[control]", "[control]\ngains = { tau = 3.0 }")
    tau = tau.replace(f"gain = {refs['gain']}", "gain = 0.2")
    _refused(server, tmp_path, tau, "gain = 0.2", "gains.tau = 3", "need |gain| <= 0.167")
    # the calibration's pokes obey the same rule
    pdi = bench_toml(server, "dspgd2-pdi", 64, "pdi", "[calibration]\npoke = 6.0")
    _refused(server, tmp_path, pdi, "[calibration] poke", command="calibrate")


# ----------------------------------------------------------------------------- D2 background
def test_a_background_of_the_wrong_shape_is_refused_before_anything_moves(server, tmp_path):
    np.save(tmp_path / "small.npy", np.zeros((100, 100), np.float32))
    np.save(tmp_path / "big.npy", np.zeros((200, 200), np.float32))
    np.save(tmp_path / "roi.npy", np.zeros((64, 64), np.float32))
    cam = "[camera]\nbackground = '{}'\n"
    text = _spgd(server).replace("[camera]\n", cam.format("small.npy"))
    _refused(server, tmp_path, text, "background", "a 100 x 100 array: need 256 x 256")
    roi = "[camera]\nroi = [96, 96, 64, 64]\n" + cam[9:]
    text = _spgd(server).replace("[camera]\n", roi.format("big.npy"))
    _refused(server, tmp_path, text, "a 200 x 200 array: need 256 x 256 or 64 x 64")
    path = tmp_path / "roi.toml"  # the ROI's own shape is used as it is
    path.write_text(_spgd(server).replace("[camera]\n", roi.format("roi.npy")))
    r = dspgd("bench", "run", path, "--iterations", 2, "-o", tmp_path / "roi", timeout=90)
    assert r.returncode == 0, r.stderr


def test_a_dark_frame_recorded_with_the_light_off_is_used(server, tmp_path):
    """The tutorial's step: block the light, average frames into ``dark.npy``, name it as
    ``[camera] background``. Dark frames of the virtual bench are 0, so the run's metric is
    the metric of the raw frames."""
    from dspgd.bench.devices import MicroscopeCamera, connect, release

    _call(server, "set_light", False)
    try:
        client = connect(server.uri("camera"), "camera", data=True)
        cam = MicroscopeCamera(client, "camera")
        dark = np.mean([cam.grab()[0] for _ in range(4)], axis=0)
        cam.close()
        release(client)
    finally:
        _call(server, "set_light", True)
    assert dark.shape == (256, 256) and np.all(dark == 0)
    np.save(tmp_path / "dark.npy", dark)
    path = tmp_path / "bench.toml"
    path.write_text(_spgd(server).replace("[camera]\n", "[camera]\nbackground = 'dark.npy'\n"))
    r = dspgd("bench", "run", path, "--iterations", 2, "-o", tmp_path / "out", timeout=90)
    assert r.returncode == 0, r.stderr


# ----------------------------------------------------------------------------- D3 no light
def _start_run(path: Path, out: Path, *extra) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "dspgd", "bench", "run", str(path), "-o", str(out)]
        + ["--iterations", "100000", *map(str, extra)],
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for(client: subprocess.Popen, prefix: str, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    seen = []
    for line in client.stdout:
        seen.append(line)
        if line.startswith(prefix) or time.monotonic() > deadline:
            break
    assert client.poll() is None and seen and seen[-1].startswith(prefix), seen


def _finish(client: subprocess.Popen, timeout: float = 60) -> tuple[str, str]:
    try:
        return client.communicate(timeout=timeout)
    finally:
        if client.poll() is None:
            client.kill()
            client.wait(timeout=10)


def test_no_light_aborts_to_flat_at_the_first_non_finite_metric(server, tmp_path):
    """The source goes off mid-run: the next frame's Strehl is 0 / 0. The loop stops on that
    frame with one line, the mirror goes flat, nothing non-finite is logged or saved, and
    ``--resume`` on the log continues once the light is back."""
    import netCDF4

    path = tmp_path / "bench.toml"
    path.write_text(_spgd(server))
    out = tmp_path / "out"
    client = _start_run(path, out)
    try:
        _wait_for(client, "iteration 20/")
        _call(server, "set_light", False)
        stdout, stderr = _finish(client)
    finally:
        _call(server, "set_light", True)
    assert client.returncode == 1, stdout + stderr
    lines = [x for x in (stdout + stderr).splitlines() if "stopped" in x]
    assert len(lines) == 1 and "metric strehl = nan" in lines[0] and "mirror flat" in lines[0]
    assert "Traceback" not in stderr, stderr
    assert np.all(server.truth("commands") == 0)  # flat on the server
    with netCDF4.Dataset(out / "run.nc") as ds:
        n = ds.dimensions["iteration"].size
        u = np.asarray(ds["commands"][:])
        assert np.all(np.isfinite(u)) and np.all(np.isfinite(ds["metric"][:]))
    assert n >= 20
    np.testing.assert_array_equal(np.load(out / "last_good.npy"), u[-1])
    r = dspgd("bench", "run", path, "--iterations", n + 3, "-o", out, "--resume", timeout=90)
    assert r.returncode == 0, r.stdout + r.stderr
    with netCDF4.Dataset(out / "run.nc") as ds:
        assert ds.dimensions["iteration"].size == n + 3


# ----------------------------------------------------------------------------- D5, D6
def test_an_unknown_method_is_one_line_listing_the_allowed(server, tmp_path):
    path = tmp_path / "bench.toml"
    path.write_text(_spgd(server))
    _call(server, "reset_applied")
    r = dspgd("bench", "run", path, "--method", "nope", "-o", tmp_path / "out", timeout=60)
    _one_line(r, 2, "--method 'nope'", "allowed on a bench: spgd, dspgd2-pdi", "wfc")
    assert _call(server, "applied")["count"] == 0


def test_a_uri_naming_a_device_of_another_kind_is_one_line(server, tmp_path):
    base = _spgd(server)
    mirror, camera = server.uri("mirror"), server.uri("camera")
    swapped = base.replace(f'mirror = "{mirror}"', f'mirror = "{camera}"')
    _refused(server, tmp_path, swapped, f"mirror {camera}: is a camera, not a deformable mirror")
    swapped = base.replace(f'camera = "{camera}"', f'camera = "{mirror}"')
    _refused(server, tmp_path, swapped, f"camera {mirror}: is a deformable mirror, not a camera")


# ----------------------------------------------------------------------------- range, D8, D9
def test_the_loop_stays_in_range_and_resume_carries_the_clipped_count(server, tmp_path):
    """A +-0.3 rad range (device [0.47, 0.53]) against a 1.2 rad RMS screen: actuators are
    clipped, yet no pattern sent leaves [0.47, 0.53] (the server's own record of every value
    it received). ``--resume`` goes on counting the clipped commands from the log's count."""
    import netCDF4

    path = tmp_path / "bench.toml"
    path.write_text(_mirror(_spgd(server), "range = [0.47, 0.53]"))
    out = tmp_path / "out"
    _call(server, "reset_applied")
    r = dspgd("bench", "run", path, "--iterations", 10, "-o", out, timeout=90)
    assert r.returncode == 0, r.stderr
    a = _call(server, "applied")
    assert a["count"] >= 21 and 0.47 <= a["min"] and a["max"] <= 0.53, a
    with netCDF4.Dataset(out / "run.nc") as ds:
        c10 = int(ds["clipped"][9])
    assert c10 > 0
    r = dspgd("bench", "run", path, "--iterations", 15, "-o", out, "--resume", timeout=90)
    assert r.returncode == 0, r.stderr
    with netCDF4.Dataset(out / "run.nc") as ds:
        clipped = np.asarray(ds["clipped"][:])
    assert clipped.size == 15 and np.all(np.diff(clipped) >= 0) and clipped[10] >= c10
    assert f"{clipped[-1]} clipped" in r.stdout
    a = _call(server, "applied")
    assert 0.47 <= a["min"] and a["max"] <= 0.53, a


def test_a_dry_run_keeps_the_mirror_flat_and_saves_no_commands(server, tmp_path):
    path = tmp_path / "bench.toml"
    path.write_text(_spgd(server, "[safety]\ncheck_frozen = false"))
    out = tmp_path / "dry"
    _call(server, "reset_applied")
    r = dspgd("bench", "run", path, "--iterations", 5, "--dry-run", "-o", out, timeout=90)
    assert r.returncode == 0, r.stderr
    a = _call(server, "applied")
    assert a["count"] == 10 and a["min"] == a["max"] == server.truth("references")["offset"]
    assert (out / "run.nc").is_file()
    assert not list(out.glob("final.*")) and not list(out.glob("last_good.*"))


# ----------------------------------------------------------------------------- D4, D7
SIMULATED = """
from microscope.device_server import device
from microscope.simulators import SimulatedCamera, SimulatedDeformableMirror


def devices():
    if "{kind}" == "mirror":
        return {{"mirror": SimulatedDeformableMirror(64)}}
    camera = SimulatedCamera(sensor_shape=(64, 48))
    camera.set_exposure_time({exposure})
    return {{"camera": camera}}


DEVICES = [device(devices, "127.0.0.1", {port})]
"""


class SimulatedServer:
    """python-microscope's device server with one of its simulated devices, in a subprocess
    of its own session (``kind``: ``"mirror"`` or ``"camera"``)."""

    def __init__(self, folder: Path, kind: str, exposure: float = 0.002) -> None:
        self.kind, self.port = kind, _free_port()
        config = folder / f"{kind}_{self.port}.py"
        config.write_text(SIMULATED.format(kind=kind, exposure=exposure, port=self.port))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "microscope.device_server", str(config)],
            env=ENV,
            cwd=folder,
            start_new_session=True,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        deadline = time.monotonic() + 90
        while True:
            try:
                self.call("get_is_enabled")
                return
            except Exception:
                if time.monotonic() > deadline or self.proc.poll() is not None:
                    self.stop()
                    raise RuntimeError(f"simulated {kind} did not start") from None
                time.sleep(0.3)

    @property
    def uri(self) -> str:
        return f"PYRO:{self.kind}@127.0.0.1:{self.port}"

    def call(self, method: str, *args):
        import microscope.clients  # noqa: F401 - pickle serializer
        import Pyro4

        with Pyro4.Proxy(self.uri) as p:
            p._pyroTimeout = 5
            return getattr(p, method)(*args)

    def signal(self, sig: int) -> None:
        os.killpg(self.proc.pid, sig)

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGCONT)
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=10)


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    folder = tmp_path_factory.mktemp("simulated")
    servers = []
    try:
        servers.append(SimulatedServer(folder, "mirror"))
        servers.append(SimulatedServer(folder, "camera"))
        yield servers
    finally:
        for s in servers:
            s.stop()


def _simulated_toml(mirror: SimulatedServer, camera: SimulatedServer, timeout: float) -> str:
    return f"""
[devices]
mirror = "{mirror.uri}"
camera = "{camera.uri}"
frame_timeout = {timeout}
[mirror]
n_commands = 64
gain = 0.1
offset = 0.5
[safety]
check_frozen = false
"""


def test_an_exposure_longer_than_the_frame_timeout_is_refused(simulated, tmp_path):
    """python-microscope's simulated camera sleeps its exposure before each frame: 1.5 s
    against ``frame_timeout = 1`` would time out on the first frame, after the mirror moved."""
    mirror, camera = simulated
    mirror.call("apply_pattern", np.full(64, 0.25))
    camera.call("set_exposure_time", 1.5)
    try:
        path = tmp_path / "bench.toml"
        path.write_text(_simulated_toml(mirror, camera, 1.0))
        r = dspgd("bench", "run", path, "-o", tmp_path / "out", timeout=60)
        _one_line(r, 2, "frame_timeout = 1.0", "takes 1.5 s per frame", "need frame_timeout >= 3")
    finally:
        camera.call("set_exposure_time", 0.002)
    np.testing.assert_array_equal(mirror.call("get_current_pattern"), 0.25)  # never moved
    assert not (tmp_path / "out").exists()
    r = dspgd("bench", "run", path, "--iterations", 2, "-o", tmp_path / "ok", timeout=60)
    assert r.returncode == 0, r.stderr  # the frame shape (48 x 64) is the camera's own


def test_a_frozen_camera_is_reported_once_without_a_second_wait(simulated, tmp_path):
    """The camera's server stops (SIGSTOP) mid-run: its next call times out after
    ``frame_timeout``; the loop then sends the mirror (another server) to flat and exits at
    once, without calling the frozen camera again (which would wait ``frame_timeout`` more)."""
    mirror, camera = simulated
    timeout = 3.0
    path = tmp_path / "bench.toml"
    path.write_text(_simulated_toml(mirror, camera, timeout))
    client = _start_run(path, tmp_path / "out")
    stopped = False
    try:
        _wait_for(client, "iteration 20/")
        camera.signal(signal.SIGSTOP)
        stopped = True
        t0 = time.monotonic()
        stdout, stderr = _finish(client)
        elapsed = time.monotonic() - t0
    finally:
        if stopped:
            camera.signal(signal.SIGCONT)
    print(f"frozen camera: client exited {elapsed:.2f} s after the freeze")
    assert client.returncode == 1, stdout + stderr
    lines = [x for x in (stdout + stderr).splitlines() if "stopped" in x]
    assert len(lines) == 1 and f"lost device camera {camera.uri}" in lines[0], lines
    assert "mirror flat" in lines[0]
    np.testing.assert_array_equal(mirror.call("get_current_pattern"), 0.5)
    assert timeout - 0.5 < elapsed < 2 * timeout - 0.5, elapsed
