"""Argument types and option groups shared by the subcommands.

Every integer option is bounded by the same check as the config's integer fields
(:func:`dspgd._validation.check_int`: at most a signed 64-bit integer, and tighter where the
option sizes processes or tasks), so the command line and a config file accept the same
values. :class:`Parser` reports a bad option in one line (exit status 2).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from pathlib import Path

from dspgd._validation import INT_MAX, check_int, shown

#: Largest seed (a NetCDF attribute is a signed 64-bit integer).
MAX_SEED = INT_MAX
#: Most worker processes of ``-j`` / ``--workers``.
MAX_PROCESSES = 256
#: Most realizations per task (``--chunk``, ``sweep.chunk``) and extra tries (``--retries``).
MAX_CHUNK = 2**31 - 1
MAX_RETRIES = 100
#: Longest ``--connect-timeout`` (seconds).
MAX_CONNECT_TIMEOUT = 3600.0


class Parser(argparse.ArgumentParser):
    """An argparse parser whose errors are one line on stderr, ``dspgd <command>: error:
    ...``, with exit status 2 (``--help`` shows the usage)."""

    def error(self, message: str):  # noqa: D102 - argparse's hook
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())}\n")


def bounded_int(minimum: int, maximum: int = INT_MAX) -> Callable[[str], int]:
    """argparse type: a whole number in ``[minimum, maximum]`` (the shared check)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{shown(text)}: expected a whole number") from None
        try:
            return check_int("value", value, minimum, None if maximum == INT_MAX else maximum)
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err).removeprefix("value=")) from None

    return parse


def int_at_least(minimum: int) -> Callable[[str], int]:
    """argparse type: a whole number >= ``minimum`` (and at most 2**63 - 1)."""
    return bounded_int(minimum)


positive_int = int_at_least(1)
nonnegative_int = int_at_least(0)
processes = bounded_int(1, MAX_PROCESSES)
chunk_size = bounded_int(1, MAX_CHUNK)
retries = bounded_int(0, MAX_RETRIES)
seed = bounded_int(0, MAX_SEED)


def seconds(text: str) -> float:
    """argparse type: a positive, finite number of seconds, at most
    :data:`MAX_CONNECT_TIMEOUT`."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{shown(text)}: expected a number of seconds") from None
    if not (math.isfinite(value) and 0 < value <= MAX_CONNECT_TIMEOUT):
        raise argparse.ArgumentTypeError(
            f"{shown(text)}: must be > 0 and <= {MAX_CONNECT_TIMEOUT:g} seconds"
        )
    return value


def check_path(option: str, path: Path) -> Path:
    """``path`` if the file system can take its name (it encodes to bytes the way the
    stores write it: UTF-8), else one :class:`~dspgd.errors.ConfigError` naming
    ``option``, before anything is computed."""
    from dspgd.errors import ConfigError

    text = str(path)
    try:
        text.encode("utf-8")
        text.encode(sys.getfilesystemencoding())
    except UnicodeEncodeError as err:
        raise ConfigError(
            f"{option} {text!r}: the path has a character that is not valid UTF-8 (position "
            f"{err.start}); choose a path of UTF-8 characters"
        ) from None
    if "\x00" in text:
        raise ConfigError(f"{option} {text!r}: the path holds a NUL character")
    return path


def add_run_options(p: argparse.ArgumentParser, what: str) -> None:
    """The options of ``dspgd run`` and ``dspgd paper``; ``what`` names where the defaults
    come from ("from the config", "the paper's")."""
    p.add_argument(
        "-o", "--outdir", required=True, type=Path,
        help="output folder: NetCDF results, PNG figures, REPORT.md and the "
        "finished parts that a rerun resumes from",
    )  # fmt: skip
    p.add_argument("--screens", type=positive_int, default=None,
                   help=f"realizations (phase screens) per curve (default: {what})")  # fmt: skip
    p.add_argument("--iterations", type=positive_int, default=None,
                   help=f"controller iterations (default: {what})")  # fmt: skip
    p.add_argument("--seed", type=seed, default=None, help="master random seed: screens, "
                   f"perturbations, noise (default: {what})")  # fmt: skip
    p.add_argument(
        "-j", "--jobs", type=processes, default=1,
        help="curves computed at once, in separate processes with one FFT thread each "
        "(default: %(default)s; the results do not depend on it)",
    )  # fmt: skip
    p.add_argument(
        "--scheduler", default=None, metavar="ADDRESS",
        help="run the curves on Dask instead: 'local' (an embedded cluster) or a scheduler "
        "address such as tcp://host:8786 (default: in this process, or -j processes)",
    )  # fmt: skip
    p.add_argument("--no-progress", action="store_true", help="no progress bar (it is off "
                   "anyway when stderr is not a terminal)")  # fmt: skip
    p.add_argument("-q", "--quiet", action="store_true", help="no per-curve log lines")
    p.add_argument("--format", choices=("png", "pdf", "svg"), default="png",
                   help="figure file format (default: png, at 300 dpi)")  # fmt: skip
    p.add_argument(
        "--x", dest="x_axis", choices=("iteration", "frames"), default=None,
        help="figure abscissa: controller iterations or sensor frames consumed (the paper's "
        "bandwidth axis; default: the config's experiment.figure_x, iteration for the "
        "paper's figures); an experiment with other abscissae in experiment.figure_x also "
        "gets <name>-<axis> figures",
    )  # fmt: skip
