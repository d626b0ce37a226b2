"""The simulated bench shared by all methods: :class:`System`, one section per model.

Each section is the dataclass of the parameters of one model (or one sensor family), with its
defaults and limits as field metadata (:mod:`dspgd.parameters`); an experiment config's
sections are these dataclasses, key for key:

==============  ===========================================  ===============================
section         dataclass                                    builds
==============  ===========================================  ===============================
``pupil``       :class:`~dspgd.optics.pupil.Pupil`           the pupil grid itself
``mirror``      :class:`~dspgd.optics.deformable_mirror.MirrorParameters`  the mirror
``sensor``      :class:`SensorParameters`                    Shack-Hartmann, PDI, detector
``metric``      :class:`MetricParameters`                    the global far-field metric
``noise``       :class:`~dspgd.plant.simulation.NoiseModel`        the measurement noise
``modal``       :class:`ModalParameters`                     the modes of sspgd/dspgd1
``wfc``         :class:`WFCParameters`                       the WFC baseline's layout
``tiptilt``     :class:`~dspgd.plant.tiptilt.TipTiltParameters`    the tip/tilt stage (or none)
==============  ===========================================  ===============================

Python API: ``System()`` is the paper's bench; ``System(mirror=MirrorParameters(16))`` or
``system.with_(n_actuators=16, channels=8)`` (a field name unique over the sections) or
``system.with_({"sensor.geometry": "centred"})`` (dotted, always allowed) change it.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field, fields, replace
from typing import Any

from dspgd.geometry import max_actuators
from dspgd.optics.deformable_mirror import MirrorParameters
from dspgd.optics.far_field import METRICS, FarField
from dspgd.optics.pupil import Pupil
from dspgd.parameters import check_parameters, limits_of, parameter
from dspgd.plant.simulation import NoiseModel
from dspgd.plant.tiptilt import TipTiltParameters
from dspgd.sensors.detector import Detector
from dspgd.sensors.point_diffraction import PointDiffractionInterferometer
from dspgd.sensors.shack_hartmann import ShackHartmann


def _default(func, name: str) -> Any:
    """The default of argument ``name`` of ``func``: the constructor holds the one default."""
    return inspect.signature(func).parameters[name].default


@dataclass(frozen=True)
class SensorParameters:
    """The wavefront sensors of the decoupled methods and the WFC (``[sensor]``).

    ``model``/``padding`` are :class:`~dspgd.sensors.shack_hartmann.ShackHartmann`'s,
    ``pinhole_diameter`` the :class:`~dspgd.sensors.point_diffraction.
    PointDiffractionInterferometer`'s, ``photons``/``read_noise`` the
    :class:`~dspgd.sensors.detector.Detector`'s (defaults read from those constructors)."""

    channels: int | None = parameter(
        None, kind="int", minimum=1, optional=True,
        help="PDI regions / Shack-Hartmann lenslets across; unset: matched (N)",
    )  # fmt: skip
    model: str = parameter(
        _default(ShackHartmann, "model"), kind="str", choices=("diffractive", "geometric"),
        help="Shack-Hartmann model",
    )  # fmt: skip
    padding: int = parameter(
        _default(ShackHartmann, "padding"), kind="int", minimum=1,
        help="Shack-Hartmann spot FFT padding",
    )  # fmt: skip
    reduction: str = parameter(
        "rss", kind="str", choices=("rss", "weighted"),
        help="how a finer SH's subapertures combine per actuator (Eq. 28-29)",
    )  # fmt: skip
    geometry: str = parameter(
        "fried", kind="str", choices=("fried", "centred"),
        help="SH registration of dspgd2-sh/dspgd3/dspgd4 (the Methods page of the docs)",
    )  # fmt: skip
    pinhole_diameter: float = parameter(
        _default(PointDiffractionInterferometer, "pinhole_diameter"), kind="float",
        minimum=0.0, exclusive_min=True, units="lambda/D", help="PDI pinhole diameter",
    )  # fmt: skip
    mismatch: str = parameter(
        "pdi", kind="str", choices=("pdi", "sh"), help="local sensor of m-dspgd1/m-dspgd2"
    )
    photons: float | None = parameter(
        None, kind="float", minimum=0.0, exclusive_min=True, optional=True,
        help="photo-electrons per frame; unset: noiseless detector",
    )  # fmt: skip
    read_noise: float = parameter(
        Detector.__dataclass_fields__["read_noise"].default, kind="float", minimum=0.0,
        units="e- RMS", help="read noise per pixel",
    )  # fmt: skip

    def __post_init__(self) -> None:
        check_parameters(self)

    @property
    def detector(self) -> Detector | None:
        """Detector or None: the sensor's detector, or None for a noiseless one."""
        if self.photons is None and self.read_noise == 0:
            return None
        return Detector(photons=self.photons, read_noise=self.read_noise)


#: Metrics that take the bucket ``radius``.
_BUCKET_METRICS = ("power_in_bucket", "J3")


@dataclass(frozen=True)
class MetricParameters:
    """The global far-field metric the controller sees (``[metric]``)."""

    name: str = parameter(
        "strehl", kind="str", choices=tuple(METRICS), help="global far-field metric"
    )
    padding: int = parameter(
        _default(FarField, "padding"), kind="int", minimum=1, help="PSF zero-padding factor"
    )
    radius: float = parameter(
        _default(FarField.power_in_bucket, "radius"), kind="float", minimum=0.0,
        exclusive_min=True, units="lambda/D", help="power-in-bucket radius (J3 only)",
    )  # fmt: skip

    def __post_init__(self) -> None:
        check_parameters(self)

    @property
    def options(self) -> dict[str, float]:
        """dict of str to float: keyword options of the metric function (``radius`` for
        J3)."""
        return {"radius": self.radius} if self.name in _BUCKET_METRICS else {}


@dataclass(frozen=True)
class ModalParameters:
    """The Zernike modes controlled by sspgd, dspgd1 and modal-sensorless (``[modal]``)."""

    modes: int = parameter(
        19, kind="int", minimum=1, help="Zernike modes of sspgd, dspgd1, modal-sensorless"
    )
    first: int = parameter(2, kind="int", minimum=2, help="first Noll index of those modes")
    weighting: str = parameter(
        "variance", kind="str", choices=("variance", "rms", "perturbation"),
        help="dspgd1 reading: Noll-variance weights, their square roots, or weighted perturbations",
    )  # fmt: skip

    def __post_init__(self) -> None:
        check_parameters(self)


@dataclass(frozen=True)
class WFCParameters:
    """The WFC baseline (``[wfc]``): its mirror layout, ``"fried"``, an (N+1) x (N+1) mirror
    with actuators on the subaperture corners of an N x N Shack-Hartmann, or ``"matched"``,
    the model-free methods' N x N mirror; and its reconstructor, ``"map"`` (minimum variance
    with Kolmogorov priors) or ``"tsvd"`` (truncated SVD at ``gains.wfc.rcond``)
    (:mod:`dspgd.methods.wfc`, docs/methods.md)."""

    geometry: str = parameter(
        "fried", kind="str", choices=("fried", "matched"), help="WFC baseline mirror layout"
    )
    reconstructor: str = parameter(
        "map", kind="str", choices=("map", "tsvd"),
        help="WFC reconstructor: minimum variance with Kolmogorov priors, or truncated SVD",
    )  # fmt: skip

    def __post_init__(self) -> None:
        check_parameters(self)


#: The sections of a :class:`System` and their dataclasses, in config order.
SECTIONS: dict[str, type] = {
    "pupil": Pupil,
    "mirror": MirrorParameters,
    "sensor": SensorParameters,
    "metric": MetricParameters,
    "noise": NoiseModel,
    "modal": ModalParameters,
    "wfc": WFCParameters,
    "tiptilt": TipTiltParameters,
}

_PUPILS: dict[tuple, Pupil] = {}


def _shared(pupil: Pupil) -> Pupil:
    """One :class:`Pupil` object per grid, so that its cached mask is computed once."""
    key = (pupil.n_pix, pupil.diameter, pupil.obstruction)
    return _PUPILS.setdefault(key, pupil)


def _check_tiptilt(system: System) -> None:
    """The tip/tilt stage's own rule: its ``"sh"`` sensor has ``system.channels`` lenslets
    across (the method's sensor channels, or N when matched), which must divide the pupil grid;
    ``ValueError`` naming ``tiptilt.sensor`` otherwise."""
    tt, p, n = system.tiptilt, system.n_pix, system.channels
    if tt.stage and tt.sensor == "sh" and (p % n or n > p // 2):
        allowed = [k for k in range(1, p // 2 + 1) if p % k == 0]
        raise ValueError(
            f"tiptilt.sensor = 'sh': its {n} lenslets across (sensor.channels, or "
            f"mirror.n_actuators when matched) must divide pupil.n_pix = {p} (allowed: "
            f"{allowed}); or tiptilt.sensor = 'centroid', which takes any grid"
        )


@dataclass(frozen=True)
class System:
    """The simulated bench shared by all methods (see the module docstring).

    Attributes
    ----------
    pupil : Pupil
        The pupil grid (``[pupil]``).
    mirror : MirrorParameters
        The deformable mirror (``[mirror]``).
    sensor : SensorParameters
        The wavefront sensors (``[sensor]``).
    metric : MetricParameters
        The global far-field metric (``[metric]``).
    noise : NoiseModel
        Measurement and command noise (``[noise]``).
    modal : ModalParameters
        The Zernike modes of the modal methods (``[modal]``).
    wfc : WFCParameters
        The WFC baseline's mirror layout and reconstructor (``[wfc]``).
    tiptilt : TipTiltParameters
        The tip/tilt stage in front of the mirror loop (``[tiptilt]``).
    frame_rate : float, default 1000.0
        Sensor frame rate in Hz; the config's ``experiment.frame_rate``.
    diagnostic_modes : int, default 20
        Zernike modes (from tip) of the eta_E diagnostics.
    """

    pupil: Pupil = field(default_factory=Pupil)
    mirror: MirrorParameters = field(default_factory=MirrorParameters)
    sensor: SensorParameters = field(default_factory=SensorParameters)
    metric: MetricParameters = field(default_factory=MetricParameters)
    noise: NoiseModel = field(default_factory=NoiseModel)
    modal: ModalParameters = field(default_factory=ModalParameters)
    wfc: WFCParameters = field(default_factory=WFCParameters)
    tiptilt: TipTiltParameters = field(default_factory=TipTiltParameters)
    frame_rate: float = parameter(
        1000.0, kind="float", minimum=0.0, exclusive_min=True, units="Hz",
        help="sensor frame rate",
    )  # fmt: skip
    diagnostic_modes: int = parameter(
        20, kind="int", minimum=1, help="Zernike modes (from tip) of the eta_E diagnostics"
    )

    def __post_init__(self) -> None:
        for name, cls in SECTIONS.items():
            if not isinstance(getattr(self, name), cls):
                raise TypeError(
                    f"{name}={getattr(self, name)!r}: expected a {cls.__name__} instance"
                )
        check_parameters(self)
        object.__setattr__(self, "pupil", _shared(self.pupil))
        limit = max_actuators(self.pupil.n_pix)
        if self.mirror.n_actuators > limit:
            raise ValueError(
                f"mirror.n_actuators={self.mirror.n_actuators}: must be <= pupil.n_pix / 2 = "
                f"{limit} (2 pixels per actuator pitch)"
            )
        _check_tiptilt(self)

    # --- shortcuts ---

    @property
    def n_pix(self) -> int:
        """int: pupil grid samples across, ``P`` (``pupil.n_pix``)."""
        return self.pupil.n_pix

    @property
    def n_actuators(self) -> int:
        """int: mirror actuators across, N (``mirror.n_actuators``)."""
        return self.mirror.n_actuators

    @property
    def channels(self) -> int:
        """int: sensor channels across: ``sensor.channels``, or N when matched."""
        c = self.sensor.channels
        return self.mirror.n_actuators if c is None else c

    def with_(self, changes: dict[str, Any] | None = None, /, **fields_: Any) -> System:
        """A copy with some fields changed.

        Parameters
        ----------
        changes : dict of str to Any, optional
            Dotted keys (``{"sensor.channels": 8}``).
        **fields_ : Any
            Whole sections (``noise=NoiseModel(0.1)``), top-level fields
            (``frame_rate=500.0``) or a section field by its name when no other section has
            it (``n_actuators=16``).

        Returns
        -------
        System
            The new system (checked like any other); ``TypeError`` for an unknown field.
        """
        dotted = dict(changes or {})
        top = {}
        index = _field_index()
        for name, value in fields_.items():
            if name in SECTIONS or name in {f.name for f in fields(System)}:
                top[name] = value
            elif name in index:
                dotted[f"{index[name]}.{name}"] = value
            else:
                raise TypeError(f"with_({name}=...): not a field of System or of one section")
        out = replace(self, **top) if top else self
        by_section: dict[str, dict[str, Any]] = {}
        for key, value in dotted.items():
            section, _, name = key.partition(".")
            if section not in SECTIONS or name not in _names(SECTIONS[section]):
                raise TypeError(f"with_({key!r}): not a field of a System section")
            by_section.setdefault(section, {})[name] = value
        if by_section:
            out = replace(
                out,
                **{s: replace(getattr(out, s), **ch) for s, ch in by_section.items()},
            )
        return out


def _names(cls: type) -> list[str]:
    return [f.name for f in fields(cls) if f.init]


def _field_index() -> dict[str, str]:
    """``{field: section}`` for field names found in exactly one section."""
    seen: dict[str, list[str]] = {}
    for section, cls in SECTIONS.items():
        for name in _names(cls):
            seen.setdefault(name, []).append(section)
    return {name: s[0] for name, s in seen.items() if len(s) == 1}


def system_parameters() -> dict[str, dict]:
    """The limits of every field of every section (the config schema's source).

    Returns
    -------
    dict of str to dict
        ``{section: {field: Limits}}``.
    """
    return {section: limits_of(cls) for section, cls in SECTIONS.items()}
