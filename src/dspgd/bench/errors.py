"""Exceptions of the bench layer."""

from __future__ import annotations


class BenchError(RuntimeError):
    """A fault on the bench: the loop stops and the mirror goes back to flat."""


class DeviceLost(BenchError):
    """A device stopped answering (closed connection, timeout, crashed server).

    Parameters
    ----------
    device : str
        The role and address of the device, e.g. ``"mirror PYRO:mirror@127.0.0.1:8000"``.
    cause : BaseException or str
        What the transport said.
    """

    def __init__(self, device: str, cause: BaseException | str) -> None:
        self.device = device
        self.cause = cause
        text = str(cause) or type(cause).__name__
        super().__init__(f"lost device {device}: {text}")


class SafetyError(BenchError):
    """A safety check failed (non-finite command, stale or saturated frames)."""


class ConfigError(ValueError):
    """A bad bench config or a calibration that does not fit the bench (exit status 2)."""
