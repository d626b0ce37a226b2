"""``dspgd list``: the built-in experiments and studies, one line each."""

from __future__ import annotations

import argparse


def add_parser(subparsers) -> None:
    """Add ``dspgd list`` to the argparse sub-parsers ``subparsers``."""
    subparsers.add_parser("list", help="list the built-in experiments, one line each")


def command(args: argparse.Namespace) -> int:
    """Print one line per built-in experiment and study; returns 0."""
    from dspgd.paper import registry

    for name in [*registry.builtin_names(), *registry.study_names()]:
        print(registry.describe(name))
    return 0
