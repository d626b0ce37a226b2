"""Nothing silently wrong (engine side): verified parts and chunks (fault
injection), names that cannot leave the output folder, locks against a second writer (two
real processes), resume keys, pool workers that die with their parent, broken pipes, a port
that does not speak Dask, and one line with exit status 2 for every input error."""

from __future__ import annotations

import importlib.util
import json
import os
import random
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

import dspgd.study.experiment as runner
from dspgd.cli.main import main
from dspgd.config.io import parse_config
from dspgd.config.sweep import parse_sweep
from dspgd.study.experiment import run_experiment
from dspgd.study.netcdf_store import open_results
from dspgd.study.sweep import run_sweep
from dspgd.study.zarr_store import open_store

#: Sweep stores are Zarr 3, which needs Python >= 3.11 (the [sweep] extra has no zarr on 3.10).
needs_zarr = pytest.mark.skipif(
    importlib.util.find_spec("zarr") is None, reason="sweeps need zarr 3 (Python >= 3.11)"
)

SRC = str(Path(__file__).parents[1] / "src")

TINY_RUN = """
[experiment]
name = "tiny"
title = "a tiny experiment"
methods = ["spgd", "dspgd2-pdi"]
realizations = 2
iterations = 3
[pupil]
n_pix = 32
[mirror]
n_actuators = 4
[[configuration]]
label = "quiet"
[[configuration]]
label = "noisy"
set = { "noise.metric" = 0.1 }
"""

TINY_SWEEP = """
[experiment]
name = "tiny"
methods = ["spgd"]
iterations = 3
[pupil]
n_pix = 32
[sweep]
realizations = 4
chunk = 2
[sweep.axes]
"mirror.n_actuators" = [4, 8]
"""

RESULTS = [*runner.QUANTITIES, "frames", "fitting_limit", "final_wrapped_rms", "residual"]


def _env() -> dict:
    return os.environ | {"PYTHONPATH": SRC, "DSPGD_FFT_WORKERS": "1"}


def _cli(*args, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dspgd", *map(str, args)], env=_env(),
                          capture_output=True, text=True, timeout=300, **kw)  # fmt: skip


def _one_line_error(capsys, *needles) -> str:
    err = capsys.readouterr().err
    assert err.startswith("dspgd: error: ") and err.count("\n") == 1, err
    for n in needles:
        assert n in err, err
    return err


def _flip(path: Path, rng: random.Random) -> None:
    data = bytearray(path.read_bytes())
    for _ in range(8):
        i = rng.randrange(len(data) // 4, len(data))
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


def _fault(path: Path, kind: str, rng: random.Random) -> None:
    if kind == "flip":
        _flip(path, rng)
    elif kind == "truncate":
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    else:
        path.unlink()


# --- integrity: parts -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def clean_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("clean")
    return run_experiment(parse_config(TINY_RUN), out), out


@pytest.mark.parametrize("kind", ["flip", "truncate", "delete"])
def test_bad_part_is_detected_and_recomputed(clean_run, tmp_path, kind, monkeypatch):
    clean, _ = clean_run
    cfg = parse_config(TINY_RUN)
    run_experiment(cfg, tmp_path)
    rng = random.Random(kind)
    parts = sorted((tmp_path / "tiny.parts").glob("*.nc"))
    assert len(parts) == 4 and all(p.with_name(p.name + ".sha256").is_file() for p in parts)
    victim = rng.choice(parts)
    _fault(victim, kind, rng)
    calls, logs = [], []
    real = runner.run_point
    monkeypatch.setattr(runner, "run_point", lambda *a, **k: calls.append(a[0]) or real(*a, **k))
    again = run_experiment(cfg, tmp_path, log=logs.append)
    assert len(calls) == 1 and victim.name.startswith(calls[0])  # only the bad part
    if kind != "delete":
        assert any(victim.name in m and "recomputing" in m for m in logs), logs
    for q in RESULTS:
        np.testing.assert_array_equal(again[q].values, clean[q].values, err_msg=q)


def test_results_file_has_checksums_units_and_cf(clean_run):
    from dspgd.quantities import TABLE
    from dspgd.study.netcdf_store import verify_netcdf

    clean, out = clean_run
    ds = open_results(out / "tiny.nc")
    assert ds.attrs["Conventions"] == "CF-1.10"
    assert ds["strehl"].dims[0] == "method_name"  # ds.sel(method_name=...) works
    assert ds.sel(method_name="spgd")["strehl"].shape == (2, 2, 4)
    for q in TABLE:
        assert ds[q.name].attrs["units"] == q.units and ds[q.name].attrs["long_name"], q.name
    assert verify_netcdf(out / "tiny.nc") is None
    with xr.open_dataset(out / "tiny.nc") as raw:
        assert raw["strehl"].encoding["fletcher32"]


def test_old_results_with_method_dim_are_read(tmp_path, clean_run):
    clean, _ = clean_run
    old = clean.rename({"method_name": "method"})
    old.to_netcdf(tmp_path / "old.nc")
    ds = open_results(tmp_path / "old.nc")
    assert "method_name" in ds.dims and "method" not in ds.dims


# --- integrity: sweep chunks ------------------------------------------------------------------


@pytest.fixture(scope="module")
def clean_sweep(tmp_path_factory):
    path = tmp_path_factory.mktemp("sweep") / "s.zarr"
    assert run_sweep(parse_sweep(TINY_SWEEP), path, scheduler="none").complete
    return open_store(path).load()


def _chunk_files(store: Path) -> list[Path]:
    """Data chunk files of the per-iteration quantities (one per task)."""
    return sorted(p for p in (store / "strehl" / "c").rglob("*") if p.is_file())


@needs_zarr
@pytest.mark.parametrize("kind", ["flip", "truncate", "delete"])
def test_bad_chunk_is_detected_verified_and_recomputed(clean_sweep, tmp_path, kind, capsys):
    s = parse_sweep(TINY_SWEEP)
    path = tmp_path / "s.zarr"
    assert run_sweep(s, path, scheduler="none").complete
    rng = random.Random(kind)
    files = _chunk_files(path)
    assert len(files) == 4
    _fault(rng.choice(files), kind, rng)
    assert main(["show", str(path), "--verify"]) == 1
    cap = capsys.readouterr()
    assert "1 bad" in cap.out and cap.err.count("dspgd: bad: task") == 1
    assert main(["show", str(path)]) == 0  # no traceback, the bad task not trusted
    out = capsys.readouterr().out
    assert "complete: 3 / 4 tasks" in out and "not trusted" in out
    logs = []
    again = run_sweep(s, path, scheduler="none", log=logs.append)
    assert len(again.written) == 1 and any("recomputing" in m for m in logs)
    assert main(["show", str(path), "--verify"]) == 0
    keep = [q for q in clean_sweep.data_vars]
    xr.testing.assert_identical(
        open_store(path).load()[keep].drop_attrs(), clean_sweep[keep].drop_attrs()
    )


@needs_zarr
def test_bad_zarr_metadata_is_one_line(tmp_path, capsys):
    path = tmp_path / "s.zarr"
    assert run_sweep(parse_sweep(TINY_SWEEP), path, scheduler="none").complete
    (path / "zarr.json").write_text("{not json")
    assert main(["show", str(path)]) == 2
    _one_line_error(capsys, "unreadable Zarr metadata")


# --- names and paths --------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["../../escaped", "/tmp/abs", "", ".hidden", "a\x00b", "a/b"])
def test_unsafe_names_are_refused(tmp_path, capsys, name):
    cfg = tmp_path / "c.toml"
    cfg.write_text(TINY_RUN.replace('name = "tiny"', f"name = {json.dumps(name)}"))
    out = tmp_path / "a" / "b"
    before = set(tmp_path.rglob("*"))
    assert main(["run", str(cfg), "-o", str(out), "-q"]) == 2
    _one_line_error(capsys, "experiment.name")
    assert set(tmp_path.rglob("*")) == before  # nothing written anywhere


# --- resume keys ------------------------------------------------------------------------------


@needs_zarr
def test_cosmetic_changes_and_a_new_method_recompute_nothing_done(tmp_path, monkeypatch):
    run_experiment(parse_config(TINY_RUN), tmp_path)
    calls = []
    real = runner.run_point
    monkeypatch.setattr(runner, "run_point", lambda *a, **k: calls.append(a[0]) or real(*a, **k))
    methods = 'methods = ["dspgd2-pdi", "spgd", "dspgd2-sh"]\npanels = "single"'
    edited = TINY_RUN.replace("a tiny experiment", "another title").replace(
        'methods = ["spgd", "dspgd2-pdi"]', methods
    )
    ds = run_experiment(parse_config(edited), tmp_path)
    assert calls == ["dspgd2-sh", "dspgd2-sh"]  # the new method's two points only
    assert list(ds["method_name"].values) == ["dspgd2-pdi", "spgd", "dspgd2-sh"]
    calls.clear()
    run_experiment(parse_config(edited.replace("iterations = 3", "iterations = 4")), tmp_path)
    assert len(calls) == 6  # a change of the numbers recomputes


# --- concurrency ------------------------------------------------------------------------------


def _holder(lock: Path) -> subprocess.Popen:
    code = ("import sys, time; from dspgd.study.lock import StoreLock; "
            f"l = StoreLock({str(lock)!r}, 'x'); l.acquire(); print('held', flush=True); "
            "time.sleep(60)")  # fmt: skip
    p = subprocess.Popen([sys.executable, "-c", code], env=_env(), stdout=subprocess.PIPE,
                         text=True)  # fmt: skip
    assert p.stdout.readline().strip() == "held"
    return p


@needs_zarr
def test_second_writer_is_refused_while_the_first_holds_the_store(tmp_path, capsys):
    cfg = tmp_path / "s.toml"
    cfg.write_text(TINY_SWEEP)
    store = tmp_path / "s.zarr"
    holder = _holder(tmp_path / "s.zarr.lock")  # another process writes this store
    try:
        assert main(["sweep", str(cfg), "-o", str(store), "--scheduler", "none", "-q"]) == 2
        _one_line_error(capsys, f"in use by PID {holder.pid}", "s.zarr.lock")
        assert not store.exists()
        run = tmp_path / "r.toml"
        run.write_text(TINY_RUN)
        (tmp_path / "out").mkdir()
        holder2 = _holder(tmp_path / "out" / "tiny.lock")
        try:
            assert main(["run", str(run), "-o", str(tmp_path / "out"), "-q"]) == 2
            _one_line_error(capsys, f"in use by PID {holder2.pid}")
        finally:
            holder2.kill()
            holder2.wait()
    finally:
        holder.kill()
        holder.wait()
    # the holder is gone (SIGKILL: its lock stays): a stale lock is taken over
    assert (tmp_path / "s.zarr.lock").exists()
    assert main(["sweep", str(cfg), "-o", str(store), "--scheduler", "none", "-q"]) == 0
    assert not (tmp_path / "s.zarr.lock").exists() and open_store(store)["done"].values.all()


@needs_zarr
@pytest.mark.slow
def test_two_sweeps_creating_one_new_store_at_once(tmp_path):
    """Two sweeps start on the same new store at the same moment (a barrier): one creates
    and fills it, the other is refused in one line naming the lock (or, when it comes after,
    finds the store complete); never a crash or a broken store (main before #15: both
    crashed and could leave a half-made store)."""
    from dspgd.errors import ConfigError
    from dspgd.study.zarr_store import verify

    path = tmp_path / "s.zarr"
    barrier = threading.Barrier(2)
    outcomes: list = [None, None]

    def sweep(i: int) -> None:
        barrier.wait()
        try:
            outcomes[i] = run_sweep(parse_sweep(TINY_SWEEP), path, scheduler="none")
        except ConfigError as err:
            outcomes[i] = err

    threads = [threading.Thread(target=sweep, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=240)
    runs = [o for o in outcomes if not isinstance(o, ConfigError)]
    refused = [str(o) for o in outcomes if isinstance(o, ConfigError)]
    assert len(runs) >= 1 and all(r is not None and r.complete for r in runs), outcomes
    assert sum(len(r.written) for r in runs) == 4  # every task computed exactly once
    assert all("in use by PID" in m and "s.zarr.lock" in m and "\n" not in m for m in refused)
    assert verify(path) == (4, [])  # complete, every task verified
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.zarr"]  # no lock, no temporary


@needs_zarr
def test_lock_is_exclusive_between_real_processes(tmp_path):
    """Two processes race for one lock many times: never both hold it."""
    lock = tmp_path / "x.lock"
    code = ("import sys; from dspgd.study.lock import StoreLock\n"
            "from dspgd.config.schema import ConfigError\n"
            "got = 0\nfor i in range(40):\n"
            f"    l = StoreLock({str(lock)!r}, 'x')\n"
            "    try:\n        l.acquire()\n    except ConfigError:\n        continue\n"
            f"    open({str(tmp_path)!r} + '/log', 'a').write('in\\n')\n"
            f"    open({str(tmp_path)!r} + '/log', 'a').write('out\\n')\n"
            "    got += 1\n    l.release()\nprint(got)\n")  # fmt: skip
    procs = [subprocess.Popen([sys.executable, "-c", code], env=_env(), stdout=subprocess.PIPE,
                              text=True) for _ in range(2)]  # fmt: skip
    got = [int(p.communicate(timeout=120)[0]) for p in procs]
    lines = (tmp_path / "log").read_text().split()
    assert sum(got) == len(lines) // 2 and sum(got) > 0
    assert lines == ["in", "out"] * (len(lines) // 2)  # never two holders at once


# --- processes, pipes, schedulers -------------------------------------------------------------

SLOW_RUN = TINY_RUN.replace("iterations = 3", "iterations = 400")


def _children(pid: int) -> list[int]:
    import psutil

    try:
        return [c.pid for c in psutil.Process(pid).children(recursive=True)]
    except psutil.NoSuchProcess:
        return []


@pytest.mark.slow
def test_pool_workers_die_with_a_killed_parent(tmp_path):
    import psutil

    cfg = tmp_path / "slow.toml"
    cfg.write_text(SLOW_RUN)
    p = subprocess.Popen([sys.executable, "-m", "dspgd", "run", str(cfg), "-o", str(tmp_path),
                          "-j", "2", "-q"], env=_env())  # fmt: skip
    deadline = time.monotonic() + 120
    kids = []
    while time.monotonic() < deadline and len(kids) < 3:  # 2 workers + resource tracker
        time.sleep(0.5)
        kids = _children(p.pid)
    assert len(kids) >= 2, kids
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    deadline = time.monotonic() + 30
    alive = kids
    while alive and time.monotonic() < deadline:
        time.sleep(0.5)
        alive = [k for k in alive if psutil.pid_exists(k) and
                 psutil.Process(k).status() != psutil.STATUS_ZOMBIE]  # fmt: skip
    assert not alive, f"still running after their parent was killed: {alive}"


def test_ctrl_c_keeps_finished_points_and_names_the_lost(tmp_path, capsys, monkeypatch):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY_RUN)
    real = runner.run_point
    calls = []

    def interrupted_second(*a, **k):
        calls.append(a[0])
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(runner, "run_point", interrupted_second)
    assert main(["run", str(cfg), "-o", str(tmp_path / "o"), "-q"]) == 130
    err = capsys.readouterr().err
    assert "1 curves finished this run" in err and "lost (in flight): spgd [noisy]" in err
    assert len(list((tmp_path / "o" / "tiny.parts").glob("*.nc"))) == 1
    assert not (tmp_path / "o" / "tiny.lock").exists()


def test_broken_pipe_does_not_stop_the_run(tmp_path):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY_RUN)
    p = subprocess.Popen([sys.executable, "-m", "dspgd", "run", str(cfg), "-o", str(tmp_path)],
                         env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)  # fmt: skip
    p.stdout.readline()  # like `| head -1`
    p.stdout.close()
    err = p.stderr.read().decode()
    assert p.wait(timeout=300) == 0, err
    assert "Traceback" not in err and "results are written" in err
    assert open_results(tmp_path / "tiny.nc").sizes["method_name"] == 2


@needs_zarr
def test_a_port_that_does_not_speak_dask_is_refused_in_time(tmp_path, capsys):
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    held = []
    stop = threading.Event()

    def accept() -> None:  # accepts and never answers
        server.settimeout(0.2)
        while not stop.is_set():
            try:
                held.append(server.accept()[0])
            except TimeoutError:
                continue

    t = threading.Thread(target=accept, daemon=True)
    t.start()
    cfg = tmp_path / "s.toml"
    cfg.write_text(TINY_SWEEP)
    try:
        t0 = time.monotonic()
        code = main(["sweep", str(cfg), "-o", str(tmp_path / "s.zarr"), "--scheduler",
                     f"tcp://127.0.0.1:{port}", "--connect-timeout", "2", "-q"])  # fmt: skip
        waited = time.monotonic() - t0
    finally:
        stop.set()
        t.join()
        for c in held:
            c.close()
        server.close()
    assert code == 2
    _one_line_error(capsys, f"tcp://127.0.0.1:{port}", "cannot reach the Dask scheduler")
    assert waited < 60  # bounded: not the 150 s hang of the report


LOST_SWEEP = """
[experiment]
name = "lost"
methods = ["spgd"]
iterations = 20
[pupil]
n_pix = 16
[mirror]
n_actuators = 4
[sweep]
realizations = 4
chunk = 1
"""


def _done_flags(store: Path) -> int:
    """``done`` flags written (a chunk file each: the flags' fill value is False)."""
    d = store / "done" / "c"
    return sum(1 for p in d.rglob("*") if p.is_file()) if d.is_dir() else 0


@needs_zarr
@pytest.mark.slow
def test_a_lost_scheduler_is_one_line_and_a_rerun_resumes(tmp_path):
    """A real ``dask scheduler`` and ``dask worker`` on 127.0.0.1; the scheduler SIGKILLed
    while ``dspgd sweep --scheduler ADDRESS`` runs: one line naming the address and what was
    kept, exit 1, within a bound; a rerun in this process completes the store, equal to a
    clean run."""
    env = _env() | {"MALLOC_TRIM_THRESHOLD_": "134217728", "MALLOC_MMAP_THRESHOLD_": "33554432"}
    cfg = tmp_path / "lost.toml"
    cfg.write_text(LOST_SWEEP)
    info = tmp_path / "scheduler.json"
    dask = [sys.executable, "-m"]
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "env": env}
    sched = subprocess.Popen([*dask, "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                              "--port", "0", "--no-dashboard", "--scheduler-file", str(info)],
                             **quiet)  # fmt: skip
    procs = [sched]
    store = tmp_path / "s.zarr"
    try:
        deadline = time.monotonic() + 120
        while not (info.is_file() and info.read_text()) and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(0.2)  # the file is written whole: re-read it
        address = json.loads(info.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        procs.append(subprocess.Popen([*dask, "distributed.cli.dask_worker", address,
                                       "--nthreads", "1", "--no-nanny", "--no-dashboard"],
                                      **quiet))  # fmt: skip
        argv = ["sweep", str(cfg), "-o", str(store), "--scheduler", address, "-q"]
        pipes = {"stdout": subprocess.PIPE, "stderr": subprocess.PIPE, "text": True}
        sweep = subprocess.Popen([sys.executable, "-m", "dspgd", *argv], env=env, **pipes)
        procs.append(sweep)
        while _done_flags(store) < 1 and sweep.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert sweep.poll() is None and _done_flags(store) == 1, sweep.poll()
        sched.kill()  # mid-sweep: one task written, three to go
        sched.wait()
        t0 = time.monotonic()
        _, err = sweep.communicate(timeout=60)  # bounded: no hang on the lost scheduler
        waited = time.monotonic() - t0
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    assert sweep.returncode == 1 and waited < 60, (sweep.returncode, err)
    assert err.count("\n") == 1 and err.startswith("dspgd: error: lost the Dask scheduler at "), err
    kept = re.search(rf"; (\d+) tasks written this run and 0 earlier are kept in '{store}', "
                     r"(\d+) not done; run the same command again to resume", err)  # fmt: skip
    assert address in err and kept and "Traceback" not in err, err
    written, missing = int(kept[1]), int(kept[2])  # results may arrive while it is killed
    assert written >= 1 and missing >= 1 and written + missing == 4, err
    assert not store.with_name("s.zarr.lock").exists()  # released on the way out
    logs = []
    again = run_sweep(parse_sweep(LOST_SWEEP), store, scheduler="none", log=logs.append)
    assert again.skipped == written and len(again.written) == missing and again.complete, logs
    clean = tmp_path / "clean.zarr"
    assert run_sweep(parse_sweep(LOST_SWEEP), clean, scheduler="none").complete
    keep = [*runner.QUANTITIES, "frames", "fitting_limit", "done", "checksum"]
    xr.testing.assert_identical(
        open_store(store).load()[keep].drop_attrs(), open_store(clean).load()[keep].drop_attrs()
    )


# --- disk full, file size limit, read-only folder -----------------------------------------------


def _half_done(clean_out: Path, out: Path) -> list[str]:
    """``out`` holding the two finished spgd parts of a clean run (the first two points):
    the next point, dspgd2-pdi [quiet], is the one whose write fails."""
    (out / "tiny.parts").mkdir(parents=True)
    kept = []
    for p in sorted((clean_out / "tiny.parts").glob("spgd-*")):
        (out / "tiny.parts" / p.name).write_bytes(p.read_bytes())
        kept.append(p.name)
    assert len(kept) == 4  # two parts and their checksums
    return kept


def _resumes_to_clean(cfg: Path, out: Path, clean, capsys) -> None:
    """A rerun with room resumes the kept parts (computes only the two others) and its
    results equal a clean run's."""
    from dspgd.study.netcdf_store import NetCDFStore

    assert NetCDFStore(out, "tiny").verify() == []  # the kept parts are intact
    assert not list(out.rglob("*.tmp")) and not (out / "tiny.nc").exists()
    assert main(["run", str(cfg), "-o", str(out), "--no-progress"]) == 0
    log = capsys.readouterr().out
    assert log.count("done earlier") == 2 and "spgd [quiet] done earlier" in log, log
    again = open_results(out / "tiny.nc")
    for q in RESULTS:
        np.testing.assert_array_equal(again[q].values, clean[q].values, err_msg=q)


def _mount_tmpfs(where: Path, options: str) -> None:
    where.mkdir()
    try:
        subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(where)],
                       check=True, capture_output=True, timeout=30)  # fmt: skip
    except (OSError, subprocess.SubprocessError) as err:
        pytest.skip(f"cannot mount a tmpfs here (needs root / CAP_SYS_ADMIN): {err}")


@pytest.mark.slow
def test_a_full_disk_is_one_line_keeps_the_parts_and_a_rerun_resumes(clean_run, tmp_path, capsys):
    """A genuinely full file system (a 1 MiB tmpfs): the write of the third part fails in the
    real netCDF/HDF5 library; exit 2, one line naming that part and what is kept. A read-only
    one is refused before anything runs."""
    clean, clean_out = clean_run
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY_RUN)
    disk = tmp_path / "disk"
    _mount_tmpfs(disk, "size=1m")
    try:
        out = disk / "out"
        _half_done(clean_out, out)
        filler = disk / "filler"
        filler.write_bytes(b"\0" * (os.statvfs(disk).f_bavail * os.statvfs(disk).f_frsize))
        assert os.statvfs(disk).f_bavail == 0
        assert main(["run", str(cfg), "-o", str(out), "-q"]) == 2  # not even the lock fits
        _one_line_error(capsys, f"cannot write '{out / 'tiny.lock'}' (disk full)", "nothing was")
        with open(filler, "r+b") as f:  # room for the lock, not for a part (~56 kB)
            f.truncate(filler.stat().st_size - 8192)
        assert main(["run", str(cfg), "-o", str(out), "-q"]) == 2
        err = _one_line_error(capsys, "finished points are kept in")
        assert re.search(r"\(disk full: \d+ bytes free\)", err), err
        assert f"cannot write '{out / 'tiny.parts'}/dspgd2-pdi-" in err, err
        assert not (out / "tiny.lock").exists()
        filler.unlink()
        _resumes_to_clean(cfg, out, clean, capsys)
        ro = tmp_path / "ro"
        _mount_tmpfs(ro, "ro,size=64k")
        try:
            assert main(["run", str(cfg), "-o", str(ro / "out"), "-q"]) == 2
            _one_line_error(capsys, f"-o '{ro / 'out'}': cannot write there", "nothing was run")
        finally:
            subprocess.run(["umount", "-l", str(ro)], check=False, timeout=30)
    finally:  # lazy: HDF5 keeps the failed temporary file open (deleted) in this process
        subprocess.run(["umount", "-l", str(disk)], check=False, timeout=30)


def _file_size_limit(limit: int) -> Callable[[], None]:
    def apply() -> None:  # in the child, before exec: writes past ``limit`` fail with EFBIG
        import resource

        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return apply


@pytest.mark.slow
def test_a_file_size_limit_is_one_line_keeps_the_parts_and_a_rerun_resumes(
    clean_run, tmp_path, capsys
):
    """Portable (no mount): ``dspgd run`` in a child whose files may not grow past 20 kB
    (``RLIMIT_FSIZE``, SIGXFSZ ignored; a part is ~56 kB), so the real HDF5 write fails with
    EFBIG: exit 2, one line naming the part and what is kept; a rerun resumes."""
    clean, clean_out = clean_run
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY_RUN)
    out = tmp_path / "out"
    _half_done(clean_out, out)
    r = subprocess.run([sys.executable, "-m", "dspgd", "run", str(cfg), "-o", str(out), "-q"],
                       env=_env(), capture_output=True, text=True, timeout=300,
                       preexec_fn=_file_size_limit(20_000))  # fmt: skip
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert r.stderr.startswith(f"dspgd: error: cannot write '{out / 'tiny.parts'}/dspgd2-pdi-")
    assert "(file too large: the file size limit (ulimit -f) is 20000 bytes)" in r.stderr
    assert f"the finished points are kept in '{out / 'tiny.parts'}'" in r.stderr
    _resumes_to_clean(cfg, out, clean, capsys)


# --- one line, exit 2 -------------------------------------------------------------------------


def test_input_errors_are_one_line(tmp_path, capsys):
    good = tmp_path / "tiny.toml"
    good.write_text(TINY_RUN)
    out = tmp_path / "out"
    cases = [
        (b"\xff\xfe[experiment]\n", "not UTF-8"),
        (b"[experiment]\x00\n", "binary file"),
        (("x = " + "[" * 5000 + "]" * 5000 + "\n").encode(), "not valid TOML"),
    ]
    for data, needle in cases:
        bad = tmp_path / "bad.toml"
        bad.write_bytes(data)
        assert main(["run", str(bad), "-o", str(out), "-q"]) == 2
        _one_line_error(capsys, needle)
    with pytest.raises(SystemExit) as e:
        main(["run", str(good), "-o", str(out), "--seed", str(2**70)])
    assert e.value.code == 2 and "must be <= 2**63 - 1" in capsys.readouterr().err
    # an output folder that cannot be created (below a file)
    (tmp_path / "file").write_text("x")
    assert main(["run", str(good), "-o", str(tmp_path / "file" / "sub"), "-q"]) == 2
    _one_line_error(capsys, "-o", "cannot write there", "nothing was run")
    # a stray non-NetCDF *.nc where REPORT.md reads
    out.mkdir()
    (out / "stray.nc").write_text("not netcdf")
    assert main(["run", str(good), "-o", str(out), "-q"]) == 2
    _one_line_error(capsys, "stray.nc is not a dspgd results file")
    (out / "stray.nc").unlink()
    # named like a built-in figure but another study
    fig9 = tmp_path / "fig9.toml"
    fig9.write_text(TINY_RUN.replace('name = "tiny"', 'name = "fig9"'))
    assert main(["run", str(fig9), "-o", str(out), "-q"]) == 2
    _one_line_error(capsys, "experiment.name = 'fig9'", "another name")
    assert not list(out.iterdir())
    # show: a figure format that cannot be written, a store that is not one
    if importlib.util.find_spec("zarr") is None:  # sweeps need zarr 3 (Python >= 3.11)
        return
    sweep_cfg = tmp_path / "s.toml"
    sweep_cfg.write_text(TINY_SWEEP)
    store = tmp_path / "s.zarr"
    assert main(["sweep", str(sweep_cfg), "-o", str(store), "--scheduler", "none", "-q"]) == 0
    capsys.readouterr()
    assert main(["show", str(store), "--plot", str(tmp_path / "x.xyz")]) == 2
    _one_line_error(capsys, "unknown figure format '.xyz'")
    assert main(["show", str(tmp_path)]) == 2
    _one_line_error(capsys, "not a Zarr store")


def test_show_verify_checks_experiment_outputs(tmp_path, capsys):
    run_experiment(parse_config(TINY_RUN), tmp_path)
    assert main(["show", str(tmp_path), "--verify"]) == 0
    assert "verified 5 of 5 NetCDF files" in capsys.readouterr().out
    part = sorted((tmp_path / "tiny.parts").glob("*.nc"))[1]
    _flip(part, random.Random(1))
    assert main(["show", str(tmp_path), "--verify"]) == 1
    cap = capsys.readouterr()
    assert "1 bad" in cap.out and f"{part.name}: checksum mismatch" in cap.err
