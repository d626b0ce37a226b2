"""The method registry: one :class:`MethodSpec` per method, looked up by name.

A spec holds everything the package knows about a method: its name and the paper's label,
the paper reference, the sensors it needs, its gains (:class:`GainSpec`: default, limits,
units, help), its plant and controller builders and its cross-field rules. The experiment
config, the runner and the docs read the registry; adding a method means one new spec.

Built-in specs live in the family modules of :mod:`dspgd.methods` (``spgd``, ``decoupled``,
``mismatched``, ``wfc``). Third-party packages register theirs through the entry-point group
``dspgd.methods``: each entry point names a :class:`MethodSpec` (or a callable returning one
or a sequence of them); the group is loaded once, lazily, on the first look-up.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any, NamedTuple

from dspgd.parameters import Limits

#: Entry-point group of third-party methods.
ENTRY_POINT_GROUP = "dspgd.methods"


@dataclass(frozen=True)
class GainSpec:
    """One gain of a method: name, default, limits (exclusive unless said), units, help.

    Attributes
    ----------
    name : str
        The gain's name (a keyword of the controller, e.g. ``"gamma"``).
    default : float
        Default value.
    minimum : float, default 0.0
        Lower limit (exclusive unless ``exclusive_min`` is False).
    maximum : float, optional
        Upper limit (inclusive unless ``exclusive_max``); None: unbounded.
    exclusive_min : bool, default True
        The lower limit itself is not allowed.
    exclusive_max : bool, default False
        The upper limit itself is not allowed.
    units : str, default ""
        Units of the gain (e.g. ``"rad"``), for the config docs.
    help : str, default ""
        One line: what the gain does.
    kind : {"float", "int"}, default "float"
        ``"int"`` for a count (e.g. iterations).
    """

    name: str
    default: float
    minimum: float = 0.0
    maximum: float | None = None
    exclusive_min: bool = True
    exclusive_max: bool = False
    units: str = ""
    help: str = ""
    kind: str = "float"

    def __post_init__(self) -> None:
        if self.kind not in ("float", "int"):
            raise ValueError(f"gain {self.name!r}: kind={self.kind!r} must be 'float' or 'int'")

    @property
    def limits(self) -> Limits:
        """Limits: the gain as a config parameter (a float, or an int for ``kind="int"``)."""
        return Limits(
            self.kind, self.minimum, self.maximum, self.exclusive_min, self.exclusive_max,
            units=self.units, help=self.help,
        )  # fmt: skip

    def check(self, label: str, value: Any) -> float:
        """``value`` checked against the limits.

        Parameters
        ----------
        label : str
            The name the one-line error gives (e.g. the config key).
        value : Any
            The value to check.

        Returns
        -------
        float
            The checked value (an int for ``kind="int"``).
        """
        return self.limits.check(label, value)


class Violation(NamedTuple):
    """A broken cross-field rule.

    Attributes
    ----------
    key : str
        The dotted config key at fault (``"sensor.channels"``).
    value : Any
        Its value.
    rule : str
        The rule it breaks, as a phrase (``"must divide pupil.n_pix = 128 ..."``).
    """

    key: str
    value: Any
    rule: str


@dataclass(frozen=True)
class MethodSpec:
    """Everything about one method.

    Attributes
    ----------
    name : str
        Registry and config name (``"dspgd2-pdi"``).
    label : str
        The paper's name, for legends (``"DSPGD2-PDI"``).
    reference : str
        Where the paper defines it (``"§2.3, Eq. 19"``).
    summary : str
        One line: what it is.
    gains : tuple of GainSpec
        Its gains, in the controller's order.
    plant : callable
        ``plant(aberration, system, seed, realizations) -> SimulatedPlant``.
    controller : callable
        ``controller(plant, system, gains: dict) -> Controller``; ``gains`` complete.
    sensors : callable
        ``sensors(system) -> tuple`` of the wavefront sensors it needs besides the far-field
        detector: ``"pdi"`` and/or ``"sh"`` (a function, since some depend on the system).
    rules : tuple of callable
        Cross-field rules, each ``rule(system) -> Violation | None``.
    frames_per_iteration : int or callable, default 2
        Sensor frames one iteration costs, all measured in one call (the memory estimate
        reads it): an int, or ``frames_per_iteration(system) -> int`` where it depends on the
        system (e.g. ``2 M + 1`` for M modes); :meth:`frames` evaluates it.
    """

    name: str
    label: str
    reference: str
    summary: str
    gains: tuple[GainSpec, ...]
    plant: Callable[..., Any]
    controller: Callable[..., Any]
    sensors: Callable[[Any], tuple[str, ...]] = lambda system: ()
    rules: tuple[Callable[[Any], Violation | None], ...] = ()
    frames_per_iteration: int | Callable[[Any], int] = 2
    _gain_index: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        names = [g.name for g in self.gains]
        if len(set(names)) != len(names):
            raise ValueError(f"method {self.name!r}: gains {names} list a name twice")
        self._gain_index.update({g.name: g for g in self.gains})

    @property
    def gain_names(self) -> tuple[str, ...]:
        """tuple of str: the gains' names, in the controller's order."""
        return tuple(g.name for g in self.gains)

    @property
    def default_gains(self) -> dict[str, float]:
        """dict of str to float: ``{gain: default}`` (a fresh dict each time)."""
        return {g.name: g.default for g in self.gains}

    def gain(self, name: str) -> GainSpec:
        """The :class:`GainSpec` of one gain.

        Parameters
        ----------
        name : str
            The gain's name.

        Returns
        -------
        GainSpec
            Its spec.

        Raises
        ------
        KeyError
            If the method has no such gain.
        """
        return self._gain_index[name]

    def check_gains(self, gains: Mapping[str, Any], prefix: str = "") -> dict[str, float]:
        """Complete, checked gains: the defaults updated by ``gains``.

        Parameters
        ----------
        gains : mapping of str to Any
            Gains to set; unknown names and values out of their limits raise a one-line
            ``ValueError`` whose key is ``prefix + name``.
        prefix : str, default ""
            Prefix of the key in error messages (e.g. ``"gains."``).

        Returns
        -------
        dict of str to float
            Every gain of the method, checked.
        """
        unknown = sorted(set(gains) - set(self.gain_names))
        if unknown:
            raise ValueError(
                f"{prefix}{unknown[0]}={gains[unknown[0]]!r}: not a gain of {self.name} "
                f"(allowed: {', '.join(self.gain_names)})"
            )
        out = self.default_gains
        for name, value in gains.items():
            out[name] = self.gain(name).check(f"{prefix}{name}", value)
        return out

    def frames(self, system: Any) -> int:
        """Sensor frames one iteration costs.

        Parameters
        ----------
        system : System
            The system spec (some methods' frame count depends on it).

        Returns
        -------
        int
            Frames per iteration.
        """
        k = self.frames_per_iteration
        return int(k(system) if callable(k) else k)

    def violations(self, system: Any) -> list[Violation]:
        """The cross-field rules ``system`` breaks.

        Parameters
        ----------
        system : System
            The system spec.

        Returns
        -------
        list of Violation
            The broken rules (empty: none).
        """
        return [v for rule in self.rules if (v := rule(system)) is not None]


_REGISTRY: dict[str, MethodSpec] = {}
_entry_points_loaded = False


def register(spec: MethodSpec, *, replace: bool = False) -> MethodSpec:
    """Add a method to the registry.

    Parameters
    ----------
    spec : MethodSpec
        The method.
    replace : bool, default False
        Replace a spec already registered under the same name (otherwise ``ValueError``).

    Returns
    -------
    MethodSpec
        ``spec`` itself.
    """
    if not isinstance(spec, MethodSpec):
        raise TypeError(f"spec={spec!r}: expected a MethodSpec")
    if spec.name in _REGISTRY and not replace and _REGISTRY[spec.name] is not spec:
        raise ValueError(f"method {spec.name!r} is already registered")
    _REGISTRY[spec.name] = spec
    return spec


def _load_entry_points() -> None:
    global _entry_points_loaded
    if _entry_points_loaded:
        return
    _entry_points_loaded = True
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        try:
            obj = ep.load()
            if callable(obj) and not isinstance(obj, MethodSpec):
                obj = obj()
            specs = [obj] if isinstance(obj, MethodSpec) else list(obj)
        except Exception as err:  # a broken plugin must not hide the built-in methods
            raise RuntimeError(
                f"entry point {ep.name} = {ep.value!r} (group {ENTRY_POINT_GROUP}): "
                f"{type(err).__name__}: {err}"
            ) from err
        for spec in specs:
            if spec.name not in _REGISTRY:
                register(spec)


def method_names() -> tuple[str, ...]:
    """Every registered method: the paper's in the paper's order, then plug-ins.

    Returns
    -------
    tuple of str
        The method names.
    """
    _load_entry_points()
    return tuple(_REGISTRY)


def get_method(name: str) -> MethodSpec:
    """The spec of a registered method.

    Parameters
    ----------
    name : str
        The method's name; anything else raises a one-line ``ValueError`` naming the
        allowed methods.

    Returns
    -------
    MethodSpec
        Its spec.
    """
    _load_entry_points()
    if not isinstance(name, str) or name not in _REGISTRY:
        raise ValueError(f"method={name!r}: must be one of {', '.join(repr(m) for m in _REGISTRY)}")
    return _REGISTRY[name]


class MethodNames(Sequence):
    """Read-only live view of :func:`method_names` (``dspgd.methods.METHODS``)."""

    def __getitem__(self, i):
        return method_names()[i]

    def __len__(self) -> int:
        return len(method_names())

    def __contains__(self, name: object) -> bool:
        return name in method_names()

    def __iter__(self) -> Iterator[str]:
        return iter(method_names())

    def __repr__(self) -> str:
        return repr(method_names())


class DefaultGains(Mapping):
    """Read-only live view ``{method: {gain: default}}`` (``dspgd.methods.DEFAULT_GAINS``)."""

    def __getitem__(self, name: str) -> dict[str, float]:
        if name not in method_names():
            raise KeyError(name)
        return get_method(name).default_gains

    def __len__(self) -> int:
        return len(method_names())

    def __iter__(self) -> Iterator[str]:
        return iter(method_names())
