"""The scaling study (``dspgd paper scaling``): the statistics against known answers, and a
reduced run through the command line (stores, tuned-gain cache, reproducibility)."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from dspgd.errors import ConfigError
from dspgd.paper.scaling import (
    Fit,
    best_gain,
    bootstrap_indices,
    budget,
    censored_median,
    extended_tuning,
    first_reach,
    fit_exponent,
    fit_with_interval,
    held_gain_fits,
    interval,
    load_plan,
    next_gain,
    read_summary,
    tune_task,
    tuning_identity,
    verdict,
)
from dspgd.paper.scaling.tuning import _tuning_inputs

#: The committed state of the full study (results/scaling-full, its README).
STATE = Path(__file__).resolve().parents[1] / "results" / "scaling-full"

CHANNELS = np.array([64.0, 144.0, 256.0, 576.0, 1024.0])


def test_exact_power_law_gives_its_exponent():
    k = 3.7 * CHANNELS**0.5
    alpha, c = fit_exponent(CHANNELS, k)
    assert abs(alpha - 0.5) < 1e-9 and abs(c - 3.7) < 1e-9
    # every screen on the law: the bootstrap interval collapses onto it
    ks = [np.full(20, v) for v in k]
    f = fit_with_interval(CHANNELS, ks, bootstrap_indices(20, 200, 1))
    assert abs(f.alpha - 0.5) < 1e-9 and abs(f.low - 0.5) < 1e-9 and abs(f.high - 0.5) < 1e-9
    assert f.used == [int(v) for v in CHANNELS] and f.dropped == 0


def test_noisy_power_law_lies_in_its_interval():
    rng = np.random.default_rng(4)
    screens = 60
    # per-screen K scattered log-normally (30 %) about 5 n^0.5, the same screen factor at
    # every n (a hard screen is hard at every N) plus independent noise
    hard = np.exp(0.3 * rng.standard_normal(screens))
    ks = [5 * n**0.5 * hard * np.exp(0.1 * rng.standard_normal(screens)) for n in CHANNELS]
    f = fit_with_interval(CHANNELS, ks, bootstrap_indices(screens, 1000, 2))
    assert f.low <= 0.5 <= f.high
    assert 0.0 < f.high - f.low < 0.15  # informative: it excludes alpha = 1 by far
    assert "consistent with sqrt(n)" in verdict(f)


def test_first_reach_and_censoring():
    s = np.array([[0.2, 0.5, 0.85, 0.9], [0.2, 0.3, 0.4, 0.5], [0.9, 0.9, 0.9, 0.9]])
    k = first_reach(s, np.array([0.8, 0.8, 0.8]))
    assert k.tolist() == [2.0, math.inf, 0.0]
    # the median orders censored screens (inf) above the observed ones
    assert censored_median(np.array([3.0, 1.0, np.inf, 2.0, np.inf])) == 3.0  # 2 of 5
    assert censored_median(np.array([3.0, 1.0, np.inf, np.inf, np.inf])) == math.inf  # 3 of 5
    assert censored_median(np.array([4.0, 1.0, np.inf, 2.0])) == 3.0  # 1 of 4: (2 + 4) / 2
    assert censored_median(np.array([4.0, 1.0, np.inf, np.inf])) == math.inf  # half of 4
    lo, hi = interval(np.array([1.0, 2.0, 3.0, np.inf] * 10))
    assert lo == 1.0 and hi == math.inf  # a censored bound stays censored


def test_censored_point_drops_out_of_the_fit():
    ks = [np.full(5, 10.0), np.full(5, 20.0), np.array([1e3, np.inf, np.inf, np.inf, 1.0])]
    f = fit_with_interval([64, 256, 1024], ks, bootstrap_indices(5, 50, 3))
    assert f.used == [64, 256] and abs(f.alpha - 0.5) < 1e-9


def test_a_gain_switch_leaves_the_held_gain_exponents_free_of_it():
    # K = 2 n^0.5 while the tuned gain is 64, then 4x slower after a switch to 16 (a step
    # of the grid): the whole-axis fit carries the jump, each held-gain run does not
    gains = [64.0, 64.0, 64.0, 16.0, 16.0]
    k = 2 * CHANNELS**0.5 * np.array([1, 1, 1, 4, 4])
    ks = [np.full(10, v) for v in k]
    idx = bootstrap_indices(10, 100, 5)
    whole = fit_with_interval(CHANNELS, ks, idx)
    assert whole.alpha > 0.8
    held = held_gain_fits(list(CHANNELS), gains, ks, idx)
    assert [g for g, _ in held] == [64.0, 16.0]
    assert [f.used for _, f in held] == [[64, 144, 256], [576, 1024]]
    for _, f in held:
        assert abs(f.alpha - 0.5) < 1e-9 and abs(f.low - 0.5) < 1e-9 and abs(f.high - 0.5) < 1e-9
    # a run of one value gives no fit; one gain throughout gives the whole-axis fit
    assert held_gain_fits(list(CHANNELS), [1, 4, 1, 4, 1], ks, idx) == []
    ((g, same),) = held_gain_fits(list(CHANNELS), [8.0] * 5, ks, idx)
    assert g == 8.0 and same == whole


def test_verdict_rule():
    assert verdict(Fit(0.5, 1.0, 0.4, 0.6)).startswith("consistent with sqrt(n)")
    assert verdict(Fit(1.0, 1.0, 0.9, 1.1)).startswith("consistent with n (alpha = 1)")
    assert verdict(Fit(0.8, 1.0, 0.4, 1.2)).startswith("undecided")
    assert "grows faster than n^1" in verdict(Fit(1.5, 1.0, 1.3, 1.7))
    assert "slower than n^0.5" in verdict(Fit(0.1, 1.0, 0.0, 0.2))
    assert verdict(Fit(math.nan, math.nan)).startswith("no verdict")
    trusted = Fit(0.5, 1.0, 0.4, 0.6, dropped=25, replicates=1000)
    assert verdict(trusted).startswith("consistent")
    assert "censored in 26 of 1000" in verdict(Fit(0.5, 1.0, 0.4, 0.6, dropped=26, replicates=1000))


def test_builtin_plan_covers_the_grid():
    plan = load_plan()
    ns = sorted({c.n_actuators for c in plan.cases if c.axis == "mirror"})
    assert ns == [8, 12, 16, 24, 32, 48, 64] and not plan.skipped  # 192 px: every N divides
    assert plan.realizations >= 50
    methods = {c.method for c in plan.cases if c.axis == "mirror"}
    assert {"spgd", "adam-spgd", "dspgd2-pdi", "dspgd2-sh", "dspgd4"} <= methods
    quick = load_plan(quick=True)
    assert len(quick.cases) < len(plan.cases) and quick.realizations < plan.realizations
    assert budget({"iterations": 600, "exponent": 2.0}, 16, "mirror", 1.0, 20000) == 2400


def test_bad_study_is_one_line(tmp_path):
    bad = tmp_path / "s.toml"
    bad.write_text(
        STUDY.replace(
            'methods = ["spgd"]\n\n[scaling.mirror', 'methods = ["nope"]\n\n[scaling.mirror'
        )
    )
    with pytest.raises(ConfigError, match=r"^scaling.mirror.methods = 'nope': unknown method"):
        load_plan(bad)
    bad.write_text(STUDY.replace("factors = [0.25, 1.0]", "factors = [0.25, 1.0]\nextend = 1.5"))
    with pytest.raises(ConfigError, match=r"^scaling.tuning.extend = 1.5: must be a whole number"):
        load_plan(bad)


def test_a_best_gain_on_the_grid_edge_is_followed_beyond_it():
    """The grid (spgd's default gamma 64 times 1/4, 1, 4) is extended by its end ratio (x4
    above, /4 below) while the best score is on an edge, at most ``limit`` times per side,
    never past the gain's declared maximum; a diverged value (None) ends the extension."""
    grid = [16.0, 64.0, 256.0]
    assert next_gain("spgd", grid, grid, [0.3, 0.5, 0.4], 2) is None  # interior
    assert next_gain("spgd", grid, grid, [0.3, 0.4, 0.5], 2) == 1024.0
    assert next_gain("spgd", grid, grid, [0.5, 0.4, 0.3], 2) == 4.0
    assert next_gain("spgd", grid, grid, [0.3, 0.4, 0.5], 0) is None
    up = [*grid, 1024.0, 4096.0]
    assert next_gain("spgd", grid, up, [0.1, 0.2, 0.3, 0.4, 0.5], 2) is None  # limit reached
    assert next_gain("spgd", grid, [*grid, 1024.0], [0.3, 0.4, 0.5, None], 2) is None
    assert next_gain("spgd", grid, grid, [0.1, 0.2, 0.3], 2, maximize=False) == 4.0
    assert best_gain(grid, [0.5, 0.5, None]) == 16.0 and best_gain(grid, [None] * 3) is None
    # a gain with a declared maximum (modal-sensorless' gain, a fraction of the fitted
    # correction, <= 2) is clipped at it and stops there
    ms = [0.25, 1.0]
    assert next_gain("modal-sensorless", ms, ms, [0.1, 0.2], 2) == 2.0
    assert next_gain("modal-sensorless", ms, [*ms, 2.0], [0.1, 0.2, 0.3], 2) is None
    # the replay of a cached record: continued where it needs values, cut back where a lower
    # limit would not have reached its extensions
    rec = {"values": up, "scores": [0.1, 0.2, 0.3, 0.4, 0.5]}
    assert extended_tuning("spgd", grid, rec, 2) == (up, [])
    assert extended_tuning("spgd", grid, rec, 1) == ([*grid, 1024.0], [])
    assert extended_tuning("spgd", grid, rec, 3) == ([*up, 16384.0], [16384.0])
    assert extended_tuning("spgd", grid, {}, 2) == (grid, grid)


@pytest.mark.slow
def test_extended_tuning_equals_the_tuning_of_the_extended_grid(tmp_path):
    """A study whose grid is far below the optimum (gamma 0.64 and 2.56 on spgd) extends it
    twice (x4 each); the merged scores are exactly those of one tuning over the whole
    extended grid (same screens, same perturbations), and the tuned gain is its best."""
    from dspgd.cli.main import main

    cfg = tmp_path / "tiny.toml"
    cfg.write_text(
        STUDY.replace("factors = [0.25, 1.0]", "factors = [0.01, 0.04]\nextend = 2")
        .replace("last_modes = [6, 10]", "last_modes = [6]")
        .replace("n_actuators = [4, 8]", "n_actuators = [4]")
    )
    out = tmp_path / "a"
    assert main(["run", str(cfg), "-o", str(out), "--scheduler", "none", "-q"]) == 0
    doc = json.loads((out / "tuning.json").read_text())
    rec = doc["cases"]["mirror-spgd-N04"]
    assert rec["values"] == [0.64, 2.56, 10.24, 40.96] and rec["extended"] == [10.24, 40.96]
    plan = load_plan(cfg)
    case = next(c for c in plan.cases if c.key == "mirror-spgd-N04")
    pcfg, _, its, reals = _tuning_inputs(plan, case)
    whole = tune_task("spgd", pcfg, rec["values"], its, reals)
    assert whole["scores"] == rec["scores"] and whole["value"] == rec["value"]
    assert rec["edge"] == (rec["value"] == 40.96)
    assert doc["runs"][0]["tuned"] == 2 and doc["runs"][0]["extended"] >= 2


STUDY = """
[experiment]
name = "tiny-scaling"
methods = ["spgd"]
seed = 3

[pupil]
n_pix = 16

[aberration]
kind = "zernike"
last_mode = 10
rms = 0.8

[sweep]
realizations = 3
chunk = 2

[scaling]
bootstrap = 100
max_iterations = 40

[scaling.mirror]
n_actuators = [4, 8]
methods = ["spgd"]

[scaling.mirror.budget]
spgd = { iterations = 15, exponent = 1.0 }

[scaling.modes]
n_actuators = 8
last_modes = [6, 10]
methods = ["sspgd"]

[scaling.modes.budget]
sspgd = { iterations = 8, exponent = 0.0 }

[scaling.tuning]
realizations = 1
factors = [0.25, 1.0]
"""


def _numbers(path):
    doc = json.loads((path / "scaling.json").read_text())
    doc.pop("seconds")  # wall times
    doc.pop("cost")
    return doc


@pytest.mark.slow
def test_reduced_study_through_the_cli(tmp_path, capsys):
    """Two N and two M, 3 screens, a few iterations, in this process: the stores, the tuned
    gains in them and in the cache, a rerun that resumes, and the same numbers again from a
    fresh folder (tuning included). About 20 s of CPU (three runs; most of it is the Zarr
    stores' creation and the figure)."""
    pytest.importorskip("zarr")
    from dspgd.cli.main import main
    from dspgd.study.zarr_store import done_mask, open_store

    cfg = tmp_path / "tiny.toml"
    cfg.write_text(STUDY)
    out = tmp_path / "a"
    assert main(["run", str(cfg), "-o", str(out), "--scheduler", "none", "-q"]) == 0
    tuned = json.loads((out / "tuning.json").read_text())["cases"]
    keys = {
        "mirror-spgd-N04": "spgd",
        "mirror-spgd-N08": "spgd",
        "modes-sspgd-M03": "sspgd",
        "modes-sspgd-M07": "sspgd",
    }
    assert sorted(tuned) == sorted(keys)
    for key, method in keys.items():
        ds = open_store(out / "stores" / f"{key}.zarr")
        assert done_mask(ds).all() and ds.sizes["realization"] == 3
        assert f"[gains.{method}]" in ds.attrs["config"]
        assert f"gamma = {tuned[key]['value']!r}" in ds.attrs["config"]
        assert np.isfinite(ds["fitting_limit"].values).all()
        ds.close()
    assert (out / "SCALING.md").read_text().startswith("# Scaling study")
    assert (out / "scaling.png").stat().st_size > 10_000
    first = _numbers(out)
    assert {f["method"] for f in first["fits"]} == {"spgd", "sspgd"}
    channels = {c["key"]: c["channels"] for c in first["cases"]}
    assert channels["mirror-spgd-N04"] == 16 and channels["modes-sspgd-M07"] == 7
    budgets = {c["key"]: c["budget"] for c in first["cases"]}
    assert budgets["mirror-spgd-N04"] == 8 and budgets["mirror-spgd-N08"] == 15
    # a held-gain fit covers only cases tuned to its gain, two at least, and there is one
    # per run of neighbouring cases with one tuned gain (counted here from the cases)
    runs = 0
    for axis, method in {(c["axis"], c["method"]) for c in first["cases"]}:
        g = [c["gain"] for c in first["cases"] if (c["axis"], c["method"]) == (axis, method)]
        starts = [i for i in range(len(g) - 1) if g[i] == g[i + 1] and (i == 0 or g[i - 1] != g[i])]
        runs += len(starts)
    assert runs >= 1 and len(first["held_gain_fits"]) == runs * len(first["levels"])
    for h in first["held_gain_fits"]:
        at = [c for c in first["cases"] if c["method"] == h["method"] and c["axis"] == h["axis"]]
        on = [c for c in at if (c["channels"] if c["axis"] == "mirror" else c["x"]) in h["used"]]
        assert len(on) == len(h["used"]) and all(c["gain"] == h["gain"] for c in on)
        assert len(on) >= 2 or not math.isfinite(h["alpha"])
    # a rerun resumes: no retuning, no case recomputed (their summaries), the same numbers
    stamp = (out / "tuning.json").stat().st_mtime_ns
    capsys.readouterr()
    assert main(["run", str(cfg), "-o", str(out), "--scheduler", "none"]) == 0
    said = capsys.readouterr().out
    assert "4 tuned gains read" in said and "4 cases read from their summaries" in said
    assert "tuned mirror" not in said
    assert (out / "tuning.json").stat().st_mtime_ns == stamp and _numbers(out) == first
    # same seed, fresh folder: the same numbers (tuning included)
    again = tmp_path / "b"
    assert main(["run", str(cfg), "-o", str(again), "--scheduler", "none", "-q"]) == 0
    assert _numbers(again) == first
    # the case summaries carry a finished study without its stores (a folder moved to
    # another machine keeps only tuning.json and cases/): nothing is computed, the same
    # numbers; a tampered summary fails its checksum, and that case alone is recomputed
    shutil.rmtree(again / "stores")
    bad = again / "cases" / "modes-sspgd-M03.json"
    doc = json.loads(bad.read_text())
    assert len(doc["levels"]["0.8"]["iterations"]) == 3 and doc["run"]["tasks_written"] == 2
    doc["fitting_limit"][0] *= 0.5
    bad.write_text(json.dumps(doc))
    capsys.readouterr()
    assert main(["run", str(cfg), "-o", str(again), "--scheduler", "none"]) == 0
    said = capsys.readouterr().out
    assert "3 cases read from their summaries" in said and "tuned mirror" not in said
    assert sorted(p.name for p in (again / "stores").iterdir()) == ["modes-sspgd-M03.zarr"]
    assert json.loads(bad.read_text())["fitting_limit"][0] != doc["fitting_limit"][0]
    assert _numbers(again) == first
    runs = json.loads((again / "tuning.json").read_text())["runs"]
    assert [r["tuned"] for r in runs] == [4] and runs[0]["seconds"] > 0
    cost = json.loads((again / "scaling.json").read_text())["cost"]
    assert cost["tuning_runs"] == 1 and not cost["not_timed"] and not cost["partial"]
    assert abs(cost["total_seconds"] - cost["tuning_seconds"] - cost["sweep_seconds"]) < 0.11
    assert "Measured duration of the whole study" in (again / "SCALING.md").read_text()


def test_quick_is_only_for_studies(tmp_path, capsys):
    from dspgd.cli.main import main

    assert main(["paper", "fig4", "--quick", "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("dspgd: error: --quick: only for the studies (") and "scaling" in err
    assert "\n" not in err and not (tmp_path / "o").exists()


@pytest.mark.slow
def test_diagnostics_every_k_resolves_k_to_k(tmp_path):
    """``scaling.evaluations`` sets each case's ``[diagnostics] every``: the loop the
    controller sees is the same, the true Strehl at the evaluated iterations is
    bit-identical to the every-iteration run's, and K is the first evaluated iteration at
    the level (never below the every-iteration K; at most k - 1 above it where the curve
    stays at the level). The tuning is not an input of it (same gains, same cache
    identity)."""
    pytest.importorskip("zarr")
    from dspgd.loop import diagnosed_iterations
    from dspgd.paper.censored import first_reach
    from dspgd.paper.scaling import load_plan, run_study, store_path, tuning_identity
    from dspgd.study.zarr_store import open_store

    one = tmp_path / "one.toml"
    one.write_text(STUDY)
    few = tmp_path / "few.toml"
    few.write_text(STUDY.replace("max_iterations = 40\n", "max_iterations = 40\nevaluations = 4\n"))
    p1, pk = load_plan(one), load_plan(few)
    assert [c.every for c in p1.cases] == [1, 1, 1, 1]
    assert [c.every for c in pk.cases] == [2, 3, 2, 2]  # budgets 8, 15, 8, 8
    for a, b in zip(p1.cases, pk.cases, strict=True):
        assert tuning_identity(p1, a) == tuning_identity(pk, b)
    r1, _ = run_study(p1, tmp_path / "a", scheduler="none")
    rk, _ = run_study(pk, tmp_path / "b", scheduler="none")
    assert [c["gain"] for c in r1["cases"]] == [c["gain"] for c in rk["cases"]]
    reached = 0
    for case, c1, ck in zip(pk.cases, r1["cases"], rk["cases"], strict=True):
        assert ck["every"] == case.every and c1["every"] == 1
        s1, sk = (
            np.asarray(open_store(store_path(d, case))["strehl"].values)[0]
            for d in (tmp_path / "a", tmp_path / "b")
        )
        seen = diagnosed_iterations(case.iterations, case.every)
        assert np.array_equal(sk[:, seen], s1[:, seen]) and np.isnan(sk[:, ~seen]).all()
        fl = np.asarray(open_store(store_path(tmp_path / "a", case))["fitting_limit"].values)[0]
        for level in (0.5, 0.8):
            k1, kk = first_reach(s1, level * fl), first_reach(sk, level * fl)
            masked = np.where(seen, s1, np.nan)
            assert np.array_equal(kk, first_reach(masked, level * fl))
            assert (kk >= k1).all()  # never earlier; inf where the evaluated ones miss it
            reached += int(np.isfinite(kk).sum())
    assert reached > 0  # the comparison is not empty


def test_the_committed_state_of_the_full_study_is_intact():
    """``results/scaling-full`` holds the project's run of the full study (``tuning.json``
    and ``cases/``): every tuned gain and every case summary is of a case of the built-in
    plan, with the identity the code computes for it today and an intact checksum, so that
    ``dspgd paper scaling`` started from a copy of that state computes only what is missing.
    A change of the study's config or code that changes a number fails here: the state is
    then stale and must be recomputed, not reused."""
    plan = load_plan()
    cases = {c.key: c for c in plan.cases}
    tuned = json.loads((STATE / "tuning.json").read_text())["cases"]
    assert tuned and set(tuned) <= set(cases)
    limit = plan.settings["tuning"]["extend"]
    for key, t in tuned.items():
        assert t["identity"] == tuning_identity(plan, cases[key]), key
        # settled by today's procedure: no grid extension pending, the best value kept
        grid = _tuning_inputs(plan, cases[key])[1]
        values, missing = extended_tuning(cases[key].method, grid, t, limit)
        assert not missing and values == t["values"], key
        assert t["value"] == best_gain(t["values"], t["scores"], t.get("maximize", True)), key
    for path in sorted((STATE / "cases").glob("*.json")):
        doc = read_summary(plan, STATE, cases[path.stem], tuned)
        assert doc is not None, f"{path.name}: checksum or identity does not match"
        assert doc["screens"] == plan.realizations and doc["run"]["seconds"] > 0
