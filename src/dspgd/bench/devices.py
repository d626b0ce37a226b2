"""Device adapters: what a :class:`~dspgd.bench.plant.BenchPlant` needs from its devices.

A mirror has ``name``, ``n_actuators`` and ``apply(pattern)`` (device units, shape
``(n_actuators,)``); a camera has ``name`` and ``grab() -> (image, timestamp)`` (one new frame
per call, the timestamp in seconds of ``time.time()``). Three ways to get them:

* :class:`MicroscopeMirror` / :class:`MicroscopeCamera` wrap a python-microscope
  ``microscope.abc.DeformableMirror`` / ``microscope.abc.Camera``, either a local object or a
  ``microscope.clients.Client`` connected by Pyro URI (:func:`connect`). This reaches every
  mirror and camera python-microscope supports (ALPAO, BMC, Mirao, ...): no vendor code here.
* :class:`CallableMirror` / :class:`CallableCamera` wrap two plain callables
  ``apply(commands)`` and ``grab() -> image`` for anything else.

Frames from a python-microscope camera: the camera pushes each frame to a data client
(``set_client`` / ``receiveData``). :class:`MicroscopeCamera` registers a receiver (a
``microscope.clients.DataClient`` served by a loopback Pyro daemon for a remote camera, a
local queue for a local one), software-triggers, and waits for that trigger's frame with a
timeout, counting triggers so that a frame that arrives late for an earlier trigger is
discarded, never taken for the current one (frames arrive in trigger order). The pull call
A frame later than :data:`PING_AFTER` triggers one cheap call to the camera, so a server
that died after the trigger is reported at once instead of after the timeout.
``Camera.grab_next_data()`` is not used: in python-microscope 0.7 it acquires its condition
lock and never releases it, so the first Pyro worker thread that calls it keeps the lock and a
second client connection (another thread) blocks forever (found on the virtual bench: a second
``dspgd bench run`` against the same server hung on its first frame).

Transport errors (``Pyro4.errors.CommunicationError``: closed connection, refused, timeout) are
turned into :class:`~dspgd.errors.DeviceLost` naming the device; a camera lost that way is not
called again (closing it does not wait on the transport a second time). A device of the wrong
kind (a mirror URI that names a camera) is refused on connect with one line
(:class:`~dspgd.errors.ConfigError`).
"""

from __future__ import annotations

import queue
import time
from collections.abc import Callable

import numpy as np

from dspgd.errors import ConfigError, DeviceLost


def _transport_errors() -> tuple[type[BaseException], ...]:
    try:
        import Pyro4.errors
    except ImportError:  # pragma: no cover - the bench extra is not installed
        return (ConnectionError, TimeoutError)
    return (Pyro4.errors.CommunicationError, ConnectionError, TimeoutError, OSError)


#: What each role needs of its device (python-microscope's names).
NEEDS = {
    "mirror": ("apply_pattern", "n_actuators"),
    "camera": ("trigger", "set_client", "get_sensor_shape", "get_roi", "get_binning"),
}


def _kind_of(device) -> str:
    if all(hasattr(device, a) for a in NEEDS["mirror"]):
        return "a deformable mirror"
    if all(hasattr(device, a) for a in NEEDS["camera"]):
        return "a camera"
    return "neither a deformable mirror nor a camera"


def check_kind(device, role: str, name: str) -> None:
    """Refuse a device that lacks what ``role`` needs (one line).

    Parameters
    ----------
    device : object
        A python-microscope device or a client of one.
    role : {"mirror", "camera"}
        What it must be.
    name : str
        Its role and address, for the message.

    Raises
    ------
    ConfigError
        Naming the device, what it is and what was expected.
    """
    missing = [a for a in NEEDS[role] if not hasattr(device, a)]
    if missing:
        want = "a deformable mirror" if role == "mirror" else "a camera"
        raise ConfigError(
            f"{name}: is {_kind_of(device)}, not {want} (no {', '.join(missing)}): check the URI"
        )


class CallableMirror:
    """A mirror from a callable ``apply(pattern)`` (device units, ``(n_actuators,)``).

    Parameters
    ----------
    apply : callable
        ``apply(pattern)``, the pattern a float64 ``(n_actuators,)`` array in device units.
    n_actuators : int
        Actuators.
    name : str, default "mirror"
        Role used in error messages.
    """

    def __init__(self, apply: Callable[[np.ndarray], None], n_actuators: int, name: str = "mirror"):
        self._apply = apply
        self.n_actuators = int(n_actuators)
        self.name = str(name)

    def apply(self, pattern: np.ndarray) -> None:
        """Send a pattern to the mirror.

        Parameters
        ----------
        pattern : numpy.ndarray, shape (n_actuators,)
            Device units.
        """
        self._apply(np.asarray(pattern, dtype=np.float64))


class CallableCamera:
    """A camera from a callable ``grab() -> image`` or ``grab() -> (image, timestamp)``.

    Without a timestamp the frame is stamped with ``time.time()`` when ``grab`` returns.

    Parameters
    ----------
    grab : callable
        ``grab() -> image`` or ``grab() -> (image, timestamp)`` (one new frame per call).
    name : str, default "camera"
        Role used in error messages.
    """

    def __init__(self, grab: Callable[[], object], name: str = "camera"):
        self._grab = grab
        self.name = str(name)

    def grab(self) -> tuple[np.ndarray, float]:
        """One new frame.

        Returns
        -------
        image : numpy.ndarray
            The frame.
        timestamp : float
            Its time stamp in s (``time.time()`` scale).
        """
        out = self._grab()
        if isinstance(out, tuple):
            return np.asarray(out[0]), float(out[1])
        return np.asarray(out), time.time()


class MicroscopeMirror:
    """A python-microscope deformable mirror (local object or Pyro client).

    Parameters
    ----------
    device : microscope.abc.DeformableMirror or microscope.clients.Client
        ``microscope.abc.DeformableMirror`` or a ``microscope.clients.Client`` of one.
    name : str, default "mirror"
        Role and address used in error messages.
    """

    def __init__(self, device, name: str = "mirror") -> None:
        self.device = device
        self.name = str(name)
        errors = _transport_errors()
        try:
            check_kind(device, "mirror", self.name)
            self.n_actuators = int(device.n_actuators)
            _software_trigger(device)
            device.enable()
        except errors as exc:
            raise DeviceLost(self.name, exc) from exc
        self._errors = errors

    def apply(self, pattern: np.ndarray) -> None:
        """Send a pattern to the mirror (``apply_pattern``).

        Parameters
        ----------
        pattern : numpy.ndarray, shape (n_actuators,)
            Device units.

        Raises
        ------
        DeviceLost
            When the device does not answer.
        """
        try:
            self.device.apply_pattern(np.asarray(pattern, dtype=np.float64))
        except self._errors as exc:
            raise DeviceLost(self.name, exc) from exc


#: Seconds a frame may be late before the camera is asked whether it is still there.
PING_AFTER = 0.1


class _LocalReceiver:
    """The data client of a local camera object: frames into a queue."""

    def __init__(self) -> None:
        self._buffer: queue.Queue = queue.Queue()

    def receiveData(self, data, timestamp, *args) -> None:  # noqa: N802 - microscope's name
        self._buffer.put((data, timestamp))


class MicroscopeCamera:
    """A python-microscope camera (local object or :func:`connect` client); one frame
    per software trigger, pushed to a receiver (see the module docstring).

    Parameters
    ----------
    device : microscope.abc.Camera or microscope.clients.DataClient
        ``microscope.abc.Camera`` or the ``DataClient`` of :func:`connect` (``data=True``).
    name : str, default "camera"
        Role and address used in error messages.
    timeout : float, default 5.0
        Seconds to wait for a frame after its trigger.

    Attributes
    ----------
    frame_shape : tuple of (int, int)
        ``(rows, columns)`` of the frames the camera sends: its python-microscope ROI over its
        binning (``get_sensor_shape`` is ``(width, height)``, before the ROI).
    frame_time : float
        Seconds per frame, the longer of the exposure and the cycle time the camera reports
        (0 when it reports neither).
    lost : bool
        True once the camera stopped answering; it is then not called again.

    Raises
    ------
    ConfigError
        When ``device`` is not a camera.
    DeviceLost
        When it does not answer.
    """

    def __init__(self, device, name: str = "camera", timeout: float = 5.0) -> None:
        self.device = device
        self.name = str(name)
        self.timeout = float(timeout)
        self._outstanding = 0
        #: True once the device stopped answering: it is not called again.
        self.lost = False
        errors = _transport_errors()
        try:
            check_kind(device, "camera", self.name)
            _software_trigger(device)
            if hasattr(device, "_buffer"):  # a DataClient: enable() registers it as client
                self._buffer = device._buffer
                device.enable()
            else:
                receiver = _LocalReceiver()
                self._buffer = receiver._buffer
                device.set_client(receiver)
                device.enable()
            self.sensor_shape = tuple(int(v) for v in device.get_sensor_shape())
            roi, binning = device.get_roi(), device.get_binning()
            #: ``(rows, columns)`` of the frames the camera sends (its ROI over its binning).
            self.frame_shape = (int(roi[3]) // int(binning[1]), int(roi[2]) // int(binning[0]))
            #: Seconds per frame: the longer of the exposure and the cycle time (0: unknown).
            exposure = _seconds(device, "get_exposure_time", errors)
            self.frame_time = max(exposure, _seconds(device, "get_cycle_time", errors))
        except errors as exc:
            raise DeviceLost(self.name, exc) from exc
        self._errors = errors

    def _lost(self, cause) -> DeviceLost:
        self.lost = True
        return DeviceLost(self.name, cause)

    def grab(self) -> tuple[np.ndarray, float]:
        """Software-trigger the camera and wait for that trigger's frame.

        Returns
        -------
        image : numpy.ndarray
            The frame.
        timestamp : float
            The camera's time stamp in s.

        Raises
        ------
        DeviceLost
            When no frame comes within ``timeout`` or the device does not answer.
        """
        try:
            self.device.trigger()
        except self._errors as exc:
            raise self._lost(exc) from exc
        self._outstanding += 1
        deadline = time.monotonic() + self.timeout
        while True:
            left = deadline - time.monotonic()
            try:
                data, timestamp = self._buffer.get(timeout=min(max(left, 0.0), PING_AFTER))
            except queue.Empty:
                if time.monotonic() >= deadline:
                    raise self._lost(f"no frame within {self.timeout:g} s") from None
                self._ping()  # a late frame: is the device still there?
                continue
            self._outstanding -= 1
            if isinstance(data, Exception):
                raise self._lost(data)
            if self._outstanding == 0:
                return np.asarray(data), float(timestamp)

    def _ping(self) -> None:
        """One cheap call to the device; a dead server raises :class:`DeviceLost` at once."""
        try:
            self.device.get_is_enabled()
        except self._errors as exc:
            raise self._lost(exc) from exc

    def close(self) -> None:
        """Stop sending frames to this receiver (no call to a camera that was lost)."""
        if self.lost:
            return
        try:
            self.device.set_client(None)
        except Exception:  # noqa: BLE001 - the device may be gone
            pass


def _seconds(device, method: str, errors: tuple) -> float:
    """A time the camera reports (s); 0 when it reports none (transport errors propagate)."""
    try:
        value = getattr(device, method)()
    except errors:
        raise
    except Exception:  # noqa: BLE001 - a camera that does not report it: unknown
        return 0.0
    return float(value) if isinstance(value, int | float) and value > 0 else 0.0


def _software_trigger(device) -> None:
    import microscope

    if device.trigger_type is not microscope.TriggerType.SOFTWARE:
        device.set_trigger(microscope.TriggerType.SOFTWARE, microscope.TriggerMode.ONCE)


def connect(
    uri: str,
    role: str,
    connect_timeout: float = 2.0,
    frame_timeout: float = 5.0,
    data: bool = False,
):
    """A ``microscope.clients.Client`` for the device at ``uri``.

    Connecting waits at most ``connect_timeout`` seconds; every later call at most
    ``frame_timeout``.

    Parameters
    ----------
    uri : str
        Pyro URI of the device (``PYRO:name@host:port``).
    role : str
        ``"mirror"``, ``"camera"``, ..., for the messages.
    connect_timeout : float, default 2.0
        Seconds to connect.
    frame_timeout : float, default 5.0
        Seconds for every later call.
    data : bool, default False
        A ``DataClient`` (for a camera: its frames come back to a Pyro daemon on 127.0.0.1
        for a loopback URI).

    Returns
    -------
    microscope.clients.Client or microscope.clients.DataClient
        The client.

    Raises
    ------
    DeviceLost
        Naming ``role`` and ``uri`` when the device does not answer.
    """
    import microscope.clients
    import Pyro4

    name = f"{role} {uri}"
    saved = Pyro4.config.COMMTIMEOUT
    Pyro4.config.COMMTIMEOUT = float(connect_timeout)
    try:
        cls = microscope.clients.DataClient if data else microscope.clients.Client
        client = cls(uri)
    except (Pyro4.errors.PyroError, OSError) as exc:
        raise DeviceLost(name, exc) from exc
    finally:
        Pyro4.config.COMMTIMEOUT = saved
    client._proxy._pyroTimeout = float(frame_timeout)
    return client


def release(client: object) -> None:
    """Close the Pyro connection of a client made by :func:`connect` (no-op otherwise).

    Parameters
    ----------
    client : microscope.clients.Client
        The client (anything else is ignored).
    """
    proxy = getattr(client, "_proxy", None)
    if proxy is not None:
        try:
            proxy._pyroRelease()
        except Exception:  # noqa: BLE001 - closing a dead connection must not raise
            pass
