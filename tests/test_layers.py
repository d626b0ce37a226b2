"""The package's layering (imports run one way, no circles), its size rules, and its one
table of random streams."""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from dspgd.random import Stream

ROOT = Path(__file__).parents[1]
SRC = ROOT / "src" / "dspgd"
sys.path.insert(0, str(ROOT / "scripts"))
import package_tree  # noqa: E402

GRAPH = package_tree.import_graph()


def test_imports_run_one_way():
    # every import, inside functions and as module names in strings too, points down a floor
    assert package_tree.upward_imports(GRAPH) == []


def test_no_import_circles():
    assert package_tree.cycles(GRAPH) == []


def test_every_module_is_on_a_floor():
    for name in GRAPH:
        package_tree.floor_of(name)  # raises KeyError for a module on no floor


def test_the_walker_sees_every_kind_of_import(tmp_path, monkeypatch):
    # the checks above cannot pass vacuously: a module-level import, one inside a function,
    # a relative one and a module named in a string are all seen, and an upward one is caught
    mods = package_tree.modules()
    edges = package_tree.imports_of("dspgd.study.executors", mods["dspgd.study.executors"], mods)
    assert "dspgd.study._worker" in edges  # preload=["dspgd.study._worker"]: a string
    assert "dspgd.config.points" in edges
    fake = tmp_path / "fake.py"
    fake.write_text(
        "from dspgd.errors import ConfigError\n"
        "def f():\n    from dspgd.cli.main import main\n"
        "X = 'dspgd.paper.report'\n"
        "from . import engine\n"
    )
    edges = package_tree.imports_of("dspgd.study.fake", fake, mods)
    assert edges == {"dspgd.errors", "dspgd.cli.main", "dspgd.paper.report", "dspgd.study.engine"}
    graph = dict(GRAPH, **{"dspgd.study.fake": edges})
    bad = package_tree.upward_imports(graph)
    assert any("dspgd.cli.main" in b for b in bad) and any("dspgd.paper.report" in b for b in bad)
    assert not any("dspgd.errors" in b or "dspgd.study.engine" in b for b in bad)
    assert package_tree.cycles({"a": {"b"}, "b": {"a"}, "c": set()}) == [["a", "b"]]


def test_sideways_imports_between_sibling_packages_are_caught():
    graph = {"dspgd.bench.run": {"dspgd.study.engine"}, "dspgd.study.engine": set()}
    assert package_tree.upward_imports(graph)


#: What each physics folder may import from dspgd (the ground floor and itself).
GROUND = package_tree.FLOORS[-1][1]


@pytest.mark.parametrize(
    ("folder", "allowed"),
    [
        ("optics", (*GROUND, "dspgd.optics")),
        ("sensors", (*GROUND, "dspgd.optics", "dspgd.sensors")),
        # a controller sees only the plant protocol: never the optics or the simulation
        ("control", (*GROUND, "dspgd.control", "dspgd.plant.protocol")),
    ],
)
def test_physics_folders_import_only_downward(folder, allowed):
    for name, mods in GRAPH.items():
        if not name.startswith(f"dspgd.{folder}"):
            continue
        bad = [m for m in mods if not any(m == a or m.startswith(a + ".") for a in allowed)]
        assert not bad, f"{name} imports {bad}"


def test_ground_floor_imports_nothing_above():
    for name in GROUND:
        assert {package_tree.floor_of(m)[0] for m in GRAPH[name]} <= {len(package_tree.FLOORS) - 1}


def _code_lines(src: list[str], node: ast.AST) -> int:
    """Lines of code of a function: not blank, not a comment, not its docstring."""
    skip: set[int] = set()
    body = node.body
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
        skip = set(range(body[0].lineno, body[0].end_lineno + 1))
    return sum(
        1
        for i in range(node.lineno, node.end_lineno + 1)
        if i not in skip and src[i - 1].strip() and not src[i - 1].strip().startswith("#")
    )


#: Exceptions to the size rules, each with its reason in docs/design.md ("Size exceptions").
LONG_FILES: dict[str, str] = {}
LONG_FUNCTIONS: dict[str, str] = {}


def test_no_file_over_600_lines_and_no_function_over_80_lines_of_code():
    long_files, long_functions = [], []
    for path in sorted(SRC.rglob("*.py")):
        rel = str(path.relative_to(SRC))
        text = path.read_text()
        if len(text.splitlines()) > 600 and rel not in LONG_FILES:
            long_files.append(f"{rel}: {len(text.splitlines())} lines")
        src = text.splitlines()
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = _code_lines(src, node)
                if n > 80 and f"{rel}:{node.name}" not in LONG_FUNCTIONS:
                    long_functions.append(f"{rel}:{node.name}: {n}")
    assert long_files == [] and long_functions == []


def test_size_exceptions_are_explained_in_the_design_doc():
    design = (ROOT / "docs" / "design.md").read_text()
    for name in (*LONG_FILES, *LONG_FUNCTIONS):
        assert f"`{name}`" in design


def test_the_design_doc_lists_every_module_from_its_docstring():
    # the table is generated (scripts/package_tree.py --table): a module missing from it, or
    # listed but absent, or with a docstring that changed, fails here
    assert package_tree.table_in() == package_tree.module_table()
    for name, path in package_tree.modules().items():
        assert package_tree.summary(path), f"{name} has no module docstring"


def test_stream_ids_are_unique_and_the_only_ones():
    values = [s.value for s in Stream]
    assert len(values) == len(set(values))
    # no module passes a literal id: every stream= names a table entry
    literal = re.compile(r"stream\s*=\s*\d")
    for path in SRC.rglob("*.py"):
        for i, line in enumerate(path.read_text().splitlines(), 1):
            assert not literal.search(line), f"{path.relative_to(SRC)}:{i}: {line.strip()}"
    from dspgd.config.build import SCREEN_STREAM
    from dspgd.control.base import CONTROLLER_STREAM
    from dspgd.sensors.detector import DETECTOR_STREAM

    assert (SCREEN_STREAM, DETECTOR_STREAM, CONTROLLER_STREAM) == (
        Stream.SCREENS, Stream.DETECTOR, Stream.CONTROLLER,
    )  # fmt: skip


def test_tuner_draws_the_loops_streams():
    """The best pair's run in tune_gains is the run run_loop makes with those gains on the
    same seed: the same perturbations, hence the same metric trajectory, bit for bit."""
    from dspgd.control import SPGD, tune_gains
    from dspgd.loop import run_loop
    from dspgd.methods import System, build_plant
    from dspgd.optics.turbulence import zernike_screens
    from dspgd.plant.aberrations import StaticAberration

    system = System().with_({"pupil.n_pix": 32, "mirror.n_actuators": 4})
    screens = zernike_screens(system.pupil, 6.0, batch=3, seed=4, target_rms=1.0)[0]

    def make_plant():  # realizations 5..7: the streams follow the plant's realizations
        return build_plant("spgd", StaticAberration(screens), system, seed=2,
                           realizations=[5, 6, 7])  # fmt: skip

    result = tune_gains(make_plant, lambda g, t: SPGD(g, t), [8.0, 32.0], [0.05, 0.2],
                        iterations=6, seed=9)  # fmt: skip
    h = run_loop(make_plant(), SPGD(result.gamma, result.tau), 6, seed=9)
    i = list(result.gammas).index(result.gamma)
    k = list(result.taus).index(result.tau)
    np.testing.assert_array_equal(result.curves[i, k], h.metric[:, 1:].mean(axis=0))
    # and a different pair gives a different trajectory (the comparison can fail)
    other = result.curves[1 - i, k]
    assert not np.array_equal(other, h.metric[:, 1:].mean(axis=0))
