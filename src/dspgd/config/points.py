"""Points and tasks: what a study computes, and the keys that say when a result is reusable.

A study is a list of :class:`Point` (a method on a checked point config, at a position of
the study's axes) times chunks of realizations. An experiment's axes are ``method_name`` x
``configuration`` (the labelled configurations; :func:`experiment_points`), a sweep's are its
grid (:mod:`dspgd.config.sweep`). A :class:`Task` is one point and one chunk: the unit that
an executor runs and a store writes.

:func:`point_key` digests only what changes a point's numbers: the method, the point config
without the presentation fields of ``[experiment]`` (name, title, figure, the list of
methods, the plotted quantities, panels, plot and figure abscissae) and without other
methods' gains, and the realizations. Editing a title, the panels, or adding a method
recomputes nothing. A ``[diagnostics]`` section at its defaults is left out of the key, so
that results written before the section existed are still found.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass, field

#: Layout version of a task's result; part of every key, so a change recomputes.
RESULT_FORMAT = 5

#: ``[experiment]`` fields that do not change a point's numbers.
PRESENTATION = (
    "name", "title", "figure", "methods", "quantities", "panels", "plot", "figure_x",
)  # fmt: skip


@dataclass(frozen=True)
class Point:
    """One point of a study: ``method`` on the checked sections ``config``.

    ``index`` is its position along the study's axes, ``label`` a short human name (a
    configuration label, or the sweep's axis values), ``configuration`` its configuration
    index in an experiment (``index[1]``)."""

    method: str
    configuration: int
    label: str
    config: dict = field(repr=False)
    index: tuple[int, ...] = ()


@dataclass(frozen=True)
class Task:
    """One point and one chunk of its realizations; ``id`` is ``point * n_chunks + chunk``."""

    id: int
    point: int
    chunk: int
    realizations: range


def experiment_points(resolved: dict) -> list[Point]:
    """The (method, configuration) points of a resolved experiment config, method-major."""
    from dspgd.config.schema import point_config

    out = []
    for m, method in enumerate(resolved["experiment"]["methods"]):
        for i, c in enumerate(resolved["configuration"]):
            cfg = point_config(resolved, method, i)
            out.append(Point(method, i, c["label"], cfg, (m, i)))
    return out


def chunked(n_points: int, realizations: int, chunk: int | None = None) -> list[Task]:
    """Every task, point-major; chunk ``k`` holds realizations ``k*chunk ..`` (one chunk of
    all realizations when ``chunk`` is None)."""
    chunk = chunk or realizations
    n_chunks = -(-realizations // chunk)
    out = []
    for p in range(n_points):
        for k in range(n_chunks):
            r = range(k * chunk, min((k + 1) * chunk, realizations))
            out.append(Task(p * n_chunks + k, p, k, r))
    return out


def numbers_config(method: str, config: dict) -> dict:
    """The part of a point config that changes its numbers (see the module docstring)."""
    doc = {k: v for k, v in config.items() if k not in ("experiment", "gains")}
    if doc.get("diagnostics") == default_diagnostics():
        del doc["diagnostics"]
    doc["experiment"] = {k: v for k, v in config["experiment"].items() if k not in PRESENTATION}
    doc["gains"] = config.get("gains", {}).get(method, {})
    return doc


def default_diagnostics() -> dict:
    """The ``[diagnostics]`` section with every field at its default."""
    from dataclasses import asdict

    from dspgd.loop import DiagnosticsParameters

    return asdict(DiagnosticsParameters())


def digest(doc) -> str:
    """16 hex digits of the SHA-256 of ``doc`` as canonical JSON."""
    text = json.dumps(doc, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def point_key(point: Point, realizations: Sequence[int]) -> str:
    """A digest of everything a point's result depends on (the resume key)."""
    return digest(
        {
            "format": RESULT_FORMAT,
            "method": point.method,
            "config": numbers_config(point.method, point.config),
            "realizations": [int(r) for r in realizations],
        }
    )
