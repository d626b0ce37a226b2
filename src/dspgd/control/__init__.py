"""Controllers: SPGD, the decoupled DSPGD family and the wavefront-conjugation baseline.

Every controller talks to the system only through :class:`dspgd.plant.Plant` (``measure`` and
a few attributes); calibrations it needs (a modal matrix, a registration matrix) are passed in
as plain arrays. Nothing here imports :mod:`dspgd.optics` or :mod:`dspgd.sensors`.

* SPGD (Eq. 1, 30a/b): :class:`SPGD`, ``u += s gamma dJ du``;
* SSPGD, modal SPGD (Eq. 7-8): :class:`ModalSPGD`, ``a += s gamma dJ da``, ``u = M a``;
* DSPGD1 / SDSPGD (Eq. 10): :class:`SoftDecoupledSPGD`, ``a_i += s gamma dJ jr_i da_i``;
* DSPGD2 / DSPGD3 (Eq. 19): :class:`DecoupledSPGD` (:func:`dspgd2_pdi`, :func:`dspgd2_sh`,
  :func:`dspgd3`), ``u += s_l gamma (dj @ R) du``;
* DSPGD4 (Eq. 22): :class:`MixedDSPGD`, DSPGD2 ``+ s eta gamma dJ du``;
* M-DSPGD1 (Eq. 26): :class:`MismatchedDSPGD1`, ``u += s_l gamma (dj dg) @ R``;
* M-DSPGD2 (Eq. 27): :class:`MismatchedDSPGD2`, M-DSPGD1 ``+ s_l gamma2 (dj @ R) dv``;
* WFC baseline: :class:`WFC`, ``u -= g R s(u)`` (truncated-SVD or MAP reconstructor ``R``);
* accelerated SPGD (:mod:`dspgd.control.accelerated`): :class:`MomentumSPGD`,
  :class:`AdamSPGD`, :class:`NAdamSPGD`, :class:`CoolMomentumSPGD` on ``g = s dJ du``;
* Booth's modal sensorless method: :class:`ModalSensorless`, a fit of the metric per mode
  from 2M+1 or M+1 biased frames;
* :func:`tune_gains`: grid search of ``(gamma, tau)`` on the metric the controller sees.

(``s`` / ``s_l``: +1 when the global / local metric is maximised, -1 when minimised.)
"""

from dspgd.control.accelerated import (
    AdamSPGD,
    CoolMomentumSPGD,
    MomentumSPGD,
    NAdamSPGD,
    cooling_schedule,
)
from dspgd.control.base import CONTROLLER_STREAM, Controller, StepInfo
from dspgd.control.decoupled import (
    DecoupledSPGD,
    MismatchedDSPGD1,
    MismatchedDSPGD2,
    MixedDSPGD,
    dspgd2_pdi,
    dspgd2_sh,
    dspgd3,
    group_index,
)
from dspgd.control.modal import ModalSPGD, SoftDecoupledSPGD, mode_weights
from dspgd.control.modal_sensorless import ModalSensorless
from dspgd.control.perturbations import (
    PERTURBATION_KINDS,
    bernoulli_perturbation,
    draw_perturbation,
    gaussian_perturbation,
)
from dspgd.control.spgd import SPGD
from dspgd.control.tuning import TuningResult, tune_gains
from dspgd.control.wfc import WFC

#: Paper names.
SSPGD = ModalSPGD
DSPGD1 = SoftDecoupledSPGD
DSPGD2 = DecoupledSPGD
DSPGD4 = MixedDSPGD

__all__ = [
    "AdamSPGD",
    "CoolMomentumSPGD",
    "ModalSensorless",
    "MomentumSPGD",
    "NAdamSPGD",
    "cooling_schedule",
    "CONTROLLER_STREAM",
    "DSPGD1",
    "DSPGD2",
    "DSPGD4",
    "PERTURBATION_KINDS",
    "SPGD",
    "SSPGD",
    "WFC",
    "Controller",
    "DecoupledSPGD",
    "MismatchedDSPGD1",
    "MismatchedDSPGD2",
    "MixedDSPGD",
    "ModalSPGD",
    "SoftDecoupledSPGD",
    "StepInfo",
    "TuningResult",
    "bernoulli_perturbation",
    "draw_perturbation",
    "dspgd2_pdi",
    "dspgd2_sh",
    "dspgd3",
    "gaussian_perturbation",
    "group_index",
    "mode_weights",
    "tune_gains",
]
