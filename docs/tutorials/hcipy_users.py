"""Tutorial 2: for HCIPy and OOPAO users (run: python docs/tutorials/hcipy_users.py)."""

# %% [markdown]
# # 2. For HCIPy and OOPAO users
#
# This page needs HCIPy besides dspgd: `pip install hcipy` (or `pip install ".[test]"`).
# It maps HCIPy's and OOPAO's names onto dspgd's, hands a seeded HCIPy phase screen to a dspgd
# closed loop, and checks dspgd's Strehl ratios against HCIPy's own.
#
# ## Concepts, names and units
#
# | HCIPy | OOPAO | dspgd |
# |---|---|---|
# | `make_pupil_grid(N, D)` + `make_circular_aperture(D)` | `Telescope(resolution, diameter)` | `Pupil(n_pix, diameter)`: the same pixel centres, `(k - (N-1)/2) D/N` |
# | `Field` (flat, 1-D) | 2-D arrays | arrays `(B, P, P)`: a leading batch axis of `B` realizations |
# | `InfiniteAtmosphericLayer(grid, Cn2, L0, seed=...)`, `Cn_squared_from_fried_parameter(r0, 500e-9)` | `Atmosphere(telescope, r0, L0, ...)` | `kolmogorov_screens(pupil, d_over_r0, seed=...)`, `von_karman_screens`, `zernike_screens`; `Wavelength(l).d_over_r0(D, r0_500nm)` |
# | `layer.phase_for(wavelength)` (rad) | `atm.OPD` (m) | screens in **radians** at the simulation wavelength; `Wavelength(l).phase_to_opd` for metres |
# | `DeformableMirror(influence_functions)`, `dm.actuators` (m of surface) | `DeformableMirror(telescope, nSubap, mechCoupling)`, `dm.coefs` (m) | `DeformableMirror(pupil, n_actuators, coupling)`, commands in radians of phase at the influence peak; `Wavelength(l).surface_to_phase(metres)` for surface commands |
# | `SquareShackHartmannWavefrontSensorOptics` + `ShackHartmannWavefrontSensorEstimator` | `ShackHartmann(nSubap, telescope, lightRatio)` | `ShackHartmann(pupil, n_lenslets)`: slopes in rad/m |
# | `FraunhoferPropagator`; `get_strehl_from_focal(img, ref)`: the image at the diffraction-limited peak, i.e. **on axis** | `tel.computePSF(zeroPaddingFactor)`, `tel.PSF` | `FarField(pupil, padding)`: `on_axis_strehl(phase)` (the same quantity, exact, no FFT), `peak_strehl(phase)` (at the image's own peak, tilt-free), `psf(phase)` normalised to the diffraction-limited peak |
# | no controller | `calibration.InteractionMatrix.InteractionMatrix(ngs, tel, dm, wfs, M2C, stroke)` and the integrator loop of `closed_loop.run_cl.run_cl` | the `wfc` baseline (push-pull interaction matrix, integrator), and the model-free SPGD family by name (`build("dspgd2-sh", ...)`) |
#
# Mirror surface and OPD: in reflection the OPD is twice the surface, so a phase `phi` at
# wavelength `l` is `l phi / (2 pi)` metres of OPD and `l phi / (4 pi)` metres of surface.
# The Fried parameter is given at 500 nm and scales as `l^(6/5)`.
#
# **Mirror sizes.** `n_actuators = 8` is an 8 x 8 mirror for the methods that register one
# actuator per sensor cell (SPGD, DSPGD1, DSPGD2-PDI: 64 commands). The Shack-Hartmann
# methods (DSPGD2-SH, DSPGD4) and the `wfc` baseline use the Fried geometry, where the
# actuators sit at the corners of the 8 x 8 lenslet cells: 9 x 9 = 81 actuators, so 81
# commands (`plant.n_commands`).
#
# ## A screen made with HCIPy
#
# HCIPy's infinite phase screen draws from its own generator (`numpy.random.default_rng`),
# seeded by `seed=`, so the same seed gives the same screen on every run. Here `r0 = 0.10 m`
# at 500 nm, seen at 600 nm on a 64 x 64 grid across 0.8 m: D/r0 = 6.4, strong enough that
# the uncorrected on-axis Strehl is a few percent.

# %%
import hcipy
import numpy as np

import dspgd
from dspgd.units import Wavelength

n_pix, diameter, r0_500, seed = 64, 0.8, 0.10, 3
wl = Wavelength(600e-9)
grid = hcipy.make_pupil_grid(n_pix, diameter)  # the same pixel centres as dspgd.Pupil
cn2 = hcipy.Cn_squared_from_fried_parameter(r0_500, 500e-9)
layer = hcipy.InfiniteAtmosphericLayer(grid, cn2, L0=20.0, velocity=0.0, seed=seed)
phase = np.asarray(layer.phase_for(wl.metres)).reshape(1, n_pix, n_pix)  # rad at 600 nm

pupil = dspgd.Pupil(n_pix, diameter)
phase = phase - pupil.aperture_mean(phase)[:, None, None]  # piston carries no information
rms = pupil.rms(phase)[0]
print(f"D/r0 at 600 nm: {wl.d_over_r0(diameter, r0_500):.2f}")
print(f"screen RMS: {rms:.2f} rad = {1e9 * wl.phase_to_opd(rms):.0f} nm OPD")

# %% [markdown]
# ## The same Strehl ratio in both packages
#
# HCIPy's `get_strehl_from_focal(img, ref)` reads the aberrated image at the pixel where the
# diffraction-limited image peaks: the on-axis Strehl. dspgd's `FarField.on_axis_strehl`
# computes the same quantity directly from the pupil field, `|sum A exp(i phi)|^2 / (sum A)^2`.
# `peak_strehl` is another quantity: the Strehl at the aberrated image's own peak, which a
# tilt only moves (the paper's J4, and what dspgd's loops record as `strehl`).

# %%
aperture = hcipy.evaluate_supersampled(hcipy.make_circular_aperture(diameter), grid, 1)
focal = hcipy.make_focal_grid(q=4, num_airy=8, spatial_resolution=wl.metres / diameter)
prop = hcipy.FraunhoferPropagator(grid, focal)
reference = prop(hcipy.Wavefront(aperture, wl.metres)).power
aberrated = hcipy.Wavefront(aperture * np.exp(1j * phase[0].ravel()), wl.metres)
strehl_hcipy = hcipy.get_strehl_from_focal(prop(aberrated).power, reference)

farfield = dspgd.FarField(pupil, padding=2)
print(f"on-axis Strehl: HCIPy {strehl_hcipy:.5f}, dspgd {farfield.on_axis_strehl(phase)[0]:.5f}")
print(f"peak Strehl (dspgd): {farfield.peak_strehl(phase)[0]:.3f}")

# %% [markdown]
# ## Corrected by dspgd
#
# The screen becomes a static aberration; DSPGD2-SH (the paper's hardware-decoupled SPGD
# with a Shack-Hartmann sensor) closes the loop on the 9 x 9 Fried mirror of an
# `n_actuators = 8` system. The result converts back to metres of mirror surface for a real
# mirror's driver:

# %%
system = dspgd.System().with_(n_pix=n_pix, diameter=diameter, n_actuators=8)
plant, controller = dspgd.build("dspgd2-sh", dspgd.StaticAberration(phase), system)
history = dspgd.run_loop(plant, controller, iterations=60, seed=0)
print(f"commands: {plant.n_commands} (9 x 9 actuators at the lenslet corners)")
print(f"on-axis Strehl: {history.strehl_on_axis[0, 0]:.5f} -> {history.strehl_on_axis[0, -1]:.5f}")
print(f"peak Strehl: {history.strehl[0, 0]:.3f} -> {history.strehl[0, -1]:.3f}")
surface_nm = 1e9 * wl.phase_to_surface(history.final_commands[0])
print(f"mirror commands: {np.abs(surface_nm).max():.0f} nm of surface at most")
assert history.strehl_on_axis[0, -1] > 0.5 > 0.1 > history.strehl_on_axis[0, 0]

# %% [markdown]
# The same screen in HCIPy's own units: `layer.phase_for(l) * l / (2 pi)` is its OPD, the same
# at every wavelength, which is what `Wavelength.phase_to_opd` gives.

# %%
opd = wl.phase_to_opd(np.asarray(layer.phase_for(wl.metres)))
opd_500 = Wavelength(500e-9).phase_to_opd(np.asarray(layer.phase_for(500e-9)))
print(f"OPD at 600 nm and at 500 nm agree to {np.max(np.abs(opd - opd_500)):.1e} m")
