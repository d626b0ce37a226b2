"""Log lines to stdout that survive a closed pipe (``dspgd run ... | head -1``).

A command that computes keeps computing when its reader goes away: the first
``BrokenPipeError`` sends the rest of the output to ``/dev/null`` (and is remembered, so the
command can say so on stderr); the results are still written.
"""

from __future__ import annotations

import os
import sys


class Console:
    """``console(msg)`` prints one line and flushes; silent after the pipe broke."""

    def __init__(self, quiet: bool = False) -> None:
        self.quiet = quiet
        self.broken = False

    def __call__(self, msg: str) -> None:
        if self.quiet or self.broken:
            return
        try:
            print(msg, flush=True)
        except BrokenPipeError:
            self.broken = True
            silence_stdout()


def silence_stdout() -> None:
    """Point stdout at ``/dev/null`` (after a broken pipe: no error at exit either)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # pragma: no cover - stdout without a file descriptor
        pass
