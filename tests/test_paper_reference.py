"""Every paper experiment, reduced (3 screens, 30 iterations), against the stored reference
(``scripts/make_paper_reference.py``).

The rule: the true Strehl (peak and on-axis), the fitting limit and the correlation
coefficients eta and eta_step (dimensionless, in [-1, 1]) within ``1e-6`` absolute, every
other recorded quantity within ``1e-6`` relative (the metric a controller saw, the residual
RMS) and the frame counts exact. eta is absolute: its modes
are now one float64 product of the commands instead of the float32 projection of a float32
mirror phase, which moves eta by up to 1.0e-7 (fig10); a relative bound on a correlation
that crosses zero would fail on such rounding (2.9e-5 relative there). Where the arithmetic
is unchanged the results are bit-identical; ``STRICT`` lists the quantities that must still
be, and docs/benchmarks.md says which changes moved the others in the last bits.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

REF = Path(__file__).parent / "data" / "paper_reference"
sys.path.insert(0, str(Path(__file__).parents[1] / "scripts"))
from make_paper_reference import flatten  # noqa: E402

#: absolute tolerance on the Strehl-like and correlation quantities, relative on the others
ABSOLUTE_ATOL = 1e-6
OTHER_RTOL = 1e-6
ABSOLUTE = ("strehl", "strehl_on_axis", "fitting_limit", "eta", "eta_step")
#: must stay bit-identical (integers: frames consumed by a method never change)
STRICT = ("frames",)


#: The same reduced runs made on another CPU type (sub-folder named after it): CPU dispatch
#: (OpenBLAS's kernels, numpy's SIMD loops, libm) rounds the setup differently in the last
#: bits (the fitting limits by ~1e-11, the initial Strehl by ~2e-7), which 30 SPGD iterations
#: amplify to ~3e-3. A run must reproduce one of the references whole, at the tolerances.
MACHINES = sorted(p for p in REF.iterdir() if p.is_dir())


def _mismatch(new: xr.Dataset, ref: xr.Dataset, name: str) -> str | None:
    """The first quantity of ``new`` outside the tolerances of ``ref`` (its message), or
    None when every quantity is within them."""
    if list(new["point"].values) != list(ref["point"].values):
        return f"{name}: points {list(new['point'].values)} != {list(ref['point'].values)}"
    for q in ref.data_vars:
        a, b = np.asarray(new[q].values), np.asarray(ref[q].values)
        try:
            assert a.shape == b.shape, (name, q, a.shape, b.shape)
            if q in STRICT:
                np.testing.assert_array_equal(a, b, err_msg=f"{name}.{q}")
            elif q in ABSOLUTE:
                np.testing.assert_allclose(a, b, rtol=0, atol=ABSOLUTE_ATOL, err_msg=f"{name}.{q}")
            else:
                np.testing.assert_allclose(a, b, rtol=OTHER_RTOL, atol=1e-12, err_msg=f"{name}.{q}")
        except AssertionError as exc:
            return str(exc)
    return None


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(p.stem for p in REF.glob("*.nc")))
def test_paper_experiment_reproduces_reference(paper_reduced, name):
    from dspgd.study.netcdf_store import open_results

    with open_results(paper_reduced / f"{name}.nc") as ds:
        new = flatten(ds.load())
    failures = []
    for folder in [REF, *MACHINES]:
        if not (folder / f"{name}.nc").exists():
            continue
        with xr.open_dataset(folder / f"{name}.nc") as ref:
            why = _mismatch(new, ref.load(), name)
        if why is None:
            return
        failures.append(f"against {folder.name}: {why}")
    pytest.fail("\n".join(failures))


def test_machine_references_differ_only_by_rounding():
    """Every other CPU type's reference has the same points and frame counts as the main one,
    the same setup to float32 rounding (fitting limits and the uncorrected Strehl at
    iteration 0 within 1e-6), and Strehl curves apart only by what the loops amplify
    (measured between the two machines: <= 3.3e-3 per screen in fig4, 5.4e-2 in fig10's
    dspgd1, whose gain sits next to divergence; <= 2.5e-5 in every other figure)."""
    assert MACHINES, "no second CPU type's reference"
    for folder in MACHINES:
        for path in sorted(REF.glob("*.nc")):
            with xr.open_dataset(path) as a, xr.open_dataset(folder / path.name) as b:
                assert list(a["point"].values) == list(b["point"].values), path.name
                np.testing.assert_array_equal(a["frames"].values, b["frames"].values)
                fa, fb = a["fitting_limit"].values, b["fitting_limit"].values
                np.testing.assert_allclose(fa, fb, rtol=0, atol=1e-6, err_msg=path.name)
                sa, sb = a["strehl"].values, b["strehl"].values
                np.testing.assert_allclose(sa[..., 0], sb[..., 0], rtol=0, atol=1e-6)
                bound = {"fig10": 0.06, "fig4": 5e-3}.get(path.stem, 5e-5)
                np.testing.assert_allclose(sa, sb, rtol=0, atol=bound, err_msg=path.name)


#: Experiments rerun on the default FFT library (FFTW) against the scipy.fft reference: the
#: global-metric SPGD of fig4, whose loops amplify rounding the most, and fig11b (all
#: decoupled methods and the WFC).
FFTW_CHECKED = ("fig4", "fig11b")
#: mean final Strehl of a point over the 3 screens; the final Strehl of one screen
FFTW_MEAN_ATOL, FFTW_SCREEN_ATOL = 0.01, 0.03


@pytest.mark.slow
def test_fftw_default_agrees_with_reference(tmp_path, monkeypatch):
    """The default FFT library is FFTW, whose rounding differs from scipy.fft's by ~1e-7 of
    the peak per transform (tests/test_fast_paths.py); the SPGD loops amplify it (measured:
    up to 1.2e-2 in a screen's Strehl in fig4, 2.6e-2 in fig10, 6e-5 in fig11b). On FFTW the
    reduced runs must agree with the scipy.fft reference within these statistical bounds,
    with the same frame counts, and fig11b (no global-metric loop) within 1e-3."""
    from dspgd.cli.main import main
    from dspgd.study.netcdf_store import open_results

    monkeypatch.delenv("DSPGD_FFT_BACKEND", raising=False)
    from dspgd import backend

    pytest.importorskip("pyfftw")
    assert backend.fft_backend() == "pyfftw"
    for name in FFTW_CHECKED:
        argv = ["paper", name, "-o", str(tmp_path), "--screens", "3", "--iterations", "30",
                "-q", "--no-progress"]  # fmt: skip
        assert main(argv) == 0
    for name in FFTW_CHECKED:
        with xr.open_dataset(REF / f"{name}.nc") as ref:
            ref = ref.load()
        with open_results(tmp_path / f"{name}.nc") as ds:
            new = flatten(ds.load())
        np.testing.assert_array_equal(new["frames"].values, ref["frames"].values)
        a, b = new["strehl"].values[..., -1], ref["strehl"].values[..., -1]
        screen_atol = 1e-3 if name == "fig11b" else FFTW_SCREEN_ATOL
        np.testing.assert_allclose(a, b, rtol=0, atol=screen_atol, err_msg=name)
        np.testing.assert_allclose(a.mean(-1), b.mean(-1), rtol=0, atol=FFTW_MEAN_ATOL)
        assert np.abs(a - b).max() > 0 or name == "fig11b"  # the FFT library did change
