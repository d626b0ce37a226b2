"""The recommended-gains tables of the methods page are those of the scaling study's tuning
(``scripts/recommended_gains.py``), and every cell is a gain the study really tuned."""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
import recommended_gains  # noqa: E402


def test_the_methods_page_shows_the_tuned_gains():
    assert recommended_gains.in_page() == recommended_gains.tables()


def test_each_cell_is_the_best_score_of_its_tuning():
    # an independent reading of tuning.json: the value with the best seen-metric score
    data = json.loads(recommended_gains.TUNING.read_text())["cases"]
    text = recommended_gains.tables()
    for name, rec in data.items():
        scores = [
            (s, v) for s, v in zip(rec["scores"], rec["values"], strict=True) if s is not None
        ]
        best = max(scores)[1] if rec.get("maximize", True) else min(scores)[1]
        assert best == rec["value"], name
    row = next(line for line in text.splitlines() if line.startswith("| spgd | gamma | 64 |"))
    n8 = data["mirror-spgd-N08"]["value"]
    assert row.split("|")[4].strip() == f"{n8:g}"
