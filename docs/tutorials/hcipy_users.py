"""Tutorial 2: for HCIPy and OOPAO users (run: python docs/tutorials/hcipy_users.py)."""

# %% [markdown]
# # 2. For HCIPy and OOPAO users
#
# ## Concepts, names and units
#
# | HCIPy | OOPAO | dspgd |
# |---|---|---|
# | `make_pupil_grid(N, D)` + `circular_aperture(D)` | `Telescope(resolution, diameter)` | `Pupil(n_pix, diameter)`: same pixel centres, `(k - (N-1)/2) D/N` |
# | `Field` (flat, 1-D) | 2-D arrays | arrays `(B, P, P)`: a leading batch axis of `B` realizations |
# | `InfiniteAtmosphericLayer`, `Cn_squared_from_fried_parameter(r0, 500e-9)` | `Atmosphere(r0, L0, ...)` | `kolmogorov_screens(pupil, d_over_r0)`, `von_karman_screens`, `zernike_screens`; `Wavelength(l).d_over_r0(D, r0_500nm)` |
# | `layer.phase_for(wavelength)` (rad) | `atm.OPD` (m) | screens in **radians** at the simulation wavelength; `Wavelength(l).phase_to_opd` for metres |
# | `DeformableMirror(influence_functions)`, `dm.actuators` (m of surface) | `DeformableMirror(tel, nSubap)`, `dm.coefs` (m) | `DeformableMirror(pupil, n_actuators)`, commands in radians of phase at the influence peak; `Wavelength(l).surface_to_phase(metres)` for surface commands |
# | `SquareShackHartmannWavefrontSensorOptics` + estimator | `ShackHartmann(nSubap, tel)` | `ShackHartmann(pupil, n_lenslets)`: slopes in rad/m |
# | `FraunhoferPropagator`, `get_strehl_from_focal` | `tel.PSF`, Strehl from the PSF | `FarField(pupil, padding)`: PSF normalised to the diffraction-limited peak, exact `peak_strehl` |
# | no controller | `MatrixAO` loop (interaction matrix, integrator) | the `WFC` baseline, and the model-free SPGD family (`build("dspgd2-pdi", ...)`) |
#
# Mirror surface and OPD: in reflection the OPD is twice the surface, so a phase `phi` at
# wavelength `l` is `l phi / (2 pi)` metres of OPD and `l phi / (4 pi)` metres of surface.
# The Fried parameter is given at 500 nm and scales as `l^(6/5)`.
#
# ## A screen made with HCIPy, corrected by dspgd
#
# HCIPy's infinite phase screen for `r0 = 0.15 m` at 500 nm, seen at 1.65 um (H band) on the
# same 64 x 64 grid across 0.8 m, is handed to dspgd as a static aberration.

# %%
import hcipy
import numpy as np

import dspgd
from dspgd.units import Wavelength

n_pix, diameter, r0_500 = 64, 0.8, 0.15
wl = Wavelength(1.65e-6)
grid = hcipy.make_pupil_grid(n_pix, diameter)  # the same pixel centres as dspgd.Pupil
np.random.seed(3)  # HCIPy draws from numpy's global generator
layer = hcipy.InfiniteAtmosphericLayer(
    grid, hcipy.Cn_squared_from_fried_parameter(r0_500, 500e-9), L0=20.0, velocity=0.0
)
phase = np.asarray(layer.phase_for(wl.metres)).reshape(1, n_pix, n_pix)  # rad at 1.65 um

pupil = dspgd.Pupil(n_pix, diameter)
phase = phase - pupil.aperture_mean(phase)[:, None, None]  # piston carries no information
print(f"D/r0 at 1.65 um: {wl.d_over_r0(diameter, r0_500):.2f}")
print(
    f"screen RMS: {pupil.rms(phase)[0]:.2f} rad = {1e9 * wl.phase_to_opd(pupil.rms(phase)[0]):.0f} nm OPD"
)

# %% [markdown]
# Close the loop with the paper's DSPGD2 and an 8 x 8 mirror; the result converts back to
# metres of mirror surface for a real mirror's driver:

# %%
system = dspgd.System().with_(n_pix=n_pix, diameter=diameter, n_actuators=8)
plant, controller = dspgd.build("dspgd2-pdi", dspgd.StaticAberration(phase), system)
history = dspgd.run_loop(plant, controller, iterations=40, seed=0)
print(f"true Strehl {history.strehl[0, 0]:.2f} -> {history.strehl[0, -1]:.2f}")
surface_nm = 1e9 * wl.phase_to_surface(history.final_commands[0])
print(f"mirror commands: {np.abs(surface_nm).max():.0f} nm of surface at most")
assert history.strehl[0, -1] > history.strehl[0, 0]

# %% [markdown]
# The same screen in HCIPy's own units: `layer.phase_for(l) * l / (2 pi)` is its OPD, the same
# at every wavelength, which is what `Wavelength.phase_to_opd` gives.

# %%
opd = wl.phase_to_opd(np.asarray(layer.phase_for(wl.metres)))
opd_500 = Wavelength(500e-9).phase_to_opd(np.asarray(layer.phase_for(500e-9)))
print(f"OPD at 1.65 um and at 500 nm agree to {np.max(np.abs(opd - opd_500)):.1e} m")
