"""The bandwidth study: its plan, its numbers (crossings, rates, the integrator's theory),
the plant's latency option and the study run end to end through ``dspgd run`` (resumed)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from dspgd.errors import ConfigError
from dspgd.methods import System, get_method
from dspgd.optics.pupil import Pupil
from dspgd.optics.turbulence import FrozenFlow, ZernikeAR1
from dspgd.paper import registry
from dspgd.paper.bandwidth import (
    DELTA_UNIT,
    crossing,
    delta_grid,
    integrator_crossing,
    integrator_rejection,
    load_plan,
    rate_needed,
)
from dspgd.plant.aberrations import ModalProcess
from dspgd.random import BatchRNG


def test_registered_and_dispatched():
    assert "bandwidth" in registry.study_names()
    assert registry.select("bandwidth") == ["bandwidth"]
    assert registry.study_kind({"bandwidth": {}}) == "bandwidth"
    assert registry.study_kind({"scaling": {}}) == "scaling"
    assert registry.study_kind({"experiment": {}}) is None


def test_builtin_plan_and_quick():
    full = load_plan()
    s = full.settings
    # the delta grid covers every (wind, rate, overhead) of the study, 1 mm (Fig. 13) on it
    deltas = [d for _, d in delta_grid(s)]
    assert deltas[0] <= min(s["wind_speeds"]) / max(s["rates"])
    most = max(s["overhead_us"].values()) * 1e-6
    assert deltas[-1] >= max(s["wind_speeds"]) * (1 / min(s["rates"]) + most)
    assert any(math.isclose(d, DELTA_UNIT) for d in deltas)
    assert {"spgd", "dspgd2-pdi", "dspgd4", "wfc"} <= set(s["methods"])
    assert s["latencies"] == [0, 1, 2]
    # the overhead default is docs/bench.md's measured value per frame at N = 8 (replay
    # devices, the compiled path)
    assert s["overhead_us"]["spgd"] == 21.4 and s["overhead_us"]["dspgd4"] == 42.4
    assert s["overhead_us"]["wfc"] == 41.8 and s["overhead_us"]["modal-sensorless"] == 21.4
    quick = load_plan(quick=True)
    assert quick.quick and len(quick.tasks()) < len(full.tasks()) / 20
    assert quick.setup.n_pix == 64 and full.setup.n_pix == 128


@pytest.mark.parametrize(
    ("table", "key", "value", "needle"),
    [
        ("bandwidth", "methods", ["nope"], "bandwidth.methods"),
        ("bandwidth", "levels", [1.5], "bandwidth.levels"),
        ("bandwidth", "latencies", [-1], "bandwidth.latencies"),
        ("turbulence", "kinds", ["frozen-9"], "turbulence.kinds"),
        ("quick", "colour", 1, "quick.colour"),
    ],
)
def test_config_errors_are_one_line(tmp_path, table, key, value, needle):
    import tomli_w

    from dspgd._compat import tomllib

    raw = tomllib.loads(registry.study_path("bandwidth").read_text())
    raw[table][key] = value
    path = tmp_path / "bad.toml"
    path.write_text(tomli_w.dumps(raw))
    with pytest.raises(ConfigError) as err:
        load_plan(path, quick=table == "quick")
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_crossing_and_rates():
    d = np.array([1e-4, 1e-3, 1e-2, 1e-1])
    ratio = np.array([0.95, 0.9, 0.5, 0.1])
    # the level is met on the grid: delta* is the grid value; between: log-linear
    assert crossing(d, ratio, 0.5) == pytest.approx(1e-2, rel=1e-12)
    assert crossing(d, ratio, 0.7) == pytest.approx(math.sqrt(1e-3 * 1e-2), rel=1e-9)
    assert crossing(d, ratio, 0.99) == 0.0  # censored low: never held
    assert crossing(d, ratio, 0.05) == math.inf  # censored high: held everywhere
    # rate needed: V / delta* without overhead; 1 / (delta* / V - o) with it
    assert rate_needed(1e-3, 2.0, 0.0) == pytest.approx(2000.0)
    assert rate_needed(1e-3, 2.0, 250e-6) == pytest.approx(4000.0)
    assert rate_needed(1e-3, 4.0, 250e-6) == math.inf  # the overhead alone moves delta*
    assert rate_needed(0.0, 1.0, 0.0) == math.inf


def test_verdict_rule():
    from dspgd.paper.bandwidth import PAPER_BAND, verdict_text

    assert PAPER_BAND == (20.0, 80.0)
    assert verdict_text(40.0, 25.0, 60.0, False).startswith("consistent")
    assert verdict_text(30.0, 10.0, 90.0, False).startswith("consistent")  # meets the band
    assert "smaller" in verdict_text(8.0, 5.0, 12.0, False)
    assert "larger" in verdict_text(200.0, 120.0, math.inf, False)  # open above, still decided
    assert verdict_text(7.0, 5.0, math.inf, False).startswith("not decided")
    assert verdict_text(40.0, 25.0, 60.0, True).startswith("not measurable")


def _curve(method, deltas, ratio, boot):
    return {"turbulence": "frozen-1", "method": method, "latency": 0,
            "deltas": list(deltas), "ratio": list(ratio), "_boot": boot}  # fmt: skip


def test_half_ceiling_is_the_bandwidth_whatever_the_ceiling():
    """The correction bandwidth is where the ratio, past its peak, falls to half of its
    largest value: the same for a curve scaled by any ceiling, log-linear between grid
    values, inf when the curve never falls to half, one crossing per bootstrap replicate."""
    from dspgd.paper.bandwidth import CEILING_FRACTION, half_ceiling

    assert CEILING_FRACTION == 0.5
    d = np.array([1e-5, 1e-4, 1e-3, 1e-2, 1e-1])
    shape = np.array([1.0, 0.98, 0.7, 0.35, 0.1])  # half between 1e-3 and 1e-2
    expected = math.exp(math.log(1e-3) + (0.7 - 0.5) / (0.7 - 0.35) * math.log(10))
    for ceiling in (0.95, 0.45, 0.1):
        boot = np.stack([ceiling * shape, ceiling * shape**2], axis=1)  # (n_k, n_boot)
        got = half_ceiling(d, ceiling * shape, boot)
        assert got["delta_star"] == pytest.approx(expected, rel=1e-12)
        assert got["ceiling"] == pytest.approx(ceiling) and got["censored"] is None
        # the second replicate, shape^2 (0.9604 and 0.49 at 1e-4 and 1e-3), halves earlier
        x = (0.9604 - 0.5) / (0.9604 - 0.49)
        assert got["_boot"][1] == pytest.approx(math.exp(math.log(1e-4) + x * math.log(10)))
    flat = half_ceiling(d, np.full(5, 0.4), np.full((5, 2), 0.4))
    assert flat["delta_star"] == math.inf and flat["censored"] == "high"
    # a curve that peaks after the slowest turbulence: the ceiling is its peak, and the
    # crossing is read after it (0.8 -> 0.4 is half of the peak 0.8, at 1e-2 exactly)
    rising = np.array([0.6, 0.8, 0.7, 0.4, 0.1])
    got = half_ceiling(d, rising, np.stack([rising, rising], axis=1))
    assert got["ceiling"] == 0.8 and got["delta_star"] == pytest.approx(1e-2, rel=1e-12)
    assert np.isnan(half_ceiling(d, np.full(5, np.nan), np.full((5, 1), np.nan))["delta_star"])


def test_verdict_compares_bandwidths_where_the_limit_cannot():
    """A DSPGD curve whose ceiling (0.45 of the fitting limit) is below the 50 % level has
    no rate for that level ("not measurable"), while its bandwidth against a WFC curve of
    the same shape 40 times wider in delta gives the ratio 40: consistent with the paper;
    10 times wider gives 10: smaller than the paper's."""
    from dspgd.paper.bandwidth import bandwidths, verdict
    from dspgd.paper.bandwidth.analysis import _needed

    plan = load_plan()
    d = DELTA_UNIT * 2.0 ** np.arange(-7, 8)

    def shape(x):
        return 1 / (1 + (x / 1e-3) ** 2)  # half at 1 mm

    for wider, word in ((40.0, "consistent"), (10.0, "smaller")):
        boot = np.stack([shape(d * f) for f in np.linspace(0.9, 1.1, 21)], axis=1)
        boot_w = np.stack([shape(d / wider * f) for f in np.linspace(0.9, 1.1, 21)], axis=1)
        ours = _curve("dspgd2-pdi", d, 0.45 * shape(d), 0.45 * boot)
        theirs = _curve("wfc", d, 0.95 * shape(d / wider), 0.95 * boot_w)
        rows = verdict(plan, _needed(plan, [ours, theirs]), bandwidths([ours, theirs]))
        ceiling = next(r for r in rows if r["basis"] == "ceiling")
        assert ceiling["ratio"] == pytest.approx(wider, rel=0.02)
        assert word in ceiling["verdict"], ceiling
        half = next(r for r in rows if r["basis"] == "limit" and r["level"] == 0.5)
        assert half["verdict"].startswith("not measurable")
        # the per-method table: delta½ of each curve, 1 / delta½ frames/s per m/s of wind
        b_ours, b_theirs = bandwidths([ours, theirs])
        assert b_ours["ceiling"] == pytest.approx(0.45 * shape(d[0]))
        assert b_theirs["delta_half"] / b_ours["delta_half"] == pytest.approx(ceiling["ratio"])
        assert b_ours["rate_per_wind"] == pytest.approx(1 / b_ours["delta_half"])
        lo, hi = b_ours["delta_interval"]
        assert lo <= b_ours["delta_half"] <= hi


def test_integrator_theory():
    """|1 / (1 + g z^-1 / (1 - z^-1))|^2 = 1 at cos(2 pi nu) = 1 - g / 2 (d = 1)."""
    for g in (0.2, 0.5, 1.0):
        expected = math.acos(1 - g / 2) / (2 * math.pi)
        assert integrator_crossing(g, 1) == pytest.approx(expected, abs=1e-5)
        assert integrator_rejection(np.array([expected]), g, 1)[0] == pytest.approx(1, abs=1e-9)
    # low frequencies: (2 pi nu / g)^2; a longer delay crosses earlier
    assert integrator_rejection(np.array([1e-4]), 0.5)[0] == pytest.approx(
        (2 * math.pi * 1e-4 / 0.5) ** 2, rel=1e-3
    )
    assert integrator_crossing(0.5, 2) < integrator_crossing(0.5, 1)


def test_crossing_0db_reads_the_integrators_crossing():
    """The study's 0 dB reading (quarter-octave bands, log-log interpolation) on the
    integrator's own rejection: within 3 % of the exact crossing; a loop that never rejects
    reads 0 and one below 0 dB everywhere reads NaN."""
    from dspgd.paper.bandwidth import crossing_0db

    nu = np.arange(1, 513) / 1024
    for g in (0.3, 0.5):
        got = crossing_0db(nu, integrator_rejection(nu, g))
        assert got == pytest.approx(integrator_crossing(g), rel=0.03)
    assert crossing_0db(nu, np.full(nu.size, 2.0)) == 0.0
    assert math.isnan(crossing_0db(nu, np.full(nu.size, 0.5)))


def test_plant_depends_on_wind_over_rate_only():
    """The study's grid in delta = V / f: (V, f) and (2 V, 2 f) give the same turbulence."""
    pupil = Pupil(n_pix=32, diameter=0.8)
    a = FrozenFlow(pupil, 6.0, 1.0, 1000.0, batch=2, seed=BatchRNG(4, range(2)))
    b = FrozenFlow(pupil, 6.0, 2.0, 2000.0, batch=2, seed=BatchRNG(4, range(2)))
    for k in (0, 7, 33):
        np.testing.assert_array_equal(a.phase(k), b.phase(k))
    m1 = ZernikeAR1(1.0, frame_rate=1000.0, max_radial_order=4)
    m2 = ZernikeAR1(2.0, frame_rate=2000.0, max_radial_order=4)
    np.testing.assert_allclose(m1.correlation, m2.correlation, rtol=1e-14)


def _ar1_plant(latency: int | None):
    system = System(pupil=Pupil(n_pix=32), frame_rate=1000.0)
    model = ZernikeAR1(1.0, max_radial_order=4, form="physical")
    source = ModalProcess(model, model.basis(system.pupil), 3, [0, 1])
    plant = get_method("spgd").plant(source, system, 3, [0, 1])
    if latency is not None:
        plant.latency = latency
    return plant


def test_latency_is_dead_frames_and_zero_changes_nothing():
    rng = np.random.default_rng(0)
    n = _ar1_plant(None).n_commands
    c = rng.normal(0, 0.1, (2, 3, n))
    base, zero, two = _ar1_plant(None), _ar1_plant(0), _ar1_plant(2)
    assert base.latency == 0
    r_base, r_zero = base.measure(c), zero.measure(c)
    np.testing.assert_array_equal(r_base.metric, r_zero.metric)  # the default: no change
    assert base.frame == 3
    # with 2 dead frames the call's frames are frames 2, 3, 4 and the clock ends at 5
    r_two = two.measure(c)
    assert two.frame == 5
    ref = _ar1_plant(0)
    ref.measure(c[:, :2])  # frames 0, 1 (not read by the latent plant)
    np.testing.assert_array_equal(ref.measure(c).metric, r_two.metric)  # frames 2, 3, 4
    with pytest.raises(ValueError, match="latency"):
        two.latency = -1


def test_dspgd_run_copy_and_resume(tmp_path, capsys):
    """``dspgd run bandwidth-copy.toml``: a reduced copy runs, writes its report, figure and
    JSON, and a second run reads every task from its files."""
    import tomli_w

    from dspgd._compat import tomllib
    from dspgd.cli import main

    raw = tomllib.loads(registry.study_path("bandwidth").read_text())
    raw["bench"].update(n_pix=32, channels=8)
    b = raw["bandwidth"]
    b.update(methods=["wfc"], beyond=["adam-spgd"], latencies=[0], wind_speeds=[1.0, 2.0],
             rates=[1000.0, 4000.0], delta_factor=4.0, realizations=2, chunk=2,
             gain_factors=[1.0], bootstrap=20)  # fmt: skip
    raw["turbulence"]["kinds"] = ["frozen-1"]
    b["fig13"]["turbulence"] = "frozen-1"  # the marked point on the kind that runs
    path = tmp_path / "bandwidth-copy.toml"
    path.write_text(tomli_w.dumps(raw))
    out = tmp_path / "out"
    args = ["run", str(path), "-o", str(out), "--scheduler", "none", "--iterations", "12",
            "--no-progress"]  # fmt: skip
    assert main(args) == 0
    text = (out / "BANDWIDTH.md").read_text()
    assert "## frozen-1: 80 % of the fitting limit, latency 0" in text and "| WFC |" in text
    assert (out / "bandwidth.png").stat().st_size > 1000
    doc = json.loads((out / "bandwidth.json").read_text())
    assert doc["best_beyond"] == "adam-spgd"
    wfc = next(c for c in doc["curves"] if c["method"] == "wfc")
    assert all(0 < r <= 1.05 for r in wfc["ratio"])
    half = next(h for h in doc["bandwidths"] if h["method"] == "wfc")
    assert half["ceiling"] == pytest.approx(max(wfc["ratio"]))
    assert "## Correction bandwidth: half of each method's own ceiling" in text
    capsys.readouterr()
    assert main(args) == 0
    seen = capsys.readouterr()
    assert "6 of 6 tasks done earlier, 0 to run" in seen.out + seen.err


def test_psd_of_two_samples_is_nan_without_a_warning():
    """A steady-state window of 2 samples (``--iterations 4``) has a zero Hann window: its
    PSD is NaN, and no RuntimeWarning reaches the user."""
    import warnings

    from dspgd.paper.bandwidth import psd

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        nu, power = psd(np.array([[0.0, 1.0], [1.0, 3.0]]))
    assert nu.tolist() == [0.5] and np.isnan(power).all()


def test_a_point_does_not_depend_on_the_blas_threads():
    """A point runs its BLAS on one thread, whatever the process allows: the WFC on the
    Fig. 13 bench (128 x 128 pupil, 78 AR(1) modes) gives other bits with two threads, where
    a threaded product of its least-squares solve rounds differently."""
    from threadpoolctl import threadpool_limits

    from dspgd.paper.bandwidth import Setup, run_point

    setup = Setup(n_pix=128, channels=32, wfc_channels=8, modes=(2, 3, 4, 7))
    runs = []
    for threads in (1, 2):
        with threadpool_limits(limits=threads, user_api="blas"):
            runs.append(run_point(setup, "ar1-physical", "wfc", 2e-3, 0, {}, 6, 3, range(2)))
    assert runs[0].keys() == runs[1].keys()
    for key in runs[0]:
        np.testing.assert_array_equal(runs[0][key], runs[1][key], err_msg=key)
