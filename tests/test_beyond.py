"""The ``beyond`` experiment and the instantaneous fitting limit.

* ``fitting_limit_now`` of an AR(1) run against an independent computation: numpy's
  ``lstsq`` of the current screen onto the mirror's influence functions, the residual's
  Strehl by :meth:`FarField.peak_strehl`, by the aperture mean of ``exp(i phi)`` (no FFT) and,
  for small residuals, by Marechal's ``exp(-sigma^2)``; a static screen gives the static
  fitting limit at every iteration;
* ``dspgd paper beyond`` reduced (2 screens, 3 iterations) through the CLI: both figures, the
  REPORT section and its ranking table, whose numbers are recomputed here from the results
  file by loops written apart from :mod:`dspgd.paper.ranking`; ``paper all`` does not
  run it.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from dspgd.cli.main import main
from dspgd.config.build import aberration_from, system_from
from dspgd.config.io import parse_config
from dspgd.config.schema import point_config
from dspgd.loop import run_loop
from dspgd.methods import build
from dspgd.optics.far_field import FarField
from dspgd.optics.fourier import single_thread_blas
from dspgd.optics.turbulence import ZernikeAR1
from dspgd.paper import registry
from dspgd.paper.ranking import BOOTSTRAP, BOOTSTRAP_SEED
from dspgd.plant.aberrations import ModalProcess
from dspgd.study.compute import run_point
from dspgd.study.netcdf_store import open_results

_AR1 = """
[experiment]
name = "t"
methods = ["dspgd2-pdi"]
realizations = 2
iterations = 3
[pupil]
n_pix = 64
[aberration]
kind = "{kind}"
"""


def test_fitting_limit_now_matches_lstsq_of_the_current_ar1_screen():
    pc = point_config(parse_config(_AR1.format(kind="ar1")), "dspgd2-pdi", 0)
    system = system_from(pc)
    plant, ctl = build(
        "dspgd2-pdi", aberration_from(pc, system, [0, 1]), system, seed=1, realizations=[0, 1]
    )
    with single_thread_blas():
        h = run_loop(plant, ctl, 3, seed=1)
    assert isinstance(plant.aberration.model, ZernikeAR1)
    # the screens again, from a process of their own (same model, seed and realizations)
    proc = ModalProcess(plant.aberration.model, plant.aberration.basis, 1, [0, 1])
    mask = system.pupil.mask
    a = plant.mirror.influence_functions()[:, mask].T.astype(np.float64)
    assert h.frames.tolist() == [0, 2, 4, 6]  # 2 frames per iteration, no calibration
    # the Strehl of iteration i is taken at its last frame: 0, 1, 3, 5
    phis = proc.phase(np.array([max(int(f) - 1, 0) for f in h.frames])).astype(np.float64)
    v = phis[:, :, mask].reshape(-1, int(mask.sum()))  # (2 * 4, n_valid)
    with single_thread_blas():
        x, *_ = np.linalg.lstsq(a, v.T, rcond=1e-3)  # every screen in one call
    fitted = (v - (a @ x).T).reshape(2, 4, -1)
    seen_small = False
    for i in range(4):
        res = np.zeros(phis.shape[:1] + phis.shape[2:])
        res[:, mask] = fitted[:, i]
        got = h.fitting_limit_now[:, i]
        # the same Strehl estimator on an independently fitted residual: float32 rounding
        np.testing.assert_allclose(got, FarField(system.pupil).peak_strehl(res), rtol=1e-5)
        r = res[:, mask] - res[:, mask].mean(axis=1, keepdims=True)
        on_axis = np.abs(np.exp(1j * r).mean(axis=1)) ** 2
        # the peak is at or above the on-axis value; the fit leaves little tilt (< 2e-3)
        assert np.all(got >= on_axis - 1e-6) and np.all(got - on_axis < 2e-3)
        sigma = np.sqrt((r**2).mean(axis=1))
        small = sigma < 0.35  # Marechal's error ~ sigma^4 / 2 < 0.008 there
        seen_small |= bool(small.any())
        np.testing.assert_allclose(got[small], np.exp(-(sigma[small] ** 2)), atol=0.02)
    assert seen_small
    # it moves with the screen (not a constant) and stays below 1
    assert np.ptp(h.fitting_limit_now[1]) > 1e-3 and np.all(h.fitting_limit_now < 1)


def test_fitting_limit_now_of_a_static_screen_is_the_static_fitting_limit():
    pc = point_config(parse_config(_AR1.format(kind="zernike")), "dspgd2-pdi", 0)
    ds = run_point("dspgd2-pdi", pc, [0, 1])
    now, static = ds["fitting_limit_now"].values, ds["fitting_limit"].values
    assert now.shape == (2, 4) and np.all(np.isfinite(static))
    np.testing.assert_array_equal(now, np.broadcast_to(static[:, None], now.shape))
    assert ds["fitting_limit_now"].attrs["units"] == "1"


def test_paper_all_does_not_run_beyond():
    assert "beyond" in registry.builtin_names()
    assert "beyond" not in registry.select("all")
    assert registry.select("beyond") == ["beyond"]


# --- the ranking, recomputed apart -------------------------------------------------------


def _first(strehl, limit, level):
    out = []
    for r in range(strehl.shape[0]):
        hit = [i for i in range(strehl.shape[1]) if strehl[r, i] >= level * limit[r, i]]
        out.append(hit[0] if hit else math.inf)
    return out


def _median(values):
    v = sorted(values)
    n = len(v)
    return v[n // 2] if n % 2 else (v[n // 2 - 1] + v[n // 2]) / 2


def _median_interval(values):
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    draws = rng.integers(0, len(values), size=(BOOTSTRAP, len(values)))
    meds = sorted(_median([values[j] for j in row]) for row in draws)
    low = meds[math.floor(0.025 * (BOOTSTRAP - 1))]  # "lower" and "higher" percentiles
    high = meds[math.ceil(0.975 * (BOOTSTRAP - 1))]
    return _median(values), low, high


def _cell(t):
    def one(x):
        return "not reached" if math.isinf(x) else f"{x:.0f}"

    return "not reached" if math.isinf(t[0]) else f"{one(t[0])} [{one(t[1])}, {one(t[2])}]"


def _table(report: str, label: str) -> dict[str, list[str]]:
    block = report.split(f"**{label}**", 1)[1].split("\n\n", 2)[1]
    rows = {}
    for line in block.splitlines()[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        rows[cells[1]] = cells
    return rows


@pytest.mark.slow
def test_beyond_runs_reduced_through_the_cli_with_figures_and_ranking(tmp_path):
    out = tmp_path / "out"
    rc = main(["paper", "beyond", "--screens", "2", "--iterations", "3", "-o", str(out),
               "--no-progress", "-q"])  # fmt: skip
    assert rc == 0
    assert (out / "beyond.png").stat().st_size > 0
    assert (out / "beyond-frames.png").stat().st_size > 0
    report = (out / "REPORT.md").read_text()
    assert "(`beyond`)" in report and "![beyond-frames](beyond-frames.png)" in report
    ds = open_results(out / "beyond.nc")
    methods = [str(m) for m in ds["method_name"].values]
    assert "m-dspgd1" not in methods and len(methods) == 13
    labels = [str(c) for c in ds["configuration"].values]
    assert labels == ["Fig. 11(b) static", "AR(1) 1 m/s"]
    for j, label in enumerate(labels):
        rows = _table(report, label)
        assert sorted(rows) == sorted(methods)
        last = ds["frames"].isel(configuration=j).values[:, -1]
        budget = int(last.min())
        assert f"S at {budget} frames" in report
        # the ranking is by frames: the medians of the frames to 90 %, then 80 %, ascending
        order = [rows[m] for m in sorted(rows, key=lambda m: int(rows[m][0]))]
        keys = [tuple(math.inf if c[k] == "not reached" else float(c[k].split()[0])
                      for k in (4, 2)) for c in order]  # fmt: skip
        assert keys == sorted(keys)
    # one method recomputed from the results file: the WFC on the static screens reaches
    # both levels within 3 iterations (its calibration counts in the frames)
    for method, j in (("wfc", 0), ("dspgd2-pdi", 0), ("modal-sensorless", 1)):
        sel = {"method_name": methods.index(method), "configuration": j}
        s = ds["strehl"].isel(sel).values
        lim = ds["fitting_limit_now"].isel(sel).values
        frames = ds["frames"].isel(sel).values
        cells = _table(report, labels[j])[method]
        for level, (cf, ci) in ((0.8, (2, 3)), (0.9, (4, 5))):
            its = _first(s, lim, level)
            frs = [math.inf if math.isinf(k) else float(frames[k]) for k in its]
            assert cells[cf] == _cell(_median_interval(frs)), (method, level)
            assert cells[ci] == _cell(_median_interval([float(k) for k in its])), (method, level)
        reached = "/".join(
            str(sum(not math.isinf(k) for k in _first(s, lim, lv))) for lv in (0.8, 0.9)
        )
        assert cells[6] == f"{reached} of 2"
        assert cells[7] == f"{lim.mean():.3f}"
        budget = int(ds["frames"].isel(configuration=j).values[:, -1].min())
        within = [i for i in range(len(frames)) if frames[i] <= budget]
        assert cells[8] == (f"{s[:, within[-1]].mean():.3f}" if within else "-")
        assert cells[9] == f"{s[:, -1].mean():.3f}"
    wfc = _table(report, labels[0])["wfc"]
    assert re.fullmatch(r"\d+ \[\d+, \d+\]", wfc[2])  # reached: a number with its interval
