"""Fixtures shared by several test modules."""

from __future__ import annotations

import pytest

#: The reduced run of every paper experiment that the reference test compares (3 screens,
#: 30 iterations, two curves at a time): made once per test session and shared by the
#: reference test, the output checks of test_experiments and the figure checks.
REDUCED = {"realizations": 3, "iterations": 30}


@pytest.fixture(scope="session")
def paper_reduced(tmp_path_factory):
    """Output folder of ``dspgd paper all --screens 3 --iterations 30 -j 2``."""
    from dspgd.cli import main

    out = tmp_path_factory.mktemp("paper-reduced")
    screens, iterations = str(REDUCED["realizations"]), str(REDUCED["iterations"])
    argv = ["paper", "all", "-o", str(out), "--screens", screens, "--iterations", iterations,
            "-j", "2", "-q", "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    return out
