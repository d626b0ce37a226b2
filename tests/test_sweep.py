"""Parameter studies on Dask: config checks, a real 2-process LocalCluster against the same
study in this process, a worker killed mid-run, interrupt and resume, failing tasks, and the
``dspgd sweep`` / ``dspgd show`` commands."""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

import cloudpickle
import numpy as np
import pytest
import xarray as xr

# sweeps store in Zarr 3, which needs Python >= 3.11 (on 3.10 the [sweep] extra has no zarr)
pytest.importorskip("zarr", reason="sweeps need zarr 3 (Python >= 3.11)")

import dspgd.study.executors as execute
import dspgd.study.task as task_module
from dspgd.cli.main import main
from dspgd.config.sweep import load_sweep, parse_sweep
from dspgd.errors import ConfigError
from dspgd.study.executors import local_cluster
from dspgd.study.experiment import QUANTITIES, run_point
from dspgd.study.show import point_rows, summary
from dspgd.study.sweep import run_sweep
from dspgd.study.task import run_task
from dspgd.study.zarr_store import STORE_FORMAT, open_store, realization_mask

# the failing task functions below are defined here: ship them to the workers by value
cloudpickle.register_pickle_by_value(sys.modules[__name__])

TINY = """
[experiment]
name = "tiny"
methods = ["spgd", "dspgd2-pdi"]
iterations = 3
[pupil]
n_pix = 32
[sweep]
realizations = 5
chunk = 2
[sweep.axes]
"mirror.n_actuators" = [4, 8]
"noise.metric" = [0, 0.1]
"""

#: ~0.2 s a task, so that a worker can be killed while tasks are in flight.
SLOW = """
[experiment]
name = "slow"
methods = ["spgd", "dspgd2-pdi"]
iterations = 200
[pupil]
n_pix = 32
[sweep]
realizations = 8
chunk = 2
"""

VARIABLES = [
    *QUANTITIES,
    "fitting_limit",
    "final_wrapped_rms",
    "final_step_fraction",
    "frames",
    "done",
    "checksum",
]


@pytest.fixture(autouse=True)
def _scipy_fft(monkeypatch):
    # FFTW (when installed) picks its plans by timing, per process: its last bits may differ
    # between this process and the workers; scipy's FFT is bit-reproducible.
    monkeypatch.setenv("DSPGD_FFT_BACKEND", "scipy")


@pytest.fixture(scope="module")
def client():
    """A real dask.distributed cluster: a LocalCluster of 2 worker processes, one thread each."""
    from distributed import Client

    with local_cluster(2, env={"DSPGD_FFT_BACKEND": "scipy"}) as cluster, Client(cluster) as c:
        assert len(c.scheduler_info()["workers"]) == 2
        yield c


@pytest.fixture(scope="module")
def tiny_reference(tmp_path_factory):
    """The TINY study run in this process (the reference of the Dask runs)."""
    path = tmp_path_factory.mktemp("ref") / "tiny.zarr"
    os.environ["DSPGD_FFT_BACKEND"] = "scipy"
    try:
        run = run_sweep(parse_sweep(TINY), path, scheduler="none")
    finally:
        del os.environ["DSPGD_FFT_BACKEND"]
    assert run.complete and not run.failed
    return open_store(path).load()


def _data(ds: xr.Dataset) -> xr.Dataset:
    return ds[VARIABLES].drop_attrs()


# --- config -----------------------------------------------------------------------------------


def test_config_grid_and_tasks():
    s = parse_sweep(TINY)
    assert [a.key for a in s.axes] == ["method", "mirror.n_actuators", "noise.metric"]
    assert s.axes[2].values == (0.0, 0.1)  # cleaned: floats for a float field
    assert s.shape == (2, 2, 2) and len(s.points) == 8 and s.n_chunks == 3
    p = s.points[5]  # C order: dspgd2-pdi, 4 actuators, R_noise 0.1
    assert (p.method, p.changes) == ("dspgd2-pdi", {"mirror.n_actuators": 4, "noise.metric": 0.1})
    assert p.config["mirror"]["n_actuators"] == 4 and p.config["noise"]["metric"] == 0.1
    tasks = s.tasks()
    assert len(tasks) == 24 and [t.id for t in tasks] == list(range(24))
    assert [list(t.realizations) for t in tasks[:3]] == [[0, 1], [2, 3], [4]]
    assert "realizations 4-4" in s.describe(tasks[2]) and "method='spgd'" in s.describe(tasks[2])
    # the resolved sweep loads back to the same study; retries and title do not change it
    again = parse_sweep(s.to_toml())
    assert again.digest() == s.digest() and again.axes == s.axes
    other = parse_sweep(TINY.replace("chunk = 2", "chunk = 2\nretries = 5"))
    assert other.retries == 5 and other.digest() == s.digest()
    assert parse_sweep(TINY, overrides={"iterations": 4}).digest() != s.digest()
    # an explicit method axis, in any position
    text = TINY.replace('methods = ["spgd", "dspgd2-pdi"]\n', "")
    m = parse_sweep(text.replace('"noise.metric"', 'method = ["dspgd2-pdi"]\n"noise.metric"'))
    assert [a.key for a in m.axes] == ["mirror.n_actuators", "method", "noise.metric"]
    assert m.base["experiment"]["methods"] == ["dspgd2-pdi"]


BAD = [
    ('"mirror.actuator" = [8]', "sweep.axes.mirror.actuator = '...': unknown axis"),
    ('"mirror.n_actuators" = [1, 8]',
     "sweep.axes.mirror.n_actuators: mirror.n_actuators = 1: must be >= 2"),
    ('"mirror.n_actuators" = [8, 32]',
     "sweep point (method='spgd', mirror.n_actuators=32): mirror.n_actuators = 32: "
     "must be <= pupil"),
    ('"sensor.channels" = [8, 6]',
     "sweep point (method='dspgd2-pdi', sensor.channels=6): sensor.channels = 6: must divide"),
    ('"noise.metric" = [0, "high"]', "sweep.axes.noise.metric: noise.metric = 'high': must be"),
    ('"noise.metric" = []', "sweep.axes.noise.metric = []: must be a non-empty list"),
    ('"noise.metric" = [0, 0.0]', "lists a value twice"),
    ('"experiment.iterations" = [3, 4]', "experiment fields (except frame_rate) are the same"),
    ('method = ["spgd", "dspgd9"]', "sweep.axes.method = 'dspgd9': not allowed"),
    ('method = ["spgd"]', "experiment.methods = ['spgd', 'dspgd2-pdi']: differs from sweep.axes"),
    ('"gains.spgd.gama" = [1.0]', "unknown axis"),
]  # fmt: skip


@pytest.mark.parametrize(("axis", "message"), BAD)
def test_bad_axis_rejected(axis, message):
    text = TINY.split("[sweep.axes]")[0] + f"[sweep.axes]\n{axis}\n"
    with pytest.raises(ConfigError) as err:
        parse_sweep(text)
    assert message in str(err.value) and "\n" not in str(err.value)


def test_bad_sweep_tables_rejected():
    cases = [
        (TINY.replace("[sweep]", "[[configuration]]\nlabel='a'\n[sweep]"), "not used in a sweep"),
        (TINY.replace("chunk = 2", "chunk = 0"), "sweep.chunk = 0: must be >= 1"),
        (TINY.replace("chunk = 2", "chunks = 2"), "sweep.chunks = 2: unknown key"),
        (TINY.split("[sweep]")[0], "needs a [sweep] table"),
        (TINY.replace("iterations = 3", "iterations = 3\nrealizations = 4"), "differs from swee"),
        (TINY.replace("[pupil]", "[overrides.spgd]\n'mirror.n_actuators' = 8\n[pupil]"),
         "overrides.spgd.mirror.n_actuators = 8: is also a sweep axis"),
        (TINY.replace("iterations = 3", "iterations = 3\nresidual_maps = 2"), "no residual maps"),
    ]  # fmt: skip
    for text, message in cases:
        with pytest.raises(ConfigError, match=message.replace("[", r"\[")):
            parse_sweep(text)


def test_bad_axis_rejected_before_anything_is_scheduled(client, tmp_path, monkeypatch, capsys):
    def no_cluster(*args, **kwargs):  # pragma: no cover - must not be reached
        raise AssertionError("a cluster was contacted")

    monkeypatch.setattr(execute, "dask_client", no_cluster)
    n_before = client.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.tasks))
    cfg = tmp_path / "bad.toml"
    cfg.write_text(TINY.replace("[4, 8]", "[4, 64]"))
    store = tmp_path / "bad.zarr"
    address = client.scheduler.address
    assert main(["sweep", str(cfg), "-o", str(store), "--scheduler", address]) == 2
    err = capsys.readouterr().err
    assert err.startswith("dspgd: error: sweep point (method='spgd', mirror.n_actuators=64, noise")
    assert err.count("\n") == 1
    assert not store.exists()
    assert client.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.tasks)) == n_before


# --- Dask against the same study in this process ----------------------------------------------


def test_dask_sweep_matches_in_process(client, tmp_path, tiny_reference):
    s = parse_sweep(TINY)
    run = run_sweep(s, tmp_path / "tiny.zarr", scheduler=client)
    assert run.complete and run.workers == 2 and sorted(run.written) == list(range(24))
    ds = open_store(tmp_path / "tiny.zarr").load()
    # same tasks, same per-realization streams: every value bit-identical (NaN where NaN)
    xr.testing.assert_identical(_data(ds), _data(tiny_reference))
    assert ds["done"].values.all()
    assert ds.attrs["store_format"] == STORE_FORMAT and ds.attrs["seed"] == 1
    assert parse_sweep(ds.attrs["config"]).digest() == s.digest() == ds.attrs["sweep_digest"]
    assert ds["strehl"].dims == ("method_name", "mirror.n_actuators", "noise.metric", "realization",
                                 "iteration")  # fmt: skip
    assert list(ds["method_name"].values) == ["spgd", "dspgd2-pdi"]
    # against one batch of all realizations of a point (another split of the work)
    p = s.points[6]  # dspgd2-pdi, 8 actuators, R_noise 0
    whole = run_point(p.method, p.config, range(5))
    got = ds.isel({"method_name": 1, "mirror.n_actuators": 1, "noise.metric": 0})
    np.testing.assert_array_equal(got["metric"].values, whole["metric"].values)
    for q in QUANTITIES:
        np.testing.assert_allclose(got[q].values, whole[q].values, rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(got["frames"].values, whole["frames"].values)


@pytest.mark.slow
def test_worker_killed_mid_run_loses_and_duplicates_nothing(client, tmp_path):
    s = parse_sweep(SLOW)
    reference = tmp_path / "ref.zarr"
    assert run_sweep(s, reference, scheduler="none").complete
    killed = []

    def kill_a_busy_worker(task):
        if killed:
            return
        busy = [w for w, keys in client.processing().items() if keys]
        assert busy, "no task in flight to lose"
        pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
        os.kill(pid, signal.SIGKILL)
        killed.append(pid)

    run = run_sweep(s, tmp_path / "slow.zarr", scheduler=client, on_written=kill_a_busy_worker)
    assert killed and not run.failed
    assert sorted(run.written) == list(range(len(s.tasks())))  # each task once
    xr.testing.assert_identical(
        _data(open_store(tmp_path / "slow.zarr").load()), _data(open_store(reference).load())
    )
    client.wait_for_workers(2, timeout=60)  # the nanny restarts the killed worker


def test_interrupted_run_resumes_without_recomputing(client, tmp_path, tiny_reference):
    s = parse_sweep(TINY)
    path = tmp_path / "tiny.zarr"
    first = []

    def interrupt_after_three(task):
        first.append(task.id)
        if len(first) == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(s, path, scheduler=client, on_written=interrupt_after_three)
    partial = open_store(path).load()
    assert int(partial["done"].sum()) == 3
    assert "complete: 3 / 24 tasks" in summary(path)
    assert sum(r["n"] for r in point_rows(partial)) == int(realization_mask(partial).sum())
    again = run_sweep(s, path, scheduler=client)
    assert again.skipped == 3 and sorted(again.written) == sorted(set(range(24)) - set(first))
    xr.testing.assert_identical(_data(open_store(path).load()), _data(tiny_reference))
    assert run_sweep(s, path, scheduler=client).written == []  # nothing left to do


# --- failures ---------------------------------------------------------------------------------


def _failing_task(method, config, realizations, marker_dir):
    """Fails always for dspgd2-pdi with 8 actuators on realization 0; fails once (then works)
    for spgd on realization 4."""
    if method == "dspgd2-pdi" and config["mirror"]["n_actuators"] == 8 and realizations[0] == 0:
        if config["noise"]["metric"] == 0:
            raise ValueError("boom")
    if method == "spgd" and realizations[0] == 4 and config["mirror"]["n_actuators"] == 4:
        marker = Path(marker_dir) / f"tried-{config['noise']['metric']}"
        if not marker.exists():
            marker.write_text("1")
            raise RuntimeError("flaky")
    return run_task(method, config, realizations)


def test_failing_task_retried_then_reported_others_complete(client, tmp_path, tiny_reference):
    s = parse_sweep(TINY.replace("chunk = 2", "chunk = 2\nretries = 1"))
    markers = tmp_path / "markers"
    markers.mkdir()

    def fn(method, config, realizations):
        return _failing_task(method, config, realizations, str(markers))

    path = tmp_path / "tiny.zarr"
    run = run_sweep(s, path, scheduler=client, task_fn=fn)
    assert len(run.failed) == 1 and not run.complete
    f = run.failed[0]
    assert f.task.id == 18  # point 6 (dspgd2-pdi, 8, 0.0), chunk 0
    assert "method='dspgd2-pdi', mirror.n_actuators=8, noise.metric=0.0" in str(f)
    assert "realizations 0-1" in str(f) and "ValueError: boom" in str(f)
    assert sorted(run.written) == [i for i in range(24) if i != 18]  # flaky ones retried
    assert len(list(markers.iterdir())) == 2
    ds = open_store(path).load()
    assert not ds["done"].values.ravel()[18] and ds["done"].values.sum() == 23
    ref = _data(tiny_reference)
    mask = realization_mask(ds)
    xr.testing.assert_identical(
        ds["strehl"].where(mask).drop_attrs(), ref["strehl"].where(mask).drop_attrs()
    )
    # a rerun retries only the failed task
    again = run_sweep(s, path, scheduler=client)
    assert again.written == [18] and again.complete
    xr.testing.assert_identical(_data(open_store(path).load()), ref)


# --- command line -----------------------------------------------------------------------------


def test_cli_sweep_and_show(tmp_path, capsys, monkeypatch):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY)
    store = tmp_path / "tiny.zarr"
    args = ["sweep", str(cfg), "-o", str(store), "--scheduler", "none", "--realizations", "3"]
    calls = []

    def failing(method, config, realizations):
        calls.append(method)
        if method == "dspgd2-pdi":
            raise ValueError("broken")
        return run_task(method, config, realizations)

    monkeypatch.setattr(task_module, "run_task", failing)
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "task 8 (method='dspgd2-pdi', mirror.n_actuators=4, noise.metric=0.0; realizations " \
           "0-1) failed: ValueError: broken" in err  # fmt: skip
    assert "8 of 16 tasks failed" in err
    assert calls.count("dspgd2-pdi") == 8 * 3  # two retries each
    monkeypatch.setattr(task_module, "run_task", run_task)
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "8 of 16 tasks done earlier" in out and "8 tasks written" in out
    assert main(["show", str(store), "--level", "0.2", "--plot", str(tmp_path / "s.png")]) == 0
    out = capsys.readouterr().out
    assert "complete: 16 / 16 tasks" in out and "mirror.n_actuators    2  4, 8" in out
    assert "| dspgd2-pdi | 8" + " " * 18 + "| 0.1" + " " * 10 + "| 3 " in out
    assert out.count("| diverged |") == 1 and "| 0/3      |" in out  # healthy points: none
    assert (tmp_path / "s.png").stat().st_size > 10_000
    # another study in the same store is refused; a missing store too
    assert main([*args, "--iterations", "4"]) == 2
    err = capsys.readouterr().err
    assert "holds another study (experiment.iterations: store 3, config 4)" in err
    assert main(["show", str(tmp_path / "none.zarr")]) == 2


def test_example_config_is_valid():
    from dspgd.paper.registry import config_dir

    s = load_sweep(config_dir() / "sweeps" / "example.toml")
    assert len(s.axes) >= 3 and len(s.tasks()) > 1


def test_store_of_another_format_is_refused(tmp_path):
    import zarr

    from dspgd.study.zarr_store import prepare

    s = parse_sweep(TINY)
    path = tmp_path / "old.zarr"
    assert prepare(path, s) is True and prepare(path, s) is False
    zarr.open_group(str(path), mode="a").attrs["store_format"] = STORE_FORMAT - 1
    with pytest.raises(ConfigError, match=f"store_format = {STORE_FORMAT - 1}"):
        prepare(path, s)


def test_experiment_on_dask_matches_in_process(client, tmp_path):
    """The one executor choice: an experiment's points on the Dask cluster give the numbers
    of the serial run, bit for bit."""
    from dspgd.config.io import parse_config
    from dspgd.study.experiment import run_experiment

    text = TINY.split("[sweep]")[0].replace("iterations = 3", "iterations = 3\nrealizations = 2")
    text += '[[configuration]]\nlabel = "a"\n[[configuration]]\nlabel = "b"\n'
    text += 'set = { "noise.metric" = 0.1 }\n'
    cfg = parse_config(text)
    serial = run_experiment(cfg, tmp_path / "serial")
    on_dask = run_experiment(cfg, tmp_path / "dask", scheduler=client)
    for q in (*QUANTITIES, "frames", "fitting_limit", "residual"):
        np.testing.assert_array_equal(on_dask[q].values, serial[q].values, err_msg=q)
