"""The environment over the virtual bench served over Pyro on 127.0.0.1 (python-microscope's
device server, started and stopped here): the same spaces as the simulated environment, the
same numbers within the camera's rounding on the same screen, a method policy running
unchanged, and the bench's safety kept (a NaN action refused with the mirror sent flat,
actions clipped into the range, the mirror flat on close)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("gymnasium")
pytest.importorskip("microscope")
pytest.importorskip("Pyro4")

from test_bench_pyro import Server  # noqa: E402 - the virtual bench in its own session

import dspgd.gym as dg  # noqa: E402
from dspgd.errors import SafetyError  # noqa: E402

#: The virtual bench: the simulated environment's default screen (Noll 4-20, D/r0 = 6,
#: 1.2 rad RMS) is realization 0 of seed 1, its 8 x 8 mirror, 128 pixel pupil, 2x padding.
VIRTUAL = """
[virtual]
port = PORT
seed = 1
[wfs]
kind = "none"
"""


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    s = Server(tmp_path_factory.mktemp("gym_bench"), VIRTUAL)
    yield s
    s.stop()


def _config(server: Server, folder: Path) -> Path:
    refs = server.truth("references")
    path = folder / "bench.toml"
    path.write_text(f"""
[devices]
mirror = "{server.uri("mirror")}"
camera = "{server.uri("camera")}"
truth = "{server.uri("truth")}"
[mirror]
n_commands = 64
gain = {refs["gain"]}
offset = {refs["offset"]}
stroke = {dg.DEFAULT_STROKE}
[camera]
strehl_reference = {refs["strehl_reference"]}
[wfs]
kind = "none"
[control]
method = "spgd"
""")
    return path


def test_the_simulated_policy_runs_on_the_bench_unchanged(server, tmp_path):
    bench = dg.bench_env(_config(server, tmp_path), steps=50, strehl="peak")
    sim = dg.SensorlessEnv(steps=50, strehl="peak")
    try:
        assert bench.action_space == sim.action_space
        assert bench.observation_space == sim.observation_space
        ob, ib = bench.reset(seed=0)
        os_, is_ = sim.reset(seed=1)  # the bench's screen: realization 0 of seed 1
        np.testing.assert_allclose(ob["metric"], os_["metric"], rtol=1e-4)
        np.testing.assert_allclose(ib["strehl"], is_["strehl"], rtol=1e-4)
        rng = np.random.default_rng(0)
        for _ in range(3):  # the same fixed actions: the same frames, to the camera's rounding
            a = rng.uniform(-0.3, 0.3, 64).astype(np.float32)
            ob, rb, *_, ib = bench.step(a)
            os_, rs, *_, is_ = sim.step(a)
            np.testing.assert_allclose(ob["metric"], os_["metric"], rtol=1e-4)
            np.testing.assert_allclose(rb, rs, rtol=1e-4)
            np.testing.assert_allclose(ib["strehl"], is_["strehl"], rtol=1e-4)
        policy = dg.MethodPolicy("spgd", bench, seed=0)  # the bench's own controller build
        out = dg.rollout(bench, policy, 20, seed=0)
        assert len(policy.metrics) == 10 and np.isfinite(out["strehl"]).all()
        # the mirror holds the last frame's commands (through the device units and back)
        np.testing.assert_allclose(server.truth("commands"), bench.core.commands[0], atol=1e-6)
    finally:
        bench.close()
        sim.close()
    np.testing.assert_array_equal(server.truth("commands"), 0.0)  # flat on close


def test_the_bench_keeps_its_safety(server, tmp_path):
    env = dg.bench_env(_config(server, tmp_path), steps=10)
    try:
        env.reset(seed=0)
        env.step(np.full(64, 0.5, np.float32))
        assert np.all(server.truth("commands") > 0.4)
        bad = np.full(64, 0.5)
        bad[3] = np.nan
        with pytest.raises(SafetyError, match="NaN"):
            env.step(bad)
        np.testing.assert_array_equal(server.truth("commands"), 0.0)  # sent flat
        env.reset()
        env.step(np.full(64, 50.0))  # far beyond the stroke: clipped to it
        np.testing.assert_allclose(server.truth("commands"), dg.DEFAULT_STROKE, rtol=1e-6)
        applied = server.truth("applied")
        assert 0.0 <= applied["min"] and applied["max"] <= 1.0  # inside the device range
    finally:
        env.close()
    np.testing.assert_array_equal(server.truth("commands"), 0.0)
