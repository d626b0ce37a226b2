"""Config files in, results files out.

* :func:`load_config`: a TOML experiment file, parsed and resolved (validated, defaults in);
* :func:`config_to_toml`: the resolved config as TOML (saved with the results, re-loadable);
* :func:`parse_toml`, :func:`read_config_text`: the bounded reading of a TOML file.

Results files are written and read by :mod:`dspgd.study.netcdf_store`.
"""

from __future__ import annotations

import copy
import os
import stat
from pathlib import Path

import tomli_w

from dspgd._compat import tomllib
from dspgd.config.names import check_name
from dspgd.config.schema import resolve
from dspgd.errors import ConfigError

#: Largest config file read (bytes): a config is a few kB.
MAX_CONFIG_BYTES = 1 << 20
#: Deepest nesting of tables and arrays in a config (a configuration's ``set`` of a gain is
#: five levels deep).
MAX_DEPTH = 16


def parse_toml(text: str, source: str) -> dict:
    """The TOML ``text`` parsed; any problem (syntax, NUL characters, nesting deeper than
    :data:`MAX_DEPTH`) is one :class:`ConfigError` naming ``source``."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{source}: not valid TOML ({str(err).splitlines()[0]})") from None
    except RecursionError:
        raise ConfigError(f"{source}: not valid TOML (nested too deeply)") from None
    _check_depth(doc, source)
    return doc


def _check_depth(doc: dict, source: str) -> None:
    """Refuse tables and arrays nested deeper than :data:`MAX_DEPTH` (an iterative walk)."""
    stack: list[tuple[object, int, str]] = [(doc, 0, "")]
    while stack:
        node, depth, key = stack.pop()
        if depth > MAX_DEPTH:
            raise ConfigError(
                f"{source}: {key.lstrip('.')[:60]}...: tables or arrays nested more than "
                f"{MAX_DEPTH} deep, not a config"
            )
        if isinstance(node, dict):
            stack.extend((v, depth + 1, f"{key}.{k}") for k, v in node.items())
        elif isinstance(node, list):
            stack.extend((v, depth + 1, f"{key}[{i}]") for i, v in enumerate(node))


def read_config_bytes(path: str | Path) -> bytes:
    """At most :data:`MAX_CONFIG_BYTES` of the config file at ``path``, read once: the path
    is opened once (without blocking on a FIFO), checked to be a regular file of at most
    :data:`MAX_CONFIG_BYTES` (``fstat``, before anything is read), and read up to that limit;
    one :class:`ConfigError` otherwise (``/dev/zero``, a FIFO, a folder, a huge file)."""
    name = repr(str(path))
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        raise ConfigError(f"config {name}: no such file") from None
    except OSError as err:
        raise ConfigError(f"config {name}: cannot open ({err.strerror})") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise ConfigError(f"config {name}: not a regular file (a config is a TOML file)")
        if info.st_size > MAX_CONFIG_BYTES:
            raise ConfigError(
                f"config {name}: {info.st_size} bytes, over {MAX_CONFIG_BYTES}: not a config"
            )
        chunks, left = [], MAX_CONFIG_BYTES + 1
        while left > 0:
            chunk = os.read(fd, min(left, 1 << 16))
            if not chunk:
                break
            chunks.append(chunk)
            left -= len(chunk)
    except OSError as err:
        raise ConfigError(f"config {name}: cannot read ({err.strerror})") from None
    finally:
        os.close(fd)
    data = b"".join(chunks)
    if len(data) > MAX_CONFIG_BYTES:  # it grew while it was read
        raise ConfigError(f"config {name}: over {MAX_CONFIG_BYTES} bytes, not a config")
    return data


def read_config_text(path: str | Path) -> str:
    """The text of the config file at ``path`` (:func:`read_config_bytes`): one
    :class:`ConfigError` if it is missing, not a regular file, too big, binary or not
    UTF-8."""
    path = Path(path)
    data = read_config_bytes(path)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError(
            f"config {str(path)!r}: not UTF-8 text (byte 0x{data[err.start]:02x} at offset "
            f"{err.start})"
        ) from None
    if "\x00" in text:
        raise ConfigError(f"config {str(path)!r}: binary file (NUL at offset {text.index(chr(0))})")
    return text


def parse_config(text: str, source: str = "<config>", experiment: dict | None = None) -> dict:
    """Resolve the TOML ``text`` (errors name ``source``); ``experiment`` replaces fields of
    its ``[experiment]`` table first (e.g. ``{"realizations": 4}`` from the command line).
    ``experiment.name`` must be a safe file-name stem (:func:`dspgd.config.names.check_name`)."""
    raw = parse_toml(text, source)
    if experiment:
        section = raw.setdefault("experiment", {})
        if not isinstance(section, dict):
            raise ConfigError(f"experiment = {section!r}: must be a table")
        section.update(experiment)
    section = raw.get("experiment")
    if isinstance(section, dict) and "name" in section:
        check_name("experiment.name", section["name"])
    return resolve(raw)


def load_config(path: str | Path, experiment: dict | None = None) -> dict:
    """Read and resolve the experiment config at ``path`` (see :func:`parse_config`)."""
    return parse_config(read_config_text(path), str(path), experiment)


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
