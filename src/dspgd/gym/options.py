"""An environment's options: the sections of :class:`~dspgd.methods.System`, the
:class:`~dspgd.config.build.AberrationParameters` and the :class:`EpisodeParameters`, given
whole or field by field (``steps=50``, ``d_over_r0=4.0``, ``n_actuators=16``)."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any

from dspgd.config.build import AberrationParameters
from dspgd.gym.parameters import DEFAULT_STROKE, EpisodeParameters
from dspgd.methods import System, get_method
from dspgd.optics.deformable_mirror import MirrorParameters

#: The screens of the registered environments: the paper's static setup (Noll modes 4-20 at
#: D/r0 = 6, rescaled to 1.2 rad RMS).
DEFAULT_RMS = 1.2


def default_system() -> System:
    """The system of the registered environments: ``System()`` (the paper's bench) with a
    mirror stroke of :data:`~dspgd.gym.parameters.DEFAULT_STROKE` rad.

    Returns
    -------
    System
        The system.
    """
    return System(mirror=MirrorParameters(stroke=DEFAULT_STROKE))


def default_aberration() -> AberrationParameters:
    """The screens of the registered environments (:data:`DEFAULT_RMS`).

    Returns
    -------
    AberrationParameters
        The turbulence.
    """
    return AberrationParameters(rms=DEFAULT_RMS)


def _names(cls: type) -> set[str]:
    return {f.name for f in fields(cls) if f.init}


@dataclass(frozen=True)
class Options:
    """Everything an environment is built from.

    Attributes
    ----------
    method : str
        The registered method whose plant (sensors, mirror) the environment uses.
    system : System
        The system.
    aberration : AberrationParameters
        The turbulence.
    episode : EpisodeParameters
        The episode.
    """

    method: str
    system: System
    aberration: AberrationParameters
    episode: EpisodeParameters


def resolve(
    method: str = "spgd",
    system: System | None = None,
    aberration: AberrationParameters | None = None,
    episode: EpisodeParameters | None = None,
    **fields_: Any,
) -> Options:
    """The options of an environment.

    Parameters
    ----------
    method : str, default "spgd"
        A registered method (:func:`dspgd.methods.method_names`): the plant it needs is the
        environment's (``"spgd"``: mirror and far-field metric; ``"dspgd2-pdi"``: with a PDI;
        ``"dspgd2-sh"``: with a Shack-Hartmann).
    system : System, optional
        Default :func:`default_system`.
    aberration : AberrationParameters, optional
        Default :func:`default_aberration`.
    episode : EpisodeParameters, optional
        Default ``EpisodeParameters()``.
    **fields_ : Any
        Single fields, looked up in the episode, then the aberration, then the system
        (:meth:`System.with_`: a section, or a field unique over the sections).

    Returns
    -------
    Options
        The checked options.
    """
    get_method(method)
    system = default_system() if system is None else system
    aberration = default_aberration() if aberration is None else aberration
    episode = EpisodeParameters() if episode is None else episode
    ep, ab, rest = {}, {}, {}
    for name, value in fields_.items():
        if name in _names(EpisodeParameters):
            ep[name] = value
        elif name in _names(AberrationParameters):
            ab[name] = value
        else:
            rest[name] = value
    if ep:
        episode = replace(episode, **ep)
    if ab:
        aberration = replace(aberration, **ab)
    if rest:
        system = system.with_(**rest)
    return Options(method, system, aberration, episode)
