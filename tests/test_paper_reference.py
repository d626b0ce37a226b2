"""Every paper experiment, reduced (3 screens, 30 iterations), against the stored reference
made before the middle-layer redesign (issue #10; ``scripts/make_paper_reference.py``).

The rule: the true Strehl (peak and on-axis) and the fitting limit within ``1e-6`` absolute,
every other recorded quantity within ``1e-6`` relative (the metric a controller saw, the
residual RMS, eta) and the frame counts exact. Where the arithmetic is unchanged the results
are bit-identical; ``STRICT`` lists the quantities that must still be, and
``docs/design.md`` ("Same numbers") says why the others may move in the last bits.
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

#: absolute tolerance on Strehl-like quantities, relative on the others
STREHL_ATOL = 1e-6
OTHER_RTOL = 1e-6
STREHL_LIKE = ("strehl", "strehl_on_axis", "fitting_limit")
#: must stay bit-identical (integers: frames consumed by a method never change)
STRICT = ("frames",)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(p.stem for p in REF.glob("*.nc")))
def test_paper_experiment_reproduces_reference(paper_reduced, name):
    with xr.open_dataset(REF / f"{name}.nc") as ref:
        ref = ref.load()
    from dspgd.experiments.io import open_results

    with open_results(paper_reduced / f"{name}.nc") as ds:
        new = flatten(ds.load())
    assert list(new["point"].values) == list(ref["point"].values)
    for q in ref.data_vars:
        a, b = np.asarray(new[q].values), np.asarray(ref[q].values)
        assert a.shape == b.shape, (name, q)
        if q in STRICT:
            np.testing.assert_array_equal(a, b, err_msg=f"{name}.{q}")
        elif q in STREHL_LIKE:
            np.testing.assert_allclose(a, b, rtol=0, atol=STREHL_ATOL, err_msg=f"{name}.{q}")
        else:
            np.testing.assert_allclose(a, b, rtol=OTHER_RTOL, atol=1e-12, err_msg=f"{name}.{q}")
