"""Tutorial 1: the first closed loop in ten lines (run: python docs/tutorials/first_loop.py)."""

# %% [markdown]
# # 1. The first closed loop
#
# A turbulent wavefront, an 8 x 8 deformable mirror, the point-diffraction interferometer and
# the decoupled controller DSPGD2 of Fu et al., all from the top-level API. Everything takes a
# leading batch axis: here 4 turbulence screens are corrected at once, each from its own
# random stream, so a screen gives the same result alone or in a batch.

# %%
import dspgd

pupil = dspgd.Pupil(n_pix=64, diameter=0.8)  # 64 x 64 samples across D = 0.8 m
screens, _ = dspgd.zernike_screens(pupil, d_over_r0=6.0, batch=4, seed=1, target_rms=1.2)
system = dspgd.System().with_(n_pix=64, n_actuators=8)  # the paper's 8 x 8 mirror and sensors
plant, controller = dspgd.build("dspgd2-pdi", dspgd.StaticAberration(screens), system)
history = dspgd.run_loop(plant, controller, iterations=40, seed=0)
strehl = history.strehl.mean(axis=0)  # the true Strehl, mean over the 4 screens
print(f"Strehl: {strehl[0]:.2f} before, {strehl[10]:.2f} after 10, {strehl[40]:.2f} after 40")

# %% [markdown]
# `screens` is in radians of phase, shape `(4, 64, 64)`. `history` holds, per screen and
# iteration, the true Strehl (`strehl`), the metric the controller saw (`metric`), the residual
# RMS in radians, the correlations of Eq. 15 and the sensor frames used. It converts to xarray,
# saves to NetCDF and plots itself:

# %%
import tempfile
from pathlib import Path

ds = history.to_xarray()
print(ds["strehl"].attrs)  # units and long_name on every variable
out = Path(tempfile.mkdtemp())  # a new folder; print it to find the files
history.save(out / "history.nc")
ax = history.plot()  # mean and 10-90 % band over the screens
ax.figure.savefig(out / "history.png", dpi=150)
print(f"wrote {out / 'history.nc'} and {out / 'history.png'}")
assert strehl[40] > 0.8 > strehl[0]
