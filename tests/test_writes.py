"""Nothing written outside the output folder, nothing half written: links planted in ``-o``
are refused in one line (real runs, real files, a real sweep store), stale figures of an
earlier run under the same name are removed, and bookkeeping files that are not what they
should be (a part that is a folder, a lock holding garbage, a truncated ``zarr.json``) give
one line naming the file and what to do."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

from dspgd.cli.main import main
from dspgd.config.io import parse_config
from dspgd.config.sweep import parse_sweep
from dspgd.errors import ConfigError, StoreWriteError
from dspgd.files import check_outputs, make_folder, write_bytes, write_text, write_with
from dspgd.study.experiment import (
    figure_names,
    preflight_outputs,
    remove_stale_figures,
    run_experiment,
)
from dspgd.study.lock import StoreLock

needs_zarr = pytest.mark.skipif(
    importlib.util.find_spec("zarr") is None, reason="sweeps need zarr 3 (Python >= 3.11)"
)

SRC = str(Path(__file__).parents[1] / "src")

TINY = """
[experiment]
name = "tiny"
methods = ["spgd"]
realizations = 2
iterations = 2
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

SWEEP = """
[experiment]
name = "tiny"
methods = ["spgd"]
iterations = 2
[pupil]
n_pix = 32
[sweep]
realizations = 2
chunk = 1
[sweep.axes]
"mirror.n_actuators" = [4, 6]
"""


def _one_line(capsys, *needles) -> str:
    err = capsys.readouterr().err
    assert err.startswith("dspgd: error: ") and err.count("\n") == 1, err
    for n in needles:
        assert n in err, err
    return err


def _victim(tmp_path: Path) -> Path:
    victim = tmp_path / "victim"
    victim.write_text("precious\n")
    return victim


# --- dspgd.files ------------------------------------------------------------------------------


def test_a_planted_link_is_refused_and_its_target_kept(tmp_path):
    victim = _victim(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    (out / "REPORT.md").symlink_to(victim)
    with pytest.raises(ConfigError, match=r"REPORT\.md'?: is a symbolic link") as err:
        write_text(out / "REPORT.md", "# report\n", out)
    assert "\n" not in str(err.value)
    assert victim.read_text() == "precious\n"
    assert (out / "REPORT.md").is_symlink()  # refused, not replaced either


def test_a_linked_folder_under_the_output_folder_is_refused(tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    out = tmp_path / "out"
    out.mkdir()
    (out / "tiny.parts").symlink_to(elsewhere, target_is_directory=True)
    with pytest.raises(ConfigError, match="tiny.parts'?: is a symbolic link"):
        write_bytes(out / "tiny.parts" / "spgd-0.nc", b"x", out)
    with pytest.raises(ConfigError, match="symbolic link"):
        make_folder(out / "tiny.parts", out)
    assert list(elsewhere.iterdir()) == []


def test_the_output_folder_itself_may_be_a_link(tmp_path):
    real = tmp_path / "real"
    real.mkdir()
    (tmp_path / "out").symlink_to(real, target_is_directory=True)
    write_text(tmp_path / "out" / "a" / "b.txt", "ok", tmp_path / "out")
    assert (real / "a" / "b.txt").read_text() == "ok"


def test_a_folder_where_a_file_belongs_is_one_line(tmp_path):
    (tmp_path / "tiny.nc").mkdir()
    with pytest.raises(ConfigError, match="is a folder, where dspgd writes a file"):
        write_text(tmp_path / "tiny.nc", "x")


def test_a_write_is_whole_or_not_at_all(tmp_path):
    path = tmp_path / "f.txt"
    write_text(path, "old")

    def half(tmp: Path) -> None:
        tmp.write_text("half")
        raise OSError(28, "No space left on device")

    with pytest.raises(StoreWriteError, match=r"cannot write .*f\.txt' \(disk full\)"):
        write_with(path, half)
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.txt"]  # no temporary file left
    write_with(path, lambda tmp: tmp.write_bytes(b"new"))
    assert path.read_bytes() == b"new"


def test_check_outputs_looks_inside_the_parts_folder(tmp_path):
    victim = _victim(tmp_path)
    (tmp_path / "tiny.parts").mkdir()
    (tmp_path / "tiny.parts" / "spgd-0123.nc").symlink_to(victim)
    with pytest.raises(ConfigError, match=r"spgd-0123\.nc'?: is a symbolic link"):
        check_outputs(tmp_path, ["tiny.nc"], ["tiny.parts"])


# --- runs -------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished run of TINY (its parts are copied by the tests)."""
    out = tmp_path_factory.mktemp("finished")
    run_experiment(parse_config(TINY), out)
    return out


@pytest.mark.parametrize(
    "name", ["REPORT.md", "tiny.png", "tiny-frames.png", "tiny.nc", "tiny.resolved.toml",
             "tiny.lock", "tiny.parts"],
)  # fmt: skip
def test_preflight_names_every_planted_link(tmp_path, name):
    victim = _victim(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    (out / name).symlink_to(victim)
    cfg = parse_config(TINY)
    cfg["experiment"]["figure_x"] = ["iteration", "frames"]
    assert figure_names(cfg) == ["tiny.png", "tiny-frames.png"]
    with pytest.raises(ConfigError, match=f"{name}'?: is a symbolic link") as err:
        preflight_outputs([cfg], out)
    assert "\n" not in str(err.value) and victim.read_text() == "precious\n"


@pytest.mark.parametrize(
    "name", ["tiny.nc", "tiny.parts", "tiny.lock", "tiny.resolved.toml", "tiny.png", "REPORT.md"]
)
def test_a_run_never_writes_through_a_link(finished, tmp_path, capsys, name):
    victim = tmp_path / "victim.nc"  # a results file of another run: REPORT.md may read it
    victim.write_bytes((finished / "tiny.nc").read_bytes())
    before = victim.read_bytes()
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY.replace("iterations = 2", "iterations = 3"))
    out = tmp_path / "out"
    out.mkdir()
    if name == "tiny.parts":  # a folder elsewhere: the parts would land there
        target = tmp_path / "elsewhere"
        target.mkdir()
        (out / name).symlink_to(target, target_is_directory=True)
    else:
        (out / name).symlink_to(victim)
    assert main(["run", str(cfg), "-o", str(out), "-q", "--no-progress"]) == 2
    _one_line(capsys, f"{out / name}", "symbolic link")
    assert victim.read_bytes() == before
    assert not (tmp_path / "elsewhere").exists() or not any((tmp_path / "elsewhere").iterdir())
    assert not (out / "tiny.parts").is_dir() or (out / "tiny.parts").is_symlink()


def test_a_rerun_with_another_config_leaves_no_old_figure(tmp_path, capsys):
    cfg = tmp_path / "tiny.toml"
    out = tmp_path / "out"
    both = TINY.replace('name = "tiny"', 'name = "tiny"\nfigure_x = ["iteration", "frames"]')
    cfg.write_text(both)
    assert main(["run", str(cfg), "-o", str(out), "-q", "--no-progress"]) == 0
    assert (out / "tiny.png").is_file() and (out / "tiny-frames.png").is_file()
    cfg.write_text(TINY.replace("iterations = 2", "iterations = 3"))  # one abscissa only
    assert main(["run", str(cfg), "-o", str(out), "-q", "--no-progress"]) == 0
    assert (out / "tiny.png").is_file() and not (out / "tiny-frames.png").exists()
    assert "tiny-frames" not in (out / "REPORT.md").read_text()


def test_stale_figures_of_the_same_name_are_removed(tmp_path):
    out = tmp_path
    for f in ["tiny.png", "tiny-frames.png", "tiny.pdf", "tiny-frames.svg", "tiny.nc",
              "tinyx.png", "other.png", "tiny-iteration.pdf", "notes.txt"]:  # fmt: skip
        (out / f).write_text(f)
    (out / "tiny.svg").symlink_to(out / "notes.txt")  # a link is left alone
    removed = remove_stale_figures(out, "tiny", ["tiny.png"])
    assert sorted(p.name for p in removed) == [
        "tiny-frames.png", "tiny-frames.svg", "tiny-iteration.pdf", "tiny.pdf",
    ]  # fmt: skip
    left = sorted(p.name for p in out.iterdir())
    assert left == ["notes.txt", "other.png", "tiny.nc", "tiny.png", "tiny.svg", "tinyx.png"]


def test_a_figure_of_another_experiment_is_not_stale(tmp_path):
    (tmp_path / "tiny-frames.nc").write_text("results of the experiment 'tiny-frames'")
    (tmp_path / "tiny-frames.png").write_text("its figure")
    (tmp_path / "tiny-frames.pdf").write_text("its figure")
    assert remove_stale_figures(tmp_path, "tiny", ["tiny.png"]) == []
    assert (tmp_path / "tiny-frames.png").exists() and (tmp_path / "tiny-frames.pdf").exists()


# --- bookkeeping files ------------------------------------------------------------------------


def _copy_run(src: Path, dst: Path) -> list[Path]:
    (dst / "tiny.parts").mkdir(parents=True)
    for p in sorted((src / "tiny.parts").iterdir()):
        (dst / "tiny.parts" / p.name).write_bytes(p.read_bytes())
    return sorted((dst / "tiny.parts").glob("*.nc"))


@pytest.mark.parametrize("which", ["part", "checksum"])
def test_a_part_or_checksum_that_is_a_folder_is_one_line(finished, tmp_path, capsys, which):
    parts = _copy_run(finished, tmp_path)
    victim = parts[0] if which == "part" else parts[0].with_name(parts[0].name + ".sha256")
    victim.unlink()
    victim.mkdir()
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY)
    assert main(["run", str(cfg), "-o", str(tmp_path), "-q", "--no-progress"]) == 2
    _one_line(capsys, f"{which} {str(victim)!r} is a folder", "delete it")
    assert main(["show", str(tmp_path), "--verify"]) == 1
    err = capsys.readouterr().err
    assert f"{victim if which == 'part' else parts[0]}: " in err and "is a folder" in err


@pytest.mark.parametrize("text", ["", "garbage", "\xff\xfe", '{"pid": "x"}', "[1, 2]"])
def test_a_garbage_checksum_is_recomputed(finished, tmp_path, text):
    parts = _copy_run(finished, tmp_path)
    sha = parts[1].with_name(parts[1].name + ".sha256")
    sha.write_bytes(text.encode("latin-1"))
    logs = []
    run_experiment(parse_config(TINY), tmp_path, log=logs.append)
    assert any(parts[1].name in m and "recomputing" in m for m in logs), logs
    assert sha.read_text().split()[0] != text  # written again


@pytest.mark.parametrize(
    "kind, needle",
    [("garbage", "holds no owner"), ("folder", "is a folder"), ("link", "is a symbolic link"),
     ("foreign pid", "holds no owner")],
)  # fmt: skip
def test_a_lock_that_is_not_a_lock_is_one_line(tmp_path, kind, needle):
    path = tmp_path / "tiny.lock"
    if kind == "garbage":
        path.write_bytes(b"\x00\x01 not json")
    elif kind == "folder":
        path.mkdir()
    elif kind == "link":
        path.symlink_to(_victim(tmp_path))
    else:
        path.write_text('{"pid": "12", "host": "h"}')
    lock = StoreLock(path, "experiment 'tiny'")
    with pytest.raises(ConfigError, match=needle) as err:
        lock.acquire()
    assert "\n" not in str(err.value) and "delete it" in str(err.value)
    if kind == "link":
        assert (tmp_path / "victim").read_text() == "precious\n"


# --- sweep stores -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    from dspgd.study.sweep import run_sweep

    path = tmp_path_factory.mktemp("sweep") / "s.zarr"
    assert run_sweep(parse_sweep(SWEEP), path, scheduler="none").complete
    return path


def _copy_store(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


@needs_zarr
def test_a_linked_folder_inside_a_store_is_refused(store, tmp_path):
    from dspgd.study.sweep import run_sweep

    path = _copy_store(store, tmp_path / "s.zarr")
    elsewhere = tmp_path / "elsewhere"
    (path / "strehl").rename(elsewhere)
    (path / "strehl").symlink_to(elsewhere, target_is_directory=True)
    before = {p: p.stat().st_mtime_ns for p in elsewhere.rglob("*")}
    with pytest.raises(ConfigError, match="strehl'? is a symbolic link") as err:
        run_sweep(parse_sweep(SWEEP), path, scheduler="none")
    assert "\n" not in str(err.value)
    assert {p: p.stat().st_mtime_ns for p in elsewhere.rglob("*")} == before


@needs_zarr
def test_show_plot_never_writes_through_a_link(store, tmp_path, capsys):
    victim = _victim(tmp_path)
    (tmp_path / "fig.png").symlink_to(victim)
    assert main(["show", str(store), "--plot", str(tmp_path / "fig.png")]) == 2
    _one_line(capsys, "fig.png", "symbolic link")
    assert victim.read_text() == "precious\n"
    assert main(["show", str(store), "--plot", str(tmp_path / "real.pdf")]) == 0
    assert (tmp_path / "real.pdf").read_bytes()[:5] == b"%PDF-"
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []


def _cli(*args) -> subprocess.CompletedProcess:
    env = os.environ | {"PYTHONPATH": SRC, "DSPGD_FFT_WORKERS": "1"}
    return subprocess.run([sys.executable, "-m", "dspgd", *map(str, args)], env=env,
                          capture_output=True, text=True, timeout=120)  # fmt: skip


@needs_zarr
@pytest.mark.parametrize("meta", ["zarr.json", "checksum/zarr.json"])
def test_truncated_zarr_metadata_is_one_line_without_asyncio_noise(store, tmp_path, meta):
    path = _copy_store(store, tmp_path / "s.zarr")
    f = path / meta
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    for args in (["show", path], ["show", path, "--verify"]):
        run = _cli(*args)
        assert run.returncode == 2, run.stderr
        assert run.stderr.startswith("dspgd: error: store ") and run.stderr.count("\n") == 1, (
            run.stderr
        )
        assert "delete the store" in run.stderr
    resume = (  # a resume of the sweep opens the store the same way
        "import sys\nfrom dspgd.config.sweep import parse_sweep\n"
        "from dspgd.study.sweep import run_sweep\nfrom dspgd.errors import ConfigError\n"
        f"try:\n    run_sweep(parse_sweep({SWEEP!r}), {str(path)!r}, scheduler='none')\n"
        "except ConfigError as err:\n    sys.exit(f'dspgd: error: {err}')\n"
    )
    env = os.environ | {"PYTHONPATH": SRC, "DSPGD_FFT_WORKERS": "1"}
    run = subprocess.run([sys.executable, "-c", resume], env=env, capture_output=True,
                         text=True, timeout=120)  # fmt: skip
    assert run.returncode == 1 and run.stderr.count("\n") == 1, run.stderr
    assert "delete the store" in run.stderr


@needs_zarr
@pytest.mark.parametrize("chunk", ["done/c/0/0/0", "checksum/c/0/1/1"])
def test_a_damaged_flag_or_checksum_chunk_is_recomputed(store, tmp_path, capsys, chunk):
    from dspgd.study.sweep import run_sweep
    from dspgd.study.zarr_store import verify

    path = _copy_store(store, tmp_path / "s.zarr")
    (path / chunk).write_bytes(b"garbage" * 3)  # fails to decompress
    good, bad = verify(path)
    assert good == 3 and len(bad) == 1 and "unreadable" in bad[0], bad
    assert main(["show", str(path)]) == 0
    assert "not trusted" in capsys.readouterr().out
    logs = []
    again = run_sweep(parse_sweep(SWEEP), path, scheduler="none", log=logs.append)
    assert len(again.written) == 1 and any("unreadable" in m and "recomputing" in m for m in logs)
    assert verify(path) == (4, [])
