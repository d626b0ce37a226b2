"""Command line: ``dspgd run``, ``dspgd paper``, ``dspgd list``, ``dspgd config``, and the
parameter studies ``dspgd sweep`` and ``dspgd show``.

Exit status: 0 done, 2 bad input (one line on stderr naming the key, value and what is
allowed; nothing has run), 130 interrupted (finished points are on disk; rerun to resume);
``dspgd sweep`` exits 1 when some tasks failed after their retries (listed on stderr).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from dspgd import __version__
from dspgd.bench.cli import add_bench_parser, bench_command
from dspgd.sweep.commands import add_sweep_parsers, sweep_command


def _int_at_least(minimum: int):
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


_positive_int = _int_at_least(1)
_seed = _int_at_least(0)


def _run_options(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument(
        "-o",
        "--outdir",
        required=True,
        type=Path,
        help="output folder: NetCDF results, PNG figures, REPORT.md and the "
        "finished parts that a rerun resumes from",
    )
    p.add_argument(
        "--screens",
        type=_positive_int,
        default=None,
        help=f"realizations (phase screens) per curve (default: {what})",
    )
    p.add_argument(
        "--iterations",
        type=_positive_int,
        default=None,
        help=f"controller iterations (default: {what})",
    )
    p.add_argument(
        "--seed",
        type=_seed,
        default=None,
        help=f"master random seed: screens, perturbations, noise (default: {what})",
    )
    p.add_argument(
        "-j",
        "--jobs",
        type=_positive_int,
        default=1,
        help="curves computed at once, in separate processes with one FFT thread each "
        "(default: %(default)s; the results do not depend on it)",
    )
    p.add_argument(
        "--no-progress",
        action="store_true",
        help="no progress bar (it is off anyway when stderr is not a terminal)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no per-curve log lines")  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dspgd",
        description="Model-free adaptive optics: SPGD and decoupled SPGD on a simulated bench "
        "(Fu, Pott, Shen, Rao, Li). Units: metres, radians of phase, m/s, Hz.",
    )
    parser.add_argument("--version", action="version", version=f"dspgd {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = sub.add_parser(
        "run", help="run one experiment from a TOML config file",
        description="Run the experiment described by CONFIG (a TOML file; see "
        "`dspgd config fig4` for an example and docs/experiments.md for every key). The "
        "config is validated before anything runs.",
    )  # fmt: skip
    run.add_argument("config", type=Path, help="experiment config (TOML)")
    _run_options(run, "from the config")

    paper = sub.add_parser(
        "paper", help="reproduce the paper's figures (built-in experiments)",
        description="Run the paper's experiments with the paper's parameters (50 screens) "
        "and write results, figures and REPORT.md (claims against measurements).",
    )  # fmt: skip
    paper.add_argument(
        "figure", help="'all', a figure number (4, 6, 7, 8, 9, 10, 11, 12, 13) or an "
        "experiment name from `dspgd list` (e.g. fig11a)",
    )  # fmt: skip
    _run_options(paper, "the paper's")

    sub.add_parser("list", help="list the built-in experiments, one line each")
    show = sub.add_parser("config", help="print a built-in experiment's config (to copy)")
    show.add_argument("name", help="experiment name from `dspgd list`")
    add_sweep_parsers(sub, _positive_int, _seed)  # dspgd sweep, dspgd show
    add_bench_parser(sub)  # dspgd bench calibrate | run | flat | serve-virtual
    return parser


def _run(configs: list[tuple[str, Path]], args, t0: float) -> int:
    from dspgd.experiments.figures import plot_experiment
    from dspgd.experiments.io import load_config
    from dspgd.experiments.report import write_report
    from dspgd.experiments.runner import run_experiment

    overrides = {}
    if args.screens is not None:
        overrides["realizations"] = args.screens
    if args.iterations is not None:
        overrides["iterations"] = args.iterations
    if args.seed is not None:
        overrides["seed"] = args.seed
    resolved = [load_config(path, overrides) for _, path in configs]  # all checked first
    log = (lambda msg: None) if args.quiet else (lambda msg: print(msg, flush=True))
    progress = False if args.no_progress else None
    out = args.outdir
    for cfg in resolved:
        name = cfg["experiment"]["name"]
        t = time.perf_counter()
        try:
            ds = run_experiment(cfg, out, progress=progress, log=log, jobs=args.jobs)
        except KeyboardInterrupt:
            print(
                f"dspgd: interrupted; finished curves are kept in {out / (name + '.parts')}; "
                "run the same command again to resume",
                file=sys.stderr,
            )
            return 130
        plot_experiment(ds, out / f"{name}.png")
        log(f"{name}: wrote {out / (name + '.nc')} and .png ({time.perf_counter() - t:.1f} s)")
    report = write_report(out)
    log(f"wrote {report} ({time.perf_counter() - t0:.1f} s in all)")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    t0 = time.perf_counter()
    from dspgd.experiments import registry
    from dspgd.experiments.schema import ConfigError

    try:
        if args.command == "list":
            for name in registry.builtin_names():
                print(registry.describe(name))
            return 0
        if args.command == "config":
            print(registry.builtin_path(args.name).read_text(), end="")
            return 0
        if args.command == "run":
            return _run([(str(args.config), args.config)], args, t0)
        if args.command in ("sweep", "show"):
            return sweep_command(args)
        if args.command == "bench":
            return bench_command(args)
        names = registry.select(args.figure)
        return _run([(n, registry.builtin_path(n)) for n in names], args, t0)
    except ConfigError as err:
        print(f"dspgd: error: {err}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into e.g. `head`, which closed it: not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
