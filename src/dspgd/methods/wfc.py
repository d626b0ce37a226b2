"""Spec of the classical wavefront-conjugation baseline (WFC)."""

from __future__ import annotations

import inspect
import math

from dspgd.control import WFC
from dspgd.methods.parts import fried_mirror, mirror, shack_hartmann, simulated_plant
from dspgd.methods.registry import GainSpec, MethodSpec

#: The reconstructor's SVD threshold has one default: :class:`~dspgd.control.WFC`'s own.
RCOND = inspect.signature(WFC).parameters["rcond"].default


def _plant(aberration, system, seed, realizations):
    dm = fried_mirror(system) if system.wfc.geometry == "fried" else mirror(system)
    slopes = shack_hartmann(system, system.channels, model="geometric")
    return simulated_plant(aberration, system, dm, seed, realizations, slopes=slopes)


SPECS = (
    MethodSpec(
        name="wfc",
        label="WFC",
        reference="§5 (baseline)",
        summary="wavefront conjugation: Shack-Hartmann, least-squares reconstructor, integrator",
        gains=(
            GainSpec(
                "gain", 0.5, 0.0, 2.0, exclusive_max=True, help="integrator gain (stable in (0, 2))"
            ),
            GainSpec("poke", 0.1, 0.0, math.pi, units="rad", help="calibration poke amplitude"),
            GainSpec(
                "rcond",
                RCOND,
                0.0,
                1.0,
                exclusive_min=False,
                exclusive_max=True,
                help="reconstructor SVD threshold (relative)",
            ),
        ),  # fmt: skip
        plant=_plant,
        controller=lambda plant, system, g: WFC(g["gain"], g["poke"], rcond=g["rcond"]),
        sensors=lambda system: ("sh",),
        frames_per_iteration=1,
    ),
)
