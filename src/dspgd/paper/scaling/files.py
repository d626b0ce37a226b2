"""The study's output folder: where each case's store lies, and its JSON files.

``OUT/stores/<case>.zarr`` (one Zarr store per case), ``OUT/tuning.json`` (the tuned gains),
``OUT/cases/<case>.json`` (the case summaries) and ``OUT/scaling.json`` (every number of the
report), each JSON file with its :data:`FORMAT` and written atomically.
"""

from __future__ import annotations

import json
from pathlib import Path

from dspgd.paper.scaling.plan import Case
from dspgd.study.netcdf_store import atomic_write_text

#: Version of ``tuning.json`` and ``scaling.json``.
FORMAT = 1


def store_path(out: Path, case: Case) -> Path:
    """The Zarr store of ``case`` under ``out``."""
    return out / "stores" / f"{case.key}.zarr"


def read_json(path: Path) -> dict:
    """The document at ``path``, or ``{}`` when it cannot be read, is not a JSON object or is
    of another :data:`FORMAT`."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return doc if isinstance(doc, dict) and doc.get("format") == FORMAT else {}


def write_json(path: Path, doc: dict) -> None:
    """Write ``doc`` to ``path`` atomically (indented, keys sorted, one final newline)."""
    atomic_write_text(path, json.dumps(doc, indent=1, sort_keys=True) + "\n")
