"""The one way to write a file under an output folder: never through a link, always whole.

Every file the package writes under an output folder ``root`` (results, parts, checksums,
resolved configs, figures, reports, FITS files) goes through :func:`write_bytes`,
:func:`write_text` or :func:`write_with`:

* the target and every folder between ``root`` and it are looked at with ``lstat``: a
  symbolic link (or a folder where a file belongs, or a file where a folder belongs) is
  refused in one line naming the path (:class:`~dspgd.errors.ConfigError`, exit status 2),
  so a link planted in the output folder never makes the package write outside it;
* the data goes to a temporary file in the same folder, created with
  ``O_CREAT | O_EXCL | O_NOFOLLOW``, is flushed to disk (``fsync``) and renamed into place
  (``os.replace``: the rename replaces a name, it never follows one), then the folder is
  flushed, so a reader sees the old file or the new one, never half of one;
* a failed write raises :class:`~dspgd.errors.StoreWriteError` (one line: the file, the
  cause such as "disk full", and what was kept) and leaves no temporary file behind.

``root`` itself is the user's choice (``-o``) and may be a link; nothing under it may.
:func:`check_outputs` runs the same checks on a list of names before any work.
"""

from __future__ import annotations

import errno
import os
import secrets
import stat
from collections.abc import Callable, Iterable
from pathlib import Path

from dspgd.errors import ConfigError, StoreWriteError

__all__ = [
    "WRITE_ERRORS",
    "check_outputs",
    "check_path",
    "make_folder",
    "remove_file",
    "write_bytes",
    "write_error",
    "write_text",
    "write_with",
]

#: Short names of the write errors a user can act on.
WRITE_ERRORS = {
    errno.ENOSPC: "disk full",
    errno.EDQUOT: "disk quota exceeded",
    errno.EACCES: "permission denied",
    errno.EROFS: "read-only file system",
    errno.EFBIG: "file too large",
}

#: What the message of a refused path tells the user to do.
_ADVICE = "remove it or choose another -o"


def write_error(path: str | Path, err: OSError, kept: str) -> StoreWriteError:
    """The one-line error of a failed write of ``path``: ``cannot write PATH (why); kept``.

    ``why`` is the short name of ``err.errno`` (:data:`WRITE_ERRORS`), or the error's own
    text when it carries more (a diagnosis such as
    :func:`dspgd.study.integrity.hdf_write_failure`'s)."""
    name = WRITE_ERRORS.get(err.errno)
    text = err.strerror or str(err) or type(err).__name__
    if name is None or (err.strerror and err.strerror != os.strerror(err.errno)):
        why = text
    else:
        why = name
    return StoreWriteError(f"cannot write {str(path)!r} ({why}); {kept}")


def _lstat(path: Path) -> os.stat_result | None:
    try:
        return os.lstat(path)
    except FileNotFoundError:
        return None
    except NotADirectoryError:  # a component is a file: reported by the caller's walk
        return None


def _refuse_link(path: Path) -> ConfigError:
    try:
        target = os.readlink(path)
    except OSError:
        target = "?"
    return ConfigError(
        f"{str(path)!r}: is a symbolic link (to {target!r}); dspgd does not write through "
        f"links: {_ADVICE}"
    )


def _components(path: Path, root: Path) -> list[Path]:
    """The folders from just below ``root`` down to the parent of ``path``."""
    try:
        rel = path.relative_to(root)
    except ValueError:
        raise ConfigError(f"{str(path)!r}: not inside the output folder {str(root)!r}") from None
    out, here = [], root
    for part in rel.parts[:-1]:
        here = here / part
        out.append(here)
    return out


def _check_folders(path: Path, root: Path, create: bool) -> None:
    for folder in _components(path, root):
        st = _lstat(folder)
        if st is None:
            if not create:
                return  # nothing below a missing folder exists yet
            try:
                os.mkdir(folder)
            except FileExistsError:
                st = _lstat(folder)
            except OSError as err:
                raise write_error(folder, err, "nothing was written") from None
            else:
                continue
        if st is None:
            continue
        if stat.S_ISLNK(st.st_mode):
            raise _refuse_link(folder)
        if not stat.S_ISDIR(st.st_mode):
            raise ConfigError(f"{str(folder)!r}: is a file where a folder belongs; {_ADVICE}")


def check_path(
    path: str | Path, root: str | Path | None = None, folder: bool = False, create: bool = False
) -> Path:
    """Check that ``path`` can be written without following a link; returns it.

    Parameters
    ----------
    path : str or pathlib.Path
        The file (or, with ``folder``, the folder) to write.
    root : str or pathlib.Path, optional
        The output folder ``path`` lies in (default: the parent of ``path``); the folders
        between it and ``path`` are checked too (``root`` itself is not).
    folder : bool, default False
        ``path`` is a folder: it may exist as a folder, not as a file or a link.
    create : bool, default False
        Create the missing folders between ``root`` and ``path`` (without following links).

    Raises
    ------
    ConfigError
        One line naming the path: a symbolic link, a folder where a file belongs or a file
        where a folder belongs.
    """
    path = Path(path)
    root = path.parent if root is None else Path(root)
    _check_folders(path, root, create)
    st = _lstat(path)
    if st is None:
        return path
    if stat.S_ISLNK(st.st_mode):
        raise _refuse_link(path)
    if folder and not stat.S_ISDIR(st.st_mode):
        raise ConfigError(f"{str(path)!r}: is a file where a folder belongs; {_ADVICE}")
    if not folder and not stat.S_ISREG(st.st_mode):
        kind = "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file"
        raise ConfigError(f"{str(path)!r}: is {kind}, where dspgd writes a file; {_ADVICE}")
    return path


def make_folder(path: str | Path, root: str | Path | None = None) -> Path:
    """Create the folder ``path`` (and the missing ones between ``root`` and it) without
    following a link; an existing folder is kept. Raises :class:`ConfigError` (a link, a
    file in the way) or :class:`StoreWriteError` (the file system refused)."""
    path = Path(path)
    root = path.parent if root is None else Path(root)
    check_path(path, root, folder=True, create=True)
    if _lstat(path) is None:
        try:
            os.mkdir(path)
        except FileExistsError:
            check_path(path, root, folder=True)
        except OSError as err:
            raise write_error(path, err, "nothing was written") from None
    return path


def check_outputs(root: str | Path, names: Iterable[str | Path], folders: Iterable = ()) -> None:
    """Before any work: check every file ``root/name`` and every folder ``root/folder`` (and
    what it holds, one level down) that a run will write (see :func:`check_path`)."""
    root = Path(root)
    for name in names:
        check_path(root / name, root)
    for name in folders:
        folder = check_path(root / name, root, folder=True)
        if _lstat(folder) is None:
            continue
        for entry in os.scandir(folder):
            if entry.is_symlink():
                raise _refuse_link(Path(entry.path))


def _fsync_folder(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some file systems cannot flush a folder
    finally:
        os.close(fd)


def _temporary(path: Path) -> tuple[Path, int]:
    """A new temporary file beside ``path`` (``O_EXCL | O_NOFOLLOW``) and its descriptor."""
    flags = os.O_CREAT | os.O_EXCL | os.O_WRONLY | getattr(os, "O_NOFOLLOW", 0)
    while True:
        tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
        try:
            return tmp, os.open(tmp, flags, 0o666)
        except FileExistsError:
            continue


def write_with(
    path: str | Path,
    writer: Callable[[Path], object],
    root: str | Path | None = None,
    kept: str = "nothing else was changed",
) -> Path:
    """Write ``path`` by calling ``writer(tmp)`` on a temporary path beside it, then rename.

    For libraries that write to a path (``Figure.savefig(tmp, format=...)``,
    ``Dataset.to_netcdf(tmp)``, ``HDUList.writeto(tmp, overwrite=True)``): ``tmp`` exists
    (empty) when ``writer`` is called and has no meaningful suffix, so name the format.

    Parameters
    ----------
    path : str or pathlib.Path
        The file to write.
    writer : callable
        ``writer(tmp)`` writes the whole file at ``tmp``; an ``OSError`` it raises becomes a
        :class:`StoreWriteError` naming ``path``.
    root : str or pathlib.Path, optional
        The output folder (see :func:`check_path`; missing folders below it are created).
    kept : str, optional
        What the error message says was kept.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    path = Path(path)
    root = path.parent if root is None else Path(root)
    check_path(path, root, create=True)
    try:
        tmp, fd = _temporary(path)
    except OSError as err:
        raise write_error(path, err, kept) from None
    os.close(fd)
    try:
        writer(tmp)
        st = os.lstat(tmp)
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(f"{str(path)!r}: the temporary file {str(tmp)!r} was replaced")
        fd = os.open(tmp, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        check_path(path, root)  # nothing planted while it was written
        os.replace(tmp, path)
    except OSError as err:
        raise write_error(path, err, kept) from None
    finally:
        try:
            os.unlink(tmp)
        except OSError:
            pass
    _fsync_folder(path.parent)
    return path


def write_bytes(
    path: str | Path,
    data: bytes,
    root: str | Path | None = None,
    kept: str = "nothing else was changed",
) -> Path:
    """Write ``data`` to ``path`` whole, never through a link (see :func:`write_with`)."""

    def write(tmp: Path) -> None:
        fd = os.open(tmp, os.O_WRONLY | os.O_TRUNC | getattr(os, "O_NOFOLLOW", 0))
        with os.fdopen(fd, "wb") as f:
            f.write(data)

    return write_with(path, write, root, kept)


def write_text(
    path: str | Path,
    text: str,
    root: str | Path | None = None,
    kept: str = "nothing else was changed",
    encoding: str = "utf-8",
) -> Path:
    """Write ``text`` to ``path`` whole, never through a link (see :func:`write_with`)."""
    return write_bytes(path, text.encode(encoding), root, kept)


def remove_file(path: str | Path) -> bool:
    """Remove the regular file ``path`` (a link or a folder there is left alone); True if
    it was removed."""
    path = Path(path)
    st = _lstat(path)
    if st is None or not stat.S_ISREG(st.st_mode):
        return False
    try:
        os.unlink(path)
    except FileNotFoundError:
        return False
    except OSError as err:
        raise write_error(path, err, "nothing else was changed") from None
    return True
