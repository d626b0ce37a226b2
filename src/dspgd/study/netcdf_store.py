"""The NetCDF store of an experiment: one verified part file per point, then one results file.

Layout in the output folder ``OUTDIR``:

* ``<name>.parts/<method>-<key>.nc``: one finished point (all its realizations), written as
  soon as it finishes; ``<key>`` is :func:`dspgd.config.points.point_key` (only what changes
  the numbers), so a part is found again after a cosmetic edit, a reordering, or another
  method added;
* ``<name>.parts/<method>-<key>.nc.sha256``: the SHA-256 of the part file, written after it;
  a part whose digest is missing or does not match is reported in one line and recomputed;
* ``<name>.nc``: the combined results (dims ``method_name, configuration, realization,
  iteration``), NetCDF-4 with zlib and HDF5 fletcher32 checksums on every data variable;
* ``<name>.lock``: held while a run writes (:class:`dspgd.study.lock.StoreLock`).

Every file is written under a temporary name and renamed into place.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import xarray as xr

from dspgd.errors import ConfigError
from dspgd.quantities import annotate
from dspgd.study.integrity import file_digest, hdf_write_failure, write_error
from dspgd.study.lock import StoreLock

#: The method dimension of the results (``method`` collides with ``Dataset.sel(method=...)``).
METHOD_DIM = "method_name"


def netcdf_encoding(ds: xr.Dataset, compress: bool = True) -> dict:
    """fletcher32 (and zlib) on every numeric data variable."""
    enc = {}
    for v in ds.data_vars:
        if ds[v].dtype.kind in "fiub":
            enc[v] = {"fletcher32": True} | ({"zlib": True, "complevel": 4} if compress else {})
    return enc


def atomic_to_netcdf(
    ds: xr.Dataset, path: Path, encoding: dict | None = None, kept: str = ""
) -> None:
    """Write ``ds`` to ``path`` through a temporary file renamed into place; a failed write
    raises :class:`~dspgd.errors.StoreWriteError` (one line naming ``path``)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        ds.to_netcdf(tmp, engine="netcdf4", encoding=encoding)
        os.replace(tmp, path)
    except OSError as err:
        raise write_error(path, err, kept or "nothing else was changed") from None
    except RuntimeError as err:  # netCDF4 reports e.g. a full disk as "NetCDF: HDF error"
        why = hdf_write_failure(path.parent, ds.nbytes, err)
        raise write_error(path, why, kept or "nothing else was changed") from None
    finally:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass


def atomic_write_text(path: Path, text: str, kept: str = "") -> None:
    """Write ``text`` to ``path`` through a temporary file renamed into place."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise write_error(path, err, kept or "nothing else was changed") from None


def open_netcdf(path: str | Path) -> xr.Dataset:
    """Load a results file into memory; an old file's ``method`` dim is renamed to
    :data:`METHOD_DIM`."""
    with xr.open_dataset(path, engine="netcdf4") as ds:
        ds = ds.load()
    if "method" in ds.dims and METHOD_DIM not in ds.dims:
        ds = ds.rename({"method": METHOD_DIM})
    return ds


class NetCDFStore:
    """Parts of the experiment ``name`` in ``outdir`` (see the module docstring)."""

    def __init__(self, outdir: str | Path, name: str) -> None:
        self.outdir = Path(outdir)
        self.name = name
        self.parts = self.outdir / f"{name}.parts"
        self.results = self.outdir / f"{name}.nc"
        self.lock = StoreLock(
            self.outdir / f"{name}.lock", f"experiment {name!r} in {str(self.outdir)!r}"
        )

    def kept(self) -> str:
        return f"the finished points are kept in {str(self.parts)!r}"

    def part_path(self, method: str, key: str) -> Path:
        return self.parts / f"{method}-{key}.nc"

    def __enter__(self) -> NetCDFStore:
        try:
            self.outdir.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise write_error(self.outdir, err, "nothing was run") from None
        self.lock.acquire()
        try:
            self.parts.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            self.lock.release()
            raise write_error(self.parts, err, "nothing was run") from None
        return self

    def __exit__(self, *exc) -> None:
        self.lock.release()

    def check_part(self, path: Path, key: str | None = None) -> str | None:
        """Why the part at ``path`` cannot be trusted (None: it can): no checksum, a checksum
        that does not match, unreadable, or another key."""
        sha = path.with_name(path.name + ".sha256")
        if not sha.is_file():
            return "no checksum"
        try:
            if sha.read_text().split()[0] != file_digest(path):
                return "checksum mismatch"
            with xr.open_dataset(path, engine="netcdf4") as ds:
                if key is not None and ds.attrs.get("point_key") != key:
                    return "other settings"
                ds.load()  # HDF5 verifies the fletcher32 checksums
        except (OSError, ValueError, RuntimeError, IndexError) as err:
            return f"unreadable ({type(err).__name__})"
        return None

    def read(self, method: str, key: str, log: Callable[[str], None]) -> xr.Dataset | None:
        """The verified part of ``(method, key)``, or None (missing or bad: bad ones are
        logged in one line and removed, to be recomputed)."""
        path = self.part_path(method, key)
        if not path.exists():
            return None
        why = self.check_part(path, key)
        if why is not None:
            log(f"{self.name}: part {path.name}: {why}; recomputing it")
            for p in (path, path.with_name(path.name + ".sha256")):
                p.unlink(missing_ok=True)
            return None
        with xr.open_dataset(path, engine="netcdf4") as ds:
            ds = ds.load()
        del ds.attrs["point_key"]
        return ds

    def write(self, method: str, key: str, ds: xr.Dataset) -> None:
        """Write one finished point with its key, then its checksum."""
        path = self.part_path(method, key)
        ds = ds.copy()
        ds.attrs["point_key"] = key
        kept = self.kept()
        atomic_to_netcdf(ds, path, netcdf_encoding(ds, compress=False), kept)
        atomic_write_text(
            path.with_name(path.name + ".sha256"), f"{file_digest(path)}  {path.name}\n", kept
        )

    def write_results(self, ds: xr.Dataset) -> None:
        annotate(ds)
        atomic_to_netcdf(ds, self.results, netcdf_encoding(ds), self.kept())

    def verify(self) -> list[str]:
        """One line per part file that cannot be trusted (an empty list: all verified)."""
        bad = []
        for path in sorted(self.parts.glob("*.nc")):
            why = self.check_part(path)
            if why:
                bad.append(f"{path}: {why}")
        return bad


def verify_netcdf(path: str | Path) -> str | None:
    """Why the results file ``path`` cannot be trusted (None: every checksum verified)."""
    try:
        with xr.open_dataset(path, engine="netcdf4") as ds:
            ds.load()
            if not any(np.asarray(ds[v].encoding.get("fletcher32", False)) for v in ds.data_vars):
                return "no checksums (written by an older dspgd)"
    except (OSError, ValueError, RuntimeError, IndexError) as err:
        return f"unreadable ({type(err).__name__}: {str(err)[:80]})"
    return None


def write_results(path: Path, ds: xr.Dataset) -> None:
    """Write the combined results of an experiment (NetCDF-4, zlib, fletcher32 checksums)."""
    atomic_to_netcdf(ds, Path(path), netcdf_encoding(ds))


def open_results(path: str | Path) -> xr.Dataset:
    """Load a results file into memory (an old file's ``method`` dim renamed to
    ``method_name``); one :class:`ConfigError` if it is not a readable NetCDF file."""
    try:
        return open_netcdf(path)
    except (OSError, ValueError, RuntimeError) as err:
        raise ConfigError(
            f"results {str(path)!r}: not a readable NetCDF file ({type(err).__name__})"
        ) from None
