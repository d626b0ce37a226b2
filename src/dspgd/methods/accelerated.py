"""Specs of the accelerated SPGD variants (beyond the paper): momentum, Adam, NAdam and
CoolMomentum updates of the two-sided SPGD gradient estimate.

Each is sensorless: the plant of ``spgd`` (the mirror and the global far-field metric, no
wavefront sensor), 2 frames per iteration (``[u + du, u - du]``); the controllers are in
:mod:`dspgd.control.accelerated`. Default gains were tuned with
:func:`dspgd.control.tune_gains` on the Fig. 11(b) setup (``scripts/tune_beyond.py``,
docs/methods.md).

Gain limits: ``gamma`` of momentum and CoolMomentum and every ``tau`` as SPGD's
(:func:`~dspgd.methods.parts.gamma`, :func:`~dspgd.methods.parts.tau`); Adam's and NAdam's
``gamma`` is a step in command units (each channel moves by about ``gamma`` rad per
iteration), so it is bounded like a perturbation, (0, pi] rad: a larger step jumps over a
whole wave of phase; the decay coefficients ``beta``, ``beta1``, ``beta2``, ``rho0`` in
[0, 1) (1 never forgets, the controllers refuse it); ``eps`` >= 0 (metric x command units);
``cooling_iterations`` an integer >= 1.
"""

from __future__ import annotations

from dspgd.control import AdamSPGD, CoolMomentumSPGD, MomentumSPGD, NAdamSPGD
from dspgd.methods.parts import MAX_TAU, gamma, sensorless_plant, tau
from dspgd.methods.registry import GainSpec, MethodSpec

#: The paper all four come from (Zhao et al. for momentum, Adam and NAdam).
ZHAO_2021 = "Zhao et al., Appl. Opt. 60, 6858 (2021), doi:10.1364/AO.428465"
#: CoolMomentum SPGD.
ZHANG_2023 = "Zhang et al., Photonics 10, 102 (2023)"


def coefficient(name: str, default: float, help: str) -> GainSpec:
    """A decay coefficient in [0, 1).

    Parameters
    ----------
    name : str
        The gain's name (e.g. ``"beta"``).
    default : float
        Its default.
    help : str
        One line for the config docs.

    Returns
    -------
    GainSpec
        The gain.
    """
    return GainSpec(name, default, 0.0, 1.0, exclusive_min=False, exclusive_max=True, help=help)


def _adam_gains(default_gamma: float) -> tuple[GainSpec, ...]:
    return (
        GainSpec(
            "gamma", default_gamma, 0.0, MAX_TAU, units="rad",
            help="step per channel and iteration (not per metric unit, unlike SPGD)",
        ),
        tau(),
        coefficient("beta1", 0.9, "decay of the first moment"),
        coefficient("beta2", 0.999, "decay of the second moment"),
        GainSpec(
            "eps", 1e-8, 0.0, None, exclusive_min=False,
            help="regulariser of the denominator (metric x command units)",
        ),
    )  # fmt: skip


def _adam(cls):
    def build(plant, system, g):
        return cls(g["gamma"], g["tau"], beta1=g["beta1"], beta2=g["beta2"], eps=g["eps"])

    return build


SPECS = (
    MethodSpec(
        name="momentum-spgd",
        label="Momentum-SPGD",
        reference=f"{ZHAO_2021}; Polyak, USSR Comput. Math. Math. Phys. 4, 1 (1964)",
        summary="heavy-ball momentum on the SPGD estimate: v <- beta v + gamma g, u <- u + v",
        gains=(gamma(default=32.0), tau(), coefficient("beta", 0.5, "momentum coefficient")),
        plant=sensorless_plant,
        controller=lambda plant, system, g: MomentumSPGD(g["gamma"], g["tau"], beta=g["beta"]),
    ),
    MethodSpec(
        name="adam-spgd",
        label="Adam-SPGD",
        reference=f"{ZHAO_2021}; Kingma & Ba, ICLR 2015, arXiv:1412.6980",
        summary="Adam on the SPGD estimate: bias-corrected moments, step about gamma per channel",
        gains=_adam_gains(0.08),
        plant=sensorless_plant,
        controller=_adam(AdamSPGD),
    ),
    MethodSpec(
        name="nadam-spgd",
        label="NAdam-SPGD",
        reference=f"{ZHAO_2021}; Dozat, ICLR 2016 workshop",
        summary="Nesterov-accelerated Adam (NAdam) on the SPGD estimate",
        gains=_adam_gains(0.08),
        plant=sensorless_plant,
        controller=_adam(NAdamSPGD),
    ),
    MethodSpec(
        name="coolmomentum-spgd",
        label="CoolMomentum-SPGD",
        reference=f"{ZHANG_2023}; Borysenko & Byshkin, Sci. Rep. 11, 10705 (2021)",
        summary="momentum annealed from rho0 to 0 over cooling_iterations, then SPGD at gamma/2",
        gains=(
            gamma(default=16.0),
            tau(),
            coefficient("rho0", 0.9, "initial momentum coefficient"),
            GainSpec(
                "cooling_iterations",
                100,
                1,
                None,
                exclusive_min=False,
                kind="int",
                help="iterations after which the momentum is 0",
            ),
        ),  # fmt: skip
        plant=sensorless_plant,
        controller=lambda plant, system, g: CoolMomentumSPGD(
            g["gamma"], g["tau"], rho0=g["rho0"], cooling_iterations=g["cooling_iterations"]
        ),
    ),
)
