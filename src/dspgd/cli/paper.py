"""``dspgd paper FIGURE``: the paper's experiments and the studies beyond it, built in."""

from __future__ import annotations

import argparse
import time

from dspgd.cli.options import add_run_options


def add_parser(subparsers) -> None:
    """Add ``dspgd paper`` to the argparse sub-parsers ``subparsers``."""
    paper = subparsers.add_parser(
        "paper", help="reproduce the paper's figures (built-in experiments)",
        description="Run the paper's experiments with the paper's parameters (50 screens) "
        "and write results, figures and REPORT.md (claims against measurements).",
    )  # fmt: skip
    paper.add_argument(
        "figure", help="'all', a figure number (4, 6, 7, 8, 9, 10, 11, 12, 13) or an "
        "experiment name from `dspgd list` (e.g. fig11a, or the study scaling)",
    )  # fmt: skip
    add_run_options(paper, "the paper's")
    paper.add_argument(
        "--quick", action="store_true",
        help="studies (scaling): the reduction of the study's [quick] table (fewer channel "
        "counts, screens and iterations)",
    )  # fmt: skip


def command(args: argparse.Namespace, t0: float | None = None) -> int:
    """Run ``dspgd paper``; returns the exit status."""
    from dspgd.cli.experiments import run_configs
    from dspgd.cli.study import study_command
    from dspgd.errors import ConfigError
    from dspgd.paper import registry

    t0 = time.perf_counter() if t0 is None else t0
    names = registry.select(args.figure)
    if names[0] in registry.study_names():
        return study_command(registry.study_path(names[0]), args, t0)
    if args.quick:
        raise ConfigError(
            f"--quick: only for the studies ({', '.join(registry.study_names())}), not "
            f"{args.figure!r}"
        )
    return run_configs([(n, registry.builtin_path(n)) for n in names], args, t0)
