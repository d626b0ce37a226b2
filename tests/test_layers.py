"""The package's layering and its one table of random streams (issue #10, item 6)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import numpy as np
import pytest

from dspgd.random import Stream

SRC = Path(__file__).parents[1] / "src" / "dspgd"


def _imports(path: Path) -> set[str]:
    """Every module a file imports (absolute names; ``from . import x`` resolved)."""
    tree = ast.parse(path.read_text())
    package = ".".join(path.relative_to(SRC.parent).with_suffix("").parts[:-1])
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                out.add(f"{base}.{node.module}" if node.module else base)
            else:
                out.add(node.module)
    return out


def _dspgd_imports(folder: str) -> dict[str, set[str]]:
    return {
        str(p.relative_to(SRC)): {m for m in _imports(p) if m.startswith("dspgd")}
        for p in sorted((SRC / folder).rglob("*.py"))
    }


#: What each physics folder may import from dspgd (the ground floor and itself).
GROUND = ("dspgd._validation", "dspgd._linalg", "dspgd.random", "dspgd.geometry",
          "dspgd.parameters", "dspgd.backend")  # fmt: skip


@pytest.mark.parametrize(
    ("folder", "allowed"),
    [
        ("optics", (*GROUND, "dspgd.optics")),
        ("sensors", (*GROUND, "dspgd.optics", "dspgd.sensors")),
        ("control", (*GROUND, "dspgd.control", "dspgd.plant.protocol")),
    ],
)
def test_physics_folders_import_only_downward(folder, allowed):
    for path, mods in _dspgd_imports(folder).items():
        bad = [m for m in mods if not any(m == a or m.startswith(a + ".") for a in allowed)]
        assert not bad, f"{path} imports {bad}"


def test_the_walker_sees_imports():
    # the check above cannot pass vacuously: it sees the mirror's ground-floor import
    mods = _dspgd_imports("optics")["optics/deformable_mirror.py"]
    assert "dspgd.geometry" in mods and "dspgd.optics.pupil" in mods
    assert not any(m.startswith("dspgd.sensors") for m in mods)


def test_ground_floor_imports_nothing_above():
    for name in ("geometry.py", "parameters.py", "random.py", "_validation.py", "backend.py"):
        mods = {m for m in _imports(SRC / name) if m.startswith("dspgd")}
        assert mods <= {"dspgd._validation"}, (name, mods)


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
