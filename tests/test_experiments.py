"""Built-in experiments: reduced runs of all, output files and dims, resume, reproducibility."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr
from conftest import REDUCED

import dspgd.study.experiment as runner
from dspgd.config.io import load_config, parse_config
from dspgd.config.schema import gains_in_force
from dspgd.paper.figures import plot_experiment
from dspgd.paper.registry import builtin_path, paper_names
from dspgd.paper.report import View, write_report
from dspgd.study.compute import run_point
from dspgd.study.experiment import run_experiment, run_experiments
from dspgd.study.netcdf_store import open_results

SMALL = {"realizations": 2, "iterations": 3}

SMALL_TOML = """
[experiment]
name = "small"
methods = ["spgd", "dspgd2-pdi"]
realizations = 3
iterations = 4
residual_maps = 2
[[configuration]]
label = "8x8"
set = { "mirror.n_actuators" = 8 }
[[configuration]]
label = "R=0.1"
set = { "noise.metric" = 0.1 }
"""


@pytest.fixture(scope="module")
def paper_out(paper_reduced):
    """Every built-in experiment, reduced (3 screens, 30 iterations), through the CLI."""
    return paper_reduced


@pytest.mark.slow
@pytest.mark.parametrize("name", paper_names())
def test_reduced_experiment_outputs(paper_out, name):
    cfg = load_config(builtin_path(name), REDUCED)
    ds = open_results(paper_out / f"{name}.nc")
    assert (paper_out / f"{name}.png").stat().st_size > 10_000
    n_conf = len(cfg["configuration"])
    assert ds["strehl"].dims == ("method_name", "configuration", "realization", "iteration")
    shape = (len(cfg["experiment"]["methods"]), n_conf, REDUCED["realizations"],
             REDUCED["iterations"] + 1)  # fmt: skip
    assert ds["strehl"].shape == shape
    assert list(ds["method_name"].values) == cfg["experiment"]["methods"]
    assert list(ds.configuration.values) == [c["label"] for c in cfg["configuration"]]
    assert ds.attrs["seed"] == 1 and ds.attrs["dspgd_version"]
    # the resolved config, re-loadable, with every method's gains in force
    in_force = {m: gains_in_force(m, cfg) for m in cfg["experiment"]["methods"]}
    assert parse_config(ds.attrs["config"]) == {**cfg, "gains": in_force}
    s = ds["strehl"].values
    assert np.all((s > 0) & (s <= 1.0 + 1e-9))
    assert ds["residual"].dims == ("method_name", "configuration", "map_realization", "y", "x")
    assert len(list((paper_out / f"{name}.parts").glob("*.nc"))) == ds.sizes["method_name"] * n_conf


@pytest.mark.slow
def test_report_has_every_figure(paper_out):
    text = (paper_out / "REPORT.md").read_text()
    for name in paper_names():
        assert f"(`{name}`)" in text
    assert text.count("**holds**") + text.count("**does not hold**") + text.count("**partly**") > 20
    assert "Bandwidth estimate" in text and "| wfc |" in text


@pytest.mark.slow
def test_report_names_the_mirrors_and_the_way_each_verdict_fails(paper_out):
    """Fig. 11(b)'s title says 8 x 8, but the Shack-Hartmann methods (Fried registration)
    and the WFC drive the 9 x 9 Fried mirror: the summary table says so per row, as the
    results' actuator positions count (64 or 81). Every verdict that is not "holds" says
    which way it fails; the paper's header counts every verdict row."""
    import re

    text = (paper_out / "REPORT.md").read_text()
    part = text.split("(`fig11b`)", 1)[1].split("\n## ", 1)[0]
    mirror = {"dspgd1": "8 x 8", "dspgd2-pdi": "8 x 8", "dspgd2-sh": "9 x 9 Fried",
              "dspgd4": "9 x 9 Fried", "wfc": "9 x 9 Fried"}  # fmt: skip
    ds = open_results(paper_out / "fig11b.nc")
    for i, m in enumerate(ds["method_name"].values):
        n = int(np.isfinite(ds["actuator_x"].values[i, 0]).sum())
        assert n == {"8 x 8": 64, "9 x 9 Fried": 81}[mirror[str(m)]]
        assert f"| {m} | {ds.configuration.values[0]} | {mirror[str(m)]} |" in part
    verdict = re.compile(r"\*\*(holds|partly|does not hold)\*\*")
    rows = [ln for ln in text.splitlines() if verdict.search(ln)]
    for row in rows:
        if "**holds**" not in row:
            assert re.search(
                r"\*\*(partly|does not hold)\*\* \(3 realizations: indicative\): \w", row
            ), row
    tally = re.search(r"Verdicts: (\d+) hold, (\d+) partly, (\d+) do not hold", text)
    assert sum(map(int, tally.groups())) == len(rows)
    assert "issue" not in text.lower() and "docs/" not in text


def test_same_seed_same_results_and_chunking():
    cfg = load_config(builtin_path("fig9"), SMALL)
    pt = [p for p in runner.points(cfg) if p.method == "dspgd2-sh" and p.configuration == 2][0]
    whole = run_point(pt.method, pt.config, [0, 1, 2])
    again = run_point(pt.method, pt.config, [0, 1, 2])
    xr.testing.assert_identical(whole, again)
    q = list(runner.QUANTITIES)
    chunks = [run_point(pt.method, pt.config, r)[q] for r in ([2], [0, 1])]
    part = xr.concat(chunks, dim="realization", join="exact").sortby("realization")
    # what feeds back into the controller is bit-identical; float64 diagnostics are reduced
    # over differently shaped batches, so they agree to rounding (docs/design.md)
    np.testing.assert_array_equal(part["metric"].values, whole["metric"].values)
    for q in runner.QUANTITIES:
        np.testing.assert_allclose(part[q].values, whole[q].values, rtol=1e-12, atol=1e-14)
    other = load_config(builtin_path("fig9"), SMALL | {"seed": 2})
    pt2 = [p for p in runner.points(other) if p.method == "dspgd2-sh"][2]
    assert not np.array_equal(run_point(pt2.method, pt2.config, [0])["strehl"], whole["strehl"][:1])


def test_interrupted_run_resumes_without_recomputing(tmp_path, monkeypatch):
    cfg = parse_config(SMALL_TOML)
    calls = []
    fail_at = [3]
    real = runner.run_point

    def flaky(method, c, realizations, callback=None):
        calls.append(method)
        if len(calls) == fail_at[0]:
            raise RuntimeError("simulated crash")
        return real(method, c, realizations, callback)

    monkeypatch.setattr(runner, "run_point", flaky)
    with pytest.raises(RuntimeError, match="simulated crash"):
        run_experiment(cfg, tmp_path)
    assert len(list((tmp_path / "small.parts").glob("*.nc"))) == 2
    assert not (tmp_path / "small.nc").exists()
    calls.clear()
    fail_at[0] = None
    ds = run_experiment(cfg, tmp_path)
    assert calls == ["dspgd2-pdi", "dspgd2-pdi"]  # the two spgd points were on disk
    calls.clear()
    again = run_experiment(cfg, tmp_path)
    assert calls == []
    xr.testing.assert_identical(ds, again)
    monkeypatch.setattr(runner, "run_point", real)
    fresh = run_experiment(cfg, tmp_path / "fresh")
    for q in runner.QUANTITIES:
        np.testing.assert_array_equal(fresh[q].values, ds[q].values)
    changed = parse_config(SMALL_TOML.replace("iterations = 4", "iterations = 5"))
    monkeypatch.setattr(runner, "run_point", flaky)
    calls.clear()
    run_experiment(changed, tmp_path)
    assert len(calls) == 4  # other settings: nothing reused


def test_small_experiment_dataset_and_figure(tmp_path):
    cfg = parse_config(SMALL_TOML)
    ds = run_experiment(cfg, tmp_path)
    assert ds.sizes == {"method_name": 2, "configuration": 2, "realization": 3, "iteration": 5,
                        "map_realization": 2, "y": 128, "x": 128, "actuator": 64}  # fmt: skip
    assert ds["frames"].sel({"method_name": "spgd"}).values.tolist() == [[0, 2, 4, 6, 8]] * 2
    # metric noise changes what the controller sees, not the noiseless start
    assert np.allclose(ds["strehl"][:, 0, :, 0], ds["strehl"][:, 1, :, 0])
    assert not np.allclose(ds["metric"][0, 0, :, 1:], ds["metric"][0, 1, :, 1:])
    res = ds["residual"].values
    assert np.isnan(res[..., 0, 0]).all() and np.isfinite(res[..., 64, 64]).all()
    mean = np.nanmean(res, axis=(-2, -1))
    assert np.abs(mean).max() < 1e-5  # piston removed
    lim = ds["fitting_limit"].values
    assert np.all((lim > ds["strehl"].values[..., 0]) & (lim <= 1))
    assert plot_experiment(ds, tmp_path / "small.png").stat().st_size > 10_000
    text = write_report(tmp_path).read_text()
    assert "| spgd | R=0.1 |" in text


def test_view_convergence_rule():
    it = np.arange(101)
    curve = 0.2 + 0.7 * (1 - np.exp(-it / 10))  # 95 % of the gain at ln(20) * 10 = 30
    ds = xr.Dataset(
        {"strehl": (("method_name", "configuration", "realization", "iteration"),
                    curve[None, None, None, :].repeat(2, axis=2))},
        coords={"method_name": ["a"], "configuration": ["base"], "iteration": it},
    )  # fmt: skip
    v = View(ds)
    assert v.converged("a") == 30
    assert v.converged("a", level=0.5) == int(np.ceil(-10 * np.log(1 - 0.3 / 0.7)))
    assert v.converged("a", level=0.95) is None
    assert v.final("a") == pytest.approx(curve[-1])


def test_parallel_points_give_the_same_results(tmp_path):
    cfg = parse_config(SMALL_TOML)
    serial = run_experiment(cfg, tmp_path / "serial")
    parallel = run_experiment(cfg, tmp_path / "parallel", jobs=2)
    for q in (*runner.QUANTITIES, "fitting_limit", "residual", "frames"):
        np.testing.assert_array_equal(parallel[q].values, serial[q].values, err_msg=q)
    again = run_experiment(cfg, tmp_path / "parallel", jobs=2)  # resumes from the parts
    xr.testing.assert_identical(again, parallel)


def test_experiments_on_one_pool_give_each_its_own_results(tmp_path):
    """Two experiments whose points share one pool of 2 processes (``dspgd paper all -j 2``)
    give, file for file, what each gives alone in this process; each is combined (and
    reported to ``on_complete``) once, when its last point is in; a rerun after one part is
    lost recomputes that point only."""
    first = parse_config(SMALL_TOML)
    second = parse_config(SMALL_TOML.replace('name = "small"', 'name = "other"').replace(
        "iterations = 4", "iterations = 4\nseed = 4"))  # fmt: skip
    assert second["experiment"]["name"] == "other" and second["experiment"]["seed"] == 4
    alone = [run_experiment(cfg, tmp_path / "alone") for cfg in (first, second)]
    completed = []
    pooled = run_experiments([first, second], tmp_path / "pool", jobs=2,
                             on_complete=lambda e, ds: completed.append((e, ds)))  # fmt: skip
    assert sorted(e for e, _ in completed) == [0, 1]
    for a, b, (_, c) in zip(alone, pooled, sorted(completed, key=lambda x: x[0]), strict=True):
        assert b is c
        for q in (*runner.QUANTITIES, "fitting_limit", "residual", "frames"):
            np.testing.assert_array_equal(b[q].values, a[q].values, err_msg=q)
    assert not np.array_equal(pooled[0]["strehl"].values, pooled[1]["strehl"].values)
    lost = sorted((tmp_path / "pool" / "other.parts").glob("*.nc"))[0]
    lost.unlink()
    lines = []
    again = run_experiments([first, second], tmp_path / "pool", jobs=2, log=lines.append)
    n_points = len(pooled[0]["method_name"]) * len(pooled[0]["configuration"])
    assert sum("done earlier" in line for line in lines) == 2 * n_points - 1

    def numbers(ds):  # what the rerun measured of itself (time, memory) differs, by design
        return ds.drop_vars(["point_seconds", "peak_rss"]).assign_attrs(peak_rss_mb=None)

    for a, b in zip(again, pooled, strict=True):
        xr.testing.assert_identical(numbers(a), numbers(b))


def test_a_plant_fault_among_several_experiments_names_its_experiment(tmp_path, monkeypatch):
    """On a shared executor the error of a faulty point says which experiment it is in; the
    finished points of the others are kept."""
    from dspgd.loop import LoopInterrupted

    first = parse_config(SMALL_TOML)
    second = parse_config(SMALL_TOML.replace('name = "small"', 'name = "other"'))
    real = runner.run_point

    def faulty(method, cfg, realizations, callback=None):
        if cfg["experiment"]["name"] == "other":
            raise LoopInterrupted("iteration 2 of 4: the plant failed", None, 2)
        return real(method, cfg, realizations, callback=callback)

    monkeypatch.setattr(runner, "run_point", faulty)
    with pytest.raises(LoopInterrupted, match=r"^other: iteration 2 of 4: the plant failed$"):
        run_experiments([first, second], tmp_path)
    assert len(list((tmp_path / "small.parts").glob("*.nc"))) == 4
