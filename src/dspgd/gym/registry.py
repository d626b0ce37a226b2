"""The registered environment ids: three sensor setups, each with static, AR(1) and
frozen-flow turbulence.

====================================  ===================  ====================================
id                                    plant of             observation
====================================  ===================  ====================================
``dspgd/Sensorless-v0``               ``spgd``             the far-field metric
``dspgd/PDI-v0``                      ``dspgd2-pdi``       the metric and the PDI intensities
``dspgd/ShackHartmann-v0``            ``dspgd2-sh``        the metric, the spot radii ``S_r``
                                                           and the slopes
====================================  ===================  ====================================

Each also as ``...-AR1-v0`` (the paper's AR(1) Zernike turbulence, §5.3) and
``...-FrozenFlow-v0`` (a Kolmogorov screen blown across the pupil). ``gymnasium.make(id)``
builds the single environment, ``gymnasium.make_vec(id, num_envs=B)`` the batched one; any
option of :func:`dspgd.gym.options.resolve` is a keyword of both.
"""

from __future__ import annotations

import gymnasium

#: ``{setup: (method, options)}`` of the registered ids.
SETUPS: dict[str, tuple[str, dict]] = {
    "Sensorless": ("spgd", {}),
    "PDI": ("dspgd2-pdi", {"observe_local": True}),
    "ShackHartmann": ("dspgd2-sh", {"observe_local": True, "observe_slopes": True}),
}

#: ``{variant: options}``: the turbulence of each id ("" is the static one).
TURBULENCE: dict[str, dict] = {
    "": {},
    "-AR1": {"kind": "ar1"},
    "-FrozenFlow": {"frozen_flow": True},
}

ENTRY_POINT = "dspgd.gym.envs:SensorlessEnv"
VECTOR_ENTRY_POINT = "dspgd.gym.envs:SensorlessVectorEnv"


def env_ids() -> list[str]:
    """Every registered id, setups in :data:`SETUPS` order, static first.

    Returns
    -------
    list of str
        The ids (``"dspgd/Sensorless-v0"``, ...).
    """
    return [f"dspgd/{s}{t}-v0" for s in SETUPS for t in TURBULENCE]


def register_envs() -> None:
    """Register every id with Gymnasium (again: a no-op)."""
    for setup, (method, options) in SETUPS.items():
        for variant, turbulence in TURBULENCE.items():
            env_id = f"dspgd/{setup}{variant}-v0"
            if env_id in gymnasium.registry:
                continue
            gymnasium.register(
                env_id,
                entry_point=ENTRY_POINT,
                vector_entry_point=VECTOR_ENTRY_POINT,
                kwargs={"method": method, **options, **turbulence},
                disable_env_checker=True,
            )
