"""The recommended gains of docs/methods.md, generated from the scaling study's tuning.

``python scripts/recommended_gains.py`` prints the tables; ``--write`` puts them into
``docs/methods.md`` between the ``<!-- gains -->`` markers. ``tests/test_recommended_gains.py``
fails when the page and ``results/scaling-full/tuning.json`` disagree.

Each cell is the tuned gain of one case of the full scaling study: the value of the method's
default times 4^k (k = -3 .. 1, extended beyond an edge when the best value sat on it) whose
runs on held-out screens reached the best mean metric that the controller saw. The screens are
the paper's (Noll modes 4-20 at the Kolmogorov covariance of D/r0 = 6, 1.2 rad RMS) at every
N, so only the mirror changes along N (the scaling study's page has the set-up). The other
gain is held at its default.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TUNING = ROOT / "results" / "scaling-full" / "tuning.json"
METHODS_PAGE = ROOT / "docs" / "methods.md"
BEGIN = "<!-- gains: begin (scripts/recommended_gains.py --write) -->"
END = "<!-- gains: end -->"
_CASE = re.compile(r"(?P<axis>mirror|modes)-(?P<method>.+)-(?P<kind>[NM])(?P<n>\d+)$")


def cases(path: Path = TUNING) -> dict[tuple[str, str], dict[int, dict]]:
    """``(axis, method) -> {N or M: tuning record}`` of the study's tuning file."""
    out: dict[tuple[str, str], dict[int, dict]] = {}
    for name, rec in json.loads(path.read_text())["cases"].items():
        m = _CASE.match(name)
        if m is None:
            raise SystemExit(f"{path}: case {name!r} is not AXIS-METHOD-N<n> or -M<n>")
        out.setdefault((m["axis"], m["method"]), {})[int(m["n"])] = rec
    return out


def _cell(rec: dict) -> str:
    if rec.get("value") is None:
        return "diverged"
    text = f"{rec['value']:g}"
    return f"{text} (edge)" if rec.get("edge") else text


def table(axis: str, by: dict[tuple[str, str], dict[int, dict]]) -> list[str]:
    """The Markdown table of one axis: a row per method, a column per N (or M)."""
    from dspgd.methods import get_method

    rows = {m: recs for (a, m), recs in sorted(by.items()) if a == axis}
    sizes = sorted({n for recs in rows.values() for n in recs})
    head = "N" if axis == "mirror" else "M"
    lines = [
        "| method | gain | default | " + " | ".join(f"{head} = {n}" for n in sizes) + " |",
        "|---|---|---|" + "---|" * len(sizes),
    ]
    for method, recs in rows.items():
        gain = next(iter(recs.values()))["gain"]
        default = get_method(method).gain(gain).default
        cells = [_cell(recs[n]) if n in recs else "-" for n in sizes]
        lines.append(f"| {method} | {gain} | {default:g} | " + " | ".join(cells) + " |")
    return lines


def tables(path: Path = TUNING) -> str:
    """Both tables with their captions."""
    by = cases(path)
    return "\n".join(
        ["On an N x N mirror (the Shack-Hartmann methods drive the (N+1) x (N+1) Fried "
         "mirror):", ""]
        + table("mirror", by)
        + ["", "On M Zernike modes (Noll 4 .. M + 3) of a 16 x 16 mirror:", ""]
        + table("modes", by)
    )  # fmt: skip


def in_page(page: Path = METHODS_PAGE) -> str:
    """The tables as they stand in the methods page."""
    return page.read_text().partition(BEGIN)[2].partition(END)[0].strip()


def write(page: Path = METHODS_PAGE) -> None:
    """Put :func:`tables` into ``page`` between the markers (appended when absent)."""
    text = page.read_text()
    if BEGIN not in text:
        text = text.rstrip() + f"\n\n{BEGIN}\n{END}\n"
    head, _, rest = text.partition(BEGIN)
    tail = rest.partition(END)[2]
    page.write_text(f"{head}{BEGIN}\n{tables()}\n{END}{tail}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--write", action="store_true", help="rewrite the tables in docs/methods.md")
    if p.parse_args().write:
        write()
    else:
        print(tables())


if __name__ == "__main__":
    main()
