"""Replay devices: a mirror and cameras that answer at once with stored frames.

For timing the software alone (the controller, the frame bookkeeping, the safety checks and
the metrics), without the optics of the virtual bench or the exposure of a real camera:

* :class:`ReplayFrames` -- a stack of stored camera frames ``(F, H, W)``, recorded from any
  camera adapter (:meth:`ReplayFrames.record`: a bench run, the virtual bench) or given as an
  array (frames computed once by the simulator), saved to and loaded from ``.npz``;
* :class:`ReplayMirror` -- a python-microscope ``DeformableMirror`` that keeps the last
  pattern and counts the patterns;
* :class:`ReplayCamera` -- a python-microscope ``Camera`` that sends the next stored frame
  for every software trigger, cycling through the stack. Its ``_fetch_data`` waits for the
  trigger (up to :data:`WAIT` seconds) instead of returning at once with nothing, so
  python-microscope's fetch loop never sleeps its 1 ms poll between a trigger and its frame;
  what remains per frame is python-microscope's hand-over (the fetch and dispatch threads);
* :meth:`ReplayFrames.grabber` -- the same frames as a plain ``grab()`` callable for
  :class:`~dspgd.bench.devices.CallableCamera`, with no device layer at all.

Wrap the devices as any python-microscope device (:class:`~dspgd.bench.devices.MicroscopeMirror`,
:class:`~dspgd.bench.devices.MicroscopeCamera`) or serve them with python-microscope's device
server.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

import microscope
import microscope._utils
import microscope.abc
import numpy as np

#: Seconds :meth:`ReplayCamera._fetch_data` waits for a trigger before it returns None.
WAIT = 0.005


class ReplayFrames:
    """Stored camera frames, replayed in order (cycling).

    Parameters
    ----------
    frames : numpy.ndarray, shape (F, H, W)
        The frames (any real dtype: raw camera counts or float32 images).
    """

    def __init__(self, frames: np.ndarray) -> None:
        frames = np.asarray(frames)
        if frames.ndim != 3 or frames.shape[0] < 1:
            raise ValueError(f"frames has shape {frames.shape}: expected (F >= 1, H, W)")
        self.frames = np.ascontiguousarray(frames)
        self.frames.setflags(write=False)

    @property
    def shape(self) -> tuple[int, int]:
        """tuple of (int, int): ``(H, W)`` of one frame."""
        return self.frames.shape[1], self.frames.shape[2]

    def __len__(self) -> int:
        return self.frames.shape[0]

    @classmethod
    def record(cls, camera, n_frames: int, between: Callable[[int], None] | None = None):
        """Grab ``n_frames`` frames from a camera adapter.

        Parameters
        ----------
        camera : MicroscopeCamera or CallableCamera
            Anything with ``grab() -> (image, timestamp)``.
        n_frames : int
            Frames to record (>= 1).
        between : callable, optional
            ``between(k)`` before frame ``k`` (e.g. apply a new mirror pattern).

        Returns
        -------
        ReplayFrames
            The recorded frames.
        """
        out = []
        for k in range(int(n_frames)):
            if between is not None:
                between(k)
            out.append(np.array(camera.grab()[0]))
        return cls(np.stack(out))

    def save(self, path: str | Path) -> Path:
        """Write the frames to ``path`` (``.npz``).

        Parameters
        ----------
        path : str or pathlib.Path
            The file.

        Returns
        -------
        pathlib.Path
            The path written.
        """
        path = Path(path)
        np.savez(path, frames=self.frames)
        return path if path.suffix == ".npz" else path.with_name(path.name + ".npz")

    @classmethod
    def load(cls, path: str | Path) -> ReplayFrames:
        """Frames written by :meth:`save`.

        Parameters
        ----------
        path : str or pathlib.Path
            The ``.npz`` file.

        Returns
        -------
        ReplayFrames
            The frames.
        """
        with np.load(Path(path)) as data:
            return cls(data["frames"])

    def grabber(self) -> Callable[[], tuple[np.ndarray, float]]:
        """A ``grab()`` callable for :class:`~dspgd.bench.devices.CallableCamera`.

        Returns
        -------
        callable
            ``grab() -> (frame, timestamp)``: the next frame (a read-only view, no copy) and
            a strictly increasing ``time.time()`` stamp.
        """
        frames, count = self.frames, len(self)
        state = {"k": 0, "t": 0.0}

        def grab() -> tuple[np.ndarray, float]:
            k = state["k"]
            state["k"] = k + 1
            t = max(time.time(), state["t"] + 1e-9)
            state["t"] = t
            return frames[k % count], t

        return grab


class ReplayMirror(
    microscope._utils.OnlyTriggersOnceOnSoftwareMixin, microscope.abc.DeformableMirror
):
    """A python-microscope deformable mirror that only stores what it is sent.

    Parameters
    ----------
    n_actuators : int
        Actuators.
    **kwargs : Any
        python-microscope device arguments.

    Attributes
    ----------
    pattern : numpy.ndarray, shape (n_actuators,)
        The last pattern (device units).
    count : int
        Patterns applied.
    """

    def __init__(self, n_actuators: int, **kwargs) -> None:
        super().__init__(**kwargs)
        self._n = int(n_actuators)
        self.pattern = np.zeros(self._n)
        self.count = 0

    @property
    def n_actuators(self) -> int:
        return self._n

    def _do_apply_pattern(self, pattern: np.ndarray) -> None:
        self.pattern[:] = pattern
        self.count += 1

    def _do_shutdown(self) -> None:
        pass


class ReplayCamera(microscope._utils.OnlyTriggersOnceOnSoftwareMixin, microscope.abc.Camera):
    """A python-microscope camera sending stored frames, one per software trigger.

    Parameters
    ----------
    frames : ReplayFrames or numpy.ndarray
        The frames ``(F, H, W)``, replayed in order and cycled.
    **kwargs : Any
        python-microscope device arguments.
    """

    def __init__(self, frames: ReplayFrames | np.ndarray, **kwargs) -> None:
        super().__init__(**kwargs)
        self._frames = frames if isinstance(frames, ReplayFrames) else ReplayFrames(frames)
        rows, cols = self._frames.shape
        self._sensor_shape = (int(cols), int(rows))  # python-microscope's (width, height)
        self._roi = microscope.ROI(0, 0, int(cols), int(rows))
        self._binning = microscope.Binning(1, 1)
        self._next = 0
        self._pending = 0
        self._ready = threading.Condition()
        self._acquiring = False

    def _do_trigger(self) -> None:
        if not self._acquiring:
            return
        with self._ready:
            self._pending += 1
            self._ready.notify()

    def _fetch_data(self):
        with self._ready:
            if not self._pending:
                self._ready.wait(WAIT)
            if not self._pending:
                return None
            self._pending -= 1
        frame = self._frames.frames[self._next % len(self._frames)]
        self._next += 1
        return frame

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
        pass

    def get_exposure_time(self) -> float:
        return 0.0

    def get_cycle_time(self) -> float:
        return 0.0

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
