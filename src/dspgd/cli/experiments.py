"""Running experiment configs for ``dspgd run`` and ``dspgd paper``: checks before any work,
the study, the figures as each experiment completes, REPORT.md, and the exit status.

Exit status: 0 done; 1 when a true Strehl came out non-finite (the run diverged; named on
stderr, the results are written) or a plant fault stopped a point; 130 interrupted (finished
points are on disk, the lost ones are named; rerun to resume).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dspgd.study.console import warn


def preflight(resolved: list[dict], out: Path, fmt: str = "png", x_axis: str | None = None) -> None:
    """Checks before any work: names, the output folder, links planted at any name the run
    writes, stray files that REPORT.md would read, and configs named like a built-in
    experiment but holding another study."""
    from dspgd.cli.options import check_path
    from dspgd.config.names import check_name
    from dspgd.errors import ConfigError
    from dspgd.study.integrity import check_writable_folder

    check_path("-o", out)
    names = [check_name("experiment.name", cfg["experiment"]["name"]) for cfg in resolved]
    if len(set(names)) != len(names):
        raise ConfigError(f"experiment.name: {names}: two experiments of one run share a name")
    for cfg in resolved:
        _check_builtin_name(cfg)
    check_writable_folder(out, "-o")
    from dspgd.study.experiment import preflight_outputs

    preflight_outputs(resolved, out, fmt=fmt, x_axis=x_axis)
    _check_results_files(out)


def _check_builtin_name(cfg: dict) -> None:
    """A config named like a built-in experiment must hold that experiment's curves."""
    from dspgd.config.io import load_config
    from dspgd.errors import ConfigError
    from dspgd.paper import registry

    exp = cfg["experiment"]
    if exp["name"] not in set(registry.builtin_names()):
        return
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


def _check_results_files(out: Path) -> None:
    """Every ``*.nc`` in ``out`` must be a dspgd results file (REPORT.md reads them all)."""
    import xarray as xr

    from dspgd.errors import ConfigError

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


def overrides_of(args: argparse.Namespace) -> dict:
    """The ``[experiment]`` overrides given on the command line."""
    names = {"screens": "realizations", "iterations": "iterations", "seed": "seed"}
    return {key: getattr(args, opt) for opt, key in names.items() if getattr(args, opt) is not None}


@dataclass
class Finisher:
    """What happens when an experiment completes: its figures, its log line, and the warnings
    collected for the end of the run."""

    args: argparse.Namespace
    log: object
    unhealthy: list[tuple[str, str]] = field(default_factory=list)
    peaks: list[tuple[float, str]] = field(default_factory=list)  # (bytes, "exp method [label]")

    def __call__(self, cfg: dict, ds, t: float) -> None:
        from dspgd.paper.figures import FigureTooLarge, plot_experiment
        from dspgd.study.experiment import figure_names, remove_stale_figures
        from dspgd.study.integrity import write_error

        out, fmt = self.args.outdir, self.args.format
        name = cfg["experiment"]["name"]
        axes = cfg["experiment"]["figure_x"]
        if self.args.x_axis is not None:
            axes = [self.args.x_axis] + [a for a in axes if a != self.args.x_axis]
        written = []
        for axis, file in zip(axes, figure_names(cfg, fmt, self.args.x_axis), strict=True):
            figure = out / file
            try:
                plot_experiment(ds, figure, format=fmt, x=axis)
            except FigureTooLarge as err:  # e.g. 3000 panels: skipped, said in one line
                warn(f"dspgd: {name}: figure {figure.name} skipped: {err}")
                break
            except OSError as err:
                kept = f"the results {out / (name + '.nc')} are kept"
                raise write_error(figure, err, kept) from None
            written.append(file)
        # a rerun under this name with another config (or a skipped figure) leaves no old one
        remove_stale_figures(out, name, written)
        self.log(f"{name}: wrote {out / (name + '.nc')} and .{fmt} "
                 f"({time.perf_counter() - t:.1f} s)")  # fmt: skip
        self.peaks.extend(point_peaks(ds, name))
        where = first_non_finite(ds)
        if where is not None:
            self.unhealthy.append((name, where))
        for line in diverged_lines(ds):
            warn(f"dspgd: {name}: {line}")


def batches(resolved: list[dict], args: argparse.Namespace) -> list[list[dict]]:
    """Several experiments on a pool or a scheduler go to one executor together, so that no
    worker idles at the end of each experiment (in this process it would change nothing)."""
    from dspgd.study.executors import IN_PROCESS

    names = [cfg["experiment"]["name"] for cfg in resolved]
    together = len(names) > 1 and len(set(names)) == len(names) and (
        args.jobs > 1 or args.scheduler not in (None, *IN_PROCESS))  # fmt: skip
    return [resolved] if together else [[cfg] for cfg in resolved]


def run_batch(batch: list[dict], args: argparse.Namespace, log, finish: Finisher) -> int | None:
    """Run one batch of experiments as one study; the exit status if it stopped early."""
    from dspgd.loop import LoopInterrupted
    from dspgd.study.engine import Interrupted, run_study
    from dspgd.study.experiment import ExperimentStudy

    out = args.outdir
    t = time.perf_counter()
    label = batch[0]["experiment"]["name"] if len(batch) == 1 else None
    kept = f"{out / (label + '.parts')}" if label else f"the .parts folders of {out}"
    study = ExperimentStudy(batch, out, log=log,
                            on_complete=lambda e, ds: finish(batch[e], ds, t))  # fmt: skip
    progress = False if args.no_progress else None
    try:
        run_study(study, scheduler=args.scheduler, jobs=args.jobs, progress=progress, log=log)
    except LoopInterrupted as err:  # a plant fault (a non-finite reading): one line
        # the message starts with the experiment's name (study.experiment.named_task)
        warn(f"dspgd: error: {str(err).splitlines()[0]}; the finished points are "
              f"kept in {kept}")  # fmt: skip
        return 1
    except Interrupted as err:
        warn(f"dspgd: interrupted; {len(err.kept)} curves finished this run, kept with the "
              f"earlier ones in {kept}{err.lost_text()}; run the same command again to "
              "resume")  # fmt: skip
        return 130
    except KeyboardInterrupt:
        warn(f"dspgd: interrupted; finished curves are kept in {kept}; run the same "
              "command again to resume")  # fmt: skip
        return 130
    return None


def run_configs(configs: list[tuple[str, Path]], args: argparse.Namespace, t0: float) -> int:
    """``dspgd run`` / ``dspgd paper`` of the experiment configs ``(name, path)``: every
    config checked first, then each batch run, then REPORT.md; the exit status."""
    from dspgd.config.io import load_config
    from dspgd.paper.report import write_report
    from dspgd.study.console import Console
    from dspgd.study.integrity import write_error

    resolved = [load_config(path, overrides_of(args)) for _, path in configs]
    out = args.outdir
    preflight(resolved, out, fmt=args.format, x_axis=args.x_axis)
    log = Console(quiet=args.quiet)
    finish = Finisher(args, log)
    for batch in batches(resolved, args):
        status = run_batch(batch, args, log, finish)
        if status is not None:
            return status
    try:
        report = write_report(out)
    except OSError as err:
        raise write_error(out / "REPORT.md", err, "the results and figures are kept") from None
    log(f"wrote {report} ({time.perf_counter() - t0:.1f} s in all)")
    return closing(finish, log)


def closing(finish: Finisher, log) -> int:
    """The closing lines (peak memory, non-finite Strehls, a closed pipe); the exit status."""
    if finish.peaks:
        from dspgd.config.resources import children_peak_rss, peak_rss

        top, where = max(finish.peaks)
        # this process's peak is reset when a point starts in it (see the benchmarks page)
        log(f"peak resident memory: {top / 1e6:.0f} MB at most per point ({where}); this "
            f"process {peak_rss() / 1e6:.0f} MB, worker processes "
            f"{children_peak_rss() / 1e6:.0f} MB at most")  # fmt: skip
    status = 0
    for name, where in finish.unhealthy:
        warn(f"dspgd: {name}: non-finite true Strehl ({where}): the run diverged; its "
              "results are written with NaN")  # fmt: skip
        status = 1
    if log.broken:
        warn("dspgd: output pipe closed (or stdout failed); the run went on and its results "
             "are written")  # fmt: skip
    return status


def point_peaks(ds, name: str) -> list[tuple[float, str]]:
    """``(peak resident memory in bytes, "name method [label]")`` of each point of ``ds``
    that recorded it."""
    if "peak_rss" not in ds:
        return []
    out = []
    for m in ds["method_name"].values:
        for c in ds["configuration"].values:
            value = float(ds["peak_rss"].sel(method_name=m, configuration=c))
            if np.isfinite(value):
                out.append((value, f"{name} {m} [{c}]"))
    return out


def diverged_lines(ds) -> list[str]:
    """One warning per (method, configuration) with realizations flagged as diverged."""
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


def first_non_finite(ds) -> str | None:
    """Where the true Strehl of ``ds`` is first non-finite at an iteration that evaluated it
    (``diagnostics_every``; None: nowhere)."""
    from dspgd.loop import diagnosed_iterations

    s = ds["strehl"]
    every = int(ds.attrs.get("diagnostics_every", 1))
    evaluated = diagnosed_iterations(ds.sizes["iteration"] - 1, every)
    bad = ~np.isfinite(s.values) & evaluated  # iteration is the last dim of strehl
    if not bad.any():
        return None
    at = dict(zip(s.dims, np.argwhere(bad)[0], strict=True))
    return ", ".join(f"{d}={ds[d].values[i] if d in ds.coords else i}" for d, i in at.items())
