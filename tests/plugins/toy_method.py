"""A third-party method outside ``src/``, registered through the ``dspgd.methods`` entry
point by tests/test_registry.py: one-sided SPGD on the global metric, named ``toy-spgd``."""

from __future__ import annotations

from dspgd.control import SPGD
from dspgd.methods import GainSpec, MethodSpec
from dspgd.methods.parts import mirror, simulated_plant


def _plant(aberration, system, seed, realizations):
    return simulated_plant(aberration, system, mirror(system), seed, realizations)


SPEC = MethodSpec(
    name="toy-spgd",
    label="Toy SPGD",
    reference="tests/plugins/toy_method.py",
    summary="SPGD with the global metric, registered from outside the package",
    gains=(
        GainSpec("gamma", 64.0, 0.0, 1e6, help="gradient gain"),
        GainSpec("tau", 0.1, 0.0, 3.0, units="rad", help="perturbation amplitude"),
    ),
    plant=_plant,
    controller=lambda plant, system, g: SPGD(g["gamma"], g["tau"], scheme="one-sided"),
)
