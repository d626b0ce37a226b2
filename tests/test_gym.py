"""dspgd.gym: Gymnasium's checks on every registered id, the vector env against Gymnasium's own
SyncVectorEnv of single environments, spaces and dtypes, seeding bit for bit alone and in any
batch (asynchronous autoresets included), actions, rewards and the frame history."""

from __future__ import annotations

import subprocess
import sys
import warnings

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402
from gymnasium.vector import AutoresetMode, SyncVectorEnv  # noqa: E402

import dspgd.gym as dg  # noqa: E402
from dspgd.plant.simulation import NoiseModel  # noqa: E402


def test_importing_dspgd_does_not_import_gymnasium():
    code = "import sys, dspgd; print('gymnasium' in sys.modules, 'dspgd.gym' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


def test_registered_ids():
    ids = dg.env_ids()
    assert len(ids) == 9 and len(set(ids)) == 9
    for name in ("dspgd/Sensorless-v0", "dspgd/PDI-AR1-v0", "dspgd/ShackHartmann-FrozenFlow-v0"):
        assert name in ids and name in gymnasium.registry


@pytest.mark.parametrize("env_id", dg.env_ids())
def test_check_env_passes(env_id):
    env = gymnasium.make(env_id, steps=3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # unbounded metric, radian actions
        check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=1)
    assert set(obs) == {"metric"} | {
        "dspgd/PDI": {"local"},
        "dspgd/ShackHartmann": {"local", "slopes"},
    }.get(env_id.split("-")[0], set())
    assert 0.0 < info["strehl"] <= 1.0
    env.close()


def _actions(env_ids, n, steps, scale=0.2):
    """Fixed actions per sub-environment id (the same whatever the batch)."""
    return np.stack(
        [np.random.default_rng(i).uniform(-scale, scale, (steps, n)) for i in env_ids], axis=1
    )


def test_vector_env_matches_sync_vector_env_of_single_envs():
    """Gymnasium's own vectorisation of the single env (same ids, same seed) gives the same
    observations, rewards, flags and info as the batched env, autoresets included."""
    b, steps = 3, 7
    venv = gymnasium.make_vec("dspgd/PDI-v0", num_envs=b, steps=3)
    assert isinstance(venv.unwrapped, dg.SensorlessVectorEnv)
    assert venv.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    sync = SyncVectorEnv(
        [
            lambda i=i: dg.SensorlessEnv("dspgd2-pdi", env_id=i, observe_local=True, steps=3)
            for i in range(b)
        ]  # fmt: skip
    )
    assert venv.single_observation_space == sync.single_observation_space
    assert venv.observation_space == sync.observation_space
    assert venv.action_space == sync.action_space
    o1, i1 = venv.reset(seed=5)
    o2, i2 = sync.reset(seed=[5] * b)
    assert o1 in venv.observation_space
    for key in o1:
        np.testing.assert_array_equal(o1[key], o2[key])
    np.testing.assert_array_equal(i1["strehl"], i2["strehl"])
    acts = _actions(range(b), venv.single_action_space.shape[0], steps).astype(np.float32)
    for t in range(steps):
        r1, r2 = venv.step(acts[t]), sync.step(acts[t])
        for key in r1[0]:
            np.testing.assert_array_equal(r1[0][key], r2[0][key])
        for k in (1, 2, 3):
            np.testing.assert_array_equal(r1[k], r2[k])
        for key in ("strehl", "metric", "step", "realization"):
            np.testing.assert_array_equal(r1[4][key], r2[4][key])
            assert r1[4][f"_{key}"].all()
        assert r1[0] in venv.observation_space
        assert r1[1].dtype == np.float64 and r1[2].dtype == r1[3].dtype == np.bool_
        if t == 2:  # truncated after 3 frames
            assert r1[3].all() and not r1[2].any()
        if t == 3:  # next-step autoreset: the next episode's first frame, zero reward
            assert (r1[1] == 0).all() and (r1[4]["step"] == 0).all()
            assert (r1[4]["realization"] == np.arange(b) + dg.EPISODE_STRIDE).all()
    venv.close()
    sync.close()


def _run(env, env_ids, steps):
    """Per-row observations, rewards, flags and info of ``steps`` fixed-action frames."""
    acts = _actions(env_ids, env.single_action_space.shape[0], steps)
    obs, info = env.reset(seed=11)
    rows = [[(obs["metric"][b].copy(), info["strehl"][b])] for b in range(len(env_ids))]
    for t in range(steps):
        obs, rew, term, trunc, info = env.step(acts[t])
        for b in range(len(env_ids)):
            rows[b].append((obs["metric"][b].copy(), obs["local"][b].copy(), rew[b], term[b],
                            trunc[b], info["strehl"][b], info["realization"][b]))  # fmt: skip
    return rows, info


def _same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        for u, v in zip(x, y, strict=True):
            np.testing.assert_array_equal(u, v)


@pytest.mark.parametrize("turbulence", [{"kind": "ar1"}, {"frozen_flow": True}])
def test_a_sub_environment_is_the_same_alone_and_in_any_batch(turbulence):
    """AR(1) or frozen-flow turbulence (whose rows, restarted at different frames, are at
    different shifts: integer and sub-pixel in one batch), metric and command noise, a
    target that ends episodes at different steps: sub-environment 1 sees the same numbers
    in a batch of 3, beside id 7, and alone."""
    kw = dict(method="dspgd2-pdi", noise=NoiseModel(metric=0.05, command=0.02),
              steps=4, target=0.2, observe_local=True, **turbulence)  # fmt: skip
    steps = 10
    big, info = _run(dg.SensorlessVectorEnv(3, **kw), [0, 1, 2], steps)
    pair, _ = _run(dg.SensorlessVectorEnv(2, env_ids=[7, 1], **kw), [7, 1], steps)
    alone, _ = _run(dg.SensorlessVectorEnv(1, env_ids=[1], **kw), [1], steps)
    _same(big[1], pair[1])
    _same(big[1], alone[0])
    episodes = [{r[-1] for r in row[1:]} for row in big]
    assert all(len(e) >= 2 for e in episodes)  # every row restarted at least once
    ends = [[t for t, r in enumerate(row[1:]) if r[3] or r[4]] for row in big]
    assert len({tuple(e) for e in ends}) > 1  # ... and not all at the same steps
    assert not np.array_equal(np.array(big[0][1][0]), np.array(big[1][1][0]))


def test_reset_seeds_and_next_episodes():
    env = dg.SensorlessEnv(steps=2, env_id=3)
    a, ia = env.reset(seed=2)
    b, ib = env.reset()
    c, ic = env.reset(seed=2)
    assert ia["realization"] == ic["realization"] == 3
    assert ib["realization"] == 3 + dg.EPISODE_STRIDE
    np.testing.assert_array_equal(a["metric"], c["metric"])
    assert a["metric"][0] != b["metric"][0]
    d, _ = env.reset(seed=3)
    assert d["metric"][0] != a["metric"][0]
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=-1)
    with pytest.raises(ValueError, match="options"):
        env.reset(options={"x": 1})


def test_spaces_dtypes_and_observations():
    env = dg.SensorlessVectorEnv(
        2, "dspgd2-sh", observe_local=True, observe_slopes=True, observe_image=True, history=3
    )
    s = env.single_observation_space
    n = env.plant.n_commands
    assert n == 81  # the Fried (N+1)^2 mirror of dspgd2-sh
    assert s["metric"].shape == (1,) and s["metric"].dtype == np.float64
    assert s["local"].shape == (81,) and s["slopes"].shape == (2, 52)
    assert s["image"].shape == (32, 32) and s["image"].dtype == np.float32
    assert s["commands"].shape == (3, n)
    a = env.single_action_space
    assert a.dtype == np.float32 and a.shape == (n,)
    np.testing.assert_array_equal(a.high, np.full(n, dg.DEFAULT_STROKE, np.float32))
    obs, info = env.reset(seed=0)
    assert obs in env.observation_space
    # the image is the PSF in Strehl units, centred: its axis pixel is the on-axis Strehl
    np.testing.assert_allclose(obs["image"][:, 16, 16], info["strehl"], rtol=1e-5)
    u1 = np.full((2, n), 0.1)
    u2 = np.full((2, n), 9.0)  # beyond the stroke: clipped
    env.step(u1)
    obs, *_ = env.step(u2)
    np.testing.assert_array_equal(obs["commands"][:, 0], np.full((2, n), dg.DEFAULT_STROKE))
    np.testing.assert_array_equal(obs["commands"][:, 1], u1)
    np.testing.assert_array_equal(obs["commands"][:, 2], 0.0)  # the reset frame: flat


def test_incremental_actions_and_change_reward():
    env = dg.SensorlessEnv(action="incremental", max_step=0.25, reward="change", history=1)
    assert env.action_space.high[0] == np.float32(0.25)
    obs0, _ = env.reset(seed=4)
    obs1, r1, *_ = env.step(np.full(64, 1.0))  # clipped to +0.25
    obs2, r2, *_ = env.step(np.full(64, 0.1))
    np.testing.assert_allclose(obs1["commands"][0], 0.25)
    np.testing.assert_allclose(obs2["commands"][0], 0.35)
    assert r1 == obs1["metric"][0] - obs0["metric"][0]
    assert r2 == obs2["metric"][0] - obs1["metric"][0]


def test_true_strehl_only_in_info_and_no_reset_frame():
    env = dg.SensorlessVectorEnv(2, reset_frame=False, strehl="peak")
    obs, info = env.reset(seed=0)
    np.testing.assert_array_equal(obs["metric"], 0.0)  # no frame taken
    assert np.isnan(info["strehl"]).all() and env.plant.frame == 0
    obs, rew, *_, info = env.step(np.zeros((2, 64)))
    np.testing.assert_array_equal(rew, obs["metric"][:, 0])  # the seen metric, not the truth
    h = env.plant.evaluate(np.zeros((2, 64)))
    np.testing.assert_array_equal(info["strehl"], h["strehl"])
    assert not np.array_equal(info["strehl"], obs["metric"][:, 0])


def test_option_errors_are_one_line():
    from dspgd.methods import System

    with pytest.raises(ValueError, match="mirror.stroke=None"):
        dg.SensorlessEnv(system=System())
    with pytest.raises(ValueError, match="observe_slopes"):
        dg.SensorlessEnv("dspgd2-pdi", observe_slopes=True)
    with pytest.raises(ValueError, match="observe_local"):
        dg.SensorlessEnv(observe_local=True)
    with pytest.raises(ValueError, match="episode.steps"):
        dg.SensorlessEnv(steps=0)
    with pytest.raises(TypeError, match="no_such_field"):
        dg.SensorlessEnv(no_such_field=1)
