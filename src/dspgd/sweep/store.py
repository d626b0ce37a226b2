"""The Zarr store of a sweep: created whole (NaN-filled), filled one task region at a time.

Layout (dims in this order):

* one dim per axis (coordinate: the axis values; ``method`` as strings), then
  ``realization`` and ``iteration`` (0 = before the first iteration);
* :data:`~dspgd.experiments.runner.QUANTITIES` ``(*axes, realization, iteration)`` float64;
* ``fitting_limit``, ``final_wrapped_rms``, ``final_step_fraction`` ``(*axes, realization)``
  float64;
* ``frames`` ``(*axes, iteration)`` int64 (0 until a task of the point is written);
* ``done`` ``(*axes, chunk)`` bool: task (point, chunk) written. A task's data is written first
  and its ``done`` flag after, so a flag is never set for data that is not on disk.

Zarr chunks: one per task for the data (``chunk`` realizations, every iteration), one per
flag for ``done``; each task writes exactly its own chunks. Attributes: ``config`` (the
resolved sweep as TOML, loads back with :func:`dspgd.sweep.config.parse_sweep`),
``sweep_digest``, ``dspgd_version``, ``seed``, ``experiment``, ``title``, ``axes`` (JSON list
of the axis keys), ``realizations``, ``chunk``, ``store_format``.

Only the process that runs the sweep writes (the client, as results arrive); one sweep
process per store.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import xarray as xr

from dspgd import __version__
from dspgd.experiments.runner import QUANTITIES
from dspgd.experiments.schema import ConfigError
from dspgd.sweep.config import Sweep, Task, parse_sweep
from dspgd.sweep.task import PER_REALIZATION

#: Layout version of the store.
STORE_FORMAT = 2

_ATTRS = {
    "strehl": {"long_name": "Strehl ratio (true, image peak)", "units": "1"},
    "strehl_on_axis": {"long_name": "on-axis Strehl (tilt included)", "units": "1"},
    "metric": {"long_name": "global metric seen by the controller"},
    "residual_rms": {"long_name": "residual wavefront RMS (piston removed)", "units": "rad"},
    "eta": {"long_name": "correlation eta_E of perturbation and residual (Eq. 15b)"},
    "eta_step": {"long_name": "correlation of the step and the residual"},
    "fitting_limit": {"long_name": "Strehl of the mirror's least-squares fit (NaN: dynamic)"},
    "final_wrapped_rms": {"long_name": "final residual RMS wrapped to (-pi, pi]", "units": "rad"},
    "final_step_fraction": {"long_name": "aperture fraction over pi from the residual median"},
    "frames": {"long_name": "sensor frames consumed (calibration included)"},
    "done": {"long_name": "task (grid point, realization chunk) written"},
}


def _coord(sweep: Sweep, i: int) -> np.ndarray:
    values = sweep.axes[i].values
    if all(isinstance(v, str) for v in values):
        return np.array(values, dtype=object)  # variable-length strings in Zarr
    return np.array(values)


def template(sweep: Sweep) -> xr.Dataset:
    """The empty store of ``sweep`` as lazy (dask) arrays: NaN data, ``done`` all False."""
    import dask.array as da

    axes = [a.key for a in sweep.axes]
    shape = sweep.shape
    ones = (1,) * len(axes)
    n_r, n_i, c = sweep.realizations, sweep.iterations + 1, sweep.chunk
    ri, r = (*axes, "realization", "iteration"), (*axes, "realization")
    data = {}
    for q in QUANTITIES:
        data[q] = (ri, da.full((*shape, n_r, n_i), np.nan, chunks=(*ones, c, n_i)))
    for q in PER_REALIZATION:
        data[q] = (r, da.full((*shape, n_r), np.nan, chunks=(*ones, c)))
    data["frames"] = (
        (*axes, "iteration"),
        da.zeros((*shape, n_i), dtype=np.int64, chunks=(*ones, n_i)),
    )
    n_c = sweep.n_chunks
    data["done"] = ((*axes, "chunk"), da.zeros((*shape, n_c), dtype=bool, chunks=(*ones, 1)))
    coords = {a: _coord(sweep, i) for i, a in enumerate(axes)}
    coords |= {
        "realization": np.arange(n_r),
        "iteration": np.arange(n_i),
        "chunk": np.arange(n_c),
    }
    ds = xr.Dataset(data, coords=coords)
    for name, attrs in _ATTRS.items():
        ds[name].attrs.update(attrs)
    exp = sweep.base["experiment"]
    ds.attrs.update(
        {
            "config": sweep.to_toml(),
            "sweep_digest": sweep.digest(),
            "dspgd_version": __version__,
            "seed": sweep.seed,
            "experiment": exp["name"],
            "title": exp["title"],
            "axes": json.dumps(axes),
            "realizations": sweep.realizations,
            "chunk": sweep.chunk,
            "store_format": STORE_FORMAT,
        }
    )
    return ds


def _is_store(path: Path) -> bool:
    return (path / "zarr.json").is_file() or (path / ".zgroup").is_file()


def open_store(path: str | Path) -> xr.Dataset:
    """The sweep store at ``path``, opened lazily; raises :class:`ConfigError` if there is
    none or it is not a dspgd sweep."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"store {str(path)!r}: no such store")
    if not _is_store(path):
        raise ConfigError(f"store {str(path)!r}: not a Zarr store")
    ds = xr.open_zarr(path, consolidated=False)
    if "sweep_digest" not in ds.attrs or "done" not in ds:
        raise ConfigError(f"store {str(path)!r}: not a dspgd sweep store")
    return ds


def store_sweep(ds: xr.Dataset) -> Sweep:
    """The :class:`Sweep` a store was created for (from its ``config`` attribute)."""
    return parse_sweep(ds.attrs["config"], "<store>")


def _first_difference(a: dict, b: dict, prefix: str = "") -> str:
    for key in sorted(set(a) | set(b)):
        x, y = a.get(key), b.get(key)
        if isinstance(x, dict) and isinstance(y, dict):
            diff = _first_difference(x, y, f"{prefix}{key}.")
            if diff:
                return diff
        elif x != y:
            return f"{prefix}{key}: store {x!r}, config {y!r}"
    return ""


def prepare(path: str | Path, sweep: Sweep) -> bool:
    """Create the store of ``sweep`` at ``path``, or check that the store there holds this
    study. Returns True if it was created. A store of another study raises
    :class:`ConfigError` naming the first difference."""
    path = Path(path)
    if path.exists() and not (path.is_dir() and not any(path.iterdir())):
        with open_store(path) as ds:
            attrs = dict(ds.attrs)
        if attrs.get("store_format") != STORE_FORMAT:
            raise ConfigError(
                f"store {str(path)!r}: store_format = {attrs.get('store_format')!r}, this dspgd "
                f"writes format {STORE_FORMAT}; choose another -o (or delete the old store)"
            )
        if attrs["sweep_digest"] != sweep.digest():
            old = parse_sweep(attrs["config"], "<store>")
            diff = _first_difference(old.identity(), sweep.identity()) or "stored format"
            raise ConfigError(
                f"store {str(path)!r}: holds another study ({diff}); delete it or choose "
                "another -o to start a new one"
            )
        return False
    tmp = path.with_name(f".{path.name}.creating")
    shutil.rmtree(tmp, ignore_errors=True)
    template(sweep).to_zarr(tmp, mode="w", compute=False, consolidated=False)
    if path.exists():
        path.rmdir()
    tmp.rename(path)  # a store exists only once it is complete
    return True


def done_mask(ds: xr.Dataset) -> np.ndarray:
    """``done`` as a bool array ``(*axes, chunk)``."""
    return np.asarray(ds["done"].values, dtype=bool)


def done_tasks(path: str | Path) -> set[int]:
    """Ids of the tasks whose results are in the store (see :class:`~dspgd.sweep.Task`)."""
    with open_store(path) as ds:
        return {int(i) for i in np.flatnonzero(done_mask(ds).ravel())}


def realization_mask(ds: xr.Dataset) -> xr.DataArray:
    """Which realizations are written, ``(*axes, realization)`` bool."""
    chunk = int(ds.attrs["chunk"])
    idx = ds["realization"].values // chunk
    done = xr.DataArray(done_mask(ds), dims=ds["done"].dims)
    return done.isel(chunk=xr.DataArray(idx, dims="realization")).drop_vars(
        "chunk", errors="ignore"
    )


class Writer:
    """Writes task results into an existing store through Zarr directly (the arrays stay
    open: ~1 ms a variable, against ~90 ms for an ``xarray.to_zarr(region=...)`` call that
    re-reads the store's metadata every time)."""

    def __init__(self, path: str | Path, sweep: Sweep) -> None:
        import zarr

        self.sweep = sweep
        group = zarr.open_group(str(path), mode="r+")
        self.arrays = {name: group[name] for name in (*QUANTITIES, *PER_REALIZATION, "frames")}
        self.done = group["done"]

    def done_tasks(self) -> set[int]:
        """Ids of the tasks whose ``done`` flag is set."""
        return {int(i) for i in np.flatnonzero(np.asarray(self.done[...], dtype=bool).ravel())}

    def write(self, task: Task, result: xr.Dataset) -> None:
        """Write one task's ``result`` (from :func:`dspgd.sweep.task.run_task`) into its
        region, then set its ``done`` flag."""
        sweep = self.sweep
        r = task.realizations
        got = [int(v) for v in result["realization"].values]
        if got != list(r):
            raise ValueError(f"{sweep.describe(task)}: result holds realizations {got}")
        n_i = sweep.iterations + 1
        if result.sizes["iteration"] != n_i:
            raise ValueError(
                f"{sweep.describe(task)}: result holds "
                f"{result.sizes['iteration']} iterations, expected {n_i}"
            )
        at = sweep.points[task.point].index
        rs = slice(r.start, r.stop)
        for q in QUANTITIES:
            self.arrays[q][(*at, rs, slice(None))] = result[q].transpose(
                "realization", "iteration").values  # fmt: skip
        for q in PER_REALIZATION:
            self.arrays[q][(*at, rs)] = result[q].values
        self.arrays["frames"][(*at, slice(None))] = result["frames"].values
        self.done[(*at, task.chunk)] = True
