"""Store the reduced run of every paper experiment as the regression reference of
``tests/test_paper_reference.py``.

Usage (the reference of 2026-12-16 was made from commit 9cadac8)::

    dspgd paper all --screens 3 --iterations 30 -o /tmp/ref -j 2 -q
    python scripts/make_paper_reference.py /tmp/ref tests/data/paper_reference

Files regenerated since, each alone (``dspgd paper <fig> --screens 3 --iterations 30 -o DIR``,
then this script on ``DIR``, which holds only that file), for a deliberate change of numbers:

* ``fig10.nc``: fig10's dspgd1 gain is 128, the one the search until
  divergence chose for the paper's modes 2-10 (it was the package default 64, tuned for modes
  2-20); only the dspgd1 point changed.
* ``fig11b.nc``: the ``wfc`` method's reconstructor is the MAP
  (minimum-variance) one with Kolmogorov priors (``wfc.reconstructor = "map"``), no longer
  the truncated SVD at ``rcond = 1e-3``; only the wfc point changed.
* ``fig11b.nc`` again: the WFC measures its interaction matrix on the plant's
  calibration source (no turbulence, ``SimulatedPlant.calibration_source``) instead of on the
  aberrated wavefront; only the wfc point changed (Strehl by <= 5e-7: the diffractive
  Shack-Hartmann's response to a push-pull poke depends slightly on the aberration).
* ``fig6.nc`` and ``fig13.nc``: the Shack-Hartmann's spots of small
  lenslets are one product with the 2-D DFT matrix ``kron(Wy, Wx)`` instead of two
  separable products (``MatrixFourierTransform.stacked_by_kron``); only the points with
  16 x 16 or 32 x 32 lenslets on 128 x 128 (fig6 dspgd2-sh, fig13 dspgd4) changed, by
  <= 4.7e-7 in Strehl and <= 9.5e-7 in eta (rounding, ~1e-7 of a spot).

A second CPU type (2026-12-17: an AMD EPYC VM, x86-64-v3, no AVX-512, OpenBLAS's
Haswell kernels) rounds the setup differently in the last bits (fitting limits by ~1e-11
to 1e-7, the uncorrected Strehl by ~2e-7: CPU dispatch of OpenBLAS, numpy's SIMD loops and
libm), which the 30 SPGD iterations amplify to 3.3e-3 in a screen's Strehl in fig4 and
5.4e-2 in fig10. Its reduced run of the same code (the commit of that day, scipy.fft, the
command above) is stored in ``tests/data/paper_reference/x86-64-v3-epyc/``; the test passes
when a run reproduces one of the references whole, and
``test_machine_references_differ_only_by_rounding`` bounds how far apart they are. A change
of numbers regenerates both (or drops the machine it cannot be run on, saying so).

Every per-iteration and per-realization quantity is kept; the residual maps are not (their
RMS is ``residual_rms``). Points are stored flat, one variable per
``<quantity>`` with a ``point`` dimension named ``<method>|<configuration label>``, so that
the reference does not depend on the result file's own dimension names.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import xarray as xr

KEEP = (
    "strehl",
    "strehl_on_axis",
    "metric",
    "residual_rms",
    "eta",
    "eta_step",
    "frames",
    "fitting_limit",
    "final_wrapped_rms",
    "final_step_fraction",
)


def flatten(ds: xr.Dataset) -> xr.Dataset:
    """A results Dataset as ``(point, ...)`` arrays of :data:`KEEP`."""
    method_dim = "method" if "method" in ds.dims else "method_name"
    names, rows = [], {q: [] for q in KEEP}
    for m in ds[method_dim].values:
        for c in ds["configuration"].values:
            names.append(f"{m}|{c}")
            sel = ds.sel({method_dim: m, "configuration": c})
            for q in KEEP:
                rows[q].append(np.asarray(sel[q].values))
    out = {}
    for q in KEEP:
        dims = ("point", *[d for d in ds[q].dims if d not in (method_dim, "configuration")])
        out[q] = (dims, np.stack(rows[q]))
    return xr.Dataset(out, coords={"point": names})


def main(src: str, dst: str) -> None:
    Path(dst).mkdir(parents=True, exist_ok=True)
    for path in sorted(Path(src).glob("*.nc")):
        with xr.open_dataset(path) as ds:
            flat = flatten(ds.load())
        flat.to_netcdf(Path(dst) / path.name)
        print(path.name, flat.sizes["point"], "points")


if __name__ == "__main__":
    main(*sys.argv[1:3])
