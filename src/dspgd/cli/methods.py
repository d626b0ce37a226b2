"""``dspgd methods``: every registered method (plugins included) with its paper reference,
the sensors it reads and its gains (defaults, units)."""

from __future__ import annotations

import argparse


def add_parser(subparsers) -> None:
    """Add ``dspgd methods`` to the argparse sub-parsers ``subparsers``."""
    p = subparsers.add_parser(
        "methods", help="list the registered methods, their sensors and gains",
        description="Every method a config may name in experiment.methods, plugins of the "
        "dspgd.methods entry-point group included: its label, where the paper defines it, "
        "the wavefront sensors it reads besides the far-field detector (on the default "
        "system), and its gains with their defaults and units ([gains.NAME] in a config).",
    )  # fmt: skip
    p.add_argument("name", nargs="?", default=None, help="one method (default: all)")


def describe(name: str) -> str:
    """The lines of ``dspgd methods`` for one method."""
    from dspgd.methods import System, get_method

    spec = get_method(name)
    names = {"sh": "Shack-Hartmann", "pdi": "point-diffraction interferometer"}
    sensors = ", ".join(names.get(s, s) for s in spec.sensors(System()))
    sensors = sensors or "none (far-field detector only)"
    lines = [f"{spec.name}  {spec.label}  ({spec.reference})", f"    {spec.summary}",
             f"    sensors: {sensors}"]  # fmt: skip
    for g in spec.gains:
        unit = f" {g.units}" if g.units else ""
        lines.append(f"    gain {g.name} = {g.default:g}{unit}: {g.help}".rstrip(": "))
    return "\n".join(lines)


def command(args: argparse.Namespace) -> int:
    """Print the methods; returns 0 (an unknown name is a one-line ``ConfigError``)."""
    from dspgd.errors import ConfigError
    from dspgd.methods import method_names

    names = method_names()
    if args.name is not None and args.name not in names:
        raise ConfigError(f"method {args.name!r}: unknown; allowed: {', '.join(names)}")
    for name in [args.name] if args.name else names:
        print(describe(name))
    return 0
