"""Specs of the mismatched methods (§3.2): a sensor coarser than the mirror."""

from __future__ import annotations

from dspgd.control import MismatchedDSPGD1, MismatchedDSPGD2
from dspgd.methods.parts import (
    coarser_sensor_rule,
    gamma,
    local_metric,
    mirror,
    simulated_plant,
    tau,
)
from dspgd.methods.registry import MethodSpec


def _plant(grouped: bool):
    def build(aberration, system, seed, realizations):
        dm = mirror(system)
        c, n = system.channels, system.n_actuators
        kind = "pdi" if system.sensor.mismatch == "pdi" else "sr"
        local = local_metric(kind, system, c, n)
        matrix = dm.group_matrix(n // c) if grouped else None
        return simulated_plant(
            aberration, system, dm, seed, realizations, local=local, command_matrix=matrix
        )

    return build


def _sensors(system):
    return (system.sensor.mismatch,)


SPECS = (
    MethodSpec(
        name="m-dspgd1",
        label="M-DSPGD1",
        reference="§3.2, Eq. 26",
        summary="sensor coarser than the mirror, actuators grouped",
        gains=(gamma(default=64.0), tau()),
        plant=_plant(grouped=True),
        controller=lambda plant, system, g: MismatchedDSPGD1(g["gamma"], g["tau"]),
        sensors=_sensors,
        rules=(coarser_sensor_rule("m-dspgd1"),),
    ),
    MethodSpec(
        name="m-dspgd2",
        label="M-DSPGD2",
        reference="§3.2, Eq. 27",
        summary="sensor coarser than the mirror, group + individual perturbations",
        gains=(
            gamma("gamma1", 64.0, "gain of the group step"),
            tau("tau1", 0.1, "amplitude of the group perturbation"),
            gamma("gamma2", 16.0, "gain of the individual step"),
            tau("tau2", 0.1, "amplitude of the individual perturbation"),
        ),
        plant=_plant(grouped=False),
        controller=lambda plant, system, g: MismatchedDSPGD2(
            g["gamma1"], g["tau1"], g["gamma2"], g["tau2"]
        ),
        sensors=_sensors,
        rules=(coarser_sensor_rule("m-dspgd2"),),
    ),
)
