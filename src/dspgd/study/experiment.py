"""Run experiments: every (method, configuration) point, batched over realizations.

An experiment is a study (:mod:`dspgd.study`) whose axes are ``method_name`` x
``configuration`` and whose tasks are whole points (all realizations at once). Its store is
:class:`~dspgd.study.netcdf_store.NetCDFStore`: each finished point is written to
``OUTDIR/<name>.parts/`` at once with its checksum (so Ctrl-C or a crash loses only the
points in flight), a verified part with the same key is not recomputed, and the parts are
combined into ``OUTDIR/<name>.nc``.

Each point records what it used (:func:`experiment_task`): the peak resident memory of the
process that ran it and its wall time, as the part's attributes ``peak_rss`` (bytes),
``peak_rss_scope`` and ``point_seconds``; the combined results hold them as the variables
``peak_rss`` and ``point_seconds`` on ``(method_name, configuration)`` and the largest peak as
the attribute ``peak_rss_mb`` (MB = 1e6 bytes). They describe the run, not the physics: they
are not part of any result comparison or resume key.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from dataclasses import field as dc_field
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from dspgd._version import __version__
from dspgd.config import io
from dspgd.config.names import check_name
from dspgd.config.points import Point, Task, experiment_points, point_key
from dspgd.config.resources import measured_peak
from dspgd.config.schema import gains_in_force
from dspgd.files import check_outputs, remove_file
from dspgd.loop import LoopInterrupted
from dspgd.quantities import QUANTITIES, annotate
from dspgd.study.compute import STEP_AREA, STEP_WRAPPED_RMS, has_steps, run_point, wrap_statistics
from dspgd.study.engine import run_study
from dspgd.study.netcdf_store import METHOD_DIM, NetCDFStore, atomic_write_text

__all__ = [
    "METHOD_DIM",
    "QUANTITIES",
    "STEP_AREA",
    "STEP_WRAPPED_RMS",
    "Point",
    "combine",
    "has_steps",
    "point_key",
    "points",
    "run_experiment",
    "run_experiments",
    "ExperimentStudy",
    "FIGURE_AXES",
    "FIGURE_FORMATS",
    "figure_names",
    "preflight_outputs",
    "remove_stale_figures",
    "run_point",
    "wrap_statistics",
]


#: Figure formats and horizontal axes of the figures ``dspgd run`` / ``dspgd paper`` write.
FIGURE_FORMATS = ("png", "pdf", "svg")
FIGURE_AXES = ("iteration", "frames")


def figure_names(resolved: dict, fmt: str = "png", x_axis: str | None = None) -> list[str]:
    """The file names of an experiment's figures: ``<name>.<fmt>`` for the first axis of
    ``experiment.figure_x`` (``x_axis`` first when given), ``<name>-<axis>.<fmt>`` for the
    others."""
    name = resolved["experiment"]["name"]
    axes = list(resolved["experiment"]["figure_x"])
    if x_axis is not None:
        axes = [x_axis] + [a for a in axes if a != x_axis]
    return [f"{name}.{fmt}" if k == 0 else f"{name}-{axis}.{fmt}" for k, axis in enumerate(axes)]


def preflight_outputs(
    resolved: Sequence[dict],
    outdir: str | Path,
    fmt: str = "png",
    x_axis: str | None = None,
    report: bool = True,
) -> None:
    """Before any work: every file a run of ``resolved`` writes into ``outdir`` (results,
    resolved config, lock, figures, ``REPORT.md``) and the ``.parts`` folders with what they
    hold must not be symbolic links (or a folder where a file belongs): one
    :class:`~dspgd.errors.ConfigError` naming the path (:func:`dspgd.files.check_outputs`).
    """
    names, folders = ["REPORT.md"] if report else [], []
    for cfg in resolved:
        name = cfg["experiment"]["name"]
        names += [f"{name}.nc", f"{name}.resolved.toml", f"{name}.lock"]
        names += figure_names(cfg, fmt, x_axis)
        folders.append(f"{name}.parts")
    check_outputs(outdir, names, folders)


def remove_stale_figures(
    outdir: str | Path, name: str, produced: Sequence[str | Path]
) -> list[Path]:
    """Remove the figures of the experiment ``name`` in ``outdir`` that this run did not
    write: the regular files ``<name>.<fmt>`` and ``<name>-<axis>.<fmt>``
    (:data:`FIGURE_FORMATS`, :data:`FIGURE_AXES`) not in ``produced``, so that a rerun under
    the same name with another config leaves no figure of the old one. A
    ``<name>-<axis>.<fmt>`` that is another experiment's figure (``<name>-<axis>.nc`` is
    there) is kept; links and folders are left alone.

    Returns
    -------
    list of pathlib.Path
        The files removed.
    """
    out = Path(outdir)
    keep = {Path(p).name for p in produced}
    removed = []
    for fmt in FIGURE_FORMATS:
        candidates = [(f"{name}.{fmt}", None)]
        candidates += [(f"{name}-{axis}.{fmt}", f"{name}-{axis}") for axis in FIGURE_AXES]
        for file, other in candidates:
            if file in keep or (other is not None and (out / f"{other}.nc").exists()):
                continue
            if remove_file(out / file):
                removed.append(out / file)
    return removed


def points(resolved: dict) -> list[Point]:
    """The (method, configuration) points of a resolved config, method-major."""
    return experiment_points(resolved)


def experiment_task(method: str, cfg: dict, realizations: Sequence[int], callback=None):
    """The task function of an experiment (``run_point`` looked up here, so that it can be
    replaced): the point's Dataset, with the peak resident memory of the process that ran it
    (``peak_rss``, bytes; ``peak_rss_scope``: see
    :func:`dspgd.config.resources.measured_peak`) and its wall time (``point_seconds``)
    as attributes."""
    ds, used = measured_peak(run_point, method, cfg, realizations, callback=callback)
    ds.attrs.update(
        peak_rss=used["peak_rss"], peak_rss_scope=used["scope"], point_seconds=used["seconds"]
    )
    return ds


def named_task(name: str, method: str, cfg: dict, realizations: Sequence[int], callback=None):
    """:func:`experiment_task` of a point of the experiment ``name`` (the task function of
    :func:`run_experiments`): a plant fault's message (:class:`~dspgd.loop.LoopInterrupted`)
    starts with the experiment's name, which an executor shared by several experiments
    would not give."""
    try:
        return experiment_task(method, cfg, realizations, callback=callback)
    except LoopInterrupted as err:
        err.args = (f"{name}: {err}",)  # both fault classes pickle their message from str()
        raise


def _log_point(log, name: str, pt: Point, ds: xr.Dataset, iterations: int) -> None:
    s = ds["strehl"].mean("realization")
    peak = ds.attrs.get("peak_rss")
    used = "" if peak is None else f" (peak memory {peak / 1e6:.0f} MB)"
    log(
        f"{name}: {pt.method} [{pt.label}] Strehl {float(s[0]):.3f} -> "
        f"{float(s[-1]):.3f} in {iterations} iterations{used}"
    )


def run_experiment(
    resolved: dict,
    outdir: str | Path,
    progress: bool | None = None,
    log: Callable[[str], None] | None = None,
    jobs: int = 1,
    scheduler: Any = None,
) -> xr.Dataset:
    """Run every point of ``resolved`` into ``outdir`` and return the combined Dataset.

    Writes ``outdir/<name>.parts/<method>-<key>.nc`` (and its ``.sha256``) as each point
    finishes, then ``outdir/<name>.nc`` (dims ``method_name, configuration, realization,
    iteration``; the resolved config, package version and seed as attributes) and
    ``outdir/<name>.resolved.toml``. A point whose verified part exists with the same key
    (:func:`dspgd.config.points.point_key`: only what changes its numbers) is not recomputed.
    ``progress``: a progress bar (None: only when stderr is a terminal). ``jobs``: points run
    at once in separate processes (one FFT thread each); ``scheduler``: a Dask scheduler
    (``"local"``, an address or a ``distributed.Client``) instead. The results do not depend
    on either. Raises :class:`~dspgd.errors.ConfigError` (one line) for a name
    that cannot be a file name, a second run on the same experiment and folder, or a failed
    write; :class:`~dspgd.study.engine.Interrupted` on Ctrl-C.
    """
    return run_experiments([resolved], outdir, progress, log, jobs, scheduler)[0]


@dataclass
class _Run:
    """One experiment of an :class:`ExperimentStudy`: its points, their keys and finished
    parts."""

    resolved: dict
    store: NetCDFStore
    name: str
    pts: list[Point]
    realizations: list[int]
    keys: list[str]
    parts: dict[int, xr.Dataset] = dc_field(default_factory=dict)

    @property
    def complete(self) -> bool:
        """Every point has its part."""
        return len(self.parts) == len(self.pts)


class ExperimentStudy:
    """One or several experiments as one study (:class:`dspgd.study.engine.Study`).

    Each experiment has its own store (``outdir/<name>.parts/``, locked while the study
    runs), its parts and its combined results, written as each point finishes; an experiment
    is combined as soon as its last point is in, and then ``on_complete(index, dataset)`` is
    called. A task is a whole point (all realizations at once), run by :func:`named_task`.

    Parameters
    ----------
    resolved : sequence of dict
        Resolved experiment configs (:func:`dspgd.config.io.load_config`).
    outdir : str or pathlib.Path
        The output folder.
    log : callable, optional
        Receives one-line messages (a point done earlier, a point written).
    on_complete : callable, optional
        ``(index into resolved, combined Dataset)``, called once per experiment.
    """

    retries = 0
    fail_fast = True
    fn = staticmethod(named_task)

    def __init__(
        self,
        resolved: Sequence[dict],
        outdir: str | Path,
        log: Callable[[str], None] | None = None,
        on_complete: Callable[[int, xr.Dataset], None] | None = None,
    ) -> None:
        self.resolved = list(resolved)
        self.outdir = outdir
        self.log = log or (lambda msg: None)
        self.on_complete = on_complete
        self.runs: list[_Run] = []
        self.results: list[xr.Dataset | None] = [None] * len(self.resolved)
        names = [check_name("experiment.name", cfg["experiment"]["name"]) for cfg in resolved]
        self.single = len(names) == 1
        self.name = names[0] if self.single else "experiments"
        its = {cfg["experiment"]["iterations"] for cfg in self.resolved}
        same = len(its) == 1  # the bar counts iterations when every point has as many
        self.unit, self.iterations = ("it", min(its)) if same else ("task", 1)
        self.where = ""
        self._where: list[tuple[int, int]] = []  # task id -> (experiment, its point)

    @contextmanager
    def opened(self) -> Iterator[ExperimentStudy]:
        """Open (and lock) every experiment's store, read the verified parts, and combine the
        experiments finished in an earlier run."""
        with ExitStack() as stack:
            for cfg in self.resolved:
                self.runs.append(self._open(cfg, stack))
            self._where = [(e, k) for e, run in enumerate(self.runs) for k in range(len(run.pts))]
            self.where = ", ".join(repr(str(run.store.parts)) for run in self.runs)
            for e, run in enumerate(self.runs):
                if run.complete:
                    self._finish(e)
            yield self
        missing = [run.name for run, ds in zip(self.runs, self.results, strict=True) if ds is None]
        if missing:  # the engine fails fast, so every experiment is complete here
            raise RuntimeError(f"experiments {missing} did not finish")

    def _open(self, cfg: dict, stack: ExitStack) -> _Run:
        name = cfg["experiment"]["name"]
        pts, realizations = points(cfg), list(range(cfg["experiment"]["realizations"]))
        keys = [point_key(pt, realizations) for pt in pts]
        run = _Run(cfg, stack.enter_context(NetCDFStore(self.outdir, name)), name, pts,
                   realizations, keys)  # fmt: skip
        for k, pt in enumerate(pts):
            ds = run.store.read(pt.method, keys[k], self.log)
            if ds is not None:
                self.log(f"{name}: {pt.method} [{pt.label}] done earlier")
                run.parts[k] = ds
        return run

    def tasks(self) -> list[Task]:
        """One task per point of every experiment, in the experiments' order."""
        return [
            Task(i, i, 0, range(len(self.runs[e].realizations)))
            for i, (e, _) in enumerate(self._where)
        ]

    def done(self) -> set[int]:
        """The points whose verified part was found."""
        return {i for i, (e, k) in enumerate(self._where) if k in self.runs[e].parts}

    def args(self, task: Task) -> tuple:
        """``(experiment name, method, point config, realizations)``."""
        e, k = self._where[task.id]
        run = self.runs[e]
        return run.name, run.pts[k].method, run.pts[k].config, run.realizations

    def describe(self, task: Task) -> str:
        """``method [label]`` (with the experiment's name when there are several)."""
        e, k = self._where[task.id]
        pt = self.runs[e].pts[k]
        return ("" if self.single else f"{self.runs[e].name} ") + f"{pt.method} [{pt.label}]"

    def write(self, task: Task, ds: xr.Dataset) -> None:
        """Write the point's part; combine its experiment when it was the last."""
        e, k = self._where[task.id]
        run = self.runs[e]
        pt = run.pts[k]
        run.store.write(pt.method, run.keys[k], ds)
        _log_point(self.log, run.name, pt, ds, run.resolved["experiment"]["iterations"])
        run.parts[k] = ds
        if run.complete:
            self._finish(e)

    def _finish(self, e: int) -> None:
        run = self.runs[e]
        combined = combine(run.resolved, run.pts, [run.parts[k] for k in range(len(run.pts))])
        run.store.write_results(combined)
        atomic_write_text(run.store.resolved,
                          combined.attrs["config"], run.store.kept(),
                          run.store.outdir)  # fmt: skip
        self.results[e] = combined
        if self.on_complete is not None:
            self.on_complete(e, combined)


def run_experiments(
    resolved: Sequence[dict],
    outdir: str | Path,
    progress: bool | None = None,
    log: Callable[[str], None] | None = None,
    jobs: int = 1,
    scheduler: Any = None,
    on_complete: Callable[[int, xr.Dataset], None] | None = None,
) -> list[xr.Dataset]:
    """Run the points of several experiments on one executor, as one
    :class:`ExperimentStudy`.

    The points of all experiments go to one pool of ``jobs`` processes (or one Dask
    scheduler) in the experiments' order, so that no worker waits for the last point of one
    experiment before it starts the next. Each experiment has its own store, parts and
    results, written as with :func:`run_experiment` (the same files, the same bits), and is
    combined as soon as its last point is in: then ``on_complete(index, dataset)`` is called.

    Returns
    -------
    list of xarray.Dataset
        The combined results, in the order of ``resolved``.
    """
    study = ExperimentStudy(resolved, outdir, log=log, on_complete=on_complete)
    run_study(study, scheduler=scheduler, jobs=jobs, progress=progress, log=log)
    return study.results


def combine(resolved: dict, pts: list[Point], parts: list[xr.Dataset]) -> xr.Dataset:
    """The parts of all points as one Dataset with ``method_name`` and ``configuration``
    dims; every variable with its ``units`` and ``long_name``, ``Conventions = CF-1.10``."""
    methods = resolved["experiment"]["methods"]
    labels = [c["label"] for c in resolved["configuration"]]
    by = {(p.method, p.configuration): ds for p, ds in zip(pts, parts, strict=True)}
    rows = [
        xr.concat(
            [by[m, i] for i in range(len(labels))],
            dim="configuration",
            data_vars="all",
            join="outer",
        )
        for m in methods
    ]
    ds = xr.concat(rows, dim=METHOD_DIM, data_vars="all", join="outer")
    ds = ds.assign_coords({METHOD_DIM: methods, "configuration": labels})
    for var, attr in (("peak_rss", "peak_rss"), ("point_seconds", "point_seconds")):
        ds[var] = (
            (METHOD_DIM, "configuration"),
            [[float(by[m, i].attrs.get(attr, np.nan)) for i in range(len(labels))]
             for m in methods],
        )  # fmt: skip
    scopes = {str(p.attrs.get("peak_rss_scope", "unknown")) for p in parts}
    ds["configuration_set"] = (
        "configuration",
        [json.dumps(c["set"], sort_keys=True) for c in resolved["configuration"]],
    )
    _record_gains(ds, resolved, by, methods, len(labels))
    exp = resolved["experiment"]
    in_force = copy.deepcopy(resolved)  # the config attribute lists every gain in force
    in_force["gains"] = {m: gains_in_force(m, resolved) for m in methods}
    ds.attrs = {
        "title": exp["title"],
        "experiment": exp["name"],
        "figure": exp["figure"],
        "seed": exp["seed"],
        "dspgd_version": __version__,
        "config": io.config_to_toml(in_force),
        "strehl": "true peak Strehl of the noiseless residual (not the controller's metric)",
        "diagnostics_every": resolved["diagnostics"]["every"],
        "peak_rss_mb": round(float(np.nanmax(ds["peak_rss"].values, initial=0.0)) / 1e6, 1),
        "peak_rss_scope": scopes.pop() if len(scopes) == 1 else "mixed",
    }
    annotate(ds)
    return ds


def _record_gains(ds: xr.Dataset, resolved: dict, by: dict, methods: list[str], n: int) -> None:
    """The gains each curve used, as variables ``gain_<name>`` on ``(method_name,
    configuration)`` (NaN where a method has no such gain), with the gain's units."""
    from dspgd.methods import get_method

    points = {(p.method, p.configuration): p for p in experiment_points(resolved)}
    names: dict[str, str] = {}
    for m in methods:
        for g in get_method(m).gains:
            names.setdefault(g.name, g.units or "1")
    for name, units in names.items():
        values = np.full((len(methods), n), np.nan)
        for i, m in enumerate(methods):
            for j in range(n):
                gains = gains_in_force(m, points[m, j].config)
                if name in gains:
                    values[i, j] = float(gains[name])
        ds[f"gain_{name}"] = (
            (METHOD_DIM, "configuration"),
            values,
            {"units": units, "long_name": f"gain {name} of the method (NaN: it has none)"},
        )
