"""The parameters of an episode: :class:`EpisodeParameters`, beside the sections of
:class:`~dspgd.methods.System` and :class:`~dspgd.config.build.AberrationParameters`.

Like every model of the package, the fields carry their limits (:mod:`dspgd.parameters`): a bad
value is a one-line error naming the field, the value and what is allowed.
"""

from __future__ import annotations

from dataclasses import dataclass

from dspgd.parameters import check_parameters, parameter

#: The actuator stroke of the registered environments (rad of mirror phase): the actions are
#: bounded by it, and the mirror clips there.
DEFAULT_STROKE = 5.0

#: How the info's true Strehl ratio is computed (:attr:`EpisodeParameters.strehl`).
STREHL_KINDS = ("on-axis", "peak", "none")


@dataclass(frozen=True)
class EpisodeParameters:
    """What an episode is: its length, the actions, the observations and the reward.

    Attributes
    ----------
    steps : int
        Frames per episode; the episode is truncated after them.
    action : {"absolute", "incremental"}
        An action is the mirror commands (rad), or their change since the last frame.
    max_step : float
        Bound of an incremental action (rad per frame).
    reward : {"metric", "change"}
        The seen global metric of the frame (signed so that larger is better), or its change
        since the last frame.
    target : float or None
        Terminate a sub-environment once its seen metric (signed) reaches this; None: never.
    reset_frame : bool
        ``reset`` measures one frame of the flat mirror (the first observation); off, it
        returns the zero observation and takes no frame.
    observe_local, observe_slopes, observe_image : bool
        Add the local metrics, the Shack-Hartmann slopes, the focal image to the observation.
    image_pixels : int
        Side of the focal image crop (pixels of the padded PSF, centred on the optical axis).
    history : int
        The last ``history`` applied command vectors, most recent first (0: none).
    strehl : {"on-axis", "peak", "none"}
        The true Strehl ratio of each frame in ``info["strehl"]``: the exact on-axis value
        (cheap), the refined image peak (the run recorder's, about ten times the cost of a
        frame), or none.
    frozen_flow : bool
        A frozen-flow screen blown across the pupil (Taylor) instead of the aberration's
        static or AR(1) kind; it takes ``d_over_r0``, ``wind_speed`` and (``kind =
        "von-karman"``) ``outer_scale`` from the aberration parameters.
    flow_direction : float
        Direction the frozen-flow screen moves to (degrees: 0, 90, 180 or 270).
    """

    steps: int = parameter(100, kind="int", minimum=1, help="frames per episode")
    action: str = parameter(
        "absolute", kind="str", choices=("absolute", "incremental"),
        help="an action is the commands or their change",
    )  # fmt: skip
    max_step: float = parameter(
        0.5, kind="float", minimum=0.0, exclusive_min=True, units="rad",
        help="bound of an incremental action",
    )  # fmt: skip
    reward: str = parameter(
        "metric", kind="str", choices=("metric", "change"),
        help="the seen metric or its change since the last frame",
    )  # fmt: skip
    target: float | None = parameter(
        None, kind="float", optional=True, help="terminate once the signed seen metric reaches it"
    )
    reset_frame: bool = parameter(True, kind="bool", help="reset measures the flat mirror")
    observe_local: bool = parameter(False, kind="bool", help="observe the local metrics")
    observe_slopes: bool = parameter(False, kind="bool", help="observe the slopes")
    observe_image: bool = parameter(False, kind="bool", help="observe the focal image")
    image_pixels: int = parameter(32, kind="int", minimum=2, help="side of the image crop")
    history: int = parameter(0, kind="int", minimum=0, help="last applied commands observed")
    strehl: str = parameter(
        "on-axis", kind="str", choices=STREHL_KINDS, help="true Strehl ratio in info"
    )
    frozen_flow: bool = parameter(False, kind="bool", help="frozen-flow turbulence")
    flow_direction: float = parameter(
        0.0, kind="float", units="deg", help="frozen-flow direction (0, 90, 180, 270)"
    )

    def __post_init__(self) -> None:
        check_parameters(self, prefix="episode.")
        if float(self.flow_direction) % 90.0:
            raise ValueError(
                f"episode.flow_direction={self.flow_direction!r}: must be 0, 90, 180 or 270"
            )
