"""Run experiments: every (method, configuration) point, batched over realizations.

:func:`run_point` is the unit of work (one point and a set of realizations; the sweep engine
runs the same function on chunks). :func:`run_experiment` runs all points of a resolved
config, writes each finished point to ``OUTDIR/<name>.parts/`` at once (so Ctrl-C or a crash
loses only the point in flight), skips points already on disk with the same settings, and
combines the parts into ``OUTDIR/<name>.nc``.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr

from dspgd import __version__
from dspgd.aberrations import StaticAberration
from dspgd.experiments import io
from dspgd.experiments.build import aberration_from, system_from
from dspgd.experiments.schema import point_config
from dspgd.loop import run_loop
from dspgd.methods import build, fitting_limit
from dspgd.optics.fourier import single_thread_blas

#: Per-iteration quantities recorded for every realization (see :mod:`dspgd.loop`).
QUANTITIES = ("strehl", "strehl_on_axis", "metric", "residual_rms", "eta", "eta_step")

#: Layout version of the stored points; part of the resume key, so a change recomputes.
PART_FORMAT = 2

#: A final residual with more than this fraction of the aperture over pi from its median, while
#: its wrapped RMS stays below :data:`STEP_WRAPPED_RMS` rad, holds 2 pi steps (Fig. 12).
STEP_AREA = 0.01
STEP_WRAPPED_RMS = 1.0


@dataclass(frozen=True)
class Point:
    """One curve of an experiment: a method in a configuration, with its checked sections."""

    method: str
    configuration: int
    label: str
    config: dict

    @property
    def part_name(self) -> str:
        return f"{self.method}__c{self.configuration:02d}"


def points(resolved: dict) -> list[Point]:
    """The (method, configuration) points of a resolved config, method-major."""
    out = []
    for method in resolved["experiment"]["methods"]:
        for i, c in enumerate(resolved["configuration"]):
            out.append(Point(method, i, c["label"], point_config(resolved, method, i)))
    return out


def wrap_statistics(phase: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For residuals ``phase`` ``(B, P, P)`` (rad): the RMS of the phase wrapped into
    (-pi, pi] about its median over the aperture, and the fraction of the aperture more than
    pi from that median. A well-corrected residual (small wrapped RMS) with a sizeable such
    area holds regions a whole wave (2 pi) off: the PDI's ambiguity of §5.2. Both ``(B,)``."""
    x = phase[:, mask].astype(np.float64)
    x = x - np.median(x, axis=1, keepdims=True)
    return np.angle(np.exp(1j * x)).std(axis=1), np.mean(np.abs(x) > np.pi, axis=1)


def has_steps(wrapped_rms: np.ndarray, step_fraction: np.ndarray) -> np.ndarray:
    """Which residuals hold 2 pi steps (see :func:`wrap_statistics`)."""
    return (np.asarray(step_fraction) > STEP_AREA) & (np.asarray(wrapped_rms) < STEP_WRAPPED_RMS)


def run_point(
    method: str,
    cfg: dict,
    realizations: Sequence[int],
    callback: Callable[[int], None] | None = None,
) -> xr.Dataset:
    """Run ``method`` on the point config ``cfg`` for ``realizations``.

    Returns a Dataset with dims ``realization`` (the given indices), ``iteration`` (0 = the
    initial state) and, for the saved residual maps, ``map_realization`` (the realizations
    with index below ``experiment.residual_maps``), ``y``, ``x``:

    * the :data:`QUANTITIES` ``(realization, iteration)``; Strehl is the true peak Strehl of
      the noiseless residual, ``metric`` what the controller saw;
    * ``frames`` ``(iteration,)``: sensor frames consumed (calibration included);
    * ``fitting_limit`` ``(realization,)``: Strehl of the mirror's least-squares fit of a
      static screen (NaN for dynamic turbulence);
    * ``final_wrapped_rms``, ``final_step_fraction`` ``(realization,)``: the final residual's
      RMS wrapped to (-pi, pi] (rad) and its aperture fraction over pi from the median
      (:func:`wrap_statistics`; :func:`has_steps` flags 2 pi steps);
    * ``residual`` ``(map_realization, y, x)`` float32: final residual phase (rad, piston
      removed, NaN outside the pupil).

    ``callback(i)`` is called after every iteration ``i``.
    """
    # BLAS on one thread for the whole point (the plant's own per-frame setting then nests
    # without touching the thread pools again); FFTs keep their workers
    with single_thread_blas():
        return _run_point(method, cfg, [int(r) for r in realizations], callback)


def _run_point(method, cfg, realizations, callback) -> xr.Dataset:
    exp = cfg["experiment"]
    system = system_from(cfg)
    aberration = aberration_from(cfg, system, realizations)
    gains = cfg["gains"].get(method, {})
    plant, controller = build(
        method, aberration, system, seed=exp["seed"], realizations=realizations, **gains
    )
    cb = None if callback is None else (lambda i, _record: callback(i))
    history = run_loop(plant, controller, exp["iterations"], seed=exp["seed"], callback=cb)
    mask = system.pupil.mask
    final = plant.residual_phase(history.final_commands[:, None], np.array([plant.frame]))[:, 0]
    wrapped, steps = wrap_statistics(final, mask)
    if isinstance(aberration, StaticAberration):  # the screens already built, not regenerated
        limit = fitting_limit(aberration.phase(np.array([0]))[:, 0], plant.mirror)
    else:
        limit = np.full(len(realizations), np.nan)
    keep = [b for b, r in enumerate(realizations) if r < exp["residual_maps"]]
    maps = final[keep].astype(np.float64)
    maps -= maps[:, mask].mean(axis=1)[:, None, None]
    maps = np.where(mask, maps, np.nan).astype(np.float32)
    ri = ("realization", "iteration")
    data = {q: (ri, getattr(history, q)) for q in QUANTITIES}
    data |= {
        "frames": ("iteration", history.frames),
        "fitting_limit": ("realization", np.asarray(limit, dtype=np.float64)),
        "final_wrapped_rms": ("realization", wrapped),
        "final_step_fraction": ("realization", steps),
        "residual": (("map_realization", "y", "x"), maps),
    }
    p = system.n_pix
    coords = {
        "realization": realizations,
        "iteration": np.arange(exp["iterations"] + 1),
        "map_realization": [realizations[b] for b in keep],
        "y": np.arange(p),
        "x": np.arange(p),
    }
    return xr.Dataset(data, coords=coords)


def point_key(point: Point, realizations: Sequence[int]) -> str:
    """A digest of everything a point's result depends on (resume key)."""
    text = json.dumps(
        {
            "format": PART_FORMAT,
            "method": point.method,
            "config": point.config,
            "realizations": list(realizations),
        },
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _init_worker() -> None:
    """Worker process of ``run_experiment(jobs > 1)``: one FFT thread per process (the
    processes share the cores), quiet on Ctrl-C (the parent stops the pool)."""
    import signal

    os.environ["DSPGD_FFT_WORKERS"] = "1"
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _log_point(log, name: str, pt: Point, ds: xr.Dataset, iterations: int) -> None:
    s = ds["strehl"].mean("realization")
    log(
        f"{name}: {pt.method} [{pt.label}] Strehl {float(s[0]):.3f} -> "
        f"{float(s[-1]):.3f} in {iterations} iterations"
    )


def run_experiment(
    resolved: dict,
    outdir: str | Path,
    progress: bool | None = None,
    log: Callable[[str], None] | None = None,
    jobs: int = 1,
) -> xr.Dataset:
    """Run every point of ``resolved`` into ``outdir`` and return the combined Dataset.

    Writes ``outdir/<name>.parts/<method>__cNN.nc`` as each point finishes, then
    ``outdir/<name>.nc`` (dims ``method, configuration, realization, iteration``; the resolved
    config, package version and seed as attributes) and ``outdir/<name>.resolved.toml``. A
    point whose part exists with the same settings is not recomputed. ``progress``: a
    progress bar (None: only when stderr is a terminal). ``jobs``: points run at once in
    separate processes (one FFT thread each); the results are the same as with ``jobs=1``.
    """
    from tqdm.auto import tqdm

    log = log or (lambda msg: None)
    exp = resolved["experiment"]
    name = exp["name"]
    its = exp["iterations"]
    out = Path(outdir)
    parts_dir = out / f"{name}.parts"
    parts_dir.mkdir(parents=True, exist_ok=True)
    pts = points(resolved)
    realizations = range(exp["realizations"])
    disable = (not sys.stderr.isatty()) if progress is None else not progress
    parts: dict[int, xr.Dataset] = {}
    todo = []
    with tqdm(total=len(pts) * its, desc=name, unit="it", disable=disable, leave=True) as bar:
        for k, pt in enumerate(pts):
            path = parts_dir / f"{pt.part_name}.nc"
            key = point_key(pt, realizations)
            ds = io.read_part(path, key)
            if ds is not None:
                log(f"{name}: {pt.method} [{pt.label}] done earlier")
                bar.update(its)
                parts[k] = ds
            else:
                todo.append((k, pt, path, key))
        if jobs > 1 and len(todo) > 1:
            report = functools.partial(_log_point, log, name, iterations=its)
            _run_parallel(todo, parts, realizations, jobs, bar, report)
        else:
            for k, pt, path, key in todo:
                bar.set_postfix_str(f"{pt.method} [{pt.label}]")
                ds = run_point(pt.method, pt.config, realizations, callback=lambda i: bar.update())
                io.write_part(path, ds, key)
                _log_point(log, name, pt, ds, its)
                parts[k] = ds
    combined = combine(resolved, pts, [parts[k] for k in range(len(pts))])
    io.write_results(out / f"{name}.nc", combined)
    (out / f"{name}.resolved.toml").write_text(combined.attrs["config"])
    return combined


def _run_parallel(todo, parts, realizations, jobs, bar, done) -> None:
    """Run the ``todo`` points in a pool of ``jobs`` processes; each part is written by this
    process as soon as its point returns."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=_init_worker)
    try:
        futures = {
            pool.submit(run_point, pt.method, pt.config, list(realizations)): (k, pt, path, key)
            for k, pt, path, key in todo
        }
        for fut in as_completed(futures):
            k, pt, path, key = futures[fut]
            ds = fut.result()
            io.write_part(path, ds, key)
            parts[k] = ds
            bar.update(pt.config["experiment"]["iterations"])
            done(pt, ds)
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def combine(resolved: dict, pts: list[Point], parts: list[xr.Dataset]) -> xr.Dataset:
    """The parts of all points as one Dataset with ``method`` and ``configuration`` dims."""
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
    ds = xr.concat(rows, dim="method", data_vars="all", join="outer")
    ds = ds.assign_coords(method=methods, configuration=labels)
    ds["configuration_set"] = (
        "configuration",
        [json.dumps(c["set"], sort_keys=True) for c in resolved["configuration"]],
    )
    exp = resolved["experiment"]
    ds.attrs.update(
        {
            "title": exp["title"],
            "experiment": exp["name"],
            "figure": exp["figure"],
            "seed": exp["seed"],
            "dspgd_version": __version__,
            "config": io.config_to_toml(resolved),
            "strehl": "true peak Strehl of the noiseless residual (not the controller's metric)",
        }
    )
    ds["strehl"].attrs.update(long_name="Strehl ratio (true, image peak)", units="1")
    ds["residual_rms"].attrs.update(long_name="residual wavefront RMS", units="rad")
    ds["residual"].attrs.update(long_name="final residual phase", units="rad")
    ds["eta"].attrs.update(long_name="correlation eta_E of perturbation and residual (Eq. 15b)")
    return ds
