"""Tutorial 5: choosing gains with tune_gains (run: python docs/tutorials/tune_gains.py)."""

# %% [markdown]
# # 5. Choosing gains with `tune_gains`
#
# SPGD-type controllers have a gain `gamma` and a perturbation amplitude `tau`. Their best
# values depend on the metric's scale, the number of actuators and the noise, so the paper
# tunes them per case. `dspgd.tune_gains` runs a small grid of `(gamma, tau)` on a few
# realizations and keeps the pair whose runs reach the best metric, as the controller sees it
# (on a bench the true Strehl is not known: the search uses only what a real loop could use).

# %%
import numpy as np

import dspgd
from dspgd.control import SPGD

pupil = dspgd.Pupil(n_pix=32)
screens, _ = dspgd.zernike_screens(pupil, d_over_r0=6.0, batch=3, seed=7, target_rms=1.0)
system = dspgd.System().with_(n_pix=32, n_actuators=4)


def make_plant():
    plant, _ = dspgd.build("spgd", dspgd.StaticAberration(screens), system)
    return plant


result = dspgd.tune_gains(
    make_plant,
    lambda gamma, tau: SPGD(gamma, tau),
    gammas=[4.0, 16.0, 64.0],
    taus=[0.05, 0.2],
    iterations=30,
)
print(f"best gamma = {result.gamma:g}, tau = {result.tau:g}")
print(np.array2string(result.scores, precision=3))  # rows: gammas, columns: taus

# %% [markdown]
# The scores are the mean final metric per pair. Use the best pair on new realizations (not
# the ones it was tuned on) to judge it, and pass it to `build` as keyword arguments:

# %%
gamma, tau = result.gamma, result.tau
fresh, _ = dspgd.zernike_screens(pupil, d_over_r0=6.0, batch=3, seed=8, target_rms=1.0)
plant, controller = dspgd.build("spgd", dspgd.StaticAberration(fresh), system, gamma=gamma, tau=tau)
history = dspgd.run_loop(plant, controller, iterations=30, seed=1)
print(f"true Strehl {history.strehl.mean(0)[0]:.2f} -> {history.strehl.mean(0)[-1]:.2f}")
