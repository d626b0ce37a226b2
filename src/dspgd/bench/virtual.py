"""A virtual bench: python-microscope devices whose images come from dspgd's optics.

:func:`construct_devices` builds, from a ``VIRTUAL.toml``, one shared :class:`VirtualOptics`
(pupil, deformable mirror, static or AR(1) turbulence, far field, PDI or Shack-Hartmann) and
four python-microscope devices over it, all in ONE device-server process so that they share
the optics:

* ``mirror``: a ``microscope.abc.DeformableMirror`` of ``n_actuators`` x ``n_actuators``
  actuators (``n_actuators + 1`` across for the Fried geometry; patterns in device units, flat at
  ``flat``, ``rad_per_unit`` radians of phase per unit). A new pattern is seen by the cameras
  only ``settle_time`` seconds after it was applied (before that they see the previous shape).
* ``camera``: a ``microscope.abc.Camera``, the focal-plane image (the PSF of the residual,
  ``padding`` times oversampled, normalised to a diffraction-limited peak of 1 before the
  detector).
* ``wfs``: a ``microscope.abc.Camera``, the PDI interferogram on the pupil grid or the
  Shack-Hartmann spot mosaic (with a dark border of ``border`` pixels around it).
* ``truth``: a side channel for tests and tutorials only: the true Strehl (peak, free of PSF
  sampling, :meth:`dspgd.optics.far_field.FarField.peak_strehl`) of the residual the cameras
  see, the references a bench config needs, a record of the patterns applied (their count and
  extreme values, as sent) and a shutter (``set_light(False)``: every frame is dark).

Clock: the turbulence advances one frame per focal-camera trigger (the wavefront-sensor camera
images the same frame), so a run is reproducible; triggers are held to at most ``frame_rate``
per second, and an image is delivered ``latency`` seconds after its trigger. Detector noise
(photons, read noise) from :class:`dspgd.sensors.detector.Detector`, seeded.

:func:`serve` runs python-microscope's device server on 127.0.0.1 with these devices.
"""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import microscope
import microscope._utils
import microscope.abc
import numpy as np

from dspgd.bench.images import diffraction_references
from dspgd.bench.sections import check_section, read_sections
from dspgd.optics.deformable_mirror import DeformableMirror
from dspgd.optics.far_field import FarField
from dspgd.optics.pupil import Pupil
from dspgd.optics.turbulence import ZernikeAR1, zernike_screens
from dspgd.parameters import parameter
from dspgd.plant.aberrations import ModalProcess, StaticAberration
from dspgd.random import BatchRNG, Stream
from dspgd.sensors.detector import Detector
from dspgd.sensors.point_diffraction import PointDiffractionInterferometer
from dspgd.sensors.regions import block_regions
from dspgd.sensors.shack_hartmann import ShackHartmann

#: The virtual bench serves on loopback only.
HOST = "127.0.0.1"


def _positive(default, units: str, help: str, optional: bool = False):
    return parameter(
        default, kind="float", minimum=0.0, exclusive_min=True, optional=optional, units=units,
        help=help,
    )  # fmt: skip


@dataclass(frozen=True)
class VirtualSection:
    """``[virtual]``: the server's port, the seed and the pupil grid."""

    port: int = parameter(
        8000, kind="int", minimum=1, maximum=65535, help="TCP port of the device server"
    )
    seed: int = parameter(1, kind="int", minimum=0, help="seed of screens and detector noise")
    screen: int = parameter(0, kind="int", minimum=0, help="which realization of the screens")
    n_pix: int = parameter(128, kind="int", minimum=16, help="pupil grid samples across")
    diameter: float = _positive(0.8, "m", "aperture diameter")

    def __post_init__(self) -> None:
        check_section(self)


@dataclass(frozen=True)
class VirtualMirrorSection:
    """``[mirror]``: the simulated mirror. ``n_actuators`` counts the actuators across the pupil
    of its square grid, as ``[mirror] n_actuators`` of an experiment config (the device serves
    ``n_actuators**2`` of them, ``(n_actuators + 1)**2`` for the Fried geometry)."""

    n_actuators: int = parameter(
        8, kind="int", minimum=2, help="actuators across the pupil (square grid)"
    )
    geometry: str = parameter(
        "centred", kind="str", choices=("centred", "fried"), help="actuator layout"
    )
    coupling: float = parameter(
        0.15, kind="float", minimum=0.0, maximum=1.0, exclusive_min=True, exclusive_max=True,
        help="Gaussian influence at the neighbouring actuator",
    )  # fmt: skip
    rad_per_unit: float = _positive(10.0, "rad / device unit", "phase per device unit")
    flat: float = parameter(
        0.5, kind="float", minimum=0.0, maximum=1.0, units="device units", help="flat mirror"
    )
    settle_time: float = parameter(
        0.0, kind="float", minimum=0.0, units="s", help="a new shape is seen after this"
    )

    def __post_init__(self) -> None:
        check_section(self)


@dataclass(frozen=True)
class VirtualAberrationSection:
    """``[aberration]``: a static Zernike screen or an AR(1) process."""

    kind: str = parameter(
        "zernike", kind="str", choices=("zernike", "ar1"), help="static screen or AR(1)"
    )
    d_over_r0: float = _positive(6.0, "", "D / r0")
    first_mode: int = parameter(4, kind="int", minimum=2, help="first Noll mode")
    last_mode: int = parameter(20, kind="int", minimum=2, help="last Noll mode")
    rms: float = _positive(1.2, "rad", "screen RMS (zernike)")
    wind_speed: float = _positive(5.0, "m/s", "wind speed (ar1)")

    def __post_init__(self) -> None:
        check_section(self)


@dataclass(frozen=True)
class VirtualCameraSection:
    """``[camera]``: the focal-plane camera."""

    padding: int = parameter(2, kind="int", minimum=1, help="focal-plane oversampling")
    frame_rate: float = _positive(1000.0, "Hz", "largest trigger rate")
    latency: float = parameter(
        0.0, kind="float", minimum=0.0, units="s", help="from trigger to image"
    )
    photons: float | None = _positive(None, "photons", "per frame; unset: no noise", True)
    read_noise: float = parameter(0.0, kind="float", minimum=0.0, units="e-", help="read noise")

    def __post_init__(self) -> None:
        check_section(self)


@dataclass(frozen=True)
class VirtualWfsSection:
    """``[wfs]``: the wavefront-sensor camera."""

    kind: str = parameter(
        "pdi", kind="str", choices=("pdi", "shack-hartmann", "none"), help="wavefront sensor"
    )
    channels: int = parameter(8, kind="int", minimum=1, help="PDI regions / lenslets across")
    pinhole_diameter: float = _positive(1.0, "lambda/D", "PDI pinhole")
    sh_padding: int = parameter(2, kind="int", minimum=1, help="Shack-Hartmann spot padding")
    border: int = parameter(6, kind="int", minimum=0, help="dark pixels around the spot mosaic")
    photons: float | None = _positive(None, "photons", "per frame; unset: no noise", True)
    read_noise: float = parameter(0.0, kind="float", minimum=0.0, units="e-", help="read noise")

    def __post_init__(self) -> None:
        check_section(self)


#: The sections of a virtual-bench config, in file order.
SECTIONS: dict[str, type] = {
    "virtual": VirtualSection,
    "mirror": VirtualMirrorSection,
    "aberration": VirtualAberrationSection,
    "camera": VirtualCameraSection,
    "wfs": VirtualWfsSection,
}

#: Keys that were renamed: ``{(section, old): new}``.
RENAMED = {("mirror", "actuators"): "n_actuators"}


def load_virtual(path: str | Path) -> dict:
    """The checked virtual-bench config: ``{section: dataclass instance}`` (one-line
    :class:`~dspgd.errors.ConfigError` on a bad key)."""
    return read_sections(path, SECTIONS, RENAMED)


def _detector(section: VirtualCameraSection | VirtualWfsSection) -> Detector | None:
    if section.photons is None and section.read_noise == 0:
        return None
    return Detector(photons=section.photons, read_noise=section.read_noise)


class VirtualOptics:
    """The optics shared by the virtual devices (thread-safe: one lock)."""

    def __init__(self, cfg: dict) -> None:
        v, m, ab, cam, w = (cfg[k] for k in ("virtual", "mirror", "aberration", "camera", "wfs"))
        self.cfg = cfg
        self.pupil = pupil = Pupil(v.n_pix, v.diameter)
        n = m.n_actuators
        if m.geometry == "fried":
            self.mirror = DeformableMirror(pupil, n + 1, m.coupling, pitch=v.diameter / n)
        else:
            self.mirror = DeformableMirror(pupil, n, m.coupling)
        self.n_actuators = self.mirror.n_commands
        seed, screen = v.seed, v.screen
        if ab.kind == "zernike":
            rng = BatchRNG(seed, [screen], stream=Stream.SCREENS)
            phase, _ = zernike_screens(
                pupil,
                ab.d_over_r0,
                last=ab.last_mode,
                first=ab.first_mode,
                batch=1,
                seed=rng,
                target_rms=ab.rms,
            )
            self.aberration = StaticAberration(phase)
        else:
            model = ZernikeAR1(
                ab.wind_speed,
                d_over_r0=ab.d_over_r0,
                diameter=v.diameter,
                frame_rate=cam.frame_rate,
            )
            self.aberration = ModalProcess(model, model.basis(pupil), seed, [screen])
        self.farfield = FarField(pupil, padding=cam.padding)
        self.camera_detector = _detector(cam)
        self.wfs_detector = _detector(w)
        self.wfs_kind = w.kind
        if w.kind == "pdi":
            self.pdi = PointDiffractionInterferometer(
                pupil,
                pinhole_diameter=w.pinhole_diameter,
                regions=block_regions(pupil, w.channels),
                detector=self.wfs_detector,
            )
        elif w.kind == "shack-hartmann":
            self.sh = ShackHartmann(
                pupil, w.channels, padding=w.sh_padding, detector=self.wfs_detector
            )
        self.border = w.border
        self.rad_per_unit = m.rad_per_unit
        self.flat = m.flat
        self.settle_time = m.settle_time
        self.frame_rate = cam.frame_rate
        self.latency = cam.latency
        self._lock = threading.RLock()
        self._pattern = np.full(self.n_actuators, self.flat)
        self._previous = self._pattern.copy()
        self._t_apply = -np.inf
        self.frame = -1  # advanced to 0 by the first focal-camera trigger
        self._t_frame = -np.inf
        self._cam_rng = BatchRNG(seed, [screen], stream=Stream.DETECTOR)
        self._wfs_rng = BatchRNG(seed, [screen], stream=Stream.WFS_CAMERA)
        #: The source: off, every camera sees no light (a closed shutter).
        self.light = True
        #: Patterns applied so far, and the lowest and highest value sent (device units).
        self.applied = {"count": 0, "min": np.inf, "max": -np.inf}

    # --- mirror ---
    def apply(self, pattern: np.ndarray) -> None:
        with self._lock:
            now = time.perf_counter()
            pattern = np.asarray(pattern, np.float64)
            a = self.applied
            a["count"] += 1
            a["min"], a["max"] = min(a["min"], pattern.min()), max(a["max"], pattern.max())
            self._previous = self._seen_pattern(now)
            self._pattern = np.clip(pattern, 0.0, 1.0)
            self._t_apply = now

    def _seen_pattern(self, t: float) -> np.ndarray:
        return self._pattern if t - self._t_apply >= self.settle_time else self._previous

    def commands(self, t: float | None = None) -> np.ndarray:
        """Mirror commands (rad) the cameras see at time ``t`` (default now), ``(n,)``."""
        t = time.perf_counter() if t is None else t
        with self._lock:
            return (self._seen_pattern(t) - self.flat) * self.rad_per_unit

    # --- clock and phase ---
    def next_frame(self) -> None:
        """Advance the turbulence by one frame, no faster than ``frame_rate``."""
        with self._lock:
            wait = self._t_frame + 1.0 / self.frame_rate - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
            self._t_frame = time.perf_counter()
            self.frame += 1

    def residual(self) -> np.ndarray:
        """Residual phase ``(1, P, P)`` (rad) at the current frame and mirror shape."""
        with self._lock:
            f = max(self.frame, 0)
            u = self.commands().astype(np.float32)
            return self.aberration.phase(np.array([f]))[:, 0] + self.mirror.phase(u[None])

    # --- images ---
    def focal_image(self) -> np.ndarray:
        psf = self.farfield.psf(self.residual(), centred=True)
        if self.camera_detector is not None:
            psf = self.camera_detector.read(psf, self._cam_rng, frame_ndim=2)
        return np.asarray(psf[0], np.float32) * np.float32(self.light)

    def wfs_image(self) -> np.ndarray:
        phase = self.residual()
        if self.wfs_kind == "pdi":
            return np.asarray(
                self.pdi.measure(phase, rng=self._wfs_rng, return_image=True).interferogram[0],
                np.float32,
            ) * np.float32(self.light)
        spots = self.sh.measure(phase, rng=self._wfs_rng, return_spots=True).spots
        mosaic = self.sh.mosaic(spots)[0]
        return np.pad(mosaic, self.border).astype(np.float32) * np.float32(self.light)

    def true_strehl(self) -> float:
        return float(self.farfield.peak_strehl(self.residual())[0])


class VirtualMirror(
    microscope._utils.OnlyTriggersOnceOnSoftwareMixin, microscope.abc.DeformableMirror
):
    """The virtual deformable mirror (python-microscope device)."""

    def __init__(self, optics: VirtualOptics, **kwargs) -> None:
        super().__init__(**kwargs)
        self._optics = optics

    @property
    def n_actuators(self) -> int:
        return self._optics.n_actuators

    def _do_apply_pattern(self, pattern: np.ndarray) -> None:
        self._optics.apply(pattern)

    def _do_shutdown(self) -> None:
        pass


class VirtualCamera(microscope._utils.OnlyTriggersOnceOnSoftwareMixin, microscope.abc.Camera):
    """A virtual camera (``role``: ``"focal"`` or ``"wfs"``): one image per software trigger."""

    def __init__(self, optics: VirtualOptics, role: str, **kwargs) -> None:
        super().__init__(**kwargs)
        self._optics = optics
        self._role = role
        self._pending: list[tuple[float, np.ndarray]] = []
        self._pending_lock = threading.Lock()
        self._acquiring = False
        rows, cols = self._render().shape
        self._sensor_shape = (int(cols), int(rows))  # python-microscope's (width, height)
        self._roi = microscope.ROI(0, 0, int(cols), int(rows))
        self._binning = microscope.Binning(1, 1)
        self._exposure = 0.0

    def _render(self) -> np.ndarray:
        if self._role == "focal":
            return self._optics.focal_image()
        return self._optics.wfs_image()

    def _do_trigger(self) -> None:
        if not self._acquiring:
            return
        if self._role == "focal":
            self._optics.next_frame()
        image = self._render()
        with self._pending_lock:
            self._pending.append((time.perf_counter() + self._optics.latency, image))

    def _fetch_data(self):
        with self._pending_lock:
            if self._pending and time.perf_counter() >= self._pending[0][0]:
                return self._pending.pop(0)[1]
        return None

    def abort(self) -> None:
        self._acquiring = False

    def _do_enable(self) -> bool:
        self._acquiring = True
        return True

    def _do_disable(self) -> None:
        self.abort()

    def _do_shutdown(self) -> None:
        self.abort()

    def set_exposure_time(self, value: float) -> None:
        self._exposure = float(value)

    def get_exposure_time(self) -> float:
        return self._exposure

    def get_cycle_time(self) -> float:
        return 1.0 / self._optics.frame_rate

    def _get_sensor_shape(self):
        return self._sensor_shape

    def _get_binning(self):
        return self._binning

    def _set_binning(self, binning) -> bool:
        return False

    def _get_roi(self):
        return self._roi

    def _set_roi(self, roi) -> bool:
        return False


class VirtualTruth(microscope.abc.Device):
    """Side channel of the virtual bench, for tests and tutorials only (a real bench has
    none): the true Strehl and the numbers a bench config needs."""

    def __init__(self, optics: VirtualOptics, **kwargs) -> None:
        super().__init__(**kwargs)
        self._optics = optics

    def true_strehl(self) -> float:
        """Peak Strehl of the residual wavefront at the current frame and mirror shape."""
        return self._optics.true_strehl()

    def frame(self) -> int:
        return int(self._optics.frame)

    def commands(self) -> np.ndarray:
        """Mirror commands (rad) the cameras see now."""
        return self._optics.commands()

    def applied(self) -> dict:
        """``count`` of the patterns applied so far, ``min`` / ``max`` of their values
        (device units, as sent, before the device's own clip to [0, 1])."""
        with self._optics._lock:
            return {k: float(v) for k, v in self._optics.applied.items()}

    def reset_applied(self) -> None:
        """Start the record of :meth:`applied` afresh."""
        with self._optics._lock:
            self._optics.applied = {"count": 0, "min": np.inf, "max": -np.inf}

    def set_light(self, on: bool) -> None:
        """Switch the source on or off (off: every camera frame is dark, a closed shutter)."""
        self._optics.light = bool(on)

    def references(self) -> dict:
        """``strehl_reference`` / ``sharpness_reference`` of the focal camera, the mirror's
        ``gain`` (device units per rad) and ``offset``, for a bench config."""
        o = self._optics
        s, j2 = diffraction_references(o.farfield.diffraction_limited_psf)
        return {
            "strehl_reference": s,
            "sharpness_reference": j2,
            "pixel_scale": 1.0 / o.farfield.padding,
            "gain": 1.0 / o.rad_per_unit,
            "offset": o.flat,
            "n_commands": o.n_actuators,
        }

    def _do_shutdown(self) -> None:
        pass


def construct_devices(config: str) -> dict:
    """The virtual devices of ``config`` (a VIRTUAL.toml path), by Pyro object id."""
    optics = VirtualOptics(load_virtual(config))
    devices = {
        "mirror": VirtualMirror(optics),
        "camera": VirtualCamera(optics, "focal"),
        "truth": VirtualTruth(optics),
    }
    if optics.wfs_kind != "none":
        devices["wfs"] = VirtualCamera(optics, "wfs")
    return devices


def uris(port: int, wfs: bool = True) -> dict[str, str]:
    """Pyro URIs of the virtual devices on 127.0.0.1:``port``."""
    names = ["mirror", "camera", "truth"] + (["wfs"] if wfs else [])
    return {n: f"PYRO:{n}@{HOST}:{port}" for n in names}


def serve(config: str | Path, port: int | None = None, workdir: str | Path = ".") -> int:
    """Serve the virtual devices with python-microscope's device server on 127.0.0.1 until
    interrupted (SIGINT/SIGTERM). Logs go to ``workdir``. Returns 0."""
    import os

    from microscope import device_server

    config = Path(config).resolve()
    cfg = load_virtual(config)
    port = cfg["virtual"].port if port is None else int(port)
    workdir = Path(workdir).resolve()
    workdir.mkdir(parents=True, exist_ok=True)
    devices = [device_server.device(construct_devices, HOST, port, conf={"config": str(config)})]
    for name, uri in uris(port, cfg["wfs"].kind != "none").items():
        print(f"{name:7s} {uri}", flush=True)
    options = device_server.DeviceServerOptions(
        config_fpath=str(config), logging_level=30, logging_dir=str(workdir)
    )
    os.chdir(workdir)  # the server writes __MAIN__.log in the working directory
    device_server.serve_devices(devices, options)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(serve(sys.argv[1]))
