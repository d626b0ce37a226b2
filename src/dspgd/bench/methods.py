"""The one place where the bench builds controllers.

Today through :func:`dspgd.methods.build_controller` and :data:`dspgd.methods.DEFAULT_GAINS`;
switch to the method registry here when it lands. Only methods whose state is the command
vector and that need no mirror model run on a bench (the modal sspgd/dspgd1 need the mirror's
modal matrix, which a bench would have to measure).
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


def default_gains(method: str) -> dict[str, float]:
    """The method's default gains.

    Parameters
    ----------
    method : str
        One of :data:`BENCH_METHODS`.

    Returns
    -------
    dict of str to float
        A copy of ``dspgd.methods.DEFAULT_GAINS[method]``.
    """
    from dspgd.methods import DEFAULT_GAINS

    return dict(DEFAULT_GAINS[method])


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
