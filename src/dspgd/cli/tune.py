"""``dspgd tune CONFIG -o NEW.toml``: tune each method's gain of an experiment config on
held-out screens and write a new config with ``[gains.<method>]`` set."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from dspgd.cli.options import nonnegative_int, positive_int


def _factor(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a number") from None
    if not (0 < value < 1e6):
        raise argparse.ArgumentTypeError(f"{value}: a factor must be in (0, 1e6)")
    return value


def add_parser(subparsers) -> None:
    """Add ``dspgd tune`` to the argparse sub-parsers ``subparsers``."""
    p = subparsers.add_parser(
        "tune", help="tune the gains of a config on held-out screens; write a new config",
        description="For every method of CONFIG (an experiment config), search its main gain "
        "(gamma where it has one) over its default times --factors on held-out screens "
        "(seed experiment.seed + --seed-offset, never the screens a run is judged on), "
        "scored by the mean metric the controller sees (never the true Strehl), on the "
        "system of the config's first configuration. Writes CONFIG with [gains.<method>] set "
        "to the best values into -o (a new file).",
    )  # fmt: skip
    p.add_argument("config", type=Path, help="experiment config (TOML)")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="NEW.toml",
                   help="the tuned config (a new file)")  # fmt: skip
    p.add_argument("--screens", type=positive_int, default=10,
                   help="held-out screens per value (default: %(default)s)")  # fmt: skip
    p.add_argument("--iterations", type=positive_int, default=None,
                   help="tuning horizon (default: the config's experiment.iterations)")  # fmt: skip
    p.add_argument("--factors", type=_factor, nargs="+", default=None, metavar="F",
                   help="values tried: the default gain times these "
                   "(default: 0.25 0.5 1 2 4)")  # fmt: skip
    p.add_argument("--seed-offset", type=nonnegative_int, default=None,
                   help="held-out screens: experiment.seed + this (default: 1000)")  # fmt: skip
    p.add_argument("--force", action="store_true", help="replace -o if it exists")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (it is off "
                   "anyway when stderr is not a terminal)")  # fmt: skip
    p.add_argument("-q", "--quiet", action="store_true", help="no per-method lines")


def command(args: argparse.Namespace) -> int:
    """Run ``dspgd tune``; returns the exit status."""
    from dspgd.config.io import load_config, parse_toml, read_config_text
    from dspgd.errors import ConfigError
    from dspgd.study.console import Console
    from dspgd.study.tune import FACTORS, SEED_OFFSET, tune_config, write_tuned_config

    t0 = time.perf_counter()
    out = args.output
    if out.suffix != ".toml":
        raise ConfigError(f"-o {str(out)!r}: the tuned config must be a .toml file")
    if (out.exists() or out.is_symlink()) and not args.force:
        raise ConfigError(f"-o {str(out)!r}: exists; choose a new file or pass --force")
    if out.is_symlink() or (out.exists() and not out.is_file()):
        raise ConfigError(f"-o {str(out)!r}: not a regular file")
    if not out.parent.is_dir():
        raise ConfigError(f"-o {str(out)!r}: no folder {str(out.parent)!r}")
    resolved = load_config(args.config)  # checked before any work
    raw = parse_toml(read_config_text(args.config), str(args.config))
    log = Console(quiet=args.quiet)
    tuned = tune_config(
        resolved,
        factors=args.factors or FACTORS,
        realizations=args.screens,
        iterations=args.iterations,
        seed_offset=SEED_OFFSET if args.seed_offset is None else args.seed_offset,
        progress=False if args.no_progress else None,
        log=log,
    )
    write_tuned_config(out, raw, tuned)
    changed = sum(t.value is not None and t.value != t.default for t in tuned)
    print(f"dspgd tune: {len(tuned)} methods tuned on {args.screens} held-out screens, "
          f"{changed} changed from their defaults; wrote {out} "
          f"({time.perf_counter() - t0:.1f} s)")  # fmt: skip
    return 0
