"""Run log: every iteration to NetCDF as it goes, final commands as FITS.

:class:`RunLog` writes one record per finished iteration along an unlimited ``iteration``
dimension: ``commands`` (rad, the controller's unperturbed commands after the update),
``metric`` (what the controller saw), ``local`` (the mean of the local metrics of the
iteration's frames), ``time_start`` / ``time_end`` (s, ``time.time()``), ``frames``,
``clipped`` (commands clipped so far) and, on a virtual bench with a truth channel,
``true_strehl``. The file is synced after every record, so a crash loses at most the
iteration in flight. :meth:`RunLog.last` gives the last commands to resume from.
"""

from __future__ import annotations

import datetime
import json
from pathlib import Path
from typing import NamedTuple

import netCDF4
import numpy as np

from dspgd.files import check_path, write_with


class RunLog:
    """A NetCDF run log (create, or append with ``resume``).

    Parameters
    ----------
    path : str or pathlib.Path
        The ``.nc`` file (its folder is created).
    n_commands : int
        Length of the command vector.
    local_size : int or None
        Number of local metrics (None: no ``local`` variable).
    attrs : dict
        Global attributes; ``attrs["config"]`` is stored as JSON.
    resume : bool, default False
        Append to an existing log (its actuator count must match).
    """

    def __init__(
        self,
        path: str | Path,
        n_commands: int,
        local_size: int | None,
        attrs: dict,
        resume: bool = False,
    ) -> None:
        self.path = check_path(Path(path))  # the log is streamed: never through a link
        if resume:
            self.ds = netCDF4.Dataset(self.path, "a")
            if self.ds.dimensions["actuator"].size != n_commands:
                raise ValueError(
                    f"{self.path}: logged {self.ds.dimensions['actuator'].size} actuators: the "
                    f"bench has {n_commands}"
                )
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        ds = self.ds = netCDF4.Dataset(self.path, "w")
        ds.createDimension("iteration", None)
        ds.createDimension("actuator", n_commands)
        ds.createVariable("iteration", "i4", ("iteration",))
        v = ds.createVariable("commands", "f8", ("iteration", "actuator"))
        v.units = "rad"
        ds.createVariable("metric", "f8", ("iteration",))
        if local_size is not None:
            ds.createDimension("channel", local_size)
            ds.createVariable("local", "f8", ("iteration", "channel"))
        for name in ("time_start", "time_end"):
            ds.createVariable(name, "f8", ("iteration",)).units = "s since 1970-01-01"
        ds.createVariable("frames", "i4", ("iteration",))
        ds.createVariable("clipped", "i8", ("iteration",))
        ds.createVariable("true_strehl", "f8", ("iteration",))
        ds.created = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
        ds.config = json.dumps(attrs.get("config", {}), default=str)
        for key, value in attrs.items():
            if key != "config":
                setattr(ds, key, str(value))
        ds.sync()

    @property
    def iterations(self) -> int:
        """int: records written so far."""
        return self.ds.dimensions["iteration"].size

    def write(
        self,
        iteration: int,
        commands,
        metric: float,
        local,
        t_start: float,
        t_end: float,
        frames: int,
        clipped: int,
        true_strehl: float | None = None,
    ) -> None:
        """Append one iteration's record and sync the file.

        Parameters
        ----------
        iteration : int
            The controller iteration.
        commands : numpy.ndarray, shape (n_commands,)
            Unperturbed commands after the update, rad.
        metric : float
            The metric the controller saw.
        local : numpy.ndarray, shape (local_size,), or None
            Mean local metrics of the iteration's frames.
        t_start, t_end : float
            Start and end of the iteration, s since 1970-01-01.
        frames : int
            Frames of the iteration.
        clipped : int
            Commands clipped so far.
        true_strehl : float, optional
            The virtual bench's true Strehl ratio (NaN when None).
        """
        i = self.iterations
        ds = self.ds
        ds["iteration"][i] = iteration
        ds["commands"][i] = np.asarray(commands, np.float64)
        ds["metric"][i] = float(metric)
        if local is not None and "local" in ds.variables:
            ds["local"][i] = np.asarray(local, np.float64)
        ds["time_start"][i] = t_start
        ds["time_end"][i] = t_end
        ds["frames"][i] = frames
        ds["clipped"][i] = clipped
        ds["true_strehl"][i] = np.nan if true_strehl is None else float(true_strehl)
        ds.sync()

    def close(self) -> None:
        """Close the file (a no-op when already closed)."""
        if self.ds.isopen():
            self.ds.close()


class LastRecord(NamedTuple):
    """The state a run log ends in (what ``--resume`` continues from).

    Attributes
    ----------
    iterations : int
        Records logged.
    commands : numpy.ndarray, shape (n_commands,), float64, or None
        The last commands (rad), None for an empty log.
    clipped : int
        Commands clipped up to the last record (0 for an empty log).
    """

    iterations: int
    commands: np.ndarray | None
    clipped: int


def last_commands(path: str | Path) -> LastRecord:
    """The iterations, last commands and clipped count of a log file, read only.

    Parameters
    ----------
    path : str or pathlib.Path
        A log written by :class:`RunLog`.

    Returns
    -------
    LastRecord
        ``(iterations, commands, clipped)``.
    """
    with netCDF4.Dataset(path, "r") as ds:
        n = ds.dimensions["iteration"].size
        if n == 0:
            return LastRecord(0, None, 0)
        u = np.asarray(ds["commands"][n - 1], np.float64)
        return LastRecord(n, u, int(ds["clipped"][n - 1]))


def save_fits(path: str | Path, commands: np.ndarray, pattern: np.ndarray, header: dict) -> None:
    """Commands (rad) in the primary HDU, device pattern in HDU ``PATTERN``, with ``header``.

    Parameters
    ----------
    path : str or pathlib.Path
        The FITS file (written atomically).
    commands : numpy.ndarray
        Commands in rad.
    pattern : numpy.ndarray
        The device pattern (device units).
    header : dict
        Primary header cards (keys cut to 8 upper-case characters).
    """
    from astropy.io import fits

    primary = fits.PrimaryHDU(np.asarray(commands, np.float64))
    primary.header["BUNIT"] = "rad"
    for key, value in header.items():
        primary.header[key[:8].upper()] = value
    pat = fits.ImageHDU(np.asarray(pattern, np.float64), name="PATTERN")
    pat.header["BUNIT"] = "device units"
    write_with(Path(path), lambda tmp: fits.HDUList([primary, pat]).writeto(tmp, overwrite=True))
