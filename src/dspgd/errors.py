"""The package's exceptions, one hierarchy for every layer (ground floor: imports nothing).

==============================  ===============================================================
exception                       raised for
==============================  ===============================================================
:class:`DspgdError`             the base of everything below
:class:`ConfigError`            bad input: a config key, a command-line value, a file that is
                                not what it should be. The message is one line naming the
                                field, the value and what is allowed; the command line exits
                                with status 2
:class:`StoreWriteError`        a result that cannot be written (a :class:`ConfigError`: the
                                output folder is the user's input)
:class:`BenchError`             a fault on the bench: the loop stops, the mirror goes flat
:class:`DeviceLost`             a device stopped answering
:class:`SafetyError`            a safety check failed (non-finite command, stale frames)
==============================  ===============================================================

``ConfigError`` is a :class:`ValueError` and ``BenchError`` a :class:`RuntimeError`, so code
that catches the builtin types keeps working.
"""

from __future__ import annotations

__all__ = [
    "BenchError",
    "ConfigError",
    "DeviceLost",
    "DspgdError",
    "SafetyError",
    "StoreWriteError",
]


class DspgdError(Exception):
    """The base of every exception the package raises on purpose."""


class ConfigError(DspgdError, ValueError):
    """A value that is not allowed; the message names the field, the value and the rule
    (one line; the command line exits with status 2)."""


class StoreWriteError(ConfigError):
    """A file under the output folder that cannot be written (permissions, disk full, a
    name the file system refuses); one line naming the file and the cause."""


class BenchError(DspgdError, RuntimeError):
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
