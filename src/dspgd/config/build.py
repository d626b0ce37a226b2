"""From a resolved point config (see :mod:`dspgd.config.schema`) to simulation objects.

Realization ``i`` of a point always gets the same screen, perturbations and noise, whatever
other realizations run beside it: the screens come from ``BatchRNG(seed, realizations,
stream=SCREEN_STREAM)`` and the plant and controller from their own per-realization streams.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np

from dspgd.methods import SECTIONS, System
from dspgd.optics.turbulence import ZernikeAR1, kolmogorov_screens, zernike_screens
from dspgd.parameters import check_parameters, parameter
from dspgd.plant.aberrations import AberrationSource, ModalProcess, StaticAberration
from dspgd.random import BatchRNG, Stream

#: Random sub-stream of the static phase screens (:class:`dspgd.random.Stream`).
SCREEN_STREAM = int(Stream.SCREENS)

#: Highest Noll mode of the Zernike-statistics screens: the last of radial order 19. The
#: Noll (1976) covariance of modes ``first..J`` stops being positive definite in float64 at
#: J = 229 (first_mode 4) or 231 (first_mode 2), measured; beyond, the Cholesky factor fails
#: (and J = 100000 would build a 10^10-entry matrix first).
MAX_NOLL_MODE = 210
#: Highest radial order of the AR(1) model: order 20 (231 modes) fails with "noise
#: covariance C_w is not positive definite", order 19 passes (measured at D/r0 = 1-20, wind
#: 0.1-30 m/s); 18 keeps one order of margin.
MAX_AR1_RADIAL_ORDER = 18


@dataclass(frozen=True)
class AberrationParameters:
    """The ``[aberration]`` section: which turbulence a point sees.

    It chooses among several generators (:func:`~dspgd.optics.turbulence.zernike_screens`,
    :func:`~dspgd.optics.turbulence.kolmogorov_screens`,
    :class:`~dspgd.optics.turbulence.ZernikeAR1`), so its keys are the study's names; the
    bounds of ``last_mode`` and ``max_radial_order`` are where the Noll covariance stops being
    computable (:data:`MAX_NOLL_MODE`, :data:`MAX_AR1_RADIAL_ORDER`)."""

    kind: str = parameter(
        "zernike", kind="str", choices=("zernike", "kolmogorov", "von-karman", "ar1"),
        help="static Zernike-statistics, FFT screens, or the AR(1) model (§5.3)",
    )  # fmt: skip
    d_over_r0: float = parameter(6.0, kind="float", minimum=0.0, exclusive_min=True,
                                 help="D / r0")  # fmt: skip
    first_mode: int = parameter(4, kind="int", minimum=2, help="first Noll mode (zernike)")
    last_mode: int = parameter(
        20, kind="int", minimum=2, maximum=MAX_NOLL_MODE, help="last Noll mode (zernike)"
    )
    rms: float | None = parameter(
        None, kind="float", minimum=0.0, exclusive_min=True, optional=True, units="rad",
        help="rescale every static screen to this RMS",
    )  # fmt: skip
    outer_scale: float = parameter(
        20.0, kind="float", minimum=0.0, exclusive_min=True, units="m",
        help="von Karman outer scale",
    )  # fmt: skip
    wind_speed: float = parameter(1.0, kind="float", minimum=0.0, exclusive_min=True,
                                  units="m/s", help="ar1 wind")  # fmt: skip
    max_radial_order: int = parameter(
        11, kind="int", minimum=1, maximum=MAX_AR1_RADIAL_ORDER, help="ar1 highest radial order"
    )
    ar1_form: str = parameter(
        "paper", kind="str", choices=("paper", "physical"),
        help="ar1 pole: as printed, or with the 2 pi",
    )  # fmt: skip

    def __post_init__(self) -> None:
        check_parameters(self)


def system_from(cfg: dict) -> System:
    """The :class:`~dspgd.methods.System` of a point config: each section's keys are its
    dataclass's fields, so this is one constructor call per section (no renaming)."""
    sections = {}
    for name, cls in SECTIONS.items():
        names = [f.name for f in fields(cls) if f.init]
        sections[name] = cls(**{k: cfg[name][k] for k in names if k in cfg[name]})
    return System(**sections, frame_rate=cfg["experiment"]["frame_rate"])


def is_static(cfg: dict) -> bool:
    """Whether the aberration of a point is frozen (a fitting limit exists)."""
    return cfg["aberration"]["kind"] != "ar1"


def static_screens(cfg: dict, system: System, realizations: Sequence[int]) -> np.ndarray:
    """The static phase screens ``(R, P, P)`` (rad) of ``realizations``."""
    ab = cfg["aberration"]
    rng = BatchRNG(cfg["experiment"]["seed"], realizations, stream=SCREEN_STREAM)
    pupil = system.pupil
    b = len(realizations)
    if ab["kind"] == "zernike":
        phase, _ = zernike_screens(
            pupil, ab["d_over_r0"], first=ab["first_mode"], last=ab["last_mode"],
            batch=b, seed=rng, target_rms=ab["rms"],
        )  # fmt: skip
        return phase
    outer = ab["outer_scale"] if ab["kind"] == "von-karman" else None
    phase = kolmogorov_screens(pupil, ab["d_over_r0"], batch=b, seed=rng, outer_scale=outer)
    phase = np.where(pupil.mask, phase, 0).astype(np.float32)
    if ab["rms"] is not None:
        phase *= (ab["rms"] / pupil.rms(phase))[:, None, None].astype(np.float32)
    return phase


def aberration_from(cfg: dict, system: System, realizations: Sequence[int]) -> AberrationSource:
    """The aberration source of a point for ``realizations``."""
    ab = cfg["aberration"]
    if is_static(cfg):
        return StaticAberration(static_screens(cfg, system, realizations))
    model = ZernikeAR1(
        ab["wind_speed"],
        d_over_r0=ab["d_over_r0"],
        diameter=cfg["pupil"]["diameter"],
        frame_rate=cfg["experiment"]["frame_rate"],
        max_radial_order=ab["max_radial_order"],
        form=ab["ar1_form"],
    )
    return ModalProcess(model, model.basis(system.pupil), cfg["experiment"]["seed"], realizations)
