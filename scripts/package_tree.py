"""The package's tree read from its own code: modules, their one-line docstrings, their imports
and the floors they sit on.

Used three ways:

* ``python scripts/package_tree.py --table``: writes the module table of ``docs/design.md``
  (between the ``<!-- modules -->`` markers) from each module's own docstring;
* ``python scripts/package_tree.py --draw docs/images``: draws ``layers.png`` (the floors and
  the imports between their packages) and ``dataflow.png`` (config to results);
* ``tests/test_layers.py`` imports :func:`import_graph`, :data:`FLOORS` and :func:`floor_of`
  to prove that imports run one way.

An import is every ``import`` and ``from ... import`` statement anywhere in a module (inside
functions and ``TYPE_CHECKING`` blocks too) and every string constant that names a dspgd
module (``preload=["dspgd.study._worker"]``, ``importlib.import_module("dspgd.x")``).
"""

from __future__ import annotations

import argparse
import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
PACKAGE = SRC / "dspgd"
DESIGN = ROOT / "docs" / "design.md"

#: The floors, top first. A module may import from its own package and from any lower floor;
#: never from a higher floor, and never from another package of its own floor. A prefix names
#: a module or a package (and everything in it); the longest matching prefix decides.
FLOORS: list[tuple[str, tuple[str, ...]]] = [
    ("front doors", ("dspgd", "dspgd.__main__", "dspgd.cli")),
    ("the paper's studies and the environments", ("dspgd.paper", "dspgd.gym")),
    ("studies and the bench", ("dspgd.study", "dspgd.bench")),
    ("configs", ("dspgd.config",)),
    ("methods", ("dspgd.methods",)),
    ("the loop", ("dspgd.loop",)),
    ("controllers", ("dspgd.control",)),
    ("the plant", ("dspgd.plant",)),
    ("sensors", ("dspgd.sensors",)),
    ("optics", ("dspgd.optics",)),
    (
        "ground floor",
        (
            "dspgd.errors",
            "dspgd._version",
            "dspgd._validation",
            "dspgd._linalg",
            "dspgd._compat",
            "dspgd.backend",
            "dspgd.random",
            "dspgd.parameters",
            "dspgd.units",
            "dspgd.geometry",
            "dspgd.quantities",
            "dspgd.files",
            "dspgd.kernels",
            "dspgd._jit",
            "dspgd._transpose",
        ),
    ),
]

#: The front doors form one group: ``python -m dspgd`` is the command line.
SAME_GROUP = {("dspgd.__main__", "dspgd.cli"), ("dspgd", "dspgd.cli")}

#: String constants that look like a module name but are not an import (with the reason).
NOT_IMPORTS = {
    ("dspgd.methods.registry", "dspgd.methods"): "the entry-point group's name",
}

_MODULE_NAME = re.compile(r"dspgd(\.[A-Za-z_][A-Za-z0-9_]*)+")


def modules() -> dict[str, Path]:
    """Every module of the package: dotted name -> file (a package is its ``__init__.py``)."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(SRC).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def _owner(name: str, mods: dict[str, Path]) -> str | None:
    """The module that ``name`` (a module, or a name inside one) belongs to."""
    while name and name not in mods:
        name = name.rpartition(".")[0]
    return name or None


def imports_of(name: str, path: Path, mods: dict[str, Path]) -> set[str]:
    """The dspgd modules that the module ``name`` at ``path`` imports (see the module doc)."""
    tree = ast.parse(path.read_text())
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(_owner(a.name, mods) for a in node.names if a.name.startswith("dspgd"))
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package
                for _ in range(node.level - 1):
                    anchor = anchor.rpartition(".")[0]
                base = f"{anchor}.{base}" if base else anchor
            if not (base == "dspgd" or base.startswith("dspgd.")):
                continue
            for alias in node.names:
                full = f"{base}.{alias.name}"
                out.add(full if full in mods else _owner(base, mods))
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            if _MODULE_NAME.fullmatch(node.value) and node.value in mods:
                if (name, node.value) not in NOT_IMPORTS:
                    out.add(node.value)
    out.discard(None)
    out.discard(name)
    return out


def import_graph() -> dict[str, set[str]]:
    """Module -> the dspgd modules it imports."""
    mods = modules()
    return {name: imports_of(name, path, mods) for name, path in mods.items()}


def floor_of(module: str) -> tuple[int, str]:
    """``(floor index, group prefix)`` of a module (0 is the top floor)."""
    best: tuple[int, str] | None = None
    for i, (_, prefixes) in enumerate(FLOORS):
        for p in prefixes:
            if module == p or (p != "dspgd" and module.startswith(p + ".")):
                if best is None or len(p) > len(best[1]):
                    best = (i, p)
    if best is None:
        raise KeyError(f"{module} is on no floor: add it to FLOORS in scripts/package_tree.py")
    return best


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    """Every import that runs up a floor, or sideways into another package of its floor."""
    bad = []
    ground = len(FLOORS) - 1
    for a, targets in sorted(graph.items()):
        fa, ga = floor_of(a)
        for b in sorted(targets):
            fb, gb = floor_of(b)
            sideways = fb == fa and ga != gb and fa != ground
            if (ga, gb) in SAME_GROUP:
                continue
            if fb < fa or sideways:
                bad.append(f"{a} ({FLOORS[fa][0]}) imports {b} ({FLOORS[fb][0]})")
    return bad


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import circles (strongly connected components of more than one module), where a
    package's ``__init__`` importing its own submodules is not a circle unless a submodule
    imports the ``__init__`` back."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:  # Tarjan, iterative enough for a package of this size
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def summary(path: Path) -> str:
    """The first sentence of a module's docstring, on one line ("" when it has none)."""
    doc = ast.get_docstring(ast.parse(path.read_text())) or ""
    first = " ".join(doc.split("\n\n")[0].split())
    return first.replace("|", "\\|")


def module_table() -> str:
    """The Markdown table of every module, grouped by floor (top first), with its summary."""
    mods = modules()
    rows = ["| floor | module | what it does |", "|---|---|---|"]
    for i, (title, _) in enumerate(FLOORS):
        names = [n for n in mods if floor_of(n)[0] == i]
        for n in sorted(names):
            rows.append(f"| {title} | `{n}` | {summary(mods[n])} |")
    return "\n".join(rows)


BEGIN, END = "<!-- modules: begin (scripts/package_tree.py --table) -->", "<!-- modules: end -->"


def write_table(design: Path = DESIGN) -> None:
    """Replace the text between the markers of ``design`` with :func:`module_table`."""
    text = design.read_text()
    head, _, rest = text.partition(BEGIN)
    _, _, tail = rest.partition(END)
    design.write_text(f"{head}{BEGIN}\n{module_table()}\n{END}{tail}")


def table_in(design: Path = DESIGN) -> str:
    """The module table as it stands in ``design``."""
    text = design.read_text()
    return text.partition(BEGIN)[2].partition(END)[0].strip()


def package_edges(graph: dict[str, set[str]]) -> dict[tuple[str, str], int]:
    """Imports between groups (a floor's packages): ``(from, to) -> count``."""
    out: dict[tuple[str, str], int] = {}
    for a, targets in graph.items():
        ga = floor_of(a)[1]
        for b in targets:
            gb = floor_of(b)[1]
            if ga != gb:
                out[ga, gb] = out.get((ga, gb), 0) + 1
    return out


def draw_layers(path: Path) -> None:
    """The floors as rows of boxes (one per package), with arrows for the imports between
    packages, drawn from :func:`import_graph`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    graph = import_graph()
    edges = package_edges(graph)
    ground = len(FLOORS) - 1
    pos: dict[str, tuple[float, float]] = {}
    fig, ax = plt.subplots(figsize=(11, 9))
    for i, (title, prefixes) in enumerate(FLOORS):
        y = ground - i
        shown = ("ground floor",) if i == ground else prefixes
        for k, p in enumerate(shown):
            x = (k + 1) / (len(shown) + 1)
            if len(shown) == 1 and i != ground:
                x = 0.38 if i % 2 else 0.62  # a zigzag keeps arrows off the boxes between
            names = [n.removeprefix("dspgd.") for n in prefixes]
            half = (len(names) + 1) // 2
            label = (", ".join(names[:half]) + "\n" + ", ".join(names[half:])
                     if i == ground else p)  # fmt: skip
            pos[p] = (x, y)
            ax.text(x, y, label, ha="center", va="center", fontsize=8 if i == ground else 10,
                    bbox={"boxstyle": "round", "fc": "#e8eef7", "ec": "#34568b"})  # fmt: skip
        ax.text(-0.02, y, title, ha="right", va="center", fontsize=9, color="#555")
    for p in FLOORS[ground][1]:
        pos[p] = pos["ground floor"]
    for (a, b), n in sorted(edges.items()):
        (xa, ya), (xb, yb) = pos[a], pos[b]
        if (xa, ya) == (xb, yb):
            continue
        ax.annotate("", xy=(xb, yb + 0.25), xytext=(xa, ya - 0.25),
                    arrowprops={"arrowstyle": "->", "color": "#888", "lw": 0.4 + 0.1 * n ** 0.5,
                                "shrinkA": 2, "shrinkB": 2,
                                "connectionstyle": "arc3,rad=0.12"})  # fmt: skip
    ax.set_xlim(-0.35, 1.05)
    ax.set_ylim(-1.2, ground + 0.6)
    ax.axis("off")
    bad = upward_imports(graph)
    ax.set_title(f"dspgd: {len(graph)} modules on {len(FLOORS)} floors, "
                 f"{sum(edges.values())} imports between packages, {len(bad)} upward")  # fmt: skip
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


#: The data flow from a config to the results, as (stage, the module that does it).
DATAFLOW = [
    ("config.toml / a sweep / a study", "dspgd.config.io"),
    ("resolved config (validated, defaults in)", "dspgd.config.schema"),
    ("points x chunks of realizations", "dspgd.config.points"),
    ("one executor: serial, process pool, Dask", "dspgd.study.executors"),
    ("run_point: System, plant and controller", "dspgd.study.compute"),
    ("run_loop -> History (true Strehl, metric, ...)", "dspgd.loop"),
    ("a store: NetCDF parts or a Zarr store", "dspgd.study.netcdf_store"),
    ("results: .nc / .zarr, figure, REPORT.md", "dspgd.paper.report"),
]


def draw_dataflow(path: Path) -> None:
    """The stages from a config to the results, each with its module, checked against the
    tree (every module named exists)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mods = modules()
    missing = [m for _, m in DATAFLOW if m not in mods]
    if missing:
        raise SystemExit(f"DATAFLOW names modules that do not exist: {missing}")
    fig, ax = plt.subplots(figsize=(8, 8))
    n = len(DATAFLOW)
    for k, (stage, module) in enumerate(DATAFLOW):
        y = n - 1 - k
        ax.text(0.5, y, f"{stage}\n{module}", ha="center", va="center", fontsize=10,
                bbox={"boxstyle": "round", "fc": "#eef7e8", "ec": "#3b7a2a"})  # fmt: skip
        if k:
            ax.annotate("", xy=(0.5, y + 0.3), xytext=(0.5, y + 0.7),
                        arrowprops={"arrowstyle": "->", "color": "#555"})  # fmt: skip
    ax.set_xlim(0, 1)
    ax.set_ylim(-0.6, n - 0.4)
    ax.axis("off")
    ax.set_title("dspgd: from a config to the results")
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--table", action="store_true", help="rewrite the module table of docs/design.md"
    )
    p.add_argument("--draw", metavar="FOLDER", help="draw layers.png and dataflow.png there")
    p.add_argument("--check", action="store_true", help="list upward imports and circles")
    args = p.parse_args(argv)
    if args.table:
        write_table()
    if args.draw:
        folder = Path(args.draw)
        folder.mkdir(parents=True, exist_ok=True)
        draw_layers(folder / "layers.png")
        draw_dataflow(folder / "dataflow.png")
    if args.check or not (args.table or args.draw):
        graph = import_graph()
        bad, loops = upward_imports(graph), cycles(graph)
        print("\n".join(bad + [" <-> ".join(c) for c in loops]) or "one way down: no upward import")
        return 1 if bad or loops else 0
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
