"""Config files in, results files out.

* :func:`load_config`: a TOML experiment file, parsed and resolved (validated, defaults in);
* :func:`config_to_toml`: the resolved config as TOML (saved with the results, re-loadable);
* results are NetCDF-4 files written through xarray, atomically (a temporary file renamed into
  place), so an interrupted write never leaves a half file that a rerun would trust.
"""

from __future__ import annotations

import copy
import os
from pathlib import Path

import tomli_w
import xarray as xr

from dspgd._compat import tomllib
from dspgd.experiments.schema import ConfigError, resolve


def parse_config(text: str, source: str = "<config>", experiment: dict | None = None) -> dict:
    """Resolve the TOML ``text`` (errors name ``source``); ``experiment`` replaces fields of
    its ``[experiment]`` table first (e.g. ``{"realizations": 4}`` from the command line)."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{source}: not valid TOML ({err})") from None
    if experiment:
        section = raw.setdefault("experiment", {})
        if not isinstance(section, dict):
            raise ConfigError(f"experiment = {section!r}: must be a table")
        section.update(experiment)
    return resolve(raw)


def load_config(path: str | Path, experiment: dict | None = None) -> dict:
    """Read and resolve the experiment config at ``path`` (see :func:`parse_config`)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config {str(path)!r}: no such file")
    return parse_config(path.read_text(), str(path), experiment)


def drop_none(x):
    """``x`` (nested dicts and lists) without the ``None`` values (TOML has no null)."""
    if isinstance(x, dict):
        return {k: drop_none(v) for k, v in x.items() if v is not None}
    if isinstance(x, list):
        return [drop_none(v) for v in x]
    return x


def config_to_toml(resolved: dict) -> str:
    """The resolved config as TOML; unset optional fields (None) are left out, which is how a
    config says "default"."""
    doc = copy.deepcopy(resolved)
    doc = drop_none(doc)
    if not doc.get("overrides"):
        doc.pop("overrides", None)
    return tomli_w.dumps(doc)


def _atomic_to_netcdf(ds: xr.Dataset, path: Path, encoding: dict | None = None) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        ds.to_netcdf(tmp, engine="netcdf4", encoding=encoding)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_part(path: Path, ds: xr.Dataset, key: str) -> None:
    """Write one finished point; ``key`` (its settings digest) is stored for :func:`read_part`."""
    ds = ds.copy()
    ds.attrs["point_key"] = key
    _atomic_to_netcdf(ds, path)


def read_part(path: Path, key: str) -> xr.Dataset | None:
    """The point stored at ``path`` if it exists and was computed with settings ``key``."""
    if not path.is_file():
        return None
    try:
        with xr.open_dataset(path, engine="netcdf4") as ds:
            if ds.attrs.get("point_key") != key:
                return None
            ds = ds.load()
    except (OSError, ValueError):
        return None
    del ds.attrs["point_key"]
    return ds


def write_results(path: Path, ds: xr.Dataset) -> None:
    """Write the combined results of an experiment (NetCDF-4, compressed)."""
    encoding = {v: {"zlib": True, "complevel": 4} for v in ds.data_vars if ds[v].dtype.kind == "f"}
    _atomic_to_netcdf(ds, path, encoding)


def open_results(path: str | Path) -> xr.Dataset:
    """Load a results file written by :func:`write_results` into memory."""
    with xr.open_dataset(path, engine="netcdf4") as ds:
        return ds.load()
