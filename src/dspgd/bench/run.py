"""Open a bench from its config, run the closed loop, calibrate, flatten.

Order of a run: validate the config, connect every device (bounded timeouts), check the
actuator count and the ROIs against the devices, load units, flat file and calibration: only
then does the first pattern move the mirror. The loop writes each finished iteration to the
run log; any exception, SIGINT or lost device stops it, sends the mirror to flat (when the
mirror still answers) and saves the last good commands (``last_good.npy`` and FITS).
"""

from __future__ import annotations

import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dspgd.bench import methods as bench_methods
from dspgd.bench.calibration import Calibration
from dspgd.bench.devices import MicroscopeCamera, MicroscopeMirror, connect, release
from dspgd.bench.images import (
    FocalMetric,
    ImagePipeline,
    LensletGrid,
    PDIImage,
    ShackHartmannImage,
)
from dspgd.bench.plant import BenchPlant, PDILocal, ShackHartmannLocal
from dspgd.bench.runlog import RunLog, save_fits
from dspgd.bench.safety import CommandUnits, Watchdog, load_vector
from dspgd.errors import ConfigError, DeviceLost
from dspgd.random import BatchRNG, Stream

LOG_NAME = "run.nc"
#: A progress line every this many iterations.
PROGRESS_EVERY = 10


@dataclass
class Bench:
    """An opened bench: the plant, the Pyro clients, the optional truth channel.

    Attributes
    ----------
    plant : BenchPlant
        The bench behind the plant interface.
    clients : list
        The Pyro clients to release on :meth:`close`.
    truth : object or None
        The virtual bench's truth channel (true Strehl), if any.
    """

    plant: BenchPlant
    clients: list = field(default_factory=list)
    truth: object | None = None

    def close(self) -> None:
        """Stop the cameras' receivers and release the Pyro clients."""
        for cam in (self.plant.camera, self.plant.wfs):
            if cam is not None and hasattr(cam, "close"):
                cam.close()
        for c in self.clients:
            release(c)


def _roi_inside(src: str, section: str, roi, shape) -> None:
    if roi is None:
        return
    y0, x0, h, w = roi
    if h < 1 or w < 1 or y0 + h > shape[0] or x0 + w > shape[1]:
        raise ConfigError(
            f"{src}: [{section}] roi = {list(roi)}: outside the {shape[0]} x {shape[1]} sensor "
            f"(need y0 + height <= {shape[0]}, x0 + width <= {shape[1]}, sizes >= 1)"
        )


def _vector(value, n: int, name: str) -> np.ndarray:
    if isinstance(value, str):
        try:
            return load_vector(value, n, name)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
    return np.broadcast_to(np.asarray(value, np.float64), (n,)).copy()


def _background(path: str | None, name: str):
    if path is None:
        return None
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{name}={path!r}: no such file")
    return np.load(p) if p.suffix == ".npy" else np.loadtxt(p)


def open_bench(
    cfg: dict,
    dry_run: bool = False,
    local: str | None = "method",
    calibration: Calibration | None = None,
) -> Bench:
    """Connect and check everything; nothing moves.

    Parameters
    ----------
    cfg : dict
        The checked bench config (:func:`dspgd.bench.config.load_bench`).
    dry_run : bool, default False
        The plant exercises the devices but never sends the controller's commands.
    local : {"method", "raw"} or None, default "method"
        ``"method"``: the local metric of ``[control] method``, from the calibration;
        ``"raw"``: per-channel metrics, for the calibration itself; None: no local metric.
    calibration : Calibration, optional
        A calibration already loaded (default: the config's ``[calibration] file``).

    Returns
    -------
    Bench
        The opened bench.

    Raises
    ------
    ConfigError, DeviceLost
        One line, naming the device or the config key.
    """
    src = cfg["_path"]
    dev = cfg["devices"]
    ct, ft = dev["connect_timeout"], dev["frame_timeout"]
    clients = []
    try:
        mc = connect(dev["mirror"], "mirror", ct, ft)
        clients.append(mc)
        cc = connect(dev["camera"], "camera", ct, ft, data=True)
        clients.append(cc)
        wc = None
        if cfg["wfs"]["kind"] != "none":
            wc = connect(dev["wfs"], "wfs", ct, ft, data=True)
            clients.append(wc)
        truth = None
        if dev["truth"] is not None:
            truth = connect(dev["truth"], "truth", ct, ft)
            clients.append(truth)
        mirror = MicroscopeMirror(mc, f"mirror {dev['mirror']}")
        camera = MicroscopeCamera(cc, f"camera {dev['camera']}", ft)
        wfs = None if wc is None else MicroscopeCamera(wc, f"wfs {dev['wfs']}", ft)
    except DeviceLost:
        for c in clients:
            release(c)
        raise
    try:
        plant = _plant(cfg, src, mirror, camera, wfs, dry_run, local, calibration)
    except Exception:
        for c in clients:
            release(c)
        raise
    return Bench(plant, clients, truth)


def _plant(cfg, src, mirror, camera, wfs, dry_run, local, calibration) -> BenchPlant:
    m = cfg["mirror"]
    if mirror.n_actuators != m["actuators"]:
        raise ConfigError(
            f"{src}: [mirror] actuators = {m['actuators']}: the device {mirror.name} has "
            f"{mirror.n_actuators}"
        )
    _roi_inside(src, "camera", cfg["camera"]["roi"], camera.sensor_shape)
    if wfs is not None:
        _roi_inside(src, "wfs", cfg["wfs"]["roi"], wfs.sensor_shape)
    n = mirror.n_actuators
    try:
        units = CommandUnits(
            n,
            _vector(m["gain"], n, "[mirror] gain"),
            _vector(m["offset"], n, "[mirror] offset"),
            m["range"],
            m["stroke"],
        )
    except ValueError as exc:
        raise ConfigError(f"{src}: {exc}") from None
    c = cfg["camera"]
    metric = FocalMetric(
        c["metric"],
        c["strehl_reference"],
        c["sharpness_reference"],
        c["pixel_scale"],
        c["bucket_radius"],
    )
    cam_pipe = ImagePipeline(
        c["roi"], _background(c["background"], "[camera] background"), c["saturation"]
    )
    w = cfg["wfs"]
    wfs_pipe = ImagePipeline(
        w["roi"], _background(w["background"], "[wfs] background"), w["saturation"]
    )
    adapter, registration = None, None
    kind = bench_methods.local_kind(cfg["control"]["method"]) if local == "method" else None
    if local == "raw" or kind is not None:
        if w["kind"] == "pdi":
            roi_shape = wfs.sensor_shape if w["roi"] is None else tuple(w["roi"][2:])
            if roi_shape[0] != roi_shape[1] or roi_shape[0] % w["channels"]:
                raise ConfigError(
                    f"{src}: [wfs] roi = {w['roi']}: the PDI pupil ROI must be square with a side "
                    f"divisible by channels = {w['channels']} (it is {roi_shape})"
                )
            adapter = PDILocal(PDIImage(roi_shape[0], w["channels"]))
            if local == "method":
                calibration = calibration or Calibration.load(cfg["calibration"]["file"])
                calibration.check(cfg)
                registration = calibration.local_to_command
        else:
            if local == "method":
                calibration = calibration or Calibration.load(cfg["calibration"]["file"])
                calibration.check(cfg)
                g = calibration.grid
                grid = LensletGrid(
                    g["n_lenslets"],
                    g["pixels"],
                    tuple(g["origin"]),
                    tuple(g["pitch"]),
                    np.asarray(g["valid"], bool),
                )
                sh = ShackHartmannImage(grid, w["threshold"])
                adapter = ShackHartmannLocal(sh, kind, calibration.membership)
            else:  # raw: register the lenslet grid on a frame taken now (flat mirror)
                image, _ = wfs_pipe.process(wfs.grab()[0])
                grid = LensletGrid.find(image, w["channels"], w["min_illumination"])
                adapter = ShackHartmannLocal(ShackHartmannImage(grid, w["threshold"]), "sr")
    s = cfg["safety"]
    return BenchPlant(
        mirror,
        camera,
        units,
        metric,
        cam_pipe,
        wfs=wfs,
        wfs_pipeline=wfs_pipe,
        local=adapter,
        local_to_command=registration,
        settle_time=m["settle_time"],
        max_step=m["max_step"],
        watchdog=Watchdog(s["max_bad_frames"], s["saturation_fraction"], s["check_frozen"]),
        dry_run=dry_run,
    )


def calibrate(cfg: dict, out: Path | None = None) -> Calibration:
    """Register the sensor (grid, pokes) and save the calibration to ``[calibration] file``.

    Parameters
    ----------
    cfg : dict
        The checked bench config (:func:`dspgd.bench.config.load_bench`).
    out : pathlib.Path, optional
        Not used: the calibration always goes to ``[calibration] file``.

    Returns
    -------
    Calibration
        The calibration saved.
    """
    from dspgd.bench.calibration import measure

    if cfg["wfs"]["kind"] == "none":
        raise ConfigError(f"{cfg['_path']}: [wfs] kind = 'none': nothing to calibrate")
    bench = open_bench(cfg, local="raw")
    try:
        plant = bench.plant
        plant.flat()
        meta = {
            "devices": {k: v for k, v in cfg["devices"].items() if isinstance(v, str)},
            "roi": cfg["wfs"]["roi"],
            "camera_roi": cfg["camera"]["roi"],
            "channels": cfg["wfs"]["channels"],
            "file": cfg["calibration"]["file"],
        }
        cal = measure(
            plant, plant.local, cfg["calibration"]["poke"], cfg["calibration"]["threshold"], meta
        )
        if cfg["wfs"]["kind"] == "shack-hartmann":
            g = plant.local.sh.grid
            cal.grid = {
                "n_lenslets": g.n_lenslets,
                "pixels": g.pixels,
                "origin": list(g.origin),
                "pitch": list(g.pitch),
                "valid": g.valid,
            }
        cal.save(cfg["calibration"]["file"])
        return cal
    finally:
        bench.close()


def flat(cfg: dict) -> None:
    """Send the mirror to flat.

    Parameters
    ----------
    cfg : dict
        The checked bench config (:func:`dspgd.bench.config.load_bench`).
    """
    bench = open_bench(cfg, local=None)
    try:
        bench.plant.flat()
    finally:
        bench.close()


def save_commands(out: Path, name: str, plant: BenchPlant, u: np.ndarray, header: dict) -> None:
    """Save commands as ``<name>.npy`` and ``<name>.fits`` (with the device pattern).

    Parameters
    ----------
    out : pathlib.Path
        The output folder.
    name : str
        The file stem.
    plant : BenchPlant
        The bench (its units turn the commands into the device pattern).
    u : numpy.ndarray, shape (n_commands,)
        Commands in rad.
    header : dict
        FITS header cards.
    """
    np.save(out / f"{name}.npy", u)
    c, _ = plant.units.clip(u)
    save_fits(out / f"{name}.fits", u, plant.units.to_device(c), header)


def run(
    cfg: dict,
    out: Path,
    method: str | None = None,
    iterations: int | None = None,
    resume: bool = False,
    dry_run: bool = False,
    echo=print,
) -> int:
    """The closed loop.

    Parameters
    ----------
    cfg : dict
        The checked bench config (:func:`dspgd.bench.config.load_bench`).
    out : pathlib.Path
        The output folder (run log, final commands).
    method : str, optional
        Overrides ``[control] method``.
    iterations : int, optional
        Overrides ``[control] iterations``.
    resume : bool, default False
        Continue the run log in ``out``.
    dry_run : bool, default False
        Exercise the devices without sending the controller's commands.
    echo : callable, default print
        Receives the progress lines.

    Returns
    -------
    int
        The exit status: 0 done, 1 fault, 130 interrupted.
    """
    out = Path(out)
    if method is not None:
        cfg["control"]["method"] = method
        kind = bench_methods.needs_wfs(method)
        if kind != "none" and cfg["wfs"]["kind"] != kind:
            raise ConfigError(f"--method {method}: needs [wfs] kind = {kind!r}")
    method = cfg["control"]["method"]
    total = cfg["control"]["iterations"] if iterations is None else int(iterations)
    log_path = out / LOG_NAME
    done, initial = 0, None
    if resume:
        if not log_path.is_file():
            raise ConfigError(f"--resume: no run log {str(log_path)!r} to resume")
        from dspgd.bench.runlog import last_commands

        done, initial = last_commands(log_path)
    elif log_path.exists():
        raise ConfigError(f"{str(log_path)!r} exists: pass --resume to continue it, or use -o")
    import astropy.io.fits  # noqa: F401 - imported now, so an abort never waits on an import

    bench = open_bench(cfg, dry_run=dry_run)
    plant = bench.plant
    controller = bench_methods.build(method, plant, cfg["control"]["gains"])
    out.mkdir(parents=True, exist_ok=True)
    header = {"METHOD": method, "BENCH": cfg["bench"]["name"]}
    log = RunLog(
        log_path,
        plant.n_commands,
        plant.local_size,
        {"method": method, "config": cfg, "dry_run": dry_run},
        resume=resume,
    )
    last_good = initial if initial is not None else np.zeros(plant.n_commands)
    status = 0
    restore = _DeferSigint()
    try:
        rng = BatchRNG(cfg["bench"]["seed"], [done], stream=Stream.CONTROLLER)
        controller.start(plant, rng, initial=initial)
        for i in range(done, total):
            restore.check()
            t0 = time.time()
            info = controller.step(plant)
            u = controller.commands[0]
            truth = None if bench.truth is None else float(bench.truth.true_strehl())
            local = plant.last_local
            log.write(
                i,
                u,
                float(info.metric[0]),
                local,
                t0,
                time.time(),
                info.frames,
                plant.clipped,
                truth,
            )
            last_good = u
            if (i + 1) % PROGRESS_EVERY == 0:
                echo(
                    f"iteration {i + 1}/{total}: metric {float(info.metric[0]):.4g}"
                    + ("" if truth is None else f", true Strehl {truth:.3f}"),
                    flush=True,
                )
        restore.check()
        if not dry_run:
            plant.apply(last_good)  # leave the correction on the mirror
        stats = plant.statistics()
        echo(
            f"dspgd bench run: {method}, {total - done} iterations, "
            f"{stats.get('rate', float('nan')):.0f} frames/s, latency median "
            f"{1e3 * stats.get('latency_median', float('nan')):.2f} ms, {plant.clipped} clipped"
            + ("" if bench.truth is None else f", true Strehl {bench.truth.true_strehl():.3f}")
        )
    except KeyboardInterrupt:
        _abort(plant, "interrupted (SIGINT)", echo, out)
        status = 130
    except DeviceLost as exc:
        status = _abort(plant, str(exc), echo, out, lost=exc.device)
    except Exception as exc:  # noqa: BLE001 - any fault: flat and stop
        status = _abort(plant, f"{type(exc).__name__}: {exc}", echo, out)
    finally:
        restore()
        log.close()
        save_commands(out, "last_good" if status else "final", plant, last_good, header)
        bench.close()
    return status


class _DeferSigint:
    """SIGINT sets a flag that :meth:`check` turns into ``KeyboardInterrupt`` between iterations.

    A ``KeyboardInterrupt`` raised inside a Pyro call would leave that proxy with an unread
    reply (the flat command then fails on a sequence error) and could cut a log record or the
    last good commands apart. An iteration takes milliseconds (a silent device at most
    ``frame_timeout``), so the loop still stops at once. A second SIGINT interrupts at once.
    Calling the object restores the previous handler."""

    def __init__(self) -> None:
        self.flag = False
        self.installed = threading.current_thread() is threading.main_thread()
        if self.installed:
            self.previous = signal.signal(signal.SIGINT, self._handle)
            if self.previous is None:  # set outside Python: Ctrl-C as usual afterwards
                self.previous = signal.default_int_handler

    def _handle(self, signum, frame) -> None:
        self.flag = True
        signal.signal(signal.SIGINT, self.previous)

    def check(self) -> None:
        if self.flag:
            raise KeyboardInterrupt

    def __call__(self) -> None:
        if self.installed:
            signal.signal(signal.SIGINT, self.previous)
            self.installed = False


def _abort(plant: BenchPlant, why: str, echo, out: Path, lost: str | None = None) -> int:
    """Mirror to flat (unless the mirror itself is lost); one line; status 1."""
    flat = "mirror left as it was (lost)" if lost and lost.startswith("mirror") else "mirror flat"
    if not flat.endswith("(lost)"):
        try:
            plant.flat()
        except Exception:  # noqa: BLE001
            flat = "mirror did not answer the flat command"
    echo(
        f"dspgd bench run: stopped: {why}; {flat}; last good commands in {out}/last_good.npy",
        flush=True,
    )
    return 1
