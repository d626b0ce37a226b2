"""Tutorial 3: reproducing a paper figure and reading it with xarray
(run: python docs/tutorials/paper_figure.py)."""

# %% [markdown]
# # 3. A paper figure, read with xarray
#
# `dspgd paper fig11b` reproduces Fig. 11(b): DSPGD1, DSPGD2 with the PDI and with the
# Shack-Hartmann sensor, the mixed DSPGD4 and the wavefront-conjugation baseline, on the
# paper's turbulence screens. The paper uses 50 screens and 100 iterations (about a minute on
# two cores); here 2 screens and 10 iterations keep the tutorial quick. From a shell:
#
# ```bash
# dspgd paper fig11b -o paper-out --screens 2 --iterations 10
# ```
#
# and the same from Python, with the public API (`load_config`, `run_experiment`,
# `plot_experiment`, `open_results`):

# %%
import tempfile
from pathlib import Path

import xarray as xr

import dspgd
from dspgd.paper.registry import builtin_path
from dspgd.paper.report import write_report

out = Path(tempfile.mkdtemp()) / "paper-out"
config = dspgd.load_config(builtin_path("fig11b"), {"realizations": 2, "iterations": 10})
results = dspgd.run_experiment(config, out)  # resumable: finished curves are kept in out
dspgd.plot_experiment(results, out / "fig11b.png")
write_report(out)
print(out)
print(sorted(p.name for p in out.iterdir()))

# %% [markdown]
# `fig11b.nc` is a NetCDF file: every recorded quantity by method, configuration, realization
# and iteration, with the resolved config in its attributes. `fig11b.png` is the figure and
# `REPORT.md` sets the paper's claims beside the measured numbers (with a caveat, since 2
# screens are far too few to judge a claim). Open the results with plain xarray:

# %%
ds = xr.open_dataset(out / "fig11b.nc")
strehl = ds["strehl"]
print(strehl.dims, strehl.attrs.get("units"))
method_dim = strehl.dims[0]  # the methods' dimension
final = strehl.isel(iteration=-1).mean("realization").squeeze(drop=True)
print(final.to_pandas().round(3))

# %% [markdown]
# Select by label with `.sel`: a method's mean curve, the spread over the screens, and the
# sensor frames it used (the paper's bandwidth argument counts frames, not iterations):

# %%
pdi = strehl.sel({method_dim: "dspgd2-pdi"}).squeeze(drop=True)
print("mean curve:", pdi.mean("realization").values.round(3))
frames = ds["frames"].sel({method_dim: "dspgd2-pdi"}).squeeze(drop=True)
print("frames per iteration:", int(frames[1] - frames[0]))
print(ds.attrs["config"].splitlines()[0:3])
ds.close()

# %% [markdown]
# The figure itself, as PDF for a paper, and against sensor frames:

# %%
results = dspgd.open_results(out / "fig11b.nc")
print(dspgd.plot_experiment(results, out / "fig11b.pdf"))
print(dspgd.plot_experiment(results, out / "fig11b-frames.png", x="frames"))
