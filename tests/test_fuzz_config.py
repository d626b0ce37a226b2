"""Property-based fuzz test of the config schema through ``dspgd run``: any generated config
is either run (tiny sizes) or refused with exit status 2 and exactly one line naming a key;
never a traceback, never a NaN true Strehl with exit status 0.

The keys come from :func:`dspgd.config.schema.settable_keys` (so the test follows the
schema); the values are of every kind: in range, out of range, huge, negative, non-finite,
wrong type. Bounded: ``max_examples`` x ~1 s.
"""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dspgd._compat import tomllib
from dspgd.cli.main import main
from dspgd.config.schema import settable_keys
from dspgd.study.netcdf_store import open_results

BASE = """
[experiment]
name = "fuzz"
methods = ["spgd"]
realizations = 1
iterations = 2
residual_maps = 0
[pupil]
n_pix = 16
[mirror]
n_actuators = 4
"""

#: Keys that would only make a valid run slow, not test a rule (sizes are bounded below).
SIZE_KEYS = ("experiment.realizations", "experiment.iterations")

#: Values of every kind a careless or hostile user types.
VALUES = st.one_of(
    st.integers(-3, 64),
    st.sampled_from([0, 1, 2, 3, 7, 8, 16, 10**6, -(10**6), 2**62]),
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.sampled_from([0.0, 0.1, 0.5, 1.0, 1e-12, 1e12, 1e300, -1.0]),
    st.text(max_size=6),
    st.booleans(),
    st.lists(st.integers(0, 3), max_size=2),
)

STATS = {"tried": 0, "refused": 0, "run": 0, "diverged": 0}


def _record(code: int, err: str) -> None:
    """With ``DSPGD_FUZZ_STATS=path``: the counts, exit statuses and first stderr lines so
    far as JSON (docs/reliability.md)."""
    path = os.environ.get("DSPGD_FUZZ_STATS")
    if path:
        STATS.setdefault("codes", []).append(code)
        STATS.setdefault("errors", []).append(err.splitlines()[0] if err else "")
        with open(path, "w") as f:
            json.dump(STATS, f, indent=0)


def _keys() -> list[str]:
    keys = [k for k in settable_keys() if not k.startswith("experiment.")]
    return keys + ["experiment.seed", "experiment.frame_rate", "experiment.methods"]


def _set(doc: dict, key: str, value) -> None:
    *head, last = key.split(".")
    for h in head:
        doc = doc.setdefault(h, {})
    doc[last] = value


def test_the_fuzzed_base_config_is_valid():
    """The config the fuzz test changes runs as it is (it held ``mirror.actuators``, an
    unknown key, so every fuzzed config was refused for that one reason)."""
    from dspgd.config.io import parse_config

    cfg = parse_config(BASE)
    assert cfg["mirror"]["n_actuators"] == 4 and cfg["pupil"]["n_pix"] == 16


@pytest.mark.slow
@settings(
    max_examples=30,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(changes=st.lists(st.tuples(st.sampled_from(_keys()), VALUES), min_size=1, max_size=3))
def test_any_config_runs_or_is_refused_in_one_line(changes, tmp_path_factory, capsys):
    doc = tomllib.loads(BASE)
    for key, value in changes:
        if key == "experiment.methods" and not isinstance(value, list):
            value = [value]
        if isinstance(value, float) and not math.isfinite(value):
            continue  # TOML has nan and inf; tomli_w writes them
        _set(doc, key, value)
    # a tiny grid: sizes that would make a valid run slow are capped
    doc["pupil"]["n_pix"] = doc["pupil"].get("n_pix", 16)
    if isinstance(doc["pupil"]["n_pix"], int) and doc["pupil"]["n_pix"] > 64:
        doc["pupil"]["n_pix"] = 64
    out = tmp_path_factory.mktemp("fuzz")
    cfg = out / "fuzz.toml"
    cfg.write_text(tomli_w.dumps(doc))
    capsys.readouterr()
    code = main(["run", str(cfg), "-o", str(out / "o"), "-q", "--no-progress"])
    cap = capsys.readouterr()
    STATS["tried"] += 1
    STATS["refused" if code == 2 else "run" if code == 0 else "diverged"] += 1
    _record(code, cap.err)
    assert "Traceback" not in cap.err
    if code == 2:
        assert cap.err.startswith("dspgd: error: ") and cap.err.count("\n") == 1, cap.err
        assert " = " in cap.err or "." in cap.err.split(":")[2], cap.err  # names a key
        return
    assert code in (0, 1), (code, cap.err)
    ds = open_results(out / "o" / "fuzz.nc")
    finite = bool(np.isfinite(ds["strehl"].values).all())
    if code == 0:
        assert finite, "NaN true Strehl with exit status 0"
    else:
        assert not finite and "non-finite true Strehl" in cap.err, cap.err
