"""Fixtures shared by several test modules."""

from __future__ import annotations

import os

import pytest

#: The reduced run of every paper experiment that the reference test compares (3 screens,
#: 30 iterations, two curves at a time): made once per test session and shared by the
#: reference test, the output checks of test_experiments and the figure checks.
REDUCED = {"realizations": 3, "iterations": 30}


@pytest.fixture(scope="session")
def paper_reduced(tmp_path_factory):
    """Output folder of ``dspgd paper all --screens 3 --iterations 30 -j 2``, on scipy.fft.

    The stored reference (tests/test_paper_reference.py) was made with scipy.fft: FFTW's other
    rounding (~1e-7 of the peak) is amplified by the SPGD loops to ~1e-2 in the Strehl of a
    screen, so the reference is checked on the FFT library that made it (the default FFTW
    path is checked against it statistically, ``test_fftw_default_agrees_with_reference``).
    """
    from dspgd.cli.main import main

    out = tmp_path_factory.mktemp("paper-reduced")
    screens, iterations = str(REDUCED["realizations"]), str(REDUCED["iterations"])
    argv = ["paper", "all", "-o", str(out), "--screens", screens, "--iterations", iterations,
            "-j", "2", "-q", "--no-progress"]  # fmt: skip
    saved = os.environ.get("DSPGD_FFT_BACKEND")
    os.environ["DSPGD_FFT_BACKEND"] = "scipy"  # inherited by the -j 2 pool workers
    try:
        assert main(argv) == 0
    finally:
        if saved is None:
            del os.environ["DSPGD_FFT_BACKEND"]
        else:
            os.environ["DSPGD_FFT_BACKEND"] = saved
    return out


#: A tiny experiment whose methods drive mirrors of three sizes: 4x4 and 8x8 centred mirrors
#: (spgd, dspgd2-pdi) and the WFC's 5x5 and 9x9 Fried mirrors, in two configurations.
TINY_EXPERIMENT = """
[experiment]
name = "tiny"
methods = ["spgd", "dspgd2-pdi", "wfc"]
realizations = 2
iterations = 3
residual_maps = 2
[pupil]
n_pix = 32
[mirror]
n_actuators = 4
[[configuration]]
label = "4x4"
[[configuration]]
label = "8x8 R=0.1"
set = { "mirror.n_actuators" = 8, "noise.metric" = 0.1 }
"""


@pytest.fixture(scope="session")
def tiny_results(tmp_path_factory):
    """Results file of ``dspgd run`` on :data:`TINY_EXPERIMENT` (made once per session and
    shared by the export and results-layout tests)."""
    from dspgd.cli.main import main

    out = tmp_path_factory.mktemp("tiny")
    (out / "tiny.toml").write_text(TINY_EXPERIMENT)
    assert main(["run", str(out / "tiny.toml"), "-o", str(out / "run"), "-q", "--no-progress"]) == 0
    return out / "run" / "tiny.nc"


#: Session fixtures that are costly to build: under pytest-xdist (``-n 2``, the default in
#: pyproject.toml) every test that uses one runs on one worker, so each is built once.
SHARED_FIXTURES = ("paper_reduced", "tiny_results")


def pytest_collection_modifyitems(config, items):
    """Group the tests of each costly session fixture for ``--dist loadgroup``."""
    for item in items:
        for name in SHARED_FIXTURES:
            if name in getattr(item, "fixturenames", ()):
                item.add_marker(pytest.mark.xdist_group(name))
                break
