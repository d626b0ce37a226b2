"""Specs of the hardware-decoupled methods: DSPGD2 (PDI and Shack-Hartmann), DSPGD3, DSPGD4."""

from __future__ import annotations

from dspgd.control import DecoupledSPGD, MixedDSPGD
from dspgd.methods.parts import (
    fried_mirror,
    gamma,
    local_metric,
    mirror,
    simulated_plant,
    tau,
)
from dspgd.methods.registry import GainSpec, MethodSpec


def _pdi_plant(aberration, system, seed, realizations):
    local = local_metric("pdi", system, system.channels, system.n_actuators)
    return simulated_plant(aberration, system, mirror(system), seed, realizations, local=local)


def _sh_plant(kind: str):
    def build(aberration, system, seed, realizations):
        c, n = system.channels, system.n_actuators
        if system.sensor.geometry == "fried":
            dm = fried_mirror(system)
            local = local_metric(kind, system, c, n + 1, "fried")
        else:
            dm = mirror(system)
            local = local_metric(kind, system, c, n)
        return simulated_plant(aberration, system, dm, seed, realizations, local=local)

    return build


def _decoupled(name: str):
    return lambda plant, system, g: DecoupledSPGD(g["gamma"], g["tau"], name=name)


SPECS = (
    MethodSpec(
        name="dspgd2-pdi",
        label="DSPGD2-PDI",
        reference="§2.3, Eq. 19",
        summary="hardware-decoupled, per-actuator PDI intensity",
        gains=(gamma(default=128.0), tau()),
        plant=_pdi_plant,
        controller=_decoupled("DSPGD2-PDI"),
        sensors=lambda system: ("pdi",),
    ),
    MethodSpec(
        name="dspgd2-sh",
        label="DSPGD2-SH",
        reference="§2.3, Eq. 18-19",
        summary="hardware-decoupled, Shack-Hartmann spot displacement S_r",
        gains=(gamma(default=32.0), tau()),
        plant=_sh_plant("sr"),
        controller=_decoupled("DSPGD2-SH"),
        sensors=lambda system: ("sh",),
    ),
    MethodSpec(
        name="dspgd3",
        label="DSPGD3",
        reference="§2.3",
        summary="hardware-decoupled, per-subaperture J2 of the Shack-Hartmann spots",
        gains=(gamma(default=128.0), tau()),
        plant=_sh_plant("j2"),
        controller=_decoupled("DSPGD3"),
        sensors=lambda system: ("sh",),
    ),
    MethodSpec(
        name="dspgd4",
        label="DSPGD4",
        reference="§2.4, Eq. 22",
        summary="mixed: Shack-Hartmann S_r plus eta times the global metric",
        gains=(
            gamma(default=8.0),
            tau(),
            GainSpec(
                "eta",
                8.0,
                0.0,
                1e6,
                exclusive_min=False,
                help="weight of the global metric (Eq. 22)",
            ),
        ),  # fmt: skip
        plant=_sh_plant("sr"),
        controller=lambda plant, system, g: MixedDSPGD(g["gamma"], g["tau"], g["eta"]),
        sensors=lambda system: ("sh",),
    ),
)
