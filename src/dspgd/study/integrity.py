"""Checksums of stored results and one-line errors for the file system."""

from __future__ import annotations

import errno
import hashlib
import os
from pathlib import Path

import numpy as np

from dspgd.experiments.schema import ConfigError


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


class StoreWriteError(ConfigError):
    """A write into the output folder failed (disk full, permission): one line naming the
    path and what is kept."""


def write_error(path: str | Path, err: OSError, kept: str) -> StoreWriteError:
    """The one-line error of a failed write of ``path``."""
    why = {errno.ENOSPC: "disk full", errno.EDQUOT: "disk quota exceeded",
           errno.EACCES: "permission denied", errno.EROFS: "read-only file system"}.get(
        err.errno, err.strerror or str(err) or type(err).__name__)  # fmt: skip
    return StoreWriteError(f"cannot write {str(path)!r} ({why}); {kept}")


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
