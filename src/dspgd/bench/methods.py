"""The one place where the bench builds controllers.

Through :func:`dspgd.methods.build_controller`, with the gains checked against the method
registry (:func:`dspgd.methods.get_method`) before any device is reached. Only methods whose
state is the command vector and that need no mirror model run on a bench (the modal
sspgd/dspgd1 need the mirror's modal matrix, which a bench would have to measure).
"""

from __future__ import annotations

from dspgd.control.base import Controller
from dspgd.errors import ConfigError

#: Methods that run on a bench, and the wavefront sensor each needs.
BENCH_METHODS: tuple[str, ...] = ("spgd", "dspgd2-pdi", "dspgd2-sh", "dspgd3", "dspgd4", "wfc")
_WFS = {
    "spgd": "none",
    "dspgd2-pdi": "pdi",
    "dspgd2-sh": "shack-hartmann",
    "dspgd3": "shack-hartmann",
    "dspgd4": "shack-hartmann",
    "wfc": "shack-hartmann",
}


def needs_wfs(method: str) -> str:
    """The wavefront sensor a method needs on the bench.

    Parameters
    ----------
    method : str
        One of :data:`BENCH_METHODS`.

    Returns
    -------
    {"none", "pdi", "shack-hartmann"}
        The sensor kind.

    Raises
    ------
    ConfigError
        One line listing the allowed methods, for a method that does not run on a bench.
    """
    if method not in _WFS:
        raise ConfigError(f"method={method!r}: allowed on a bench: {', '.join(BENCH_METHODS)}")
    return _WFS[method]


def local_kind(method: str) -> str | None:
    """Which local metric the method reads.

    Parameters
    ----------
    method : str
        One of :data:`BENCH_METHODS`.

    Returns
    -------
    {"pdi", "sr", "j2"} or None
        The local metric (None for SPGD).
    """
    return {
        "dspgd2-pdi": "pdi",
        "dspgd2-sh": "sr",
        "dspgd3": "j2",
        "dspgd4": "sr",
        "wfc": "sr",
    }.get(method)


def checked_gains(method: str, gains: dict[str, float], source: str = "") -> dict[str, float]:
    """Every gain of ``method``: its defaults updated by ``gains``, checked against the method
    registry's limits (no device needed).

    Parameters
    ----------
    method : str
        One of :data:`BENCH_METHODS`.
    gains : dict of str to float
        ``[control] gains``.
    source : str, default ""
        The config file, for the message.

    Returns
    -------
    dict of str to float
        The gains.

    Raises
    ------
    ConfigError
        One line naming the gain, the value and what is allowed.
    """
    from dspgd.methods import get_method

    needs_wfs(method)
    try:
        return get_method(method).check_gains(gains, "gains.")
    except (TypeError, ValueError) as exc:
        key, _, rest = str(exc).partition("=")
        raise ConfigError(f"{source}: [control] {key} = {rest}") from None


def build(method: str, plant, gains: dict[str, float]) -> Controller:
    """The controller of ``method`` with its default gains updated by ``gains``.

    Parameters
    ----------
    method : str
        One of :data:`BENCH_METHODS`.
    plant : BenchPlant
        The bench.
    gains : dict of str to float
        Gains to set (names and limits from the method registry).

    Returns
    -------
    Controller
        The controller, not yet started.

    Raises
    ------
    ConfigError
        One line, for a method that does not run on a bench or a bad gain.
    """
    from dspgd.methods import System, build_controller

    if method not in BENCH_METHODS:
        raise ConfigError(f"method={method!r}: allowed on a bench: {', '.join(BENCH_METHODS)}")
    # A bench has no model of its mirror or of the turbulence: the WFC's MAP prior (a
    # simulation default) cannot be formed, so the WFC inverts its measured interaction
    # matrix by truncated SVD (gain `rcond`).
    system = System().with_({"wfc.reconstructor": "tsvd"})
    try:
        return build_controller(method, plant, system, **gains)
    except ValueError as exc:
        raise ConfigError(f"[control] gains: {exc}") from None
