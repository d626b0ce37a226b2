"""``dspgd run CONFIG``: one experiment (or a study) from a TOML file."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from dspgd.cli.options import add_run_options


def add_parser(subparsers) -> None:
    """Add ``dspgd run`` to the argparse sub-parsers ``subparsers``."""
    run = subparsers.add_parser(
        "run", help="run one experiment from a TOML config file",
        description="Run the experiment described by CONFIG (a TOML file; see "
        "`dspgd config fig4` for an example and the experiments page of the documentation "
        "for every key). The config is validated before anything runs.",
    )  # fmt: skip
    run.add_argument("config", type=Path, help="experiment config (TOML), or a study such as "
                     "a copy of `dspgd config scaling`")  # fmt: skip
    add_run_options(run, "from the config")
    run.add_argument("--quick", action="store_true", help="a study: its [quick] reduction")


def command(args: argparse.Namespace, t0: float | None = None) -> int:
    """Run ``dspgd run``; returns the exit status."""
    from dspgd.cli.experiments import run_configs
    from dspgd.cli.study import is_study, study_command
    from dspgd.errors import ConfigError

    t0 = time.perf_counter() if t0 is None else t0
    if is_study(args.config):
        return study_command(args.config, args, t0)
    if args.quick:
        raise ConfigError(f"--quick: only for a study (a config with a [scaling] "
                          f"table), not {str(args.config)!r}")  # fmt: skip
    return run_configs([(str(args.config), args.config)], args, t0)
