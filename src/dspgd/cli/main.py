"""Command line: ``dspgd run``, ``dspgd paper``, ``dspgd list``, ``dspgd config``, and the
parameter studies ``dspgd sweep`` and ``dspgd show``.

Exit status: 0 done, 2 bad input (one line on stderr naming the key, value and what is
allowed; nothing has run) or a failed write (the path, and what was kept), 130 interrupted
(finished points are on disk, the lost ones are named; rerun to resume). Exit status 1:
``dspgd run``/``paper`` when a true Strehl came out non-finite (the run diverged; named on
stderr, the results are written), ``dspgd sweep`` when some tasks failed after their retries
(listed on stderr) or the Dask scheduler was lost midway (one line: its address and
the tasks kept; rerun to resume), ``dspgd show --verify`` when some task is bad. Output piped into a
reader that closes early (``| head``) stops the log lines, not the computation: the results
are still written.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from dspgd._compat import missing_extra
from dspgd._version import __version__
from dspgd.cli.bench import add_bench_parser, bench_command
from dspgd.cli.export import add_export_parser, export_command
from dspgd.cli.sweep import add_sweep_parsers, is_experiment_output, sweep_command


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

#: Largest seed (a NetCDF attribute is a signed 64-bit integer).
MAX_SEED = 2**63 - 1


def _seed(text: str) -> int:
    """argparse type: a seed, 0 <= seed <= :data:`MAX_SEED`."""
    value = _int_at_least(0)(text)
    if value > MAX_SEED:
        raise argparse.ArgumentTypeError(f"{value}: must be <= 2**63 - 1")
    return value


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
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="run the curves on Dask instead: 'local' (an embedded cluster) or a scheduler "
        "address such as tcp://host:8786 (default: in this process, or -j processes)",
    )
    p.add_argument(
        "--no-progress",
        action="store_true",
        help="no progress bar (it is off anyway when stderr is not a terminal)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no per-curve log lines")  # fmt: skip
    p.add_argument(
        "--format",
        choices=("png", "pdf", "svg"),
        default="png",
        help="figure file format (default: png, at 300 dpi)",
    )
    p.add_argument(
        "--x",
        dest="x_axis",
        choices=("iteration", "frames"),
        default=None,
        help="figure abscissa: controller iterations or sensor frames consumed (the paper's "
        "bandwidth axis; default: the config's experiment.figure_x, iteration for the "
        "paper's figures); an experiment with other abscissae in experiment.figure_x also "
        "gets <name>-<axis> figures",
    )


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
    run.add_argument("config", type=Path, help="experiment config (TOML), or a study such as "
                     "a copy of `dspgd config scaling`")  # fmt: skip
    _run_options(run, "from the config")
    run.add_argument("--quick", action="store_true", help="a study: its [quick] reduction")

    paper = sub.add_parser(
        "paper", help="reproduce the paper's figures (built-in experiments)",
        description="Run the paper's experiments with the paper's parameters (50 screens) "
        "and write results, figures and REPORT.md (claims against measurements).",
    )  # fmt: skip
    paper.add_argument(
        "figure", help="'all', a figure number (4, 6, 7, 8, 9, 10, 11, 12, 13) or an "
        "experiment name from `dspgd list` (e.g. fig11a, or the study scaling)",
    )  # fmt: skip
    _run_options(paper, "the paper's")
    paper.add_argument(
        "--quick",
        action="store_true",
        help="studies (scaling): the reduction of the study's [quick] table (fewer channel "
        "counts, screens and iterations; docs/scaling.md)",
    )

    sub.add_parser("list", help="list the built-in experiments, one line each")
    show = sub.add_parser("config", help="print a built-in experiment's config (to copy)")
    show.add_argument("name", help="experiment name from `dspgd list`")
    add_sweep_parsers(sub, _positive_int, _seed)  # dspgd sweep, dspgd show
    add_export_parser(sub)  # dspgd export
    add_bench_parser(sub)  # dspgd bench calibrate | run | flat | serve-virtual
    return parser


def _preflight(resolved: list[dict], out: Path) -> None:
    """Checks before any work: names, the output folder, stray files that REPORT.md would
    read, and configs named like a built-in experiment but holding another study."""
    from dspgd.config.io import load_config
    from dspgd.config.names import check_name
    from dspgd.errors import ConfigError
    from dspgd.paper import registry
    from dspgd.study.integrity import check_writable_folder

    names = [check_name("experiment.name", cfg["experiment"]["name"]) for cfg in resolved]
    if len(set(names)) != len(names):
        raise ConfigError(f"experiment.name: {names}: two experiments of one run share a name")
    builtin = set(registry.builtin_names())
    for cfg in resolved:
        exp = cfg["experiment"]
        if exp["name"] not in builtin:
            continue
        ref = load_config(registry.builtin_path(exp["name"]))
        same = [c["label"] for c in ref["configuration"]] == [
            c["label"] for c in cfg["configuration"]
        ] and set(exp["methods"]) <= set(ref["experiment"]["methods"])
        if not same:
            raise ConfigError(
                f"experiment.name = {exp['name']!r}: the name of a built-in experiment, whose "
                "paper claims REPORT.md checks, but this config has other methods or "
                "configurations; give it another name"
            )
    check_writable_folder(out, "-o")
    import xarray as xr

    for path in sorted(out.glob("*.nc")):
        try:
            with xr.open_dataset(path, engine="netcdf4") as ds:
                ok = "config" in ds.attrs
        except (OSError, ValueError, RuntimeError):
            ok = False
        if not ok:
            raise ConfigError(
                f"-o {str(out)!r}: {path.name} is not a dspgd results file (REPORT.md reads "
                "every *.nc there); move it away or choose another -o"
            )


def _run(configs: list[tuple[str, Path]], args, t0: float) -> int:
    from dspgd.config.io import load_config
    from dspgd.loop import LoopInterrupted
    from dspgd.paper.figures import plot_experiment
    from dspgd.paper.report import write_report
    from dspgd.study.console import Console
    from dspgd.study.engine import Interrupted
    from dspgd.study.executors import IN_PROCESS
    from dspgd.study.experiment import run_experiments

    overrides = {}
    if args.screens is not None:
        overrides["realizations"] = args.screens
    if args.iterations is not None:
        overrides["iterations"] = args.iterations
    if args.seed is not None:
        overrides["seed"] = args.seed
    resolved = [load_config(path, overrides) for _, path in configs]  # all checked first
    out = args.outdir
    _preflight(resolved, out)
    log = Console(quiet=args.quiet)
    progress = False if args.no_progress else None
    unhealthy = []
    peaks: list[tuple[float, str]] = []  # (bytes, "experiment method [label]") per point

    def finished(cfg: dict, ds, t: float) -> None:
        """Draw the figures of one finished experiment and collect its warnings."""
        name = cfg["experiment"]["name"]
        axes = cfg["experiment"]["figure_x"]
        if args.x_axis is not None:
            axes = [args.x_axis] + [a for a in axes if a != args.x_axis]
        try:
            for k, axis in enumerate(axes):
                figure = out / (
                    f"{name}.{args.format}" if k == 0 else f"{name}-{axis}.{args.format}"
                )
                plot_experiment(ds, figure, format=args.format, x=axis)
        except OSError as err:
            from dspgd.study.integrity import write_error

            raise write_error(figure, err, f"the results {out / (name + '.nc')} are kept") from None
        log(
            f"{name}: wrote {out / (name + '.nc')} and .{args.format} "
            f"({time.perf_counter() - t:.1f} s)"
        )
        peaks.extend(_point_peaks(ds, name))
        where = _first_non_finite(ds)
        if where is not None:
            unhealthy.append((name, where))
        for line in _diverged_lines(ds):
            print(f"dspgd: {name}: {line}", file=sys.stderr)

    names = [cfg["experiment"]["name"] for cfg in resolved]
    # several experiments on a pool or a scheduler: all their points on one executor, so that
    # no worker idles at the end of each experiment (in this process it would change nothing)
    together = len(names) > 1 and len(set(names)) == len(names) and (
        args.jobs > 1 or args.scheduler not in (None, *IN_PROCESS))  # fmt: skip
    batches = [resolved] if together else [[cfg] for cfg in resolved]
    for batch in batches:
        t = time.perf_counter()
        label = batch[0]["experiment"]["name"] if len(batch) == 1 else None
        kept = (f"{out / (label + '.parts')}" if label else
                f"the .parts folders of {out}")  # fmt: skip
        try:
            run_experiments(batch, out, progress=progress, log=log, jobs=args.jobs,
                            scheduler=args.scheduler,
                            on_complete=lambda e, ds, b=batch, t=t: finished(b[e], ds, t),
                            )  # fmt: skip
        except LoopInterrupted as err:  # a plant fault (a non-finite reading): one line
            # the message starts with the experiment's name (runner.named_task)
            print(f"dspgd: error: {str(err).splitlines()[0]}; the finished points are "
                  f"kept in {kept}", file=sys.stderr)  # fmt: skip
            return 1
        except Interrupted as err:
            lost = err.lost_text()
            print(
                f"dspgd: interrupted; {len(err.kept)} curves finished this run, kept with the "
                f"earlier ones in {kept}{lost}; run the same command again to resume",
                file=sys.stderr,
            )
            return 130
        except KeyboardInterrupt:
            print(
                f"dspgd: interrupted; finished curves are kept in {kept}; run the same "
                "command again to resume",
                file=sys.stderr,
            )
            return 130
    try:
        report = write_report(out)
    except OSError as err:
        from dspgd.study.integrity import write_error

        raise write_error(out / "REPORT.md", err, "the results and figures are kept") from None
    log(f"wrote {report} ({time.perf_counter() - t0:.1f} s in all)")
    if peaks:
        from dspgd.config.resources import children_peak_rss, peak_rss

        top, where = max(peaks)
        # this process's peak is reset when a point starts in it (docs/benchmarks.md)
        log(f"peak resident memory: {top / 1e6:.0f} MB at most per point ({where}); this "
            f"process {peak_rss() / 1e6:.0f} MB, worker processes "
            f"{children_peak_rss() / 1e6:.0f} MB at most")  # fmt: skip
    status = 0
    for name, where in unhealthy:
        print(f"dspgd: {name}: non-finite true Strehl ({where}): the run diverged; its "
              "results are written with NaN", file=sys.stderr)  # fmt: skip
        status = 1
    if log.broken:
        print("dspgd: output pipe closed; the run went on and its results are written",
              file=sys.stderr)  # fmt: skip
    return status


def _point_peaks(ds, name: str) -> list[tuple[float, str]]:
    """``(peak resident memory in bytes, "name method [label]")`` of each point of ``ds``
    that recorded it."""
    import numpy as np

    if "peak_rss" not in ds:
        return []
    out = []
    for m in ds["method_name"].values:
        for c in ds["configuration"].values:
            value = float(ds["peak_rss"].sel(method_name=m, configuration=c))
            if np.isfinite(value):
                out.append((value, f"{name} {m} [{c}]"))
    return out


def _diverged_lines(ds) -> list[str]:
    """One warning per (method, configuration) with realizations flagged as diverged."""
    import numpy as np

    if "diverged" not in ds:
        return []
    flags = ds["diverged"]
    extra = [d for d in flags.dims if d != "realization"]
    out = []
    for index in np.ndindex(*[flags.sizes[d] for d in extra]):
        sel = dict(zip(extra, index, strict=True))
        f = np.asarray(flags.isel(sel).values, dtype=bool)
        if f.any():
            where = ", ".join(f"{d}={ds[d].values[i]}" for d, i in sel.items())
            out.append(
                f"{int(f.sum())} of {f.size} realizations flagged as diverged ({where}); "
                "they are counted in REPORT.md and kept in the results"
            )
    return out


def _first_non_finite(ds) -> str | None:
    """Where the true Strehl of ``ds`` is first non-finite at an iteration that evaluated it
    (``diagnostics_every``; None: nowhere)."""
    import numpy as np

    from dspgd.loop import diagnosed_iterations

    s = ds["strehl"]
    every = int(ds.attrs.get("diagnostics_every", 1))
    evaluated = diagnosed_iterations(ds.sizes["iteration"] - 1, every)
    bad = ~np.isfinite(s.values) & evaluated  # iteration is the last dim of strehl
    if not bad.any():
        return None
    at = dict(zip(s.dims, np.argwhere(bad)[0], strict=True))
    return ", ".join(f"{d}={ds[d].values[i] if d in ds.coords else i}" for d, i in at.items())


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    t0 = time.perf_counter()
    # `show --verify` of a run's results (NetCDF, no Zarr) needs none of the sweep extra
    verifies_results = args.command == "show" and args.verify and is_experiment_output(args.store)
    if not verifies_results and (missing := missing_extra(args.command)) is not None:
        print(f"dspgd: error: {missing}", file=sys.stderr)
        return 1
    from dspgd.errors import ConfigError
    from dspgd.paper import registry
    from dspgd.study.executors import ClusterError

    try:
        if args.command == "list":
            for name in [*registry.builtin_names(), *registry.study_names()]:
                print(registry.describe(name))
            return 0
        if args.command == "config":
            path = (
                registry.study_path(args.name)
                if args.name in registry.study_names()
                else registry.builtin_path(args.name)
            )
            print(path.read_text(), end="")
            return 0
        if args.command == "run":
            from dspgd.cli.paper import is_study, study_command

            if is_study(args.config):
                return study_command(args.config, args, t0)
            if args.quick:
                raise ConfigError(f"--quick: only for a study (a config with a [scaling] "
                                  f"table), not {str(args.config)!r}")  # fmt: skip
            return _run([(str(args.config), args.config)], args, t0)
        if args.command == "export":
            return export_command(args)
        if args.command in ("sweep", "show"):
            return sweep_command(args)
        if args.command == "bench":
            return bench_command(args)
        names = registry.select(args.figure)
        if names[0] in registry.study_names():
            from dspgd.cli.paper import study_command

            return study_command(registry.study_path(names[0]), args, t0)
        if args.quick:
            raise ConfigError(
                f"--quick: only for the studies ({', '.join(registry.study_names())}), not "
                f"{args.figure!r}"
            )
        return _run([(n, registry.builtin_path(n)) for n in names], args, t0)
    except (ConfigError, ClusterError) as err:
        from dspgd.study.executors import SchedulerLost

        print(f"dspgd: error: {err}", file=sys.stderr)
        return 1 if isinstance(err, SchedulerLost) else 2
    except BrokenPipeError:  # `list`/`config`/`show` piped into e.g. `head`: not an error
        from dspgd.study.console import silence_stdout

        silence_stdout()
        return 0 if args.command in ("list", "config", "show") else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
