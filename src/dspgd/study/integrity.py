"""Checksums of stored results and one-line errors for the file system.

Three kinds of checks protect what a reader trusts:

* :func:`file_digest`: the SHA-256 of a whole file (the ``.sha256`` beside each part);
* :func:`dataset_digest`: the SHA-256 of a Dataset's content, written as the global
  attribute :data:`DIGEST_ATTR` of every results file and part (the coordinates, the string
  variables, the attributes and the data, in a canonical order and form, so that it does not
  depend on the file's layout or compression);
* :func:`array_digest`: a 63-bit digest of arrays, the per-task ``checksum`` of a sweep
  store (:mod:`dspgd.study.zarr_store`, which also binds it to the task's id and grid point).
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
from pathlib import Path

import numpy as np

from dspgd.errors import ConfigError
from dspgd.files import WRITE_ERRORS, write_error

__all__ = [
    "DIGEST_ATTR",
    "DIGEST_SCHEME",
    "WRITE_ERRORS",
    "array_digest",
    "check_writable_folder",
    "content_problem",
    "dataset_digest",
    "file_digest",
    "hdf_write_failure",
    "write_error",
]

#: The global attribute holding a Dataset's content digest: ``"<scheme>:<hex>"``.
DIGEST_ATTR = "content_digest"

#: The canonical serialization of :func:`dataset_digest` (its name is part of the digest).
DIGEST_SCHEME = "dspgd-sha256-v1"


def file_digest(path: str | Path) -> str:
    """SHA-256 of the file at ``path`` (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def array_digest(arrays) -> int:
    """A 63-bit digest of the arrays (dtype, shape and bytes, in order), NaN-safe."""
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return int.from_bytes(h.digest()[:8], "little") >> 1


def _canonical_value(v):
    """An attribute value in a form that survives a file round trip: text as ``str``, a
    one-element array as its element, numbers as Python numbers, bools as ints."""
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    if isinstance(v, str):
        return v
    a = np.asarray(v)
    if a.dtype.kind in "OUST":
        items = [x.decode("utf-8", "replace") if isinstance(x, bytes) else str(x)
                 for x in a.ravel().tolist()]  # fmt: skip
        return items[0] if len(items) == 1 else items
    if a.dtype.kind == "b":
        a = a.astype(np.int64)
    items = a.ravel().tolist()
    return items[0] if len(items) == 1 else items


def _canonical_attrs(attrs: dict, skip: tuple[str, ...] = ()) -> str:
    clean = {str(k): _canonical_value(v) for k, v in attrs.items() if k not in skip}
    return json.dumps(clean, sort_keys=True, ensure_ascii=True, allow_nan=True)


def _update_array(h, values) -> None:
    """Feed one variable's values: strings as UTF-8 with their lengths, numbers as
    little-endian bytes with NaN made canonical (a file's fill value reads back as one NaN)."""
    a = np.asarray(values)
    h.update(f"{a.shape}".encode())
    if a.dtype.kind in "OUST":
        h.update(b"str")
        for x in a.ravel().tolist():
            b = x if isinstance(x, bytes) else str(x).encode("utf-8", "surrogatepass")
            h.update(len(b).to_bytes(8, "little"))
            h.update(b)
        return
    if a.dtype.kind in "mM":
        a = a.view(np.int64)
    if a.dtype.kind in "fc":
        a = np.where(np.isnan(a), np.array(np.nan, dtype=a.dtype), a)
    if a.dtype.byteorder == ">" or (a.dtype.byteorder == "=" and np.little_endian is False):
        a = a.astype(a.dtype.newbyteorder("<"))
    a = np.ascontiguousarray(a)
    h.update(a.dtype.str.replace(">", "<").encode())
    h.update(a.tobytes())


def dataset_digest(ds, data: bool = True, skip: tuple[str, ...] = (DIGEST_ATTR,)) -> str:
    """The content digest of the Dataset ``ds``: ``"<DIGEST_SCHEME>:<sha256 hex>"``.

    Covers, in the order of their sorted names, every variable (coordinates included): its
    name, dims and attributes and its values (dtype, shape and bytes; strings as UTF-8),
    then the global attributes but ``skip``. Compute it on the Dataset as it reads back from
    the file (decoded, loaded), so that writing and reading agree.

    Parameters
    ----------
    ds : xarray.Dataset
        The content.
    data : bool, default True
        Include the values of the data variables (False: only their names, dims, dtype,
        shape and attributes; the coordinates' values always).
    skip : tuple of str
        Global attributes left out (the digest itself).

    Returns
    -------
    str
        ``"dspgd-sha256-v1:<64 hex digits>"``.
    """
    h = hashlib.sha256(DIGEST_SCHEME.encode())
    coords = set(ds.coords)
    for name in sorted(str(n) for n in ds.variables):
        var = ds.variables[name]
        head = {"name": name, "dims": [str(d) for d in var.dims], "shape": list(var.shape)}
        h.update(json.dumps(head, sort_keys=True).encode())
        h.update(_canonical_attrs(var.attrs).encode())
        if data or name in coords or var.dtype.kind in "OUST":
            _update_array(h, var.values)
        else:
            h.update(np.dtype(var.dtype).str.encode())
    h.update(b"attrs")
    h.update(_canonical_attrs(ds.attrs, skip).encode())
    return f"{DIGEST_SCHEME}:{h.hexdigest()}"


def content_problem(ds, data: bool = True) -> str | None:
    """Why the content of ``ds`` (read back from a file) cannot be trusted: ``"no content
    digest"`` (a file of an older dspgd), ``"content digest mismatch"`` (the coordinates,
    labels, attributes or data differ from what was written), or None (it matches)."""
    stored = ds.attrs.get(DIGEST_ATTR)
    if stored is None:
        return "no content digest"
    if str(stored) != dataset_digest(ds, data=data):
        return "content digest mismatch (coordinates, labels, attributes or data altered)"
    return None


def hdf_write_failure(folder: str | Path, nbytes: int, err: Exception) -> OSError:
    """What most likely made a NetCDF/HDF5 write of about ``nbytes`` into ``folder`` fail.

    The netCDF library reports a full disk or a file size limit as ``NetCDF: HDF error``
    without an errno; this looks at the free space of ``folder`` and at ``RLIMIT_FSIZE``
    (``ulimit -f``). Returns an ``OSError`` for :func:`write_error`: ``ENOSPC`` when less
    than ``nbytes`` + 1 MiB is free, ``EFBIG`` when the file size limit is below that, else
    the library's message."""
    import resource
    import shutil

    need = int(nbytes) + (1 << 20)
    try:
        free = shutil.disk_usage(folder).free
    except OSError:
        free = None
    if free is not None and free < need:
        return OSError(errno.ENOSPC, f"disk full: {free} bytes free")
    soft, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
    if soft != resource.RLIM_INFINITY and soft < need:
        return OSError(
            errno.EFBIG, f"file too large: the file size limit (ulimit -f) is {soft} bytes"
        )
    return OSError(0, f"{str(err).splitlines()[0] if str(err) else type(err).__name__}")


def check_writable_folder(folder: str | Path, what: str = "-o") -> Path:
    """Create ``folder`` if needed and check that files can be created in it (one line,
    :class:`ConfigError`, before any work)."""
    folder = Path(folder)
    if folder.is_symlink() and not folder.exists():
        raise ConfigError(f"{what} {str(folder)!r}: a symbolic link to nothing")
    if folder.exists() and not folder.is_dir():
        raise ConfigError(f"{what} {str(folder)!r}: exists and is not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".dspgd-write-test.{os.getpid()}"
        flags = os.O_CREAT | os.O_EXCL | os.O_WRONLY | getattr(os, "O_NOFOLLOW", 0)
        os.close(os.open(probe, flags, 0o600))  # never through a planted link
        probe.unlink()
    except OSError as err:
        raise ConfigError(
            f"{what} {str(folder)!r}: cannot write there ({err.strerror or err}); nothing was run"
        ) from None
    return folder
