"""Calibration on the bench: sensor registration and interaction matrix by push-pull pokes.

:func:`measure` pokes every actuator by ``+poke`` and ``-poke`` (radians) around the flat
mirror, one frame each, after one reference frame at flat (``2 n + 1`` frames):

* PDI (region intensities ``j``, an ``n x n`` block grid): the response of region ``l`` to
  actuator ``c`` is ``r_lc = sqrt((j+ - j0)^2 + (j- - j0)^2)``: first and second order
  together, since at a fringe extremum the first-order response of an intensity vanishes.
  The registration ``local_to_command`` assigns each actuator to the lit region nearest the
  response-weighted centroid of the regions that answer it at least ``threshold`` times as
  strongly as the strongest (0/1 columns, the matched convention of
  :func:`dspgd.plant.simulation.registration_matrix`; a sensor finer than the mirror gets one
  region per actuator, not the Eq. 28 overlap weights).
* Shack-Hartmann (spot centroids ``c``): the interaction matrix
  ``D = (c+ - c-) / (2 poke)``, ``(2 n_valid, n)`` pixels per radian (x rows then y rows),
  and the membership ``(n, n_valid)``: the subapertures whose spot moves at least
  ``threshold`` times as far as the one that moves most. The plant then reports one ``S_r``
  per actuator (root sum of squares over its subapertures, the simulation's ``"rss"``) and
  ``local_to_command`` is the identity.

A :class:`Calibration` is saved as ``.npz`` with its metadata (date, devices, ROI, poke
amplitude, threshold, lenslet grid) and refused at load when it does not fit the bench.
"""

from __future__ import annotations

import datetime
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dspgd.errors import ConfigError
from dspgd.files import write_with


@dataclass
class Calibration:
    """Arrays and metadata of one calibration (see the module docstring).

    Attributes
    ----------
    kind : {"pdi", "shack-hartmann"}
        The wavefront sensor calibrated.
    n_actuators : int
        Actuators ``n``.
    local_to_command : numpy.ndarray, shape (L, n), or None
        PDI: the 0/1 registration of the regions on the actuators.
    membership : numpy.ndarray, shape (n, n_valid), or None
        Shack-Hartmann: the 0/1 subapertures each actuator moves.
    interaction_matrix : numpy.ndarray, shape (2 n_valid, n), or None
        Shack-Hartmann: ``D`` in pixels per radian (x rows then y rows).
    response : numpy.ndarray, shape (L, n) or (n_valid, n), or None
        Response of each channel to each actuator.
    grid : dict or None
        The registered lenslet grid (``valid`` and the :class:`LensletGrid` fields).
    metadata : dict
        Date, devices, ROI, poke amplitude, threshold.
    """

    kind: str
    n_actuators: int
    local_to_command: np.ndarray | None = None
    membership: np.ndarray | None = None
    interaction_matrix: np.ndarray | None = None
    response: np.ndarray | None = None
    grid: dict | None = None
    metadata: dict = field(default_factory=dict)

    def save(self, path: str | Path) -> None:
        """Write the calibration as ``.npz`` (atomically: a temporary file renamed).

        Parameters
        ----------
        path : str or pathlib.Path
            The file; its folder is created.
        """
        arrays = {
            k: v
            for k, v in (
                ("local_to_command", self.local_to_command),
                ("membership", self.membership),
                ("interaction_matrix", self.interaction_matrix),
                ("response", self.response),
            )
            if v is not None
        }
        if self.grid is not None:
            arrays["grid_valid"] = np.asarray(self.grid["valid"])
        meta = dict(self.metadata, kind=self.kind, n_actuators=self.n_actuators)
        if self.grid is not None:
            meta["grid"] = {k: v for k, v in self.grid.items() if k != "valid"}
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)

        def save(tmp: Path) -> None:
            with open(tmp, "wb") as f:  # a file object: np.savez adds .npz to a bare path
                np.savez(f, metadata=np.array(json.dumps(meta)), **arrays)

        write_with(path, save)

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        """Read a calibration written by :meth:`save`.

        Parameters
        ----------
        path : str or pathlib.Path
            The ``.npz`` file.

        Returns
        -------
        Calibration
            The arrays and metadata; a missing file raises a one-line :class:`ConfigError`.
        """
        path = Path(path)
        if not path.is_file():
            raise ConfigError(
                f"calibration file {str(path)!r}: no such file (run: dspgd bench calibrate)"
            )
        with np.load(path) as z:
            meta = json.loads(str(z["metadata"]))
            arrays = {k: z[k] for k in z.files if k != "metadata"}
        grid = meta.pop("grid", None)
        if grid is not None:
            grid["valid"] = arrays.pop("grid_valid")
        return cls(
            kind=meta.pop("kind"),
            n_actuators=int(meta.pop("n_actuators")),
            local_to_command=arrays.get("local_to_command"),
            membership=arrays.get("membership"),
            interaction_matrix=arrays.get("interaction_matrix"),
            response=arrays.get("response"),
            grid=grid,
            metadata=meta,
        )

    def check(self, cfg) -> None:
        """Refuse a calibration made for another bench (one line, :class:`ConfigError`).

        Parameters
        ----------
        cfg : dspgd.bench.config.BenchConfig
            The checked bench config (its ``wfs`` kind, channels and ROI, the mirror's
            actuator count).
        """
        want = {
            "kind": cfg.wfs.kind,
            "n_actuators": cfg.mirror.n_commands,
            "channels": cfg.wfs.channels,
            "roi": None if cfg.wfs.roi is None else list(cfg.wfs.roi),
        }
        have = dict(self.metadata, kind=self.kind, n_actuators=self.n_actuators)
        for key, value in want.items():
            if have.get(key) != value:
                raise ConfigError(
                    f"{cfg.path}: calibration {self.metadata.get('file', '')!r} has {key} = "
                    f"{have.get(key)!r}, the config {value!r}: recalibrate "
                    "(dspgd bench calibrate)"
                )


def _poke_frames(n: int, poke: float) -> np.ndarray:
    eye = np.eye(n) * poke
    return np.concatenate([np.zeros((1, n)), eye, -eye])  # (2n + 1, n)


def _select(response: np.ndarray, threshold: float) -> np.ndarray:
    """0/1 per column: entries >= threshold * the column's maximum (``(L, n)``)."""
    peak = response.max(axis=0, keepdims=True)
    return (response >= threshold * peak) & (peak > 0)


def _nearest_region(response: np.ndarray, threshold: float, n: int) -> np.ndarray:
    """0/1 registration ``(L, n_act)`` of an ``n x n`` region grid: each actuator to the region
    at the response-weighted centroid of the regions answering it (at least ``threshold`` of
    its strongest). The centroid, not the strongest region, because an intensity's response
    scales with the local fringe phase: a region near a fringe extremum answers its own
    actuator weakly (first order vanishes), so the strongest region is sometimes a neighbour,
    while the centroid of the answering regions stays on the actuator."""
    w = np.where(_select(response, threshold), response, 0.0)
    rows, cols = np.divmod(np.arange(n * n), n)
    tot = w.sum(axis=0)
    cy = rows @ w / np.where(tot > 0, tot, 1)
    cx = cols @ w / np.where(tot > 0, tot, 1)
    lit = response.max(axis=1) > 0  # regions with light
    d2 = (rows[lit, None] - cy[None, :]) ** 2 + (cols[lit, None] - cx[None, :]) ** 2
    best = np.flatnonzero(lit)[np.argmin(d2, axis=0)]
    reg = np.zeros_like(response)
    reg[best, np.arange(response.shape[1])] = 1.0
    return reg


def measure(plant, raw_local, poke: float, threshold: float, metadata: dict) -> Calibration:
    """Push-pull pokes on a bench, ``2 n + 1`` frames; the mirror is left flat.

    Parameters
    ----------
    plant : BenchPlant
        The bench (:class:`~dspgd.bench.plant.BenchPlant`), with a wavefront sensor.
    raw_local : PDILocal or ShackHartmannLocal
        The per-channel adapter (:class:`~dspgd.bench.plant.PDILocal` or a per-subaperture
        :class:`~dspgd.bench.plant.ShackHartmannLocal`).
    poke : float
        Poke amplitude in rad.
    threshold : float
        Fraction of the strongest response a channel must reach to count (see the module
        docstring).
    metadata : dict
        Stored with the calibration (a PDI's needs ``channels``).

    Returns
    -------
    Calibration
        The registration (PDI) or the interaction matrix and membership (Shack-Hartmann).
    """
    n = plant.n_commands
    frames = _poke_frames(n, poke)
    values, cents = [], []
    for u in frames:
        plant.apply(u)
        if plant.settle_time > 0:
            import time

            time.sleep(plant.settle_time)
        plant.grab(plant.camera, plant.camera_pipeline)  # keep the frame clock going
        image, _ = plant.grab(plant.wfs, plant.wfs_pipeline)
        v, c = raw_local.evaluate(image)
        values.append(v)
        cents.append(c)
    plant.flat()
    meta = dict(
        metadata,
        poke=poke,
        threshold=threshold,
        date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    )
    if cents[0] is None:  # PDI
        j = np.asarray(values)  # (2n + 1, L)
        d_plus, d_minus = j[1 : n + 1] - j[0], j[n + 1 :] - j[0]  # (n, L)
        response = np.sqrt(d_plus**2 + d_minus**2).T  # (L, n)
        reg = _nearest_region(response, threshold, int(metadata["channels"]))
        return Calibration("pdi", n, local_to_command=reg, response=response, metadata=meta)
    c = np.asarray(cents)  # (2n + 1, 2, S)
    d = (c[1 : n + 1] - c[n + 1 :]) / (2 * poke)  # (n, 2, S)
    interaction = np.concatenate([d[:, 0].T, d[:, 1].T])  # (2S, n)
    response = np.hypot(d[:, 0], d[:, 1]).T  # (S, n)
    membership = _select(response, threshold).T.astype(np.float64)  # (n, S)
    return Calibration(
        "shack-hartmann",
        n,
        membership=membership,
        interaction_matrix=interaction,
        response=response,
        metadata=meta,
    )
