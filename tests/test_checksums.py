"""Checksums cover everything a reader trusts: the configuration labels, ``configuration_set``
and the attributes of a results file and of each part (content digest, checked by
``open_results``, on resume and by ``dspgd show --verify``), and a sweep store's coordinates,
attributes and task checksums bound to their task (two tasks swapped together with their
checksums are caught, on a store written by a real Dask cluster). Real NetCDF and Zarr files,
altered byte by byte; files of an older dspgd (no digest) stay readable."""

from __future__ import annotations

import importlib.util
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

import dspgd.study.experiment as runner
from dspgd.cli.main import main
from dspgd.config.io import parse_config
from dspgd.config.sweep import parse_sweep
from dspgd.errors import ConfigError
from dspgd.study.experiment import run_experiment
from dspgd.study.integrity import DIGEST_ATTR, dataset_digest
from dspgd.study.netcdf_store import NetCDFStore, open_results, verify_netcdf

needs_zarr = pytest.mark.skipif(
    importlib.util.find_spec("zarr") is None, reason="sweeps need zarr 3 (Python >= 3.11)"
)

TINY = """
[experiment]
name = "tiny"
methods = ["spgd"]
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
set = { "noise.metric" = 0.3 }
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


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    ds = run_experiment(parse_config(TINY), out)
    return ds, out


def _copy(out: Path, dst: Path) -> Path:
    shutil.copytree(out, dst)
    return dst


def _swap_labels(path: Path) -> None:
    """Swap the bytes of the labels 'quiet' and 'noisy' where the configuration coordinate
    keeps them: the file still reads, its fletcher32 checksums still verify."""
    data = path.read_bytes()
    qs = [m.start() for m in re.finditer(b"quiet", data)]
    ns = [m.start() for m in re.finditer(b"noisy", data)]
    for q in qs:
        for n in ns:
            d = bytearray(data)
            d[q : q + 5], d[n : n + 5] = b"noisy", b"quiet"
            path.write_bytes(bytes(d))
            try:
                with xr.open_dataset(path, engine="netcdf4") as ds:
                    labels = [str(c) for c in ds["configuration"].values]
                    config = ds.attrs["config"]
            except Exception:  # noqa: BLE001 - an HDF5 structure was hit: try the next pair
                continue
            if labels == ["noisy", "quiet"] and config.index("quiet") < config.index("noisy"):
                return
    raise AssertionError("no swap of the two labels left the file readable")


def test_swapped_labels_pass_fletcher32_but_not_the_content_digest(run, tmp_path, capsys):
    clean, out = run
    path = _copy(out, tmp_path / "out") / "tiny.nc"
    _swap_labels(path)
    with xr.open_dataset(path, engine="netcdf4") as raw:  # what a reader without it sees
        raw = raw.load()  # HDF5 verifies the fletcher32 checksums: they pass
        assert raw["strehl"].encoding["fletcher32"]
        np.testing.assert_array_equal(
            raw["strehl"].sel(configuration="noisy").values,
            clean["strehl"].sel(configuration="quiet").values,
        )  # the quiet curve under the noisy label
    assert not np.array_equal(
        clean["strehl"].sel(configuration="noisy").values,
        clean["strehl"].sel(configuration="quiet").values,
    )
    assert "content digest mismatch" in verify_netcdf(path)
    assert main(["show", str(path), "--verify"]) == 1
    cap = capsys.readouterr()
    assert "content digest mismatch" in cap.err and "1 bad" in cap.out
    with pytest.raises(ConfigError, match="content digest mismatch") as err:
        open_results(path)
    assert "\n" not in str(err.value) and "delete it" in str(err.value)
    assert main(["export", str(path), "--fits", "-o", str(tmp_path / "fits")]) == 2
    assert capsys.readouterr().err.count("\n") == 1 and not (tmp_path / "fits").exists()


@pytest.mark.parametrize(
    "what", ["seed", "config", "configuration_set", "units of strehl", "iteration"]
)
def test_any_altered_coordinate_attribute_or_string_is_caught(run, tmp_path, what):
    import netCDF4

    _, out = run
    path = _copy(out, tmp_path / "out") / "tiny.nc"
    with netCDF4.Dataset(path, "a") as nc:  # rewritten through the netCDF library itself
        if what == "seed":
            nc.setncattr("seed", 12345)
        elif what == "config":
            nc.setncattr("config", nc.getncattr("config").replace("0.3", "0.2"))
        elif what == "configuration_set":
            v = nc["configuration_set"]
            v[0], v[1] = v[1], v[0]
        elif what == "units of strehl":
            nc["strehl"].setncattr("units", "%")
        else:
            nc["iteration"][1] = 7
    assert "content digest mismatch" in verify_netcdf(path)
    with pytest.raises(ConfigError, match="content digest mismatch"):
        open_results(path)


def test_the_digest_is_of_the_content_not_of_the_bytes(run, tmp_path):
    """Written again with another layout (no compression), the same content has the same
    digest; the digest written is the one of the Dataset read back."""
    clean, out = run
    ds = open_results(out / "tiny.nc")
    stored = ds.attrs.pop(DIGEST_ATTR)
    assert stored == dataset_digest(ds) and stored.startswith("dspgd-sha256-v1:")
    ds.to_netcdf(tmp_path / "plain.nc", engine="netcdf4")
    with xr.open_dataset(tmp_path / "plain.nc", engine="netcdf4") as back:
        assert dataset_digest(back.load()) == stored
    changed = ds.copy()
    changed["strehl"] = changed["strehl"].copy()
    changed["strehl"][0, 0, 0, 1] = np.nextafter(changed["strehl"].values[0, 0, 0, 1], 2)
    assert dataset_digest(changed) != stored  # one ulp of one value


def test_a_results_file_without_a_digest_is_read_and_verify_says_so(run, tmp_path, capsys):
    clean, out = run
    old = tmp_path / "old.nc"
    ds = open_results(out / "tiny.nc")
    del ds.attrs[DIGEST_ATTR]
    ds.to_netcdf(old, engine="netcdf4", encoding={v: {"fletcher32": True} for v in ds.data_vars
                                                  if ds[v].dtype.kind in "fiub"})  # fmt: skip
    back = open_results(old)  # an older dspgd's file: read
    np.testing.assert_array_equal(back["strehl"].values, clean["strehl"].values)
    assert main(["show", str(old), "--verify"]) == 1
    cap = capsys.readouterr()
    assert "no content digest" in cap.err and "Traceback" not in cap.err


def test_an_altered_part_with_a_matching_sha256_is_recomputed(run, tmp_path, monkeypatch):
    """The part's labels altered and its .sha256 written again to match: the content digest
    still catches it, on resume and in --verify."""
    import netCDF4

    from dspgd.study.integrity import file_digest

    clean, out = run
    out = _copy(out, tmp_path / "out")
    part = sorted((out / "tiny.parts").glob("*.nc"))[0]
    with netCDF4.Dataset(part, "a") as nc:
        nc.setncattr("point_seconds", 0.0)
    part.with_name(part.name + ".sha256").write_text(f"{file_digest(part)}  {part.name}\n")
    bad = NetCDFStore(out, "tiny").verify()
    assert len(bad) == 1 and part.name in bad[0] and "content digest mismatch" in bad[0]
    calls, logs = [], []
    real = runner.run_point
    monkeypatch.setattr(runner, "run_point", lambda *a, **k: calls.append(a[0]) or real(*a, **k))
    again = run_experiment(parse_config(TINY), out, log=logs.append)
    assert calls == ["spgd"] and any("content digest mismatch" in m for m in logs), logs
    np.testing.assert_array_equal(again["strehl"].values, clean["strehl"].values)
    assert NetCDFStore(out, "tiny").verify() == []


def test_two_parts_swapped_with_their_checksums_are_caught(run, tmp_path, monkeypatch):
    clean, out = run
    out = _copy(out, tmp_path / "out")
    a, b = sorted((out / "tiny.parts").glob("*.nc"))
    for p, q in ((a, b), (a.with_name(a.name + ".sha256"), b.with_name(b.name + ".sha256"))):
        tmp = p.with_name("swap")
        p.rename(tmp)
        q.rename(p)
        tmp.rename(q)
    bad = NetCDFStore(out, "tiny").verify()
    assert len(bad) == 2 and all("file name and key differ" in line for line in bad), bad
    calls = []
    real = runner.run_point
    monkeypatch.setattr(runner, "run_point", lambda *a, **k: calls.append(a[0]) or real(*a, **k))
    again = run_experiment(parse_config(TINY), out)
    assert len(calls) == 2  # both recomputed, none taken for the other
    for q in ("strehl", "metric", "residual"):
        np.testing.assert_array_equal(again[q].values, clean[q].values, err_msg=q)


# --- sweep stores -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def dask_store(tmp_path_factory):
    """A sweep store written by a real dask.distributed LocalCluster (2 worker processes)."""
    pytest.importorskip("distributed")
    from distributed import Client

    from dspgd.study.executors import local_cluster
    from dspgd.study.sweep import run_sweep

    path = tmp_path_factory.mktemp("dask") / "s.zarr"
    with local_cluster(2) as cluster, Client(cluster) as client:
        assert run_sweep(parse_sweep(SWEEP), path, scheduler=client).complete
    return path


def _task_files(store: Path, task: tuple[int, ...]) -> list[Path]:
    """The chunk files of the per-realization variables of one task (grid point index along
    ``mirror.n_actuators``, chunk) of SWEEP."""
    import json

    files = []
    for var in sorted(p.parent.name for p in store.glob("*/zarr.json")):
        meta = json.loads((store / var / "zarr.json").read_text())
        dims = meta.get("dimension_names") or meta.get("attributes", {}).get("_ARRAY_DIMENSIONS")
        if var in ("done", "checksum") or dims[0] != "method_name" or "realization" not in dims:
            continue
        key = [0] * len(dims)
        key[0], key[1] = 0, task[0]  # method_name, mirror.n_actuators
        key[dims.index("realization")] = task[1]
        files.append(store / var / "c" / Path(*map(str, key)))
    return files


def _swap_tasks(path: Path) -> None:
    """Swap the two tasks of the first grid point (chunks 0 and 1: realizations 0 and 1)
    together with their checksums; ``frames``, per point, is the same for both."""
    import zarr

    a, b = _task_files(path, (0, 0)), _task_files(path, (0, 1))
    assert sum(f.is_file() for f in a) > 5
    for fa, fb in zip(a, b, strict=True):  # a chunk of fill values only is not written
        da = fa.read_bytes() if fa.is_file() else None
        db = fb.read_bytes() if fb.is_file() else None
        for f, d in ((fa, db), (fb, da)):
            if d is None:
                f.unlink(missing_ok=True)
            else:
                f.write_bytes(d)
    checksum = zarr.open_group(str(path), mode="r+")["checksum"]
    ca, cb = int(checksum[0, 0, 0]), int(checksum[0, 0, 1])
    checksum[0, 0, 0], checksum[0, 0, 1] = cb, ca


@needs_zarr
def test_two_tasks_swapped_with_their_checksums_are_caught(dask_store, tmp_path, capsys):
    from dspgd.study.sweep import run_sweep
    from dspgd.study.zarr_store import verify

    path = tmp_path / "s.zarr"
    shutil.copytree(dask_store, path)
    assert verify(path) == (4, [])
    _swap_tasks(path)
    good, bad = verify(path)
    assert good == 2 and len(bad) == 2 and all("another task" in line for line in bad), bad
    assert main(["show", str(path), "--verify"]) == 1
    assert capsys.readouterr().err.count("dspgd: bad: task") == 2
    logs = []
    again = run_sweep(parse_sweep(SWEEP), path, scheduler="none", log=logs.append)
    assert len(again.written) == 2 and sum("recomputing" in m for m in logs) == 2
    assert verify(path) == (4, [])


@needs_zarr
@pytest.mark.parametrize("what", ["seed", "coordinate", "units"])
def test_altered_store_coordinates_or_attributes_are_caught(dask_store, tmp_path, capsys, what):
    import zarr

    from dspgd.study.zarr_store import open_store, verify

    path = tmp_path / "s.zarr"
    shutil.copytree(dask_store, path)
    group = zarr.open_group(str(path), mode="r+")
    if what == "seed":
        group.attrs["seed"] = 7
    elif what == "coordinate":
        group["mirror.n_actuators"][:] = [6, 4]  # the two grid points' labels swapped
    else:
        group["strehl"].attrs["units"] = "%"
    with pytest.raises(ConfigError, match="content digest mismatch") as err:
        open_store(path)
    assert "\n" not in str(err.value)
    good, bad = verify(path)
    assert good == 4 and len(bad) == 1 and "content digest mismatch" in bad[0]
    assert main(["show", str(path)]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    assert main(["show", str(path), "--verify"]) == 1


@needs_zarr
def test_a_store_of_an_older_dspgd_is_read_and_verified(dask_store, tmp_path, capsys):
    """No content digest and task checksums of the data alone (checksum scheme 1)."""
    import zarr

    from dspgd.quantities import SWEPT
    from dspgd.study.integrity import array_digest
    from dspgd.study.zarr_store import _region, store_sweep, verify

    path = tmp_path / "s.zarr"
    shutil.copytree(dask_store, path)
    group = zarr.open_group(str(path), mode="r+")
    del group.attrs[DIGEST_ATTR]
    del group.attrs["checksum_scheme"]
    sweep = store_sweep(xr.open_zarr(path, consolidated=False))
    for t in sweep.tasks():
        arrays = [np.asarray(group[n][_region(sweep, t, n)]) for n in SWEPT]
        group["checksum"][(*sweep.points[t.point].index, t.chunk)] = array_digest(arrays)
    assert verify(path) == (4, [])
    assert main(["show", str(path), "--verify"]) == 0
    cap = capsys.readouterr()
    assert "no content digest" in cap.err and "verified 4 written tasks" in cap.out
    assert main(["show", str(path)]) == 0
    _swap_tasks(path)  # checksums of the data alone: a swapped pair goes unnoticed
    assert verify(path) == (4, [])
