"""The Zarr store of a sweep: created whole (NaN-filled), filled one task region at a time.

Layout (dims in this order):

* one dim per axis (coordinate: the axis values; the ``method`` axis is the dim
  ``method_name``, as strings), then
  ``realization`` and ``iteration`` (0 = before the first iteration);
* every variable of :data:`dspgd.quantities.SWEPT` with the axes in front: the
  per-iteration quantities ``(*axes, realization, iteration)``, the per-realization ones
  ``(*axes, realization)``, ``frames`` ``(*axes, iteration)``;
  ``frames`` is 0 until a task of the point is written;
* ``done`` ``(*axes, chunk)`` bool: task (point, chunk) written. A task's data is written first,
  then its ``checksum``, then its ``done`` flag, so a flag is never set for data that is not
  on disk;
* ``checksum`` ``(*axes, chunk)`` int64: a digest of the task's data as written, bound to
  the task (:func:`task_digest`: its id, grid point, axis values and realizations are part
  of it, so two tasks swapped together with their checksums do not verify); resume and
  ``dspgd show`` read each done task's region back and compare
  (:meth:`Writer.verified_done`, :func:`verify`), so a truncated, deleted, altered or
  misplaced chunk is reported and recomputed.

Zarr chunks: one per task for the data (``chunk`` realizations, every iteration), one per
flag for ``done``; each task writes exactly its own chunks. Attributes: ``config`` (the
resolved sweep as TOML, loads back with :func:`dspgd.config.sweep.parse_sweep`),
``sweep_digest``, ``dspgd_version``, ``seed``, ``experiment``, ``title``, ``axes`` (JSON list
of the axis keys), ``realizations``, ``chunk``, ``store_format``, ``checksum_scheme`` (2: task
checksums bound to their task; a store without it has checksums of the data alone) and
``content_digest``: the digest of the coordinates, the variables' names, dims and attributes
and the other attributes (:func:`dspgd.study.integrity.dataset_digest` without the data),
checked whenever the store is opened (:func:`open_store`).

Only the process that runs the sweep writes (the client, as results arrive). The store is
created under a temporary name and renamed (it exists only complete), and a store holding a
symbolic link to a folder is refused before anything is written; a second sweep on the
same store is refused while the first holds its lock ``<store>.lock``
(:class:`dspgd.study.lock.StoreLock`). Every variable carries ``units`` and ``long_name``
from :data:`dspgd.quantities.TABLE`, every coordinate its CF attributes
(:data:`dspgd.quantities.COORDINATES`; a swept key's: a ``long_name`` from the config
schema); ``Conventions = "CF-1.10"``. The final mirror commands are not stored (see
:mod:`dspgd.quantities`).
"""

from __future__ import annotations

import asyncio
import json
import os
import secrets
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import xarray as xr

from dspgd._version import __version__
from dspgd.config.points import Task
from dspgd.errors import ConfigError
from dspgd.quantities import BY_NAME, SWEPT, annotate
from dspgd.study.integrity import DIGEST_ATTR, array_digest, content_problem, dataset_digest

#: Layout version of the store.
STORE_FORMAT = 3

#: How task checksums are computed (:func:`task_digest`); stores without the attribute: 1.
CHECKSUM_SCHEME = 2

#: The dim of the ``method`` axis (``method`` collides with ``Dataset.sel(method=...)``).
METHOD_DIM = "method_name"


def dim_of(axis: str) -> str:
    """The store dim of a sweep axis key."""
    return METHOD_DIM if axis == "method" else axis


def _drop_orphans(loop: asyncio.AbstractEventLoop, context: dict) -> None:
    """Exception handler of Zarr's event loop: the tasks Zarr leaves behind when reading
    broken metadata fails ("Task exception was never retrieved") are dropped, the error
    itself is reported in one line; anything else goes to the default handler."""
    task = context.get("future") or context.get("task")
    coro = getattr(task, "get_coro", lambda: None)()
    code = getattr(coro, "cr_code", None)
    if code is not None and f"{os.sep}zarr{os.sep}" in code.co_filename:
        return
    loop.default_exception_handler(context)


def _quiet_zarr() -> None:
    """Install :func:`_drop_orphans` on Zarr's event loop (once)."""
    try:
        from zarr.core.sync import _get_loop

        loop = _get_loop()
    except Exception:  # noqa: BLE001 - another Zarr: its messages stay
        return
    if loop.get_exception_handler() is not _drop_orphans:
        loop.set_exception_handler(_drop_orphans)


def task_digest(sweep, task: Task, arrays, scheme: int = CHECKSUM_SCHEME) -> int:
    """The stored ``checksum`` of a task: :func:`~dspgd.study.integrity.array_digest` of its
    arrays (in the order of :data:`dspgd.quantities.SWEPT`) and, from ``scheme`` 2, of the
    task's id, grid point index, axis values, chunk and realizations."""
    arrays = list(arrays)
    if scheme >= 2:
        pt = sweep.points[task.point]
        where = {
            "task": int(task.id),
            "point": [int(i) for i in pt.index],
            "axes": [[a.key, a.values[i]] for a, i in zip(sweep.axes, pt.index, strict=True)],
            "chunk": int(task.chunk),
            "realizations": [int(task.realizations.start), int(task.realizations.stop)],
        }
        text = json.dumps(where, sort_keys=True, default=str).encode()
        arrays.append(np.frombuffer(text, dtype=np.uint8))
    return array_digest(arrays)


def store_digest(ds: xr.Dataset) -> str:
    """The content digest of a store's coordinates and attributes (opened, not loaded)."""
    return dataset_digest(ds, data=False)


def _check_links(path: Path) -> None:
    """A folder inside the store that is a symbolic link: one line (Zarr would write
    through it)."""
    for here, dirs, _files in os.walk(path, followlinks=False):
        for name in (*dirs, "zarr.json"):
            if os.path.islink(os.path.join(here, name)):
                raise ConfigError(
                    f"store {str(path)!r}: {os.path.join(here, name)!r} is a symbolic link; "
                    "dspgd does not write through links: remove it or choose another -o"
                )


def _coord(sweep, i: int) -> np.ndarray:
    values = sweep.axes[i].values
    if all(isinstance(v, str) for v in values):
        return np.array(values, dtype=object)  # variable-length strings in Zarr
    return np.array(values)


def _axis_long_name(key: str) -> str:
    """``long_name`` of a swept config key's coordinate: the key and its help (with units)."""
    from dspgd.config.schema import SCHEMA

    section, _, name = key.partition(".")
    f = SCHEMA.get(section, {}).get(name)
    return f"{key}: {f.help}" if f is not None and f.help else f"swept {key}"


def template(sweep) -> xr.Dataset:
    """The empty store of ``sweep`` as lazy (dask) arrays: fill values (NaN for floats),
    ``done`` all False."""
    import dask.array as da

    axes = [dim_of(a.key) for a in sweep.axes]
    shape = sweep.shape
    ones = (1,) * len(axes)
    n_r, n_i, c = sweep.realizations, sweep.iterations + 1, sweep.chunk
    sizes = {"realization": (n_r, c), "iteration": (n_i, n_i)}
    data = {}
    for name in SWEPT:
        q = BY_NAME[name]
        full = (*shape, *(sizes[d][0] for d in q.dims))
        chunks = (*ones, *(sizes[d][1] for d in q.dims))
        data[name] = ((*axes, *q.dims), da.full(full, q.fill, dtype=q.dtype, chunks=chunks))
    n_c = sweep.n_chunks
    flags = (*axes, "chunk")
    data["done"] = (flags, da.zeros((*shape, n_c), dtype=bool, chunks=(*ones, 1)))
    data["checksum"] = (flags, da.zeros((*shape, n_c), dtype=np.int64, chunks=(*ones, 1)))
    coords = {a: _coord(sweep, i) for i, a in enumerate(axes)}
    coords |= {
        "realization": np.arange(n_r),
        "iteration": np.arange(n_i),
        "chunk": np.arange(n_c),
    }
    ds = xr.Dataset(data, coords=coords)
    annotate(ds)
    for a, dim in zip(sweep.axes, axes, strict=True):
        if dim not in ("method_name",):
            ds[dim].attrs["long_name"] = _axis_long_name(a.key)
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
            "checksum_scheme": CHECKSUM_SCHEME,
            "diagnostics_every": sweep.base["diagnostics"]["every"],
        }
    )
    return ds


def _is_store(path: Path) -> bool:
    return (path / "zarr.json").is_file() or (path / ".zgroup").is_file()


def open_store(path: str | Path, check: bool = True) -> xr.Dataset:
    """The sweep store at ``path``, opened lazily; raises :class:`ConfigError` (one line) if
    there is none, it is not a dspgd sweep, its metadata cannot be read or (``check``) its
    coordinates and attributes do not match their content digest (a store without one, of
    an older dspgd, is opened). A store of format 2 (``method`` dim) is opened with the dim
    renamed to ``method_name``."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"store {str(path)!r}: no such store")
    if not _is_store(path):
        raise ConfigError(f"store {str(path)!r}: not a Zarr store")
    _quiet_zarr()
    try:
        ds = xr.open_zarr(path, consolidated=False)
    except Exception as err:  # noqa: BLE001 - any broken metadata: one line
        raise ConfigError(
            f"store {str(path)!r}: unreadable Zarr metadata ({type(err).__name__}: "
            f"{str(err).splitlines()[0][:120] if str(err) else ''}); delete the store and "
            "run `dspgd sweep` again"
        ) from None
    needed = ("sweep_digest", "axes", "chunk", "realizations", "config")
    if any(k not in ds.attrs for k in needed) or "done" not in ds:
        raise ConfigError(f"store {str(path)!r}: not a dspgd sweep store")
    why = store_problem(ds)
    if check and why is not None and why != "no content digest":
        raise ConfigError(
            f"store {str(path)!r}: {why}; do not use it: delete it and run `dspgd sweep` again"
        )
    if "method" in ds.dims and METHOD_DIM not in ds.dims:
        ds = ds.rename({"method": METHOD_DIM})
        ds.attrs["axes"] = json.dumps([dim_of(a) for a in json.loads(ds.attrs["axes"])])
    return ds


def store_problem(ds: xr.Dataset) -> str | None:
    """Why the coordinates and attributes of the opened store ``ds`` cannot be trusted:
    ``"no content digest"`` (a store of an older dspgd), a mismatch, or None."""
    why = content_problem(ds, data=False)
    if why is not None and why.startswith("content digest mismatch"):
        return "content digest mismatch (coordinates or attributes altered)"
    return why


def store_sweep(ds: xr.Dataset):
    """The :class:`~dspgd.config.sweep.Sweep` a store was created for (from its ``config``
    attribute)."""
    from dspgd.config.sweep import parse_sweep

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


def prepare(path: str | Path, sweep) -> bool:
    """Create the store of ``sweep`` at ``path``, or check that the store there holds this
    study. Returns True if it was created. A store of another study raises
    :class:`ConfigError` naming the first difference."""
    path = Path(path)
    if path.is_symlink() and not path.exists():
        raise ConfigError(f"store {str(path)!r}: a symbolic link to nothing")
    if path.exists() and not path.is_dir():
        raise ConfigError(f"store {str(path)!r}: exists and is not a folder")
    if path.exists():
        _check_links(path)
    if path.exists() and any(path.iterdir()):
        with open_store(path, check=False) as ds:
            attrs = dict(ds.attrs)
            why = store_problem(ds)
        if attrs.get("store_format") != STORE_FORMAT:
            raise ConfigError(
                f"store {str(path)!r}: store_format = {attrs.get('store_format')!r}, this dspgd "
                f"writes format {STORE_FORMAT}; choose another -o (or delete the old store)"
            )
        if why is not None and why != "no content digest":
            raise ConfigError(
                f"store {str(path)!r}: {why}; do not use it: delete it and run `dspgd sweep` again"
            )
        if attrs["sweep_digest"] != sweep.digest():
            from dspgd.config.sweep import parse_sweep

            old = parse_sweep(attrs["config"], "<store>")
            diff = _first_difference(old.identity(), sweep.identity()) or "stored format"
            raise ConfigError(
                f"store {str(path)!r}: holds another study ({diff}); delete it or choose "
                "another -o to start a new one"
            )
        return False
    tmp = path.with_name(f".{path.name}.creating.{os.getpid()}.{secrets.token_hex(4)}")
    try:
        os.mkdir(tmp)  # a new folder of this process: no link planted in its place
        template(sweep).to_zarr(tmp, mode="w", compute=False, consolidated=False)
        _stamp(tmp)
        if path.exists():
            path.rmdir()
        tmp.rename(path)  # a store exists only once it is complete
    except OSError as err:
        from dspgd.study.integrity import write_error

        raise write_error(path, err, "no store was created") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return True


def _stamp(path: Path) -> None:
    """Add the content digest of the new store at ``path`` (read back) to its attributes."""
    import zarr

    with xr.open_zarr(path, consolidated=False) as back:
        digest = store_digest(back)
    zarr.open_group(str(path), mode="r+").attrs.update({DIGEST_ATTR: digest})


def done_mask(ds: xr.Dataset) -> np.ndarray:
    """``done`` as a bool array ``(*axes, chunk)``."""
    return np.asarray(ds["done"].values, dtype=bool)


def done_tasks(path: str | Path) -> set[int]:
    """Ids of the tasks whose results are in the store (see :class:`~dspgd.config.sweep.Task`)."""
    with open_store(path) as ds:
        sweep = store_sweep(ds)
    return Writer(path, sweep, mode="r").done_tasks()


def realization_mask(ds: xr.Dataset) -> xr.DataArray:
    """Which realizations are written, ``(*axes, realization)`` bool."""
    chunk = int(ds.attrs["chunk"])
    idx = ds["realization"].values // chunk
    done = xr.DataArray(done_mask(ds), dims=ds["done"].dims)
    return done.isel(chunk=xr.DataArray(idx, dims="realization")).drop_vars(
        "chunk", errors="ignore"
    )


def _region(sweep, task: Task, name: str) -> tuple:
    at = sweep.points[task.point].index
    r = slice(task.realizations.start, task.realizations.stop)
    idx = {"realization": r, "iteration": slice(None)}
    return (*at, *(idx[d] for d in BY_NAME[name].dims))


def task_arrays(sweep, task: Task, result: xr.Dataset) -> dict[str, np.ndarray]:
    """The arrays of one task's ``result`` as they are stored (dtype of the quantities
    table, realization before iteration)."""
    out = {}
    for name in SWEPT:
        q = BY_NAME[name]
        out[name] = np.asarray(result[name].transpose(*q.dims).values, dtype=q.dtype)
    return out


class Writer:
    """Writes task results into an existing store through Zarr directly (the arrays stay
    open: ~1 ms a variable, against ~90 ms for an ``xarray.to_zarr(region=...)`` call that
    re-reads the store's metadata every time)."""

    def __init__(self, path: str | Path, sweep, mode: str = "r+") -> None:
        import zarr

        self.sweep = sweep
        self.path = Path(path)
        _quiet_zarr()
        group = zarr.open_group(str(path), mode=mode)
        self.arrays = {name: group[name] for name in SWEPT}
        self.done = group["done"]
        self.checksum = group["checksum"]
        self.scheme = int(group.attrs.get("checksum_scheme", 1))
        self.broken: set[int] = set()

    def flags(self) -> tuple[np.ndarray, set[int]]:
        """``done`` as a bool array ``(*axes, chunk)``, and the ids of the tasks whose flag
        cannot be read (a damaged chunk: read as not done)."""
        try:
            return np.asarray(self.done[...], dtype=bool), set()
        except Exception:  # noqa: BLE001 - a damaged flag chunk fails to decompress
            pass
        flags, broken = np.zeros(self.done.shape, dtype=bool), set()
        for i, at in enumerate(np.ndindex(*self.done.shape)):
            try:
                flags[at] = bool(self.done[at])
            except Exception:  # noqa: BLE001
                broken.add(i)
        return flags, broken

    def done_tasks(self) -> set[int]:
        """Ids of the tasks whose ``done`` flag is set (not verified); the ids of unreadable
        flags are left in :attr:`broken`."""
        flags, self.broken = self.flags()
        return {int(i) for i in np.flatnonzero(flags.ravel())}

    def check(self, task: Task) -> str | None:
        """Why the written task cannot be trusted (None: its data matches its checksum)."""
        at = (*self.sweep.points[task.point].index, task.chunk)
        try:
            arrays = [np.asarray(self.arrays[n][_region(self.sweep, task, n)]) for n in SWEPT]
        except Exception as err:  # noqa: BLE001 - a truncated chunk fails to decompress
            return f"unreadable chunk ({type(err).__name__})"
        try:
            stored = int(self.checksum[at])
        except Exception as err:  # noqa: BLE001 - a damaged checksum chunk
            return f"unreadable checksum ({type(err).__name__})"
        if task_digest(self.sweep, task, arrays, self.scheme) != stored:
            return "checksum mismatch (chunk altered, missing or of another task)"
        return None

    def verified_done(self, log: Callable[[str], None] | None = None) -> set[int]:
        """Ids of the done tasks whose data verifies; a bad one is logged in one line and its
        flag cleared, so that it is recomputed."""
        done = self.done_tasks()
        by_id = {t.id: t for t in self.sweep.tasks()}
        good = set()
        for i in sorted(self.broken):
            if log is not None:
                log(f"{self.sweep.name}: {self.sweep.describe(by_id[i])}: unreadable done flag; "
                    "recomputing it")  # fmt: skip
            self.done[(*self.sweep.points[by_id[i].point].index, by_id[i].chunk)] = False
        for i in sorted(done):
            why = self.check(by_id[i])
            if why is None:
                good.add(i)
                continue
            if log is not None:
                log(f"{self.sweep.name}: {self.sweep.describe(by_id[i])}: {why}; recomputing it")
            self.done[(*self.sweep.points[by_id[i].point].index, by_id[i].chunk)] = False
        return good

    def write(self, task: Task, result: xr.Dataset) -> None:
        """Write one task's ``result`` (from :func:`dspgd.study.task.run_task`) into its
        region, then its checksum, then its ``done`` flag."""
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
        arrays = task_arrays(sweep, task, result)
        at = (*sweep.points[task.point].index, task.chunk)
        try:
            for name, a in arrays.items():
                self.arrays[name][_region(sweep, task, name)] = a
            self.checksum[at] = task_digest(sweep, task, [arrays[n] for n in SWEPT], self.scheme)
            self.done[at] = True
        except OSError as err:
            from dspgd.study.integrity import write_error

            raise write_error(
                self.path, err, "the tasks written before are kept (this one is not marked done)"
            ) from None


def _checked(path: str | Path, check: bool = True):
    with open_store(path, check=check) as ds:
        lazy = ds
        sweep = store_sweep(ds)
        why = store_problem(ds)
    try:
        w = Writer(path, sweep, mode="r")
    except Exception as err:  # noqa: BLE001 - broken metadata of an array
        raise ConfigError(
            f"store {str(path)!r}: unreadable ({type(err).__name__}); delete the store and "
            "run `dspgd sweep` again"
        ) from None
    by_id = {t.id: t for t in sweep.tasks()}
    good, bad = [], []
    if why is not None and why != "no content digest":
        bad.append(f"store coordinates and attributes: {why}")
    done = w.done_tasks()
    bad += [f"{sweep.describe(by_id[i])}: unreadable done flag" for i in sorted(w.broken)]
    for i in sorted(done):
        why = w.check(by_id[i])
        if why:
            bad.append(f"{sweep.describe(by_id[i])}: {why}")
        else:
            good.append(by_id[i])
    return lazy, sweep, w, good, bad


def verify(path: str | Path) -> tuple[int, list[str]]:
    """Check the store's coordinates and attributes against their content digest and every
    done task against its checksum: ``(verified tasks, [one line per problem])``."""
    _, _, _, good, bad = _checked(path, check=False)
    return len(good), bad


def load_verified(path: str | Path) -> tuple[xr.Dataset, list[str]]:
    """The store at ``path`` in memory, holding only the tasks that verify (the others read
    as not written: fill values, ``done`` False), and one line per bad task."""
    lazy, sweep, w, good, bad = _checked(path)
    axes = [dim_of(a.key) for a in sweep.axes]
    data = {}
    for name in SWEPT:
        q = BY_NAME[name]
        arr = np.full(w.arrays[name].shape, q.fill, dtype=q.dtype)
        for t in good:
            region = _region(sweep, t, name)
            arr[region] = w.arrays[name][region]
        data[name] = ((*axes, *q.dims), arr, q.attrs)
    done = np.zeros(w.done.shape, dtype=bool)
    for t in good:
        done[(*sweep.points[t.point].index, t.chunk)] = True
    data["done"] = ((*axes, "chunk"), done)
    coords = {
        c: (c, np.asarray(lazy[c].values), dict(lazy[c].attrs))
        for c in (*axes, "realization", "iteration", "chunk")
    }
    ds = xr.Dataset(data, coords=coords, attrs=dict(lazy.attrs))
    ds.attrs["axes"] = json.dumps(axes)
    annotate(ds)
    return ds, bad
