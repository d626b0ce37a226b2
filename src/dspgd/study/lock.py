"""One writer per store: a lock file holding the writer's PID and host.

A second writer on the same store is refused in one line while the first holds the lock
(:class:`~dspgd.errors.ConfigError`). A lock left by a process that no longer
runs on this host is taken over; one from another host is not (remove it by hand).
"""

from __future__ import annotations

import json
import os
import socket
import stat
import time
from pathlib import Path

from dspgd.errors import ConfigError

#: Attempts to take a lock, :data:`LOCK_RETRY_S` apart while it is empty or half written.
LOCK_ATTEMPTS = 40
LOCK_RETRY_S = 0.05


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, another user's
        return True
    return True


class StoreLock:
    """Exclusive lock ``path`` (a file created with ``O_EXCL``); a context manager.

    ``what`` names the store in the refusal message."""

    def __init__(self, path: str | Path, what: str) -> None:
        self.path = Path(path)
        self.what = what
        self.held = False

    def _check_kind(self) -> None:
        """A lock that is a link, a folder or another kind of file: one line, what to do."""
        try:
            st = os.lstat(self.path)
        except OSError:
            return
        if stat.S_ISREG(st.st_mode):
            return
        kind = "a symbolic link" if stat.S_ISLNK(st.st_mode) else (
            "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file")  # fmt: skip
        raise ConfigError(
            f"{self.what}: the lock {str(self.path)!r} is {kind}, not a lock dspgd wrote; "
            "delete it (no dspgd run writes there) and run again"
        )

    def acquire(self) -> None:
        """Take the lock, or raise :class:`ConfigError` (one line): held by a running
        process, a link or folder in its place, or a file that holds no owner."""
        info = {"pid": os.getpid(), "host": socket.gethostname(), "since": time.time()}
        self._check_kind()
        # a lock just created by another writer is empty until that writer has written its
        # owner (microseconds, longer on a loaded machine): look again for up to ~2 s
        for _ in range(LOCK_ATTEMPTS):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                self._check_kind()
                owner = self._owner()
                if owner is None:
                    continue  # vanished or half written: try again
                if owner.get("host") == info["host"] and not _alive(owner["pid"]):
                    self.path.unlink(missing_ok=True)  # stale: its process is gone
                    continue
                raise ConfigError(
                    f"{self.what}: in use by PID {owner.get('pid')} on host "
                    f"{owner.get('host')} (lock {str(self.path)!r}); wait for it to finish, "
                    "or delete the lock if that process is gone"
                ) from None
            except OSError as err:
                raise ConfigError(
                    f"{self.what}: cannot create the lock {str(self.path)!r} ({err.strerror})"
                ) from None
            try:
                with os.fdopen(fd, "w") as f:
                    json.dump(info, f)
            except OSError as err:  # a full disk: the lock cannot even hold its owner
                from dspgd.study.integrity import write_error

                self.path.unlink(missing_ok=True)
                raise write_error(self.path, err, f"nothing was run on {self.what}") from None
            self.held = True
            return
        raise ConfigError(
            f"{self.what}: the lock {str(self.path)!r} holds no owner (not a lock dspgd "
            "wrote, or a damaged one); delete it if no dspgd run is writing there, and run again"
        )

    def _owner(self) -> dict | None:
        """The owner written in the lock, or None (after a short wait) when the lock has
        vanished or is still empty or half written."""
        try:
            fd = os.open(self.path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
            with os.fdopen(fd, "rb") as f:
                owner = json.loads(f.read(1 << 16).decode("utf-8"))
            if isinstance(owner, dict) and isinstance(owner.get("pid"), int):
                return owner
        except (OSError, ValueError):
            pass
        time.sleep(LOCK_RETRY_S)
        return None

    def release(self) -> None:
        if self.held:
            self.path.unlink(missing_ok=True)
            self.held = False

    def __enter__(self) -> StoreLock:
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()
