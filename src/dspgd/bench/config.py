"""The TOML bench config: devices, ROI, units, limits, settle time, method and gains.

Each section is a frozen dataclass of :mod:`dspgd.parameters` fields (kind, limits, units and
help text in one place; :mod:`dspgd.bench.sections` reads the file). Validated before anything
moves: an unknown key, a renamed key, a wrong type or an out-of-range value is one line naming
the key, the value and what is allowed (:class:`~dspgd.errors.ConfigError`, exit status 2).
:func:`check_motion` refuses units whose range in radians cannot hold the method's
perturbation or that one step would cross. The checks that need the devices (reachable, of
the right kind, actuator count, frame shape, exposure, ROI and background against the frame)
are made by :func:`dspgd.bench.run.open_bench`, still before the first pattern is sent.

Example (the virtual bench of docs/bench.md)::

    [devices]
    mirror = "PYRO:mirror@127.0.0.1:8000"
    camera = "PYRO:camera@127.0.0.1:8000"
    wfs = "PYRO:wfs@127.0.0.1:8000"

    [mirror]
    n_commands = 64         # the device's actuator count (must match the device)
    gain = 0.1              # device units per radian (or a file with one per actuator)
    offset = 0.5            # the flat pattern (or a file)
    range = [0.0, 1.0]      # what the device accepts
    max_step = 0.5          # rad per iteration

    [camera]
    metric = "strehl"
    strehl_reference = 0.1967

    [wfs]
    kind = "pdi"
    channels = 8

    [control]
    method = "dspgd2-pdi"
    iterations = 200
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dspgd.bench.methods import BENCH_METHODS, checked_gains, needs_wfs
from dspgd.bench.safety import CommandUnits, load_vector
from dspgd.bench.sections import check_section, listed, or_file, read_sections, table
from dspgd.errors import ConfigError
from dspgd.parameters import parameter

WFS_KINDS = ("none", "pdi", "shack-hartmann")
FOCAL_METRICS = (
    "strehl", "sharpness", "power_in_bucket", "mean_square_radius", "J1", "J2", "J3", "J4",
)  # fmt: skip

#: Keys that were renamed: ``{(section, old): new}`` (refused with one line naming the new).
#: Keys of an older form -> their name now (refused once, naming the new key). A bench's
#: mirror counts its commands, ``n_commands`` (every actuator of the device, the length of
#: each pattern); ``n_actuators`` is the count across a square grid in experiment and
#: virtual-bench configs, so it is refused here too.
RENAMED = {("mirror", "actuators"): "n_commands", ("mirror", "n_actuators"): "n_commands"}


def _positive(default, units: str, help: str, optional: bool = False):
    return parameter(
        default, kind="float", minimum=0.0, exclusive_min=True, optional=optional, units=units,
        help=help,
    )  # fmt: skip


@dataclass(frozen=True)
class BenchSection:
    """``[bench]``: a label and the seed of the controller's perturbations."""

    name: str = parameter("bench", kind="str", help="a label for logs and FITS headers")
    seed: int = parameter(0, kind="int", minimum=0, help="seed of the controller's perturbations")

    def __post_init__(self) -> None:
        check_section(self)


@dataclass(frozen=True)
class DevicesSection:
    """``[devices]``: the Pyro URIs and the transport's time limits."""

    mirror: str = parameter(kind="str", help="Pyro URI of the deformable mirror")
    camera: str = parameter(kind="str", help="Pyro URI of the focal-plane camera")
    wfs: str | None = parameter(
        None, kind="str", optional=True, help="Pyro URI of the wavefront-sensor camera"
    )
    truth: str | None = parameter(
        None, kind="str", optional=True, help="virtual bench only: URI of its true-Strehl channel"
    )
    connect_timeout: float = _positive(2.0, "s", "an unreachable device fails in this time")
    frame_timeout: float = _positive(
        5.0, "s", "a device call or a frame later than this is a lost device"
    )

    def __post_init__(self) -> None:
        check_section(self)


@dataclass(frozen=True)
class MirrorSection:
    """``[mirror]``: the device's actuator count and the units ``pattern = offset + gain u``.

    ``n_commands`` is the count python-microscope's ``DeformableMirror.n_actuators`` reports
    (every actuator of the device, whatever its layout: the length of each pattern and of the
    plant's command vector, ``Plant.n_commands``)."""

    n_commands: int = parameter(
        kind="int", minimum=1, help="the device's total actuator count (must match the device)"
    )
    gain: float | str = or_file(
        1.0, kind="float", units="device units / rad", help="per radian, or a file (one each)"
    )
    offset: float | str = or_file(
        0.0, kind="float", units="device units", help="the flat pattern, or a file (one each)"
    )
    range: tuple = listed(
        (0.0, 1.0), length=2, kind="float", units="device units", help="[lo, hi] the device takes"
    )
    stroke: float | None = _positive(None, "rad", "further limit |u| <= stroke", optional=True)
    max_step: float | None = _positive(
        None, "rad", "largest change of a command per iteration", optional=True
    )
    settle_time: float = parameter(
        0.0, kind="float", minimum=0.0, units="s", help="between apply and trigger"
    )

    def __post_init__(self) -> None:
        check_section(self)
        lo, hi = self.range
        if not lo < hi:
            raise ValueError(f"range={list(self.range)}: need lo < hi")


def _roi():
    return listed(
        None, length=4, kind="int", minimum=0, optional=True, units="px",
        help="[y0, x0, height, width] in the camera's frame",
    )  # fmt: skip


def _background():
    return parameter(
        None, kind="str", optional=True,
        help="dark frame file (.npy or text) of the frame's or the ROI's shape",
    )  # fmt: skip


def _saturation():
    return parameter(
        None, kind="float", optional=True, units="counts", help="raw level of a saturated pixel"
    )


@dataclass(frozen=True)
class CameraSection:
    """``[camera]``: the focal-plane camera's ROI, background, saturation and global metric."""

    roi: tuple | None = _roi()
    background: str | None = _background()
    saturation: float | None = _saturation()
    metric: str = parameter("strehl", kind="str", choices=FOCAL_METRICS, help="global metric")
    strehl_reference: float = _positive(1.0, "", "diffraction-limited peak / flux")
    sharpness_reference: float = _positive(1.0, "", "diffraction-limited sum I^2 / (sum I)^2")
    pixel_scale: float = _positive(1.0, "lambda/D per px", "focal-plane pixel (J1, J3)")
    bucket_radius: float = _positive(1.22, "lambda/D", "J3 bucket radius")

    def __post_init__(self) -> None:
        check_section(self)


@dataclass(frozen=True)
class WfsSection:
    """``[wfs]``: the wavefront-sensor camera and its local metrics."""

    kind: str = parameter("none", kind="str", choices=WFS_KINDS, help="wavefront sensor")
    roi: tuple | None = _roi()
    background: str | None = _background()
    saturation: float | None = _saturation()
    channels: int = parameter(8, kind="int", minimum=1, help="PDI regions / lenslets across")
    threshold: float = parameter(
        0.0, kind="float", minimum=0.0, maximum=0.99, help="centre-of-gravity threshold"
    )
    min_illumination: float = parameter(
        0.5, kind="float", minimum=0.0, maximum=1.0, exclusive_min=True,
        help="flux of a valid lenslet (fraction of the brightest)",
    )  # fmt: skip

    def __post_init__(self) -> None:
        check_section(self)


@dataclass(frozen=True)
class SafetySection:
    """``[safety]``: the frame watchdog."""

    max_bad_frames: int = parameter(
        3, kind="int", minimum=1, help="stale, frozen or saturated frames in a row before abort"
    )
    saturation_fraction: float = parameter(
        0.001, kind="float", minimum=0.0, maximum=1.0, help="saturated pixels a good frame may have"
    )
    check_frozen: bool = parameter(
        True, kind="bool", help="refuse frames identical to the previous one"
    )

    def __post_init__(self) -> None:
        check_section(self)


@dataclass(frozen=True)
class ControlSection:
    """``[control]``: the method, its iterations and its gains."""

    method: str = parameter("spgd", kind="str", choices=BENCH_METHODS, help="controller")
    iterations: int = parameter(100, kind="int", minimum=1, help="controller iterations")
    gains: dict = table(kind="float", help="gains of the method (defaults: dspgd methods)")

    def __post_init__(self) -> None:
        check_section(self)


@dataclass(frozen=True)
class CalibrationSection:
    """``[calibration]``: the calibration file and the push-pull pokes."""

    file: str = parameter("calibration.npz", kind="str", help="relative to the config")
    poke: float = _positive(0.3, "rad", "push-pull poke amplitude")
    threshold: float = parameter(
        0.5, kind="float", minimum=0.0, maximum=1.0, exclusive_min=True,
        help="registration threshold (fraction of the strongest response)",
    )  # fmt: skip

    def __post_init__(self) -> None:
        check_section(self)


#: The sections of a bench config, in file order.
SECTIONS: dict[str, type] = {
    "bench": BenchSection,
    "devices": DevicesSection,
    "mirror": MirrorSection,
    "camera": CameraSection,
    "wfs": WfsSection,
    "safety": SafetySection,
    "control": ControlSection,
    "calibration": CalibrationSection,
}


@dataclass(frozen=True)
class BenchConfig:
    """A checked bench config: one attribute per section, file names made absolute.

    Attributes
    ----------
    path : str
        The TOML file (the messages name it).
    bench : BenchSection
        ``[bench]``.
    devices : DevicesSection
        ``[devices]``.
    mirror : MirrorSection
        ``[mirror]``; ``gain`` / ``offset`` given as files hold the float64
        ``(n_actuators,)`` vectors read from them.
    camera : CameraSection
        ``[camera]``.
    wfs : WfsSection
        ``[wfs]``.
    safety : SafetySection
        ``[safety]``.
    control : ControlSection
        ``[control]``.
    calibration : CalibrationSection
        ``[calibration]``; its ``file`` made absolute.
    """

    path: str
    bench: BenchSection
    devices: DevicesSection
    mirror: MirrorSection
    camera: CameraSection
    wfs: WfsSection
    safety: SafetySection
    control: ControlSection
    calibration: CalibrationSection

    def with_method(self, method: str) -> BenchConfig:
        """The config with ``[control] method`` set (``--method``), checked like the file.

        Raises
        ------
        ConfigError
            One line, for a method that does not run on a bench or needs another sensor.
        """
        if method not in BENCH_METHODS:
            allowed = ", ".join(BENCH_METHODS)
            raise ConfigError(f"--method {method!r}: allowed on a bench: {allowed}")
        kind = needs_wfs(method)
        if kind != "none" and self.wfs.kind != kind:
            raise ConfigError(f"--method {method}: needs [wfs] kind = {kind!r}")
        control = dataclasses.replace(self.control, method=method)
        checked_gains(method, control.gains, self.path)
        return dataclasses.replace(self, control=control)

    def as_dict(self) -> dict:
        """The config as nested plain values (for the run log's ``config`` attribute)."""
        out = {}
        for name in SECTIONS:
            section = dataclasses.asdict(getattr(self, name))
            out[name] = {
                k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in section.items()
            }
        return out


def _absolute(sections: dict, base: Path) -> dict:
    files = {"mirror": ("gain", "offset"), "camera": ("background",), "wfs": ("background",)}
    files["calibration"] = ("file",)
    for name, keys in files.items():
        values = {k: getattr(sections[name], k) for k in keys}
        changes = {k: str(base / v) for k, v in values.items() if isinstance(v, str)}
        sections[name] = dataclasses.replace(sections[name], **changes)
    return sections


def load_bench(path: str | Path) -> BenchConfig:
    """The checked bench config; file names made absolute (relative to the config).

    Parameters
    ----------
    path : str or pathlib.Path
        The TOML file.

    Returns
    -------
    BenchConfig
        The config; gain and offset files already read.

    Raises
    ------
    ConfigError
        One line naming the key, the value and what is allowed.
    """
    path = Path(path)
    src = str(path)
    s = _absolute(read_sections(path, SECTIONS, RENAMED), path.resolve().parent)
    m = s["mirror"]
    vectors = {}
    for key in ("gain", "offset"):  # files read now: a bad file stops before any connection
        if isinstance(getattr(m, key), str):
            try:
                vectors[key] = load_vector(getattr(m, key), m.n_commands, f"[mirror] {key}")
            except ValueError as exc:
                raise ConfigError(f"{src}: {exc}") from None
    s["mirror"] = dataclasses.replace(m, **vectors)
    for name in ("camera", "wfs"):
        bg = s[name].background
        if bg is not None and not Path(bg).is_file():
            raise ConfigError(f"{src}: [{name}] background = {bg!r}: no such file")
    method, wfs = s["control"].method, s["wfs"].kind
    kind = needs_wfs(method)
    if kind != "none" and wfs != kind:
        raise ConfigError(f"{src}: [wfs] kind = {wfs!r}: method {method} needs {kind!r}")
    if wfs != "none" and s["devices"].wfs is None:
        raise ConfigError(f"{src}: [devices] wfs is missing: [wfs] kind = {wfs!r}")
    cfg = BenchConfig(src, **s)
    units(cfg)
    checked_gains(method, cfg.control.gains, src)
    return cfg


def units(cfg: BenchConfig, n: int | None = None) -> CommandUnits:
    """The mirror's :class:`~dspgd.bench.safety.CommandUnits` of a config.

    Parameters
    ----------
    cfg : BenchConfig
        The config.
    n : int, optional
        Actuators (default ``[mirror] n_commands``).

    Raises
    ------
    ConfigError
        One line (a zero gain, a flat offset outside the range).
    """
    m = cfg.mirror
    n = m.n_commands if n is None else n
    try:
        return CommandUnits(n, m.gain, m.offset, m.range, m.stroke)
    except ValueError as exc:
        raise ConfigError(f"{cfg.path}: [mirror] {exc}") from None


def perturbation(cfg: BenchConfig) -> tuple[str, float]:
    """The gain that sets the amplitude of the method's test commands, and its value.

    Returns
    -------
    name : str
        ``"tau"`` (the perturbation of the SPGD family) or ``"poke"`` (the WFC's
        interaction-matrix pokes).
    value : float
        In rad: ``[control] gains`` if given there, else the method's default.
    """
    gains = checked_gains(cfg.control.method, cfg.control.gains, cfg.path)
    name = "tau" if "tau" in gains else "poke"
    return name, float(gains[name])


def check_motion(cfg: BenchConfig, amplitude: tuple[str, float] | None = None) -> None:
    """Refuse units whose range in radians cannot hold the test commands, or that one step
    would cross: a loop with such units would clip every actuator every frame and drive the
    mirror from one end of its range to the other.

    The rule, per actuator: the range in radians (from ``range``, ``gain``, ``offset`` and
    ``stroke``) must be at least ``2 a`` wide, ``a`` the perturbation (``tau``) or poke
    amplitude (both signs of a test command fit), and ``max_step`` must be below its width.

    Parameters
    ----------
    cfg : BenchConfig
        The config.
    amplitude : tuple of (str, float), optional
        The test-command amplitude and the key that sets it (default :func:`perturbation`;
        ``("[calibration] poke", poke)`` for a calibration).

    Raises
    ------
    ConfigError
        One line naming the key that makes the range too narrow, its value and the bound.
    """
    m = cfg.mirror
    if amplitude is None:
        key, a = perturbation(cfg)
        name = f"[control] gains.{key}"
    else:
        name, a = amplitude
    u = units(cfg)
    width = u.range[1] - u.range[0]
    k = int(np.argmin(width))
    w = float(width[k])
    src = f"{cfg.path}: [mirror]"
    span = float(m.range[1] - m.range[0])
    g = float(np.abs(u.gain[k]))
    if w < 2 * a and span / g >= 2 * a:  # the stroke is what makes it narrow
        raise ConfigError(
            f"{src} stroke = {m.stroke!r}: leaves {w:.3g} rad at actuator {k}, too narrow for "
            f"test commands of +-{a:g} rad ({name} = {a:g}): need stroke >= {a:g}"
        )
    if w < 2 * a:
        gain = m.gain if np.ndim(m.gain) == 0 else f"{g:g} (actuator {k} of the file)"
        raise ConfigError(
            f"{src} gain = {gain}: the range {list(m.range)} is {w:.3g} rad wide, too narrow "
            f"for test commands of +-{a:g} rad ({name} = {a:g}): need |gain| <= "
            f"{span / (2 * a):.3g} device units per rad"
        )
    if m.max_step is not None and m.max_step >= w:
        raise ConfigError(
            f"{src} max_step = {m.max_step!r}: one step would cross the whole range "
            f"({w:.3g} rad wide at actuator {k}): need max_step < {w:.3g}"
        )
