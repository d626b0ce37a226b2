"""Open a bench from its config, run the closed loop, calibrate, flatten.

Order of a run: validate the config (units included: :func:`dspgd.bench.config.check_motion`),
connect every device (bounded timeouts) and check its kind, check the actuator count, the
cameras' exposure against ``frame_timeout``, the ROIs and the backgrounds against the frames
the cameras send, load the calibration: only then does the first pattern move the mirror. The
loop writes each finished iteration to the run log; any exception, SIGINT, lost device or
non-finite metric stops it, sends the mirror to flat (when the mirror still answers) and saves
the last good commands (``last_good.npy`` and FITS). A dry run saves no commands.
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
from dspgd.bench.config import BenchConfig, check_motion, units
from dspgd.bench.devices import MicroscopeCamera, MicroscopeMirror, connect, release
from dspgd.bench.images import (
    FocalMetric,
    ImagePipeline,
    LensletGrid,
    PDIImage,
    ShackHartmannImage,
)
from dspgd.bench.plant import BenchPlant, PDILocal, ShackHartmannLocal
from dspgd.bench.runlog import LastRecord, RunLog, last_commands, save_fits
from dspgd.bench.safety import Watchdog
from dspgd.errors import ConfigError, DeviceLost, SafetyError
from dspgd.files import write_with
from dspgd.random import BatchRNG, Stream

LOG_NAME = "run.nc"
#: A progress line every this many iterations.
PROGRESS_EVERY = 10
#: ``frame_timeout`` must be at least this many times a camera's frame time.
FRAME_TIMEOUT_MARGIN = 2.0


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
        """Stop the cameras' receivers (not those lost) and release the Pyro clients."""
        for cam in (self.plant.camera, self.plant.wfs):
            if cam is not None and hasattr(cam, "close"):
                cam.close()
        for c in self.clients:
            release(c)


def _check_camera(cfg: BenchConfig, section: str, camera: MicroscopeCamera) -> None:
    """The ROI inside the frame, the frame time against ``frame_timeout``."""
    src, rows, cols = cfg.path, *camera.frame_shape
    roi = getattr(cfg, section).roi
    if roi is not None:
        y0, x0, h, w = roi
        if h < 1 or w < 1 or y0 + h > rows or x0 + w > cols:
            raise ConfigError(
                f"{src}: [{section}] roi = {list(roi)}: outside the {rows} x {cols} frame of "
                f"{camera.name} (need y0 + height <= {rows}, x0 + width <= {cols}, sizes >= 1)"
            )
    ft, need = cfg.devices.frame_timeout, FRAME_TIMEOUT_MARGIN * camera.frame_time
    if ft < need:
        raise ConfigError(
            f"{src}: [devices] frame_timeout = {ft!r}: {camera.name} takes "
            f"{camera.frame_time:g} s per frame (exposure or cycle time): need frame_timeout "
            f">= {need:g} s ({FRAME_TIMEOUT_MARGIN:g} frame times), or a shorter exposure"
        )


def _background(cfg: BenchConfig, section: str, camera: MicroscopeCamera | None):
    """The dark frame of ``[section] background``, of the frame's shape or the ROI's."""
    s = getattr(cfg, section)
    if s.background is None or camera is None:
        return None
    key = f"{cfg.path}: [{section}] background = {s.background!r}"
    p = Path(s.background)
    try:
        bg = np.load(p) if p.suffix == ".npy" else np.loadtxt(p)
    except Exception as exc:  # noqa: BLE001 - any reader failure is one line
        raise ConfigError(f"{key}: cannot read it ({exc})") from None
    shapes = [tuple(camera.frame_shape)] + ([] if s.roi is None else [tuple(s.roi[2:])])
    if bg.shape not in shapes or not np.all(np.isfinite(bg)):
        allowed = " or ".join(f"{r} x {c}" for r, c in shapes)
        raise ConfigError(
            f"{key}: a {' x '.join(map(str, bg.shape))} array: need {allowed} finite values "
            f"(the frame of {camera.name}{'' if s.roi is None else ' or the ROI'})"
        )
    return bg


def _connect(cfg: BenchConfig) -> tuple[list, MicroscopeMirror, MicroscopeCamera, object, object]:
    dev, clients = cfg.devices, []
    ct, ft = dev.connect_timeout, dev.frame_timeout
    try:
        clients.append(connect(dev.mirror, "mirror", ct, ft))
        mirror = MicroscopeMirror(clients[-1], f"mirror {dev.mirror}")
        clients.append(connect(dev.camera, "camera", ct, ft, data=True))
        camera = MicroscopeCamera(clients[-1], f"camera {dev.camera}", ft)
        wfs = truth = None
        if cfg.wfs.kind != "none":
            clients.append(connect(dev.wfs, "wfs", ct, ft, data=True))
            wfs = MicroscopeCamera(clients[-1], f"wfs {dev.wfs}", ft)
        if dev.truth is not None:
            truth = connect(dev.truth, "truth", ct, ft)
            clients.append(truth)
    except Exception:
        for c in clients:
            release(c)
        raise
    return clients, mirror, camera, wfs, truth


def open_bench(
    cfg: BenchConfig,
    dry_run: bool = False,
    local: str | None = "method",
    calibration: Calibration | None = None,
) -> Bench:
    """Connect and check everything; nothing moves.

    Parameters
    ----------
    cfg : BenchConfig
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
    clients, mirror, camera, wfs, truth = _connect(cfg)
    try:
        plant = _plant(cfg, mirror, camera, wfs, dry_run, local, calibration)
    except Exception:
        for c in clients:
            release(c)
        raise
    return Bench(plant, clients, truth)


def _calibration(cfg: BenchConfig, calibration: Calibration | None) -> Calibration:
    calibration = calibration or Calibration.load(cfg.calibration.file)
    calibration.check(cfg)
    return calibration


def _local(cfg: BenchConfig, wfs, wfs_pipe: ImagePipeline, local, calibration):
    """The local-metric adapter and the registration (None, None without one)."""
    w = cfg.wfs
    kind = bench_methods.local_kind(cfg.control.method) if local == "method" else None
    if local != "raw" and kind is None:
        return None, None
    if w.kind == "pdi":
        side = wfs.frame_shape if w.roi is None else tuple(w.roi[2:])
        if side[0] != side[1] or side[0] % w.channels:
            raise ConfigError(
                f"{cfg.path}: [wfs] roi = {w.roi}: the PDI pupil ROI must be square with a side "
                f"divisible by channels = {w.channels} (it is {side})"
            )
        adapter = PDILocal(PDIImage(side[0], w.channels))
        if local == "raw":
            return adapter, None
        return adapter, _calibration(cfg, calibration).local_to_command
    if local == "raw":  # register the lenslet grid on a frame taken now (flat mirror)
        image, _ = wfs_pipe.process(wfs.grab()[0])
        grid = LensletGrid.find(image, w.channels, w.min_illumination)
        return ShackHartmannLocal(ShackHartmannImage(grid, w.threshold), "sr"), None
    cal = _calibration(cfg, calibration)
    g = cal.grid
    grid = LensletGrid(
        g["n_lenslets"], g["pixels"], tuple(g["origin"]), tuple(g["pitch"]),
        np.asarray(g["valid"], bool),
    )  # fmt: skip
    sh = ShackHartmannImage(grid, w.threshold)
    return ShackHartmannLocal(sh, kind, cal.membership), None


def _plant(cfg: BenchConfig, mirror, camera, wfs, dry_run, local, calibration) -> BenchPlant:
    m, c, w, s = cfg.mirror, cfg.camera, cfg.wfs, cfg.safety
    if mirror.n_actuators != m.n_commands:
        raise ConfigError(
            f"{cfg.path}: [mirror] n_commands = {m.n_commands}: the device {mirror.name} has "
            f"{mirror.n_actuators}"
        )
    _check_camera(cfg, "camera", camera)
    if wfs is not None:
        _check_camera(cfg, "wfs", wfs)
    metric = FocalMetric(
        c.metric, c.strehl_reference, c.sharpness_reference, c.pixel_scale, c.bucket_radius
    )
    cam_pipe = ImagePipeline(c.roi, _background(cfg, "camera", camera), c.saturation)
    wfs_pipe = ImagePipeline(w.roi, _background(cfg, "wfs", wfs), w.saturation)
    adapter, registration = _local(cfg, wfs, wfs_pipe, local, calibration)
    return BenchPlant(
        mirror,
        camera,
        units(cfg, mirror.n_actuators),
        metric,
        cam_pipe,
        wfs=wfs,
        wfs_pipeline=wfs_pipe,
        local=adapter,
        local_to_command=registration,
        settle_time=m.settle_time,
        max_step=m.max_step,
        watchdog=Watchdog(s.max_bad_frames, s.saturation_fraction, s.check_frozen),
        dry_run=dry_run,
    )


#: The signals that stop a bench run at the end of the iteration in flight, mirror flat
#: (Ctrl-C; a ``kill``, a batch system's time limit or a service stop; a closed terminal).
STOP_SIGNALS = ("SIGINT", "SIGTERM", "SIGHUP")


def calibrate(cfg: BenchConfig) -> Calibration:
    """Register the sensor (grid, pokes) and save the calibration to ``[calibration] file``.

    Parameters
    ----------
    cfg : BenchConfig
        The checked bench config (:func:`dspgd.bench.config.load_bench`).

    Returns
    -------
    Calibration
        The calibration saved.
    """
    from dspgd.bench.calibration import measure

    if cfg.wfs.kind == "none":
        raise ConfigError(f"{cfg.path}: [wfs] kind = 'none': nothing to calibrate")
    check_motion(cfg, ("[calibration] poke", cfg.calibration.poke))
    bench = open_bench(cfg, local="raw")
    stop = _SignalsInterrupt()
    try:
        plant = bench.plant
        plant.flat()
        meta = {
            "devices": {k: getattr(cfg.devices, k) for k in ("mirror", "camera", "wfs", "truth")},
            "roi": None if cfg.wfs.roi is None else list(cfg.wfs.roi),
            "camera_roi": None if cfg.camera.roi is None else list(cfg.camera.roi),
            "channels": cfg.wfs.channels,
            "file": cfg.calibration.file,
        }
        c = cfg.calibration
        cal = measure(plant, plant.local, c.poke, c.threshold, meta)
        if cfg.wfs.kind == "shack-hartmann":
            g = plant.local.sh.grid
            cal.grid = {
                "n_lenslets": g.n_lenslets,
                "pixels": g.pixels,
                "origin": list(g.origin),
                "pitch": list(g.pitch),
                "valid": g.valid,
            }
        cal.save(c.file)
        return cal
    except BaseException:  # any fault or stop signal during the pokes: flat, then raise
        try:
            bench.plant.flat()
        except Exception:  # noqa: BLE001 - a lost mirror; the first error is the one to show
            pass
        raise
    finally:
        stop()
        bench.close()


class _SignalsInterrupt:
    """SIGTERM and SIGHUP raise ``KeyboardInterrupt`` at once, as SIGINT does, so that a
    calibration stopped by either leaves the mirror flat (Python's default for them ends the
    process with the mirror at the last poke). Calling the object restores the handlers."""

    def __init__(self) -> None:
        self.previous = _install(STOP_SIGNALS[1:], signal.default_int_handler)

    def __call__(self) -> None:
        _restore(self.previous)
        self.previous = {}


def _install(names, handler) -> dict:
    """``handler`` for the signals ``names`` that exist here (no SIGHUP on Windows), from the
    main thread only (elsewhere nothing); returns the previous handlers, by signal."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    sigs = [getattr(signal, n) for n in names if hasattr(signal, n)]
    return {sig: signal.signal(sig, handler) for sig in sigs}


def _restore(previous: dict) -> None:
    """Put back the handlers :func:`_install` replaced (one set outside Python, None: the
    usual behaviour, Ctrl-C's ``KeyboardInterrupt`` for SIGINT, the default for the others)."""
    for sig, handler in previous.items():
        if handler is None:
            handler = signal.default_int_handler if sig == signal.SIGINT else signal.SIG_DFL
        signal.signal(sig, handler)


def flat(cfg: BenchConfig) -> None:
    """Send the mirror to flat.

    Parameters
    ----------
    cfg : BenchConfig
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

    def save(tmp: Path) -> None:
        with open(tmp, "wb") as f:  # a file object: np.save adds .npy to a bare path
            np.save(f, u)

    write_with(out / f"{name}.npy", save, root=out)
    c, _ = plant.units.clip(u)
    save_fits(out / f"{name}.fits", u, plant.units.to_device(c), header)


def _resume_state(out: Path, resume: bool) -> LastRecord:
    """Where the run starts: the log's last record with ``--resume``, else nothing."""
    log_path = out / LOG_NAME
    if not resume:
        if log_path.exists():
            raise ConfigError(f"{str(log_path)!r} exists: pass --resume to continue it, or use -o")
        return LastRecord(0, None, 0)
    if not log_path.is_file():
        raise ConfigError(f"--resume: no run log {str(log_path)!r} to resume")
    last = last_commands(log_path)
    if last.commands is not None and not np.all(np.isfinite(last.commands)):
        raise ConfigError(
            f"--resume: the last commands of {str(log_path)!r} are not finite: start a new "
            "run (-o) from flat"
        )
    return last


def run(
    cfg: BenchConfig,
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
    cfg : BenchConfig
        The checked bench config (:func:`dspgd.bench.config.load_bench`).
    out : pathlib.Path
        The output folder (run log, final commands).
    method : str, optional
        Overrides ``[control] method``.
    iterations : int, optional
        Overrides ``[control] iterations``.
    resume : bool, default False
        Continue the run log in ``out`` (commands and clipped count).
    dry_run : bool, default False
        Exercise the devices without sending the controller's commands (no commands saved).
    echo : callable, default print
        Receives the progress lines.

    Returns
    -------
    int
        The exit status: 0 done, 1 fault, 130 interrupted.

    Raises
    ------
    ConfigError, DeviceLost
        One line, before anything moves.
    """
    out = Path(out)
    cfg = cfg if method is None else cfg.with_method(method)
    method = cfg.control.method
    total = cfg.control.iterations if iterations is None else int(iterations)
    start = _resume_state(out, resume)
    check_motion(cfg)
    import astropy.io.fits  # noqa: F401 - imported now, so an abort never waits on an import

    bench = open_bench(cfg, dry_run=dry_run)
    plant = bench.plant
    try:
        controller = bench_methods.build(method, plant, cfg.control.gains)
        out.mkdir(parents=True, exist_ok=True)
        attrs = {"method": method, "config": cfg.as_dict(), "dry_run": dry_run}
        log = RunLog(out / LOG_NAME, plant.n_commands, plant.local_size, attrs, resume=resume)
        plant.clipped = start.clipped  # counted over the whole log
        loop = _Loop(bench, controller, log, echo, cfg.bench.seed, method)
        last_good = start.commands if start.commands is not None else np.zeros(plant.n_commands)
        status, last_good = loop.run(start.iterations, total, start.commands, last_good, out)
        if not dry_run:  # a dry run sent none of the controller's commands: none are saved
            header = {"METHOD": method, "BENCH": cfg.bench.name}
            save_commands(out, "last_good" if status else "final", plant, last_good, header)
    finally:
        bench.close()
    return status


@dataclass
class _Loop:
    """The iterations of one run, with abort to flat on any fault."""

    bench: Bench
    controller: object
    log: RunLog
    echo: object
    seed: int
    method: str

    def run(self, done: int, total: int, initial, last_good, out: Path) -> tuple[int, np.ndarray]:
        """Iterations ``done .. total - 1``; returns the exit status and the last good
        commands (finite, logged)."""
        plant, status = self.bench.plant, 0
        restore = _DeferSignals()
        try:
            rng = BatchRNG(self.seed, [done], stream=Stream.CONTROLLER)
            self.controller.start(plant, rng, initial=initial)
            for i in range(done, total):
                restore.check()
                last_good = self.iteration(i, total)
            restore.check()
            if not plant.dry_run:
                plant.apply(last_good)  # leave the correction on the mirror
            self.summary(total - done)
        except KeyboardInterrupt:
            _abort(plant, f"interrupted ({restore.name})", self.echo, out)
            status = restore.status
        except DeviceLost as exc:
            status = _abort(plant, str(exc), self.echo, out, lost=exc.device)
        except Exception as exc:  # noqa: BLE001 - any fault: flat and stop
            status = _abort(plant, f"{type(exc).__name__}: {exc}", self.echo, out)
        finally:
            restore()
            self.log.close()
        return status, last_good

    def iteration(self, i: int, total: int) -> np.ndarray:
        """One controller iteration, logged; returns its commands."""
        plant, truth = self.bench.plant, self.bench.truth
        t0 = time.time()
        info = self.controller.step(plant)
        u = np.array(self.controller.commands[0], np.float64)
        metric = float(info.metric[0])
        if not (np.isfinite(metric) and np.all(np.isfinite(u))):
            raise SafetyError(f"iteration {i}: metric {metric}, commands not finite: not logged")
        strehl = None if truth is None else float(truth.true_strehl())
        log_args = (u, metric, plant.last_local, t0, time.time(), info.frames, plant.clipped)
        self.log.write(i, *log_args, strehl)
        if (i + 1) % PROGRESS_EVERY == 0:
            self.echo(
                f"iteration {i + 1}/{total}: metric {metric:.4g}"
                + ("" if strehl is None else f", true Strehl {strehl:.3f}"),
                flush=True,
            )
        return u

    def summary(self, iterations: int) -> None:
        """The last line of a run that finished."""
        plant, truth = self.bench.plant, self.bench.truth
        stats = plant.statistics()
        self.echo(
            f"dspgd bench run: {self.method}, {iterations} iterations, "
            f"{stats.get('rate', float('nan')):.0f} frames/s, latency median "
            f"{1e3 * stats.get('latency_median', float('nan')):.2f} ms, "
            f"{plant.clipped} clipped"
            + ("" if truth is None else f", true Strehl {truth.true_strehl():.3f}")
        )


class _DeferSignals:
    """A stop signal (:data:`STOP_SIGNALS`) sets a flag that :meth:`check` turns into
    ``KeyboardInterrupt`` between iterations.

    A ``KeyboardInterrupt`` raised inside a Pyro call would leave that proxy with an unread
    reply (the flat command then fails on a sequence error) and could cut a log record or the
    last good commands apart; a SIGTERM or SIGHUP left to Python's default would end the
    process with the mirror where it was. An iteration takes milliseconds (a silent device
    at most ``frame_timeout``), so the loop still stops at once. A second stop signal
    interrupts at once. Calling the object restores the previous handlers."""

    def __init__(self) -> None:
        self.caught: signal.Signals | None = None
        self.previous = _install(STOP_SIGNALS, self._handle)

    def _handle(self, signum, frame) -> None:
        if self.caught is not None:  # the second one: at once
            raise KeyboardInterrupt
        self.caught = signal.Signals(signum)

    def check(self) -> None:
        if self.caught is not None:
            raise KeyboardInterrupt

    @property
    def status(self) -> int:
        """int: the exit status of the stop, ``128 + signal`` (130 for SIGINT)."""
        return 128 + int(self.caught if self.caught is not None else signal.SIGINT)

    @property
    def name(self) -> str:
        """str: the stop signal's name (``SIGINT`` for a ``KeyboardInterrupt`` raised
        otherwise)."""
        return "SIGINT" if self.caught is None else self.caught.name

    def __call__(self) -> None:
        _restore(self.previous)
        self.previous = {}


def _abort(plant: BenchPlant, why: str, echo, out: Path, lost: str | None = None) -> int:
    """Mirror to flat (unless the mirror itself is lost); one line; status 1."""
    flat = "mirror left as it was (lost)" if lost and lost.startswith("mirror") else "mirror flat"
    if not flat.endswith("(lost)"):
        try:
            plant.flat()
        except Exception:  # noqa: BLE001
            flat = "mirror did not answer the flat command"
    saved = (
        "no commands saved (dry run)"
        if plant.dry_run
        else f"last good commands in {out}/last_good.npy"
    )
    echo(f"dspgd bench run: stopped: {why}; {flat}; {saved}", flush=True)
    return 1
