"""From a resolved point config (see :mod:`dspgd.experiments.schema`) to simulation objects.

Realization ``i`` of a point always gets the same screen, perturbations and noise, whatever
other realizations run beside it: the screens come from ``BatchRNG(seed, realizations,
stream=SCREEN_STREAM)`` and the plant and controller from their own per-realization streams.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dspgd.aberrations import AberrationSource, ModalProcess, StaticAberration
from dspgd.methods import System
from dspgd.optics.turbulence import ZernikeAR1, kolmogorov_screens, zernike_screens
from dspgd.random import BatchRNG
from dspgd.sensors.detector import Detector
from dspgd.simulation import NoiseModel

#: Random sub-stream of the static phase screens (the plant uses 21-23, the loop 31).
SCREEN_STREAM = 0


def system_from(cfg: dict) -> System:
    """The :class:`~dspgd.methods.System` of a point config."""
    s, m, met, nz = cfg["sensor"], cfg["mirror"], cfg["metric"], cfg["noise"]
    detector = None
    if s["photons"] is not None or s["read_noise"] > 0:
        detector = Detector(photons=s["photons"], read_noise=s["read_noise"])
    options = {}
    if met["name"] in ("power_in_bucket", "J3"):
        options["radius"] = met["bucket_radius"]
    return System(
        n_pix=cfg["pupil"]["n_pix"],
        diameter=cfg["pupil"]["diameter"],
        n_actuators=m["actuators"],
        coupling=m["coupling"],
        stroke=m["stroke"],
        sensor_channels=s["channels"],
        mismatch_sensor=s["mismatch"],
        metric=met["name"],
        metric_options=options,
        padding=met["padding"],
        sh_model=s["model"],
        sh_padding=s["padding"],
        sh_reduction=s["reduction"],
        sh_geometry=s["geometry"],
        pinhole_diameter=s["pinhole_diameter"],
        detector=detector,
        noise=NoiseModel(
            metric=nz["r_noise"],
            command=nz["command_r_noise"],
            metric_std=nz["metric_std"],
            command_std=nz["command_std"],
        ),
        frame_rate=cfg["experiment"]["frame_rate"],
        modal_modes=cfg["modal"]["modes"],
        modal_first=cfg["modal"]["first"],
        dspgd1_weighting=cfg["modal"]["weighting"],
        wfc_geometry=cfg["wfc"]["geometry"],
    )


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
            pupil, ab["d_over_r0"], n_modes=ab["last_mode"], first=ab["first_mode"],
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
