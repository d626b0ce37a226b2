"""Checksums of stored results and one-line errors for the file system."""

from __future__ import annotations

import errno
import hashlib
import os
from pathlib import Path

import numpy as np

from dspgd.errors import ConfigError, StoreWriteError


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


#: Short names of the write errors a user can act on.
WRITE_ERRORS = {
    errno.ENOSPC: "disk full",
    errno.EDQUOT: "disk quota exceeded",
    errno.EACCES: "permission denied",
    errno.EROFS: "read-only file system",
    errno.EFBIG: "file too large",
}


def write_error(path: str | Path, err: OSError, kept: str) -> StoreWriteError:
    """The one-line error of a failed write of ``path``: ``cannot write PATH (why); kept``.

    ``why`` is the short name of ``err.errno`` (:data:`WRITE_ERRORS`), or the error's own
    text when it carries more (a diagnosis such as :func:`hdf_write_failure`'s)."""
    name = WRITE_ERRORS.get(err.errno)
    text = err.strerror or str(err) or type(err).__name__
    if name is None or (err.strerror and err.strerror != os.strerror(err.errno)):
        why = text
    else:
        why = name
    return StoreWriteError(f"cannot write {str(path)!r} ({why}); {kept}")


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
    if folder.exists() and not folder.is_dir():
        raise ConfigError(f"{what} {str(folder)!r}: exists and is not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".dspgd-write-test.{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise ConfigError(
            f"{what} {str(folder)!r}: cannot write there ({err.strerror or err}); nothing was run"
        ) from None
    return folder
