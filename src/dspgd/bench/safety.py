"""Units and safety: radians inside, device units outside; range, flat, watchdog.

Controllers work in radians of mirror phase at each actuator. The device gets
``pattern = offset + gain * u`` (``gain`` in device units per radian, a scalar or one per
actuator; ``offset`` the flat pattern, a scalar or loaded from a file). The device range
``[lo, hi]`` (device units) becomes a range in radians per actuator, intersected with an
optional stroke ``+-stroke`` (rad), and is the plant's ``command_range``: the controllers keep
their state inside it (anti-windup, :mod:`dspgd.control.base`), and the plant clips every
pattern it sends, so the device never leaves its range whatever a controller does.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dspgd import _jit
from dspgd.errors import SafetyError
from dspgd.sensors._kernels import frames_equal


def load_vector(path: str | Path, size: int, name: str) -> np.ndarray:
    """A float64 vector of ``size`` from ``.npy``, ``.fits`` (first HDU with data) or text.

    Parameters
    ----------
    path : str or pathlib.Path
        The file (``.npy``, ``.fits``/``.fit``, ``.csv`` or whitespace-separated text).
    size : int
        Number of values it must hold.
    name : str
        The config key, for the message.

    Returns
    -------
    numpy.ndarray, shape (size,), float64
        The finite values, flattened.

    Raises
    ------
    ValueError
        Naming ``name``, the file and what was wrong.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{name}={str(path)!r}: no such file")
    try:
        if path.suffix == ".npy":
            v = np.load(path)
        elif path.suffix in (".fits", ".fit"):
            from astropy.io import fits

            with fits.open(path) as hdul:
                v = next(h.data for h in hdul if h.data is not None)
        else:
            v = np.loadtxt(path, delimiter="," if path.suffix == ".csv" else None)
    except Exception as exc:  # noqa: BLE001 - any reader failure is one line
        raise ValueError(f"{name}={str(path)!r}: cannot read it ({exc})") from None
    v = np.asarray(v, dtype=np.float64).ravel()
    if v.size != size or not np.all(np.isfinite(v)):
        raise ValueError(
            f"{name}={str(path)!r}: holds {v.size} values: expected {size} finite values"
        )
    return v


class CommandUnits:
    """Radians <-> device units for ``n`` actuators.

    Parameters
    ----------
    n : int
        Actuators.
    gain : float or numpy.ndarray, shape (n,), default 1.0
        Device units per radian, scalar or ``(n,)``, nonzero.
    offset : float or numpy.ndarray, shape (n,), default 0.0
        Flat pattern (device units), scalar or ``(n,)``: the pattern for ``u = 0``.
    device_range : tuple of (float, float), default (0.0, 1.0)
        ``(lo, hi)`` device units the device accepts.
    stroke : float, optional
        Optional further limit ``|u| <= stroke`` (rad).

    Attributes
    ----------
    range : tuple of numpy.ndarray
        ``(lo, hi)``: the range in rad, two ``(n,)`` float64 arrays.
    """

    def __init__(self, n: int, gain=1.0, offset=0.0, device_range=(0.0, 1.0), stroke=None):
        self.n = int(n)
        self.gain = np.broadcast_to(np.asarray(gain, np.float64), (self.n,)).copy()
        self.offset = np.broadcast_to(np.asarray(offset, np.float64), (self.n,)).copy()
        if np.any(self.gain == 0) or not np.all(np.isfinite(self.gain)):
            raise ValueError("mirror.gain: must be finite and nonzero")
        self.device_range = (float(device_range[0]), float(device_range[1]))
        lo, hi = self.device_range
        if not lo < hi:
            raise ValueError(f"mirror.range={list(device_range)}: need lo < hi")
        if np.any(self.offset < lo) or np.any(self.offset > hi):
            raise ValueError(f"mirror flat offset: outside the device range [{lo}, {hi}]")
        a, b = (lo - self.offset) / self.gain, (hi - self.offset) / self.gain
        rlo, rhi = np.minimum(a, b), np.maximum(a, b)
        if stroke is not None:
            rlo, rhi = np.maximum(rlo, -float(stroke)), np.minimum(rhi, float(stroke))
        #: The range in radians, two ``(n,)`` arrays.
        self.range = (rlo, rhi)

    def clip(self, u: np.ndarray) -> tuple[np.ndarray, int]:
        """Commands clipped into the range.

        Parameters
        ----------
        u : numpy.ndarray, shape (n,)
            Commands in rad.

        Returns
        -------
        clipped : numpy.ndarray, shape (n,), float64
            The commands inside the range.
        n_clipped : int
            How many were out of it.
        """
        lo, hi = self.range
        c = np.clip(u, lo, hi)
        return c, int(np.count_nonzero(c != u))

    def to_device(self, u: np.ndarray) -> np.ndarray:
        """Device pattern of radian commands (no clipping; see :meth:`clip`).

        Parameters
        ----------
        u : numpy.ndarray, shape (n,)
            Commands in rad.

        Returns
        -------
        numpy.ndarray, shape (n,), float64
            ``offset + gain * u`` in device units.
        """
        return self.offset + self.gain * np.asarray(u, np.float64)

    def to_radians(self, pattern: np.ndarray) -> np.ndarray:
        """Radian commands of a device pattern (the inverse of :meth:`to_device`).

        Parameters
        ----------
        pattern : numpy.ndarray, shape (n,)
            Pattern in device units.

        Returns
        -------
        numpy.ndarray, shape (n,), float64
            ``(pattern - offset) / gain`` in rad.
        """
        return (np.asarray(pattern, np.float64) - self.offset) / self.gain


class Watchdog:
    """Refuses stale or saturated frames.

    A frame is bad when its timestamp is not later than the previous frame's of the same
    camera (stale: the camera returned an old frame), when it is bit-identical to the previous
    one (a frozen camera; a real camera always has noise, a noise-free simulated one gives
    identical frames for identical commands: ``check_frozen=False``), or when more than
    ``saturation_fraction`` of its ROI pixels are saturated. ``max_bad_frames`` bad frames in
    a row raise :class:`SafetyError`.

    Parameters
    ----------
    max_bad_frames : int, default 3
        Bad frames in a row that raise.
    saturation_fraction : float, default 0.001
        Largest fraction of saturated ROI pixels of a good frame.
    check_frozen : bool, default True
        Count a frame identical to the previous one as bad.

    Attributes
    ----------
    bad_in_row : int
        Bad frames in a row so far.
    bad_total : int
        Bad frames since construction.
    """

    def __init__(
        self,
        max_bad_frames: int = 3,
        saturation_fraction: float = 0.001,
        check_frozen: bool = True,
    ) -> None:
        self.max_bad_frames = int(max_bad_frames)
        self.check_frozen = bool(check_frozen)
        self.saturation_fraction = float(saturation_fraction)
        self._last: dict[str, tuple[float, np.ndarray | None]] = {}
        self.bad_in_row = 0
        self.bad_total = 0

    def check(self, camera: str, image: np.ndarray, timestamp: float, saturated: float) -> bool:
        """Check one frame.

        Parameters
        ----------
        camera : str
            The camera's name (frames are compared per camera).
        image : numpy.ndarray
            The frame.
        timestamp : float
            Its time stamp in s.
        saturated : float
            Fraction of its ROI pixels that are saturated.

        Returns
        -------
        bool
            True when the frame is good.

        Raises
        ------
        SafetyError
            After ``max_bad_frames`` bad frames in a row.
        """
        why = None
        prev = self._last.get(camera)
        if prev is not None and timestamp <= prev[0]:
            why = f"stale frame (timestamp {timestamp:.6f} not after {prev[0]:.6f})"
        elif self.check_frozen and prev is not None and _same_frame(prev[1], image):
            why = "frozen frame (identical to the previous one)"
        elif saturated > self.saturation_fraction:
            why = f"saturated frame ({100 * saturated:.2f} % of the ROI pixels)"
        self._last[camera] = (timestamp, _kept(prev, image) if self.check_frozen else None)
        if why is None:
            self.bad_in_row = 0
            return True
        self.bad_in_row += 1
        self.bad_total += 1
        if self.bad_in_row >= self.max_bad_frames:
            raise SafetyError(f"{camera}: {self.bad_in_row} bad frames in a row, last: {why}")
        return False


def _same_frame(previous: np.ndarray | None, image: np.ndarray) -> bool:
    """Whether ``image`` is bit-identical to the kept copy of the previous frame."""
    image = np.asarray(image)
    if previous is None or previous.shape != image.shape or previous.dtype != image.dtype:
        return False
    if image.ndim == 2 and _jit.ENABLED:
        return bool(frames_equal(previous, image))  # stops at the first difference
    return bool(np.array_equal(previous, image))


def _kept(prev: tuple | None, image: np.ndarray) -> np.ndarray:
    """A copy of ``image`` for the next frozen-frame check, in the previous copy's buffer
    when it fits (no allocation per frame; the camera may reuse its own buffer)."""
    image = np.asarray(image)
    buf = None if prev is None else prev[1]
    if buf is None or buf.shape != image.shape or buf.dtype != image.dtype:
        return image.copy()
    np.copyto(buf, image)
    return buf
