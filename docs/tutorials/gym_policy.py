"""Tutorial 6: a policy trained in the Gymnasium environment, then run on the virtual bench
(run: python docs/tutorials/gym_policy.py)."""

# %% [markdown]
# # 6. Training a policy in the Gymnasium environment
#
# `dspgd.gym` turns the simulated bench into a Gymnasium environment: one step is one camera
# frame, the action is the mirror commands (rad), the observation is what the camera gives
# (the focal-plane metric), the reward is that metric. `B` sub-environments step as one
# batch, each on its own screen. Here we train a small policy with CMA-ES (`cma`), compare it
# with SPGD and DSPGD2-PDI on screens it never saw, and run it, unchanged, on the virtual
# bench served over Pyro.
#
# The policy is linear in what it observes. It probes `M` Zernike modes in turn, `+b` then
# `-b` (one frame each), and at the end of each cycle of `2 M` frames moves every mode by
# `w_m (J+ - J-)`: a modal sensorless loop whose bias `b` and per-mode gains `w_m` are
# learned. It sees only the metric, so what it learns on the simulation holds on any bench
# with the same mirror.

# %%
import time

import cma
import numpy as np

import dspgd.gym as dg
from dspgd.methods import modal_matrix

started = time.perf_counter()
M = 9  # Noll modes 4-12
CYCLE = 2 * M
FRAMES = 3 * CYCLE  # an episode: three probing cycles
probe = dg.SensorlessEnv(steps=FRAMES)
modes = modal_matrix(probe.plant, probe.options.system.with_(modes=M, first=4))  # (64, M)
print("action space:", probe.action_space.shape, "observation:", list(probe.observation_space))


class ProbingPolicy:
    """Row ``b`` probes the modes with bias ``exp(theta[b, 0])`` and moves mode ``m`` by
    ``theta[b, 1 + m] * (J+ - J-)`` after each cycle (a policy over ``B`` rows)."""

    def __init__(self, theta: np.ndarray) -> None:
        self.theta = np.atleast_2d(theta)
        self.batch = len(self.theta)

    def reset(self) -> None:
        self.u = np.zeros((self.batch, modes.shape[0]))
        self.j = np.zeros((self.batch, M, 2))
        self.t = 0

    def _record(self, obs) -> None:
        if self.t > 0:  # the reading of the last probe frame
            m, s = divmod((self.t - 1) % CYCLE, 2)
            self.j[:, m, s] = np.asarray(obs["metric"]).reshape(self.batch)
        if self.t > 0 and self.t % CYCLE == 0:  # a cycle done: move the modes
            step = self.theta[:, 1:] * (self.j[:, :, 0] - self.j[:, :, 1])
            self.u += step @ modes.T

    def __call__(self, obs):
        self._record(obs)
        m, s = divmod(self.t % CYCLE, 2)
        bias = np.exp(self.theta[:, :1]) * (1 - 2 * s)
        self.t += 1
        action = self.u + bias * modes[:, m]
        return action if np.ndim(obs["metric"]) == 2 else action[0]

    def finish(self, obs) -> None:
        self._record(obs)


# %% [markdown]
# ## Training: CMA-ES on batches of screens
#
# Each generation draws new training screens (the reset seed is the generation's). The eight
# candidates of a generation run side by side in one vector environment, three screens each,
# and a candidate's fitness is its mean seen metric over the last cycle: the reward, never the
# true Strehl ratio (which only the simulation knows).

# %%
POP, SCREENS = 8, 3
train = dg.SensorlessVectorEnv(POP * SCREENS, steps=FRAMES, strehl="none")
es = cma.CMAEvolutionStrategy(
    np.r_[np.log(0.5), np.full(M, 2.0)], 0.5, {"popsize": POP, "seed": 1, "verbose": -9}
)
for generation in range(10):
    candidates = np.array(es.ask())
    policy = ProbingPolicy(np.repeat(candidates, SCREENS, axis=0))
    out = dg.rollout(train, policy, FRAMES, seed=generation)
    fitness = out["reward"][-CYCLE:].mean(axis=0).reshape(POP, SCREENS).mean(axis=1)
    es.tell(list(candidates), list(-fitness))
    print(f"generation {generation}: best seen metric {fitness.max():.3f}")
theta = es.result.xfavorite
print(f"learned bias {np.exp(theta[0]):.2f} rad, gains {np.round(theta[1:], 1)}")

# %% [markdown]
# ## Held-out screens: against SPGD and DSPGD2-PDI
#
# Eight screens no candidate saw (seed 1000), the same frame budget for every method. SPGD
# and DSPGD2-PDI run through `MethodPolicy`, frame for frame, exactly as `run_loop` runs them;
# DSPGD2-PDI also reads the PDI's local metrics (its environment is `dspgd/PDI-v0`'s). The
# score is the true Strehl ratio of each method's final commands.

# %%
HELD_OUT = 1000
test = dg.SensorlessVectorEnv(8, steps=FRAMES + 1)
learned = ProbingPolicy(np.repeat(theta[None], 8, axis=0))
dg.rollout(test, learned, FRAMES, seed=HELD_OUT)
scores = {
    "flat mirror": test.plant.evaluate(np.zeros((8, 64)))["strehl"],
    "learned (CMA-ES)": test.plant.evaluate(learned.u)["strehl"],
}
for method, options in (("spgd", {}), ("dspgd2-pdi", {"observe_local": True})):
    env = dg.SensorlessVectorEnv(8, method, steps=FRAMES + 1, **options)
    baseline = dg.MethodPolicy(method, env, seed=0)
    dg.rollout(env, baseline, FRAMES, seed=HELD_OUT)
    scores[method] = env.plant.evaluate(baseline.commands)["strehl"]
print(f"true Strehl after {FRAMES} frames, 8 held-out screens:")
for name, s in scores.items():
    print(f"  {name:18s} mean {s.mean():.3f}  (min {s.min():.3f}, max {s.max():.3f})")

# %% [markdown]
# With the same frames, the learned modal policy ends well above SPGD, whose 64 actuators
# share one metric; DSPGD2-PDI, which reads a wavefront sensor beside the camera, is
# better still. The learned policy has nine gains and a bias; a larger one (more modes,
# gains per cycle) trades training time for speed.
#
# ## The same policy on the virtual bench
#
# `dspgd bench serve-virtual` serves a mirror, a focal-plane camera and a truth channel as
# python-microscope devices over Pyro (here on 127.0.0.1). `dg.bench_env` opens the bench
# from its config: the spaces are the simulated environment's, the actions go through the
# bench's safety (clipped into the device range, refused when not finite, the mirror flat on
# any fault and on close).

# %%
import os
import signal
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import microscope.clients  # noqa: F401 - python-microscope's serializer
import Pyro4

folder = Path(tempfile.mkdtemp())
with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
(folder / "virtual.toml").write_text(f"[virtual]\nport = {port}\nseed = 7\n[wfs]\nkind = 'none'\n")
server = subprocess.Popen(
    [sys.executable, "-m", "dspgd", "bench", "serve-virtual", str(folder / "virtual.toml"),
     "--dir", str(folder)],
    start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
)  # fmt: skip
uri = f"PYRO:truth@127.0.0.1:{port}"
for _ in range(300):  # wait for the device server
    try:
        with Pyro4.Proxy(uri) as truth:
            refs = truth.references()
        break
    except Exception:
        time.sleep(0.2)
try:
    (folder / "bench.toml").write_text(f"""
[devices]
mirror = "PYRO:mirror@127.0.0.1:{port}"
camera = "PYRO:camera@127.0.0.1:{port}"
truth = "{uri}"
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
    bench = dg.bench_env(folder / "bench.toml", steps=FRAMES + 1, strehl="peak")
    assert bench.action_space == probe.action_space
    assert bench.observation_space == probe.observation_space
    on_bench = ProbingPolicy(theta)
    with Pyro4.Proxy(uri) as truth:
        start = truth.true_strehl()  # the flat mirror
    out = dg.rollout(bench, on_bench, FRAMES, seed=0)
    bench.step(on_bench.u[0])  # hold the learned correction for one more frame
    with Pyro4.Proxy(uri) as truth:
        final = truth.true_strehl()
    print(f"virtual bench: true Strehl {start:.3f} (flat) -> {final:.3f} after {FRAMES} frames")
    assert np.isfinite(out["strehl"]).all()
    bench.close()
finally:
    os.killpg(server.pid, signal.SIGTERM)
    server.wait(timeout=30)
print(f"tutorial ran in {time.perf_counter() - started:.0f} s")
