"""Specs of the global-metric methods: SPGD, modal SPGD (SSPGD) and soft-decoupled DSPGD1."""

from __future__ import annotations

from dspgd.control import SPGD, ModalSPGD, SoftDecoupledSPGD
from dspgd.methods.parts import gamma, modal_matrix, sensorless_plant, tau
from dspgd.methods.registry import MethodSpec
from dspgd.optics.zernike import noll_variances


def _sspgd(plant, system, g):
    return ModalSPGD(modal_matrix(plant, system), g["gamma"], g["tau"])


def _dspgd1(plant, system, g):
    m = system.modal
    return SoftDecoupledSPGD(
        modal_matrix(plant, system), g["gamma"], g["tau"],
        mode_variances=noll_variances(m.modes, first=m.first), weighting=m.weighting,
    )  # fmt: skip


SPECS = (
    MethodSpec(
        name="spgd",
        label="SPGD",
        reference="§2.1, Eq. 1, 30b",
        summary="SPGD, two-sided, global far-field metric",
        gains=(gamma(default=64.0), tau()),
        plant=sensorless_plant,
        controller=lambda plant, system, g: SPGD(g["gamma"], g["tau"]),
    ),
    MethodSpec(
        name="sspgd",
        label="SSPGD",
        reference="§2.2, Eq. 7-8",
        summary="modal SPGD without sensor: perturbations of Zernike modes",
        gains=(gamma(default=4.0), tau()),
        plant=sensorless_plant,
        controller=_sspgd,
    ),
    MethodSpec(
        name="dspgd1",
        label="DSPGD1",
        reference="§2.2, Eq. 9-10",
        summary="soft-decoupled SPGD: modal SPGD, metric split by Kolmogorov weights",
        gains=(gamma(default=64.0), tau()),
        plant=sensorless_plant,
        controller=_dspgd1,
    ),
)
