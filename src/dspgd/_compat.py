"""Python-version shims: ``tomllib`` (standard library from 3.11, the ``tomli`` package on 3.10)."""

from __future__ import annotations

import sys

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["tomllib"]


# the optional dependencies of each command, and the extra that installs them
EXTRAS = {
    "sweep": ("sweep", ("dask", "distributed", "zarr")),
    "show": ("sweep", ("zarr",)),
    "export": ("fits", ("astropy",)),
}


def missing_extra(command: str) -> str | None:
    """One line saying what to install if ``command`` needs a package that is missing, else None.

    Parameters
    ----------
    command : str
        The ``dspgd`` sub-command (``"sweep"``, ``"show"``, ``"export"``; others need nothing).

    Returns
    -------
    str or None
        ``"dspgd sweep needs dask, zarr: pip install 'dspgd[sweep]'"`` or None.
    """
    import importlib.util

    if command not in EXTRAS:
        return None
    extra, modules = EXTRAS[command]
    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    if not missing:
        return None
    if "zarr" in missing and sys.version_info < (3, 11):
        return (
            f"dspgd {command} needs zarr >= 3, which needs Python >= 3.11 (this is "
            f"{sys.version_info.major}.{sys.version_info.minor}): run sweeps with Python 3.11 "
            "or newer"
        )
    return (
        f"dspgd {command} needs {', '.join(missing)}: pip install 'dspgd[{extra}]' "
        f"(or, from a checkout, pip install '.[{extra}]')"
    )
