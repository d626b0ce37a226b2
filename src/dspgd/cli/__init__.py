"""The command line, ``dspgd``: one module per subcommand, :mod:`~dspgd.cli.main` dispatches.

Run ``dspgd --help`` for the list of subcommands.
"""

from __future__ import annotations

from dspgd.cli.main import main

__all__ = ["main"]
