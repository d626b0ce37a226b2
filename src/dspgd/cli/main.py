"""``dspgd``: parse the command line and dispatch to the subcommand's module.

Exit status: 0 done, 2 bad input (one line on stderr naming the key, value and what is
allowed; nothing has run) or a failed write (the path, and what was kept), 130 interrupted
(finished points are on disk, the lost ones are named; rerun to resume). Exit status 1:
``dspgd run``/``paper`` when a true Strehl came out non-finite (the run diverged; named on
stderr, the results are written), ``dspgd sweep`` when some tasks failed after their
retries (listed on stderr) or the Dask scheduler was lost midway (one line: its address and
the tasks kept; rerun to resume), ``dspgd show --verify`` when some task is bad. Output
piped into a reader that closes early (``| head``) stops the log lines, not the
computation: the results are still written.
"""

from __future__ import annotations

import argparse
import sys
import time

from dspgd._compat import missing_extra
from dspgd._version import __version__
from dspgd.cli import bench, config, export, methods, paper, run, show, sweep, tune
from dspgd.cli import list as list_
from dspgd.cli.options import Parser
from dspgd.study.console import warn

#: subcommand -> its module (each has ``add_parser(subparsers)`` and ``command(args)``)
COMMANDS = {
    "run": run,
    "paper": paper,
    "list": list_,
    "config": config,
    "methods": methods,
    "sweep": sweep,
    "show": show,
    "export": export,
    "tune": tune,
    "bench": bench,
}

#: Subcommands that take the run's start time (their closing line reports the total).
TIMED = {"run", "paper"}


def build_parser() -> argparse.ArgumentParser:
    """The ``dspgd`` parser with every subcommand."""
    parser = Parser(
        prog="dspgd",
        description="Model-free adaptive optics: SPGD and decoupled SPGD on a simulated bench "
        "(Fu, Pott, Shen, Rao, Li). Units: metres, radians of phase, m/s, Hz.",
    )
    parser.add_argument("--version", action="version", version=f"dspgd {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMANDS.values():
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``dspgd`` with ``argv`` (default: ``sys.argv[1:]``); returns the exit status."""
    args = build_parser().parse_args(argv)
    t0 = time.perf_counter()
    # `show --verify` of a run's results (NetCDF, no Zarr) needs none of the sweep extra
    verifies_results = (
        args.command == "show" and args.verify and show.is_experiment_output(args.store)
    )
    if not verifies_results and (missing := missing_extra(args.command)) is not None:
        warn(f"dspgd: error: {missing}")
        return 1
    from dspgd.errors import ConfigError
    from dspgd.study.executors import ClusterError, SchedulerLost

    module = COMMANDS[args.command]
    try:
        return module.command(args, t0) if args.command in TIMED else module.command(args)
    except (ConfigError, ClusterError) as err:
        warn(f"dspgd: error: {err}")
        return 1 if isinstance(err, SchedulerLost) else 2
    except BrokenPipeError:  # `list`/`config`/`show` piped into e.g. `head`: not an error
        from dspgd.study.console import silence_stdout

        silence_stdout()
        return 0 if args.command in ("list", "config", "methods", "show") else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
