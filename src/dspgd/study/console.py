"""Log lines to stdout that survive a closed pipe or a failing stream (``dspgd run ... |
head -1``, stdout on a full disk).

A command that computes keeps computing when its reader goes away or its output stream
fails: the first ``OSError`` writing stdout (a broken pipe, ``ENOSPC``, ``EIO``) sends the
rest of the output to ``/dev/null`` (and is remembered, so the command can say so on
stderr); the results are still written. :func:`warn` writes one line to stderr the same way:
a failing stderr loses the line, never the run.
"""

from __future__ import annotations

import os
import sys


class Console:
    """``console(msg)`` prints one line and flushes; silent after stdout failed."""

    def __init__(self, quiet: bool = False) -> None:
        self.quiet = quiet
        self.broken = False

    def __call__(self, msg: str) -> None:
        if self.quiet or self.broken:
            return
        try:
            print(msg, flush=True)
        except (OSError, ValueError):  # a broken pipe, a full disk, a closed stream
            self.broken = True
            silence_stdout()


def warn(msg: str) -> bool:
    """Print ``msg`` as one line on stderr; False (and stderr silenced) when that failed."""
    try:
        print(msg, file=sys.stderr, flush=True)
    except (OSError, ValueError):
        silence_stream(sys.stderr)
        return False
    return True


def silence_stdout() -> None:
    """Point stdout at ``/dev/null`` (after a failed write: no error at exit either)."""
    silence_stream(sys.stdout)


def silence_stream(stream) -> None:
    """Point the file descriptor of ``stream`` at ``/dev/null``."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, stream.fileno())
    except (OSError, ValueError, AttributeError):  # pragma: no cover - no file descriptor
        pass
