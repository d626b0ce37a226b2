"""``dspgd config NAME``: print a built-in experiment's or study's config, to copy and edit."""

from __future__ import annotations

import argparse


def add_parser(subparsers) -> None:
    """Add ``dspgd config`` to the argparse sub-parsers ``subparsers``."""
    p = subparsers.add_parser("config", help="print a built-in experiment's config (to copy)")
    p.add_argument("name", help="experiment name from `dspgd list`")


def command(args: argparse.Namespace) -> int:
    """Print the config file of ``args.name``; returns 0 (an unknown name is a one-line
    ``ConfigError``)."""
    from dspgd.paper import registry

    path = (
        registry.study_path(args.name)
        if args.name in registry.study_names()
        else registry.builtin_path(args.name)
    )
    print(path.read_text(), end="")
    return 0
