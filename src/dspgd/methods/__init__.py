"""Named methods of the paper, each a simulated plant + a controller with documented defaults.

``build(method, aberration, system, seed=..., **gains)`` returns ``(plant, controller)`` ready
for :func:`dspgd.loop.run_loop`. Every method is one :class:`MethodSpec` in the registry
(:mod:`dspgd.methods.registry`); the built-in ones are in the family modules:

====================  =========================  =============================================
module                methods                    what they are
====================  =========================  =============================================
``spgd``              spgd, sspgd, dspgd1        global metric only (§2.1-2.2)
``decoupled``         dspgd2-pdi, dspgd2-sh,     hardware-decoupled: PDI or Shack-Hartmann
                      dspgd3, dspgd4             local metrics (§2.3-2.4)
``mismatched``        m-dspgd1, m-dspgd2         sensor coarser than the mirror (§3.2)
``wfc``               wfc                        wavefront-conjugation baseline
``accelerated``       momentum-spgd, adam-spgd,  beyond the paper: accelerated SPGD, global
                      nadam-spgd,                metric only (Zhao et al. 2021, Zhang et al.
                      coolmomentum-spgd          2023)
``modal_sensorless``  modal-sensorless           beyond the paper: Booth's modal method,
                                                 2 M + 1 frames per sweep
====================  =========================  =============================================

The registry lists the paper's methods first, in the paper's order, then these, then plug-ins.

Third-party methods register through the ``dspgd.methods`` entry-point group (a
:class:`MethodSpec` per entry point, see :mod:`dspgd.methods.registry`).

Default gains (each :class:`GainSpec`'s ``default``; :data:`DEFAULT_GAINS` is a read-only view)
were chosen with :func:`dspgd.control.tune_gains` on the paper's static setup (8 x 8 mirror,
coupling 0.15, screens of Noll modes 4-20 at 1.2 rad RMS, Strehl metric from a 2x padded
PSF); see ``docs/methods.md``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dspgd.backend import single_thread_blas
from dspgd.control.base import Controller
from dspgd.methods import (
    accelerated,
    decoupled,
    mismatched,
    modal_sensorless,
    spgd,
    wfc,
)
from dspgd.methods.parts import fried_mirror, mirror, modal_matrix
from dspgd.methods.registry import (
    ENTRY_POINT_GROUP,
    DefaultGains,
    GainSpec,
    MethodNames,
    MethodSpec,
    Violation,
    get_method,
    method_names,
    register,
)
from dspgd.methods.system import (
    SECTIONS,
    MetricParameters,
    ModalParameters,
    SensorParameters,
    System,
    WFCParameters,
)
from dspgd.methods.wfc import wfc_map_priors
from dspgd.optics.deformable_mirror import DeformableMirror, MirrorParameters
from dspgd.optics.far_field import FarField
from dspgd.plant.aberrations import AberrationSource
from dspgd.plant.simulation import NoiseModel, SimulatedPlant
from dspgd.plant.tiptilt import tilt_planes

for _family in (spgd, decoupled, mismatched, wfc, accelerated, modal_sensorless):
    for _spec in _family.SPECS:
        register(_spec)

#: Every registered method (read-only live view of :func:`method_names`).
METHODS = MethodNames()
#: ``{method: {gain: default}}`` (read-only live view of the specs' gains).
DEFAULT_GAINS = DefaultGains()

__all__ = [
    "DEFAULT_GAINS",
    "ENTRY_POINT_GROUP",
    "METHODS",
    "SECTIONS",
    "GainSpec",
    "MethodSpec",
    "MetricParameters",
    "MirrorParameters",
    "ModalParameters",
    "NoiseModel",
    "SensorParameters",
    "System",
    "Violation",
    "WFCParameters",
    "build",
    "build_controller",
    "build_plant",
    "fitting_limit",
    "fried_mirror",
    "get_method",
    "method_names",
    "mirror",
    "modal_matrix",
    "register",
    "violations",
    "wfc_map_priors",
]


def _divisors(n: int) -> list[int]:
    return [k for k in range(1, n // 2 + 1) if n % k == 0]


def violations(method: str, system: System) -> list[Violation]:
    """The cross-field rules that ``system`` breaks for ``method``.

    First the sensor rules of the sensors the spec needs (channels divide the pupil grid; a
    lenslet spans >= 2 x 2 pixels), then the spec's own rules.

    Parameters
    ----------
    method : str
        A registered method name (see :func:`method_names`).
    system : System
        The system spec (pupil, mirror, sensor, metric, noise sections).

    Returns
    -------
    list of Violation
        The broken rules (empty: none); keys are the config's dotted keys.
    """
    spec = get_method(method)
    sensors = spec.sensors(system)
    p, c = system.n_pix, system.channels
    key = (
        "sensor.channels"
        if system.sensor.channels is not None
        else "mirror.n_actuators (matched sensor)"
    )
    out = []
    if sensors and p % c:
        out.append(
            Violation(
                key, c, f"must divide pupil.n_pix = {p} for {method} (allowed: {_divisors(p)})"
            )  # fmt: skip
        )
    elif "sh" in sensors and p // c < 2:
        out.append(
            Violation(
                key, c, f"{method}: each lenslet needs >= 2 x 2 pixels (<= {p // 2} for n_pix {p})"
            )  # fmt: skip
        )
    return out + spec.violations(system)


def _check(method: str, system: System) -> None:
    bad = violations(method, system)
    if bad:
        v = bad[0]
        raise ValueError(f"{v.key}={v.value!r}: {v.rule}")


def build_plant(
    method: str,
    aberration: AberrationSource,
    system: System,
    seed: int = 0,
    realizations: Sequence[int] | None = None,
) -> SimulatedPlant:
    """The simulated plant that ``method`` needs (sensor, mirror, command mapping).

    Parameters
    ----------
    method : str
        A registered method name (see :func:`method_names`).
    aberration : AberrationSource
        Incident phase source with ``B`` realizations (:mod:`dspgd.plant.aberrations`).
    system : System
        The system spec (pupil, mirror, sensor, metric, noise sections).
    seed : int, default 0
        Seed of the plant's noise streams.
    realizations : sequence of int, optional
        Realization ids of the ``B`` batch rows (default ``0 .. B-1``); the streams of row
        ``b`` derive from ``(seed, realizations[b])``.

    Returns
    -------
    SimulatedPlant
        The plant, at frame 0.
    """
    spec = get_method(method)
    _check(method, system)
    with single_thread_blas():  # the matrices built here do not depend on the cores
        return spec.plant(aberration, system, seed, realizations)


def build_controller(
    method: str, plant: SimulatedPlant, system: System, **gains: float
) -> Controller:
    """The controller of ``method``, its spec's default gains updated by ``gains``.

    Parameters
    ----------
    method : str
        A registered method name (see :func:`method_names`).
    plant : SimulatedPlant
        The plant built for ``method`` (:func:`build_plant`).
    system : System
        The system spec (pupil, mirror, sensor, metric, noise sections).
    **gains : float
        Gains of the method (names and limits from its :class:`GainSpec` list).

    Returns
    -------
    Controller
        The controller, not yet started.
    """
    spec = get_method(method)
    checked = spec.check_gains(gains)
    with single_thread_blas():  # the matrices built here do not depend on the cores
        return spec.controller(plant, system, checked)


def build(
    method: str,
    aberration: AberrationSource,
    system: System | None = None,
    seed: int = 0,
    realizations: Sequence[int] | None = None,
    **gains: float,
) -> tuple[SimulatedPlant, Controller]:
    """``(plant, controller)`` for ``method`` on ``aberration``; see the module docstring.

    The gains are checked before the plant is built.

    Parameters
    ----------
    method : str
        A registered method name (see :func:`method_names`), e.g. ``"dspgd2-pdi"``.
    aberration : AberrationSource
        Incident phase source with ``B`` realizations (:mod:`dspgd.plant.aberrations`).
    system : System, optional
        The system spec; None: ``System()``, the paper's static setup.
    seed : int, default 0
        Seed of the plant's noise streams.
    realizations : sequence of int, optional
        Realization ids of the ``B`` batch rows (default ``0 .. B-1``).
    **gains : float
        Gains of the method (e.g. ``gamma``, ``tau``); unset ones take the spec's defaults.

    Returns
    -------
    plant : SimulatedPlant
        The plant, at frame 0.
    controller : Controller
        The controller, ready for :func:`dspgd.loop.run_loop`.
    """
    system = System() if system is None else system
    spec = get_method(method)
    checked = spec.check_gains(gains)
    plant = build_plant(method, aberration, system, seed=seed, realizations=realizations)
    # BLAS on one thread, as in run_loop: the matrices built here (fits, reconstructors) do
    # not depend on the machine's cores
    with single_thread_blas():
        return plant, spec.controller(plant, system, checked)


def fitting_limit(
    aberration_phase: np.ndarray, dm: DeformableMirror, tiptilt: bool = False
) -> np.ndarray:
    """Strehl after the least-squares mirror fit of a static phase: the best any controller
    can reach with this mirror (the fitting limit).

    Parameters
    ----------
    aberration_phase : numpy.ndarray, shape (B, P, P)
        Static incident phase in rad.
    dm : DeformableMirror
        The mirror that corrects it.
    tiptilt : bool, default False
        Fit with the mirror and a tip/tilt stage together (the influence functions and the
        two planes ``x``, ``y`` of :mod:`dspgd.plant.tiptilt` in one least-squares fit over the
        aperture, truncated SVD at the mirror's ``rcond = 1e-3``).

    Returns
    -------
    numpy.ndarray, shape (B,), float64
        Peak Strehl ratio of the fitting residual (:meth:`FarField.peak_strehl`).
    """
    if not tiptilt:
        return FarField(dm.pupil).peak_strehl(dm.fitting_residual(aberration_phase))
    pupil = dm.pupil
    basis = np.concatenate([dm.influence_matrix, tilt_planes(pupil)], axis=1)  # (n_valid, n+2)
    v = np.asarray(aberration_phase)[..., pupil.mask].astype(np.float64)
    fit = v @ np.linalg.pinv(basis, rcond=1e-3).T @ basis.T
    residual = np.zeros(np.shape(aberration_phase), dtype=np.float32)
    residual[..., pupil.mask] = v - fit
    return FarField(pupil).peak_strehl(residual)
