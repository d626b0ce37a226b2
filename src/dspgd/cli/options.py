"""Argument types and option groups shared by the subcommands."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

#: Largest seed (a NetCDF attribute is a signed 64-bit integer).
MAX_SEED = 2**63 - 1


def int_at_least(minimum: int) -> Callable[[str], int]:
    """argparse type: a whole number >= ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: expected a whole number") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{value}: must be >= {minimum}")
        return value

    return parse


positive_int = int_at_least(1)
nonnegative_int = int_at_least(0)


def seed(text: str) -> int:
    """argparse type: a seed, 0 <= seed <= :data:`MAX_SEED`."""
    value = nonnegative_int(text)
    if value > MAX_SEED:
        raise argparse.ArgumentTypeError(f"{value}: must be <= 2**63 - 1")
    return value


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
        "-j", "--jobs", type=positive_int, default=1,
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
