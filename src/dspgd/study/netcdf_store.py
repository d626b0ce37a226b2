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

Every part and every results file carries its content digest, the global attribute
``content_digest`` (:func:`dspgd.study.integrity.dataset_digest`: the coordinates, the
configuration labels and ``configuration_set``, the attributes such as ``config`` and
``seed``, and the data), checked by :func:`open_results`, on resume and by ``dspgd show
--verify``; fletcher32 covers only the numeric data. Every file is written under a temporary
name, flushed and renamed into place, never through a link (:mod:`dspgd.files`).
"""

from __future__ import annotations

import os
import stat
from collections.abc import Callable
from pathlib import Path

import numpy as np
import xarray as xr

from dspgd.errors import ConfigError
from dspgd.files import check_path, make_folder, write_text, write_with
from dspgd.quantities import annotate
from dspgd.study.integrity import (
    DIGEST_ATTR,
    content_problem,
    dataset_digest,
    file_digest,
    hdf_write_failure,
    write_error,
)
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


def stamp_digest(path: Path) -> str:
    """Read the NetCDF file ``path`` back, compute its content digest
    (:func:`~dspgd.study.integrity.dataset_digest` of the Dataset as it reads back) and add
    it as the global attribute :data:`~dspgd.study.integrity.DIGEST_ATTR`; returns it."""
    import netCDF4

    with xr.open_dataset(path, engine="netcdf4") as back:
        digest = dataset_digest(back.load())
    with netCDF4.Dataset(path, "a") as nc:
        nc.setncattr(DIGEST_ATTR, digest)
    return digest


def atomic_to_netcdf(
    ds: xr.Dataset,
    path: Path,
    encoding: dict | None = None,
    kept: str = "",
    root: str | Path | None = None,
) -> None:
    """Write ``ds`` to ``path`` with its content digest (:func:`stamp_digest`), through a
    temporary file renamed into place, never through a link (:func:`dspgd.files.write_with`;
    ``root``: the output folder, default the parent of ``path``); a failed write raises
    :class:`~dspgd.errors.StoreWriteError` (one line naming ``path``)."""
    path = Path(path)

    def write(tmp: Path) -> None:
        try:
            ds.to_netcdf(tmp, engine="netcdf4", encoding=encoding)
            stamp_digest(tmp)
        except RuntimeError as err:  # netCDF4 reports e.g. a full disk as "NetCDF: HDF error"
            raise hdf_write_failure(path.parent, ds.nbytes, err) from None

    write_with(path, write, root, kept or "nothing else was changed")


def atomic_write_text(
    path: Path, text: str, kept: str = "", root: str | Path | None = None
) -> None:
    """Write ``text`` to ``path`` through a temporary file renamed into place, never through
    a link (:func:`dspgd.files.write_text`)."""
    write_text(path, text, root, kept or "nothing else was changed")


def _checked(path: Path, ds: xr.Dataset) -> None:
    why = content_problem(ds)
    if why is not None and why != "no content digest":  # a file of an older dspgd: read it
        raise ConfigError(
            f"results {str(path)!r}: {why}; do not use it: delete it and run the same command "
            "again (the verified parts are kept and the file is written again)"
        )


def open_netcdf(path: str | Path) -> xr.Dataset:
    """Load a results file into memory, its content digest checked (a mismatch raises
    :class:`ConfigError`, one line; a file without one, of an older dspgd, is read); an old
    file's ``method`` dim is renamed to :data:`METHOD_DIM`."""
    with xr.open_dataset(path, engine="netcdf4") as ds:
        ds = ds.load()
    _checked(Path(path), ds)
    if "method" in ds.dims and METHOD_DIM not in ds.dims:
        ds = ds.rename({"method": METHOD_DIM})
    return ds


def _not_a_file(path: Path, what: str) -> str | None:
    """Why ``path`` is not a regular file (None: it is, or it does not exist)."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return None
    if stat.S_ISLNK(st.st_mode):
        return f"{what} {str(path)!r} is a symbolic link"
    if not stat.S_ISREG(st.st_mode):
        kind = "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file"
        return f"{what} {str(path)!r} is {kind}"
    return None


class NetCDFStore:
    """Parts of the experiment ``name`` in ``outdir`` (see the module docstring)."""

    def __init__(self, outdir: str | Path, name: str) -> None:
        self.outdir = Path(outdir)
        self.name = name
        self.parts = self.outdir / f"{name}.parts"
        self.results = self.outdir / f"{name}.nc"
        self.resolved = self.outdir / f"{name}.resolved.toml"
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
        for path in (self.results, self.resolved, self.lock.path):
            check_path(path, self.outdir)
        check_path(self.parts, self.outdir, folder=True)
        self.lock.acquire()
        try:
            make_folder(self.parts, self.outdir)
        except BaseException:
            self.lock.release()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.lock.release()

    def check_part(self, path: Path, key: str | None = None) -> str | None:
        """Why the part at ``path`` cannot be trusted (None: it can): no checksum, a checksum
        that does not match, unreadable, another key (``key``, or the one in its file name),
        or a content digest that does not match."""
        sha = path.with_name(path.name + ".sha256")
        for p, what in ((path, "part"), (sha, "checksum")):
            why = _not_a_file(p, what)
            if why is not None:
                return why.replace(f" {str(p)!r}", "")
        if not sha.exists():
            return "no checksum"
        expected = key if key is not None else path.stem.rpartition("-")[2]
        try:
            words = sha.read_bytes().decode("ascii").split()
            if not words or len(words[0]) != 64:
                return "checksum file holds no SHA-256"
            if words[0] != file_digest(path):
                return "checksum mismatch"
            with xr.open_dataset(path, engine="netcdf4") as ds:
                if ds.attrs.get("point_key") != expected:
                    return "other settings" if key is not None else "file name and key differ"
                ds = ds.load()  # HDF5 verifies the fletcher32 checksums
        except (OSError, ValueError, RuntimeError, IndexError) as err:
            return f"unreadable ({type(err).__name__})"
        why = content_problem(ds)
        return None if why == "no content digest" else why  # the SHA-256 covers an old one

    def _bookkeeping(self, path: Path) -> None:
        """A part or checksum that is a folder or a link: one line, what to do."""
        for p, what in ((path, "part"), (path.with_name(path.name + ".sha256"), "checksum")):
            why = _not_a_file(p, what)
            if why is not None:
                raise ConfigError(
                    f"experiment {self.name!r}: {why}, not a file dspgd wrote; delete it and run "
                    "again (the point is recomputed)"
                )

    def read(self, method: str, key: str, log: Callable[[str], None]) -> xr.Dataset | None:
        """The verified part of ``(method, key)``, or None (missing or bad: bad ones are
        logged in one line and removed, to be recomputed). A part or checksum that is a
        folder or a link raises :class:`ConfigError` (one line)."""
        path = self.part_path(method, key)
        self._bookkeeping(path)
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
        ds.attrs.pop(DIGEST_ATTR, None)
        return ds

    def write(self, method: str, key: str, ds: xr.Dataset) -> None:
        """Write one finished point with its key and content digest, then its checksum."""
        path = self.part_path(method, key)
        ds = ds.copy()
        ds.attrs["point_key"] = key
        ds.attrs.pop(DIGEST_ATTR, None)
        kept = self.kept()
        atomic_to_netcdf(ds, path, netcdf_encoding(ds, compress=False), kept, self.outdir)
        atomic_write_text(path.with_name(path.name + ".sha256"),
                          f"{file_digest(path)}  {path.name}\n", kept, self.outdir)  # fmt: skip

    def write_results(self, ds: xr.Dataset) -> None:
        """Write the combined results ``<name>.nc`` (with their content digest)."""
        annotate(ds)
        ds.attrs.pop(DIGEST_ATTR, None)
        atomic_to_netcdf(ds, self.results, netcdf_encoding(ds), self.kept(), self.outdir)

    def verify(self) -> list[str]:
        """One line per part file that cannot be trusted (an empty list: all verified)."""
        bad = []
        if not self.parts.is_dir() or self.parts.is_symlink():
            return [f"{self.parts}: not a folder"]
        for path in sorted(self.parts.glob("*.nc")):
            why = self.check_part(path)
            if why:
                bad.append(f"{path}: {why}")
        return bad


def verify_netcdf(path: str | Path) -> str | None:
    """Why the results file ``path`` cannot be trusted (None: every fletcher32 checksum and
    its content digest verified): ``"no content digest ..."`` for a file of an older dspgd."""
    why = _not_a_file(Path(path), "results")
    if why is not None:
        return why.replace(f" {str(path)!r}", "")
    try:
        with xr.open_dataset(path, engine="netcdf4") as ds:
            ds = ds.load()
            if not any(np.asarray(ds[v].encoding.get("fletcher32", False)) for v in ds.data_vars):
                return "no checksums (written by an older dspgd)"
    except (OSError, ValueError, RuntimeError, IndexError) as err:
        return f"unreadable ({type(err).__name__}: {str(err)[:80]})"
    why = content_problem(ds)
    if why == "no content digest":
        return "no content digest (written by an older dspgd; rerun to write it again)"
    return why


def write_results(path: Path, ds: xr.Dataset) -> None:
    """Write the combined results of an experiment (NetCDF-4, zlib, fletcher32 checksums,
    content digest)."""
    ds = ds.copy()
    ds.attrs.pop(DIGEST_ATTR, None)
    atomic_to_netcdf(ds, Path(path), netcdf_encoding(ds))


def open_results(path: str | Path) -> xr.Dataset:
    """Load a results file into memory (an old file's ``method`` dim renamed to
    ``method_name``); one :class:`ConfigError` if it is not a readable NetCDF file or its
    content digest does not match (a file without one, of an older dspgd, is read)."""
    try:
        return open_netcdf(path)
    except ConfigError:
        raise
    except (OSError, ValueError, RuntimeError) as err:
        raise ConfigError(
            f"results {str(path)!r}: not a readable NetCDF file ({type(err).__name__})"
        ) from None
