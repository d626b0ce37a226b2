"""Tutorial 4: a parameter study on Dask, local and on a scheduler
(run: python docs/tutorials/dask_sweep.py; needs pip install ".[sweep]")."""

# %% [markdown]
# # 4. A parameter study on Dask
#
# A sweep is an experiment config with a `[sweep]` table: the axes to vary (any config key),
# the realizations per grid point and how many realizations make one task. The tasks run on
# Dask and land in a Zarr store as they finish; rerunning the same command computes only the
# missing tasks, and the result does not depend on how the work was split. Here: DSPGD2-PDI on
# a 4 x 4 and an 8 x 8 mirror, 4 screens per point, 2 per task, on a tiny 32 x 32 pupil.
#
# Dask starts worker processes that import the script that started them, so a script keeps
# its work under `if __name__ == "__main__":` (the usual rule for Dask and multiprocessing).

# %%
import tempfile
from pathlib import Path

import xarray as xr

import dspgd
from dspgd.study.show import summary

STUDY = """
[experiment]
name = "tutorial-sweep"
methods = ["dspgd2-pdi"]
iterations = 8
seed = 1

[pupil]
n_pix = 32

[sweep]
realizations = 4
chunk = 2

[sweep.axes]
"mirror.n_actuators" = [4, 8]
"""
if __name__ == "__main__":
    work = Path(tempfile.mkdtemp())
    config = work / "study.toml"
    config.write_text(STUDY)

# %% [markdown]
# ## On this machine
#
# `run_sweep` (and `dspgd sweep` in a shell: `dspgd sweep study.toml -o study.zarr
# --workers 1`) starts an embedded Dask cluster (one worker process per core by default;
# one here) and stops it at the end; `summary` is what `dspgd show` prints.

# %%
if __name__ == "__main__":
    sweep = dspgd.load_sweep(config)  # checked before anything is scheduled
    local = work / "local.zarr"
    run = dspgd.run_sweep(sweep, local, scheduler="local", workers=1, progress=False)
    assert run.complete and not run.failed
    print(summary(local, level=0.5))

# %% [markdown]
# ## On a scheduler
#
# On a cluster, start a scheduler and workers (`dask scheduler`, then
# `dask worker tcp://HOST:8786` on each machine) and pass the scheduler's address. Here a
# scheduler and one worker are started in this script with `distributed.LocalCluster`, which
# is what `dask scheduler` and `dask worker` do in separate shells:

# %%
from distributed import LocalCluster

if __name__ == "__main__":
    with LocalCluster(n_workers=1, threads_per_worker=1, dashboard_address=None) as cluster:
        remote = work / "remote.zarr"
        run = dspgd.run_sweep(sweep, remote, scheduler=cluster.scheduler_address, progress=False)
        assert run.complete and not run.failed

# %% [markdown]
# The store is plain Zarr: open it with xarray. The two runs, split differently and run on
# different clusters, hold the same numbers:

# %%
if __name__ == "__main__":
    a = xr.open_zarr(local, consolidated=False)
    b = xr.open_zarr(remote, consolidated=False)
    print(a["strehl"].dims)
    final = a["strehl"].isel(iteration=-1).mean("realization")
    print(final.to_pandas().round(3))
    xr.testing.assert_equal(a["strehl"].load(), b["strehl"].load())
