"""The registered methods as policies over the environment: frame for frame, their seen
metrics, commands and true Strehl ratios equal run_loop's on the same seeds and realizations,
bit for bit; a random policy and the baselines land where run_loop says on known screens."""

from __future__ import annotations

from dataclasses import asdict

import numpy as np
import pytest

pytest.importorskip("gymnasium")

import dspgd.gym as dg  # noqa: E402
from dspgd.config.build import aberration_from  # noqa: E402
from dspgd.loop import run_loop  # noqa: E402
from dspgd.methods import build, get_method  # noqa: E402

SEED, LOOP_SEED = 7, 3


def _frames(method: str, system) -> int:
    k = get_method(method).frames_per_iteration
    return k(system) if callable(k) else k


def _reference(env, method: str, iterations: int, realizations):
    """run_loop on the config point the environment's episode 0 is (same screens, seeds)."""
    o = env.options
    cfg = {
        "aberration": asdict(o.aberration),
        "experiment": {"seed": SEED, "frame_rate": o.system.frame_rate},
        "pupil": {"diameter": o.system.pupil.diameter},
    }
    source = aberration_from(cfg, o.system, realizations)
    plant, controller = build(method, source, o.system, seed=SEED, realizations=realizations)
    return run_loop(plant, controller, iterations, seed=LOOP_SEED)


def _policy_run(env, method: str, iterations: int):
    obs, _ = env.reset(seed=SEED)
    policy = dg.MethodPolicy(method, env, seed=LOOP_SEED)
    policy.reset()
    for _ in range(iterations * _frames(method, env.options.system)):
        obs, *_ = env.step(policy(obs))
    policy.finish(obs)
    return policy


CASES = [
    ("spgd", {}),
    ("dspgd2-pdi", {"observe_local": True}),
    ("dspgd4", {"observe_local": True}),
    ("modal-sensorless", {}),
    ("spgd", {"kind": "ar1"}),
]


@pytest.mark.parametrize(("method", "options"), CASES)
def test_method_policy_equals_run_loop(method, options):
    iterations = 3
    env = dg.SensorlessVectorEnv(2, method, env_ids=[0, 1], reset_frame=False, steps=1000,
                                 **options)  # fmt: skip
    policy = _policy_run(env, method, iterations)
    h = _reference(env, method, iterations, [0, 1])
    np.testing.assert_array_equal(np.stack(policy.metrics, axis=1), h.metric[:, 1:])
    np.testing.assert_array_equal(policy.commands, h.final_commands)
    np.testing.assert_array_equal(env.plant.evaluate(policy.commands)["strehl"], h.strehl[:, -1])
    for i, u in enumerate(policy.iterates):  # each iteration's commands, not only the last
        assert np.isfinite(u).all() and u.shape == (2, env.plant.n_commands)
        assert i < iterations


def test_method_policy_on_a_single_env_with_the_reset_frame():
    """With the reset frame the frames are one later: on static noiseless screens the same
    numbers; the single environment is sub-environment 1."""
    env = dg.SensorlessEnv("spgd", env_id=1, steps=1000)
    policy = _policy_run(env, "spgd", 4)
    h = _reference(env, "spgd", 4, [1])
    np.testing.assert_array_equal(np.stack(policy.metrics, axis=1), h.metric[:, 1:])
    np.testing.assert_array_equal(policy.commands, h.final_commands)


def test_method_policy_refuses_incremental_actions():
    env = dg.SensorlessEnv(action="incremental")
    with pytest.raises(ValueError, match="absolute"):
        dg.MethodPolicy("spgd", env)


@pytest.mark.slow
def test_random_policy_and_baselines_reach_run_loops_strehl():
    """Known screens (episode 0 of ids 0-1 under seed 7): random commands within the stroke
    stay far below the flat mirror's Strehl (speckle); each baseline reaches run_loop's Strehl
    ratios (the same numbers), well above the start."""
    start = _reference(dg.SensorlessVectorEnv(2), "spgd", 0, [0, 1]).strehl[:, 0]
    env = dg.SensorlessVectorEnv(2, steps=50, strehl="peak")
    rng = np.random.default_rng(0)
    out = dg.rollout(env, lambda obs: rng.uniform(-5, 5, (2, 64)), 20, seed=SEED)
    assert out["strehl"].shape == (20, 2)
    # a phase of many radians over ~64 independent patches: speckle, peak ~ a few / 64
    assert np.all(out["strehl"].mean(axis=0) < 0.25 * start)
    assert np.all(out["strehl"] < 0.5 * start)
    baselines = (
        ("spgd", 40, {}),
        ("dspgd2-pdi", 40, {"observe_local": True}),
        ("dspgd4", 40, {"observe_local": True}),
        ("modal-sensorless", 8, {}),  # 39 frames an iteration
    )
    for method, iterations, options in baselines:
        env = dg.SensorlessVectorEnv(2, method, reset_frame=False, steps=1000, **options)
        policy = _policy_run(env, method, iterations)
        h = _reference(env, method, iterations, [0, 1])
        final = env.plant.evaluate(policy.commands)["strehl"]
        np.testing.assert_array_equal(final, h.strehl[:, -1])
        assert np.all(final > 1.4 * start), (method, final, start)


def test_method_policy_restarts_with_the_vector_envs_episodes():
    """Over two episodes of a vector env: the policy restarts at the autoreset, and its second
    episode is run_loop's on the episode's realizations (ids + 2**32)."""
    env = dg.SensorlessVectorEnv(2, "spgd", steps=6, reset_frame=False)
    obs, _ = env.reset(seed=SEED)
    policy = dg.MethodPolicy("spgd", env, seed=LOOP_SEED)
    for _ in range(6 + 1 + 6):  # an episode, the autoreset step, an episode
        obs, *_, info = env.step(policy(obs))
    policy.finish(obs)
    assert (info["realization"] == np.array([0, 1]) + dg.EPISODE_STRIDE).all()
    h = _reference(env, "spgd", 3, [dg.EPISODE_STRIDE, 1 + dg.EPISODE_STRIDE])
    np.testing.assert_array_equal(np.stack(policy.metrics, axis=1), h.metric[:, 1:])
    np.testing.assert_array_equal(policy.commands, h.final_commands)
    ended = dg.SensorlessVectorEnv(2, "spgd", steps=50, target=0.3, reset_frame=False)
    obs, _ = ended.reset(seed=SEED)
    policy = dg.MethodPolicy("spgd", ended, seed=LOOP_SEED)
    with pytest.raises(ValueError, match="restart together"):
        for _ in range(50):
            obs, *_ = ended.step(policy(obs))


def test_an_open_policy_holds_no_blas_setting():
    """Between actions (the controller waiting for the environment) a policy holds no BLAS
    thread setting, so one left open does not keep the process's BLAS on one thread."""
    import dspgd.backend as backend

    env = dg.SensorlessVectorEnv(2, "spgd", env_ids=[0, 1], reset_frame=False, steps=1000)
    obs, _ = env.reset(seed=SEED)
    policy = dg.MethodPolicy("spgd", env, seed=LOOP_SEED)
    policy.reset()
    for _ in range(5):
        obs, *_ = env.step(policy(obs))
        assert backend._BLAS_DEPTH[0] == 0
    policy.close()
    assert backend._BLAS_DEPTH[0] == 0
