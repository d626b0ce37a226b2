"""Hostile input gets one line before any work: the config file read once and bounded, the
grid and the cost checked before any point is validated, the command line bounded like the
config, output streams that fail, an output path that cannot be encoded, a port that is not
a Dask scheduler, and a collapse in the first iterations flagged."""

from __future__ import annotations

import http.server
import importlib.util
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from dspgd.cli.main import main
from dspgd.config.io import MAX_CONFIG_BYTES, load_config, parse_config, read_config_text
from dspgd.config.sweep import parse_sweep
from dspgd.errors import ConfigError

TINY = """
[experiment]
name = "tiny"
methods = ["spgd"]
realizations = 1
iterations = 2
residual_maps = 0
[pupil]
n_pix = 16
[mirror]
n_actuators = 4
"""

SWEEP = TINY.replace("residual_maps = 0\n", "") + '[sweep.axes]\n"noise.metric" = [0.0, 0.1]\n'


def one_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.startswith("dspgd") and err.count("\n") == 1 and "Traceback" not in err, err
    return err


# --- the config file ----------------------------------------------------------------------


def test_a_device_a_fifo_a_folder_and_a_huge_sparse_file_are_refused_unread(tmp_path):
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)  # opening it must not block, reading it must not start
    sparse = tmp_path / "sparse.toml"
    with open(sparse, "wb") as f:
        f.truncate(6 * 10**9)  # 6 GB, no blocks on disk: refused by its size, not read
    t0 = time.perf_counter()
    for path, needle in [
        ("/dev/zero", "not a regular file"),
        (fifo, "not a regular file"),
        (tmp_path, "not a regular file"),
        (sparse, f"6000000000 bytes, over {MAX_CONFIG_BYTES}"),
        (tmp_path / "missing.toml", "no such file"),
    ]:
        with pytest.raises(ConfigError, match=needle):
            read_config_text(path)
    assert time.perf_counter() - t0 < 2.0


def test_is_study_reads_through_the_loader(tmp_path, capsys):
    from dspgd.cli.study import is_study

    t0 = time.perf_counter()
    assert not is_study(Path("/dev/zero"))
    assert time.perf_counter() - t0 < 2.0
    assert main(["run", "/dev/zero", "-o", str(tmp_path / "o")]) == 2
    assert "not a regular file" in one_line(capsys)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("table", ["configuration", "overrides"])
def test_a_3000_deep_dotted_key_is_one_line(table, tmp_path, capsys):
    deep = ".".join(["a"] * 3000)
    extra = (
        f'[[configuration]]\nlabel = "x"\nset.{deep} = 1\n'
        if table == "configuration"
        else f"[overrides.spgd]\n{deep} = 1\n"
    )
    # tomllib (3.11+) parses it and the schema refuses it; tomli (3.10) refuses it itself
    with pytest.raises(ConfigError, match="nested (more than 16|too) deep"):
        parse_config(TINY + extra)
    # the same depth handed over as Python tables: the key's parts are bounded
    from dspgd.config.schema import check_overrides

    nested: dict = {"leaf": 1}
    for _ in range(3000):
        nested = {"a": nested}
    with pytest.raises(ConfigError, match="more than 8 parts"):
        check_overrides({"spgd": nested}, ["spgd"])
    cfg = tmp_path / "deep.toml"
    cfg.write_text(TINY + extra)
    assert main(["run", str(cfg), "-o", str(tmp_path / "o")]) == 2
    one_line(capsys)


def test_titles_and_labels_too_long_for_a_figure_are_refused():
    with pytest.raises(ConfigError, match=r"experiment.title = 'xxx.*1000000 characters\): must"):
        parse_config(TINY.replace("residual_maps = 0", f'title = "{"x" * 10**6}"'))
    long_label = '[[configuration]]\nlabel = "%s"\n' % ("y" * 81)
    with pytest.raises(ConfigError, match=r"configuration\[0\].label = .*at most 80"):
        parse_config(TINY + long_label)
    assert parse_config(TINY + long_label.replace("y" * 81, "y" * 80))


def test_huge_numbers_are_refused_with_the_same_line_in_the_config_and_the_api():
    from dspgd.config.build import AberrationParameters

    for text, needle in [
        (f"[noise]\nmetric = {10**400}\n", "noise.metric = 100000000000...(401 digits): must"),
        (f"[modal]\nmodes = {10**400}\n", "modal.modes = 100000000000...(401 digits): must"),
        ("[aberration]\nrms = 1e300\n", "aberration.rms = 1e+300: must be within"),
        ("[aberration]\nrms = 3e38\n", "aberration.rms = 3e+38: must be <= 1e+06"),
    ]:
        with pytest.raises(ConfigError) as err:
            parse_config(TINY + text)
        assert str(err.value).startswith(needle), str(err.value)
    for key, value in [("n_pix", 10**400), ("seed", 2**63)]:
        text = TINY.replace(f"{key} = ", f"{key} = {value}\nx_{key} = ", 1)
        text = TINY.replace("n_pix = 16", f"n_pix = {value}") if key == "n_pix" else (
            TINY.replace("iterations = 2", f"iterations = 2\nseed = {value}"))  # fmt: skip
        with pytest.raises(ConfigError, match=r"(401 digits\)|9223372036854775808): must be"):
            parse_config(text)
    # the Python API: the same check, a one-line ValueError naming the field
    with pytest.raises(ValueError, match=r"^rms=1e\+300: must be within \+-3.403e\+38"):
        AberrationParameters(rms=1e300)
    with pytest.raises(ValueError, match=r"^d_over_r0=100000000000...\(401 digits\)"):
        AberrationParameters(d_over_r0=10**400)


def test_an_api_run_of_10_to_the_12_iterations_is_refused_before_allocating():
    from toy_plants import ToyPlant

    from dspgd.control import SPGD
    from dspgd.loop import run_loop

    with pytest.raises(ValueError, match=r"^iterations=1000000000000: the history .* GB"):
        run_loop(ToyPlant(4, batch=1, seed=0), SPGD(1.0, 0.1), 10**12)


# --- size and cost before any work --------------------------------------------------------


def _grid_sweep(n: int) -> str:
    values = ", ".join(str(i / (10 * n)) for i in range(n))
    axes = f'"noise.metric" = [{values}]\n"noise.command" = [{values}]\n'
    return SWEEP.replace(
        '"noise.metric" = [0.0, 0.1]\n',
        axes + f'"pupil.diameter" = [{", ".join(str(0.5 + i / n) for i in range(n))}]\n',
    )  # noqa: E501


def test_a_million_point_grid_is_refused_before_any_point_is_validated(monkeypatch):
    text = _grid_sweep(100)  # 1 method x 100 x 100 x 100
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match=r"^sweep.axes = '1 x 100 x 100 x 100': 1000000 points"):
        parse_sweep(text)
    assert time.perf_counter() - t0 < 10.0  # validating every point took more than 90 s
    with pytest.raises(ConfigError, match="above the limit of 999 .--max-points 999"):
        parse_sweep(text, max_points=999)
    monkeypatch.setenv("DSPGD_MAX_POINTS", "5")
    with pytest.raises(ConfigError, match=r"DSPGD_MAX_POINTS = 5"):
        parse_sweep(SWEEP.replace("[0.0, 0.1]", "[0.0, 0.1, 0.2, 0.3, 0.4, 0.5]"))
    assert parse_sweep(SWEEP).shape == (1, 2)


def test_the_cost_is_checked_before_any_work(monkeypatch):
    monkeypatch.setenv("DSPGD_MAX_WORK", "10")
    with pytest.raises(ConfigError) as err:
        parse_config(TINY.replace("iterations = 2", "iterations = 11"))
    assert str(err.value) == (
        "experiment.iterations = 11: 1 points x 1 realizations x 11 iterations = 11 "
        "realization-iterations, above the limit of 10 (DSPGD_MAX_WORK = 10)"
    )
    assert parse_config(TINY.replace("iterations = 2", "iterations = 10"))
    monkeypatch.setenv("DSPGD_MAX_WORK", "lots")
    with pytest.raises(ConfigError, match="DSPGD_MAX_WORK = 'lots': must be a positive"):
        parse_config(TINY)


def test_too_many_panels_skip_the_figure_in_one_line_and_the_report_is_written(tmp_path, capsys):
    from dspgd.paper.figures import MAX_PANELS

    n = MAX_PANELS + 1
    confs = "".join(
        f'[[configuration]]\nlabel = "c{i}"\nset = {{"noise.metric" = {i / 1000}}}\n'
        for i in range(n)
    )
    text = TINY.replace("iterations = 2", 'iterations = 1\npanels = "configuration"') + confs
    cfg = tmp_path / "many.toml"
    cfg.write_text(text.replace('name = "tiny"', 'name = "many"'))
    t0 = time.perf_counter()
    assert main(["run", str(cfg), "-o", str(tmp_path / "o"), "-q", "--no-progress"]) == 0
    assert time.perf_counter() - t0 < 120
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"figure many.png skipped: {n} panels" in err, err
    assert (tmp_path / "o" / "many.nc").exists() and (tmp_path / "o" / "REPORT.md").exists()
    assert not (tmp_path / "o" / "many.png").exists()


# --- the command line ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["run", "C", "-o", "O", "-j", str(10**20)], "-j/--jobs: 100000000000000000000: must"),
        (["run", "C", "-o", "O", "--screens", str(10**400)], "(401 digits): must be <= 2**63"),
        (["run", "C", "-o", "O", "--seed", str(2**64)], "must be <= 2**63 - 1"),
        (["run", "C", "-o", "O", "--iterations", "0"], "--iterations: 0: must be >= 1"),
        (["sweep", "S", "-o", "O", "--chunk", str(10**30)], "--chunk: 100000000000"),
        (["sweep", "S", "-o", "O", "--workers", "100000"], "--workers: 100000: must be <= 256"),
        (["sweep", "S", "-o", "O", "--retries", "1000"], "--retries: 1000: must be <= 100"),
        (["sweep", "S", "-o", "O", "--connect-timeout", "inf"], "'inf': must be > 0"),
    ],
)
def test_options_are_bounded_in_one_line(argv, needle, tmp_path, capsys):
    argv = [str(tmp_path / "c.toml") if a in "CS" and len(a) == 1 else a for a in argv]
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    assert needle in one_line(capsys)


def test_the_config_and_the_command_line_accept_the_same_seeds(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text(TINY.replace("iterations = 2", f"iterations = 2\nseed = {2**63 - 1}"))
    assert load_config(cfg)["experiment"]["seed"] == 2**63 - 1
    out = tmp_path / "o"
    assert main(["run", str(cfg), "-o", str(out), "-q", "--no-progress"]) == 0
    from dspgd.study.netcdf_store import open_results

    assert int(open_results(out / "tiny.nc").attrs["seed"]) == 2**63 - 1
    cfg.write_text(TINY.replace("iterations = 2", f"iterations = 2\nseed = {2**63}"))
    assert main(["run", str(cfg), "-o", str(out)]) == 2
    assert "experiment.seed = 9223372036854775808: must be <= 2**63 - 1" in one_line(capsys)


def test_an_output_path_that_cannot_be_encoded_is_refused_before_the_compute(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text(TINY)
    out = str(tmp_path) + "/o\udcff"  # the byte 0xff of a non-UTF-8 argv
    assert main(["run", str(cfg), "-o", out]) == 2
    assert "not valid UTF-8" in one_line(capsys)
    assert not any(tmp_path.glob("o*"))


# --- output streams -----------------------------------------------------------------------


def _cli(args: list[str], cwd: Path, **kw) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.run(
        [sys.executable, "-m", "dspgd", *args], cwd=cwd, env=env, capture_output=True,
        text=True, timeout=120, **kw,
    )  # fmt: skip


def test_a_stdout_that_fails_does_not_stop_the_run(tmp_path):
    """stdout on a full device (``/dev/full``: ENOSPC, not a broken pipe): the run goes on
    and its results are written."""
    (tmp_path / "c.toml").write_text(TINY)
    with open("/dev/full", "w") as full:
        env = dict(os.environ)
        r = subprocess.run(
            [sys.executable, "-m", "dspgd", "run", "c.toml", "-o", "o", "--no-progress"],
            cwd=tmp_path, stdout=full, stderr=subprocess.PIPE, text=True, timeout=120, env=env,
        )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr and "stdout failed" in r.stderr
    assert (tmp_path / "o" / "tiny.nc").exists() and (tmp_path / "o" / "REPORT.md").exists()


# --- a port that is not a Dask scheduler --------------------------------------------------


@pytest.mark.skipif(
    importlib.util.find_spec("zarr") is None, reason="sweeps need zarr 3 (Python >= 3.11)"
)
@pytest.mark.parametrize("scheme", ["http", "tcp"])
def test_an_http_server_as_scheduler_gives_one_line_and_nothing_after(scheme, tmp_path):
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), http.server.SimpleHTTPRequestHandler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        (tmp_path / "s.toml").write_text(SWEEP)
        address = f"{scheme}://127.0.0.1:{server.server_address[1]}"
        r = _cli(["sweep", "s.toml", "-o", "st", "--scheduler", address,
                  "--connect-timeout", "1", "-q"], tmp_path)  # fmt: skip
    finally:
        server.shutdown()
        server.server_close()
        thread.join(5)
    assert r.returncode == 2
    assert r.stderr.startswith("dspgd: error: cannot reach the Dask scheduler at ")
    assert r.stderr.count("\n") == 1, r.stderr  # no Client.__del__ traceback at exit


# --- a collapse in the first iterations ---------------------------------------------------


@pytest.mark.parametrize("iterations", [1, 3, 10])
def test_a_collapse_in_the_first_iterations_is_flagged(iterations, tmp_path):
    """gamma = 1e6, tau = 3: the Strehl falls from ~0.24 to ~0.01 and the commands reach
    ~1e5 rad within the first iterations; flagged at every run length (the window of the
    collapse test is 10 iterations)."""
    from dspgd.study.compute import run_point

    text = TINY.replace("n_pix = 16", "n_pix = 32").replace("n_actuators = 4", "n_actuators = 8")
    text = text.replace("realizations = 1", "realizations = 2")
    cfg = parse_config(text + "[gains.spgd]\ngamma = 1e6\ntau = 3\n")
    point = {k: v for k, v in cfg.items() if k not in ("configuration", "overrides")}
    point["experiment"] = dict(cfg["experiment"], iterations=iterations)
    ds = run_point("spgd", point, [0, 1])
    assert ds["diverged"].values.all()
    assert np.all(ds["divergence_iteration"].values == 1)  # the commands explode at once
    assert float(np.abs(ds["final_commands"]).max()) > 1e4
    healthy = parse_config(text)
    hp = {k: v for k, v in healthy.items() if k not in ("configuration", "overrides")}
    hp["experiment"] = dict(healthy["experiment"], iterations=iterations)
    assert not run_point("spgd", hp, [0, 1])["diverged"].values.any()


def test_the_command_bound_is_a_hundred_times_the_starting_scale():
    from dspgd.loop.run import command_bound, window_of

    np.testing.assert_allclose(command_bound(np.array([0.5, 10.0, np.nan])),
                               [200 * math.pi, 1000.0, 200 * math.pi])  # fmt: skip
    assert [window_of(10, d) for d in (0, 1, 2, 5, 11, 40)] == [0, 0, 1, 4, 10, 10]
    assert window_of(0, 40) == 0
