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


# --- every settable key, walked from the schema, with hostile values -----------------------

#: Hostile values of every kind: non-finite, signed zero, beyond 64 bits and float64, wrong
#: types (a string, a list, a bool, a table).
HOSTILE = [
    math.inf, -math.inf, math.nan, -0.0, 10**400, -(10**400), 2**63, -(2**63) - 1, 1e300,
    -1e300, "x" * 2000, "1", [1, 2], True, {"a": 1},
]  # fmt: skip


def _schema_keys() -> list[str]:
    """Every key of :data:`dspgd.config.schema.SCHEMA` and every gain of every method."""
    from dspgd.config.schema import SCHEMA
    from dspgd.methods import get_method, method_names

    keys = [f"{s}.{k}" for s, fields in SCHEMA.items() for k in fields]
    return keys + [f"gains.{m}.{g}" for m in method_names() for g in get_method(m).gain_names]


def _hostile_doc(key: str, value) -> dict:
    doc = tomllib.loads(BASE)
    if key.startswith("gains."):
        doc["experiment"]["methods"] = [key.split(".")[1]]
    if key == "experiment.name":
        doc["experiment"].pop("name")
    _set(doc, key, value)
    return doc


def _outcome(key: str, value) -> str:
    """``"refused"`` (one-line ConfigError naming the key) or ``"accepted"``; anything else
    fails the test."""
    from dspgd.config.io import parse_config
    from dspgd.errors import ConfigError

    text = tomli_w.dumps(_hostile_doc(key, value))
    try:
        parse_config(text, "fuzz.toml")
    except ConfigError as err:
        msg = str(err)
        assert "\n" not in msg and len(msg) < 600, (key, msg[:300])
        assert key in msg or key.rsplit(".", 1)[-1] in msg, (key, msg)
        return "refused"
    return "accepted"


def test_every_settable_key_refuses_hostile_values_in_one_line():
    """Each key of the schema (and each gain) with each hostile value: a one-line
    ConfigError naming the key, or a clean config; never another exception (a 400-digit
    integer used to raise OverflowError in 60 of the 97 float keys)."""
    outcomes = {(k, repr(v)[:20]): _outcome(k, v) for k in _schema_keys() for v in HOSTILE}
    refused = [k for k, o in outcomes.items() if o == "refused"]
    assert len(outcomes) == len(_schema_keys()) * len(HOSTILE)
    # the numbers beyond 64 bits / float64, non-finite ones and tables are refused everywhere
    for k in _schema_keys():
        for v in (10**400, -(10**400), math.inf, math.nan, {"a": 1}, "x" * 2000):
            assert (k, repr(v)[:20]) in refused, (k, v)


def _sample() -> list[tuple[str, object]]:
    """A deterministic sample of (key, hostile value) across the kinds, for the CLI."""
    keys = _schema_keys()
    return [(keys[(7 * i) % len(keys)], HOSTILE[i % len(HOSTILE)]) for i in range(24)]


@pytest.mark.parametrize(("key", "value"), _sample(), ids=lambda x: repr(x)[:24])
def test_hostile_values_through_the_command_line(key, value, tmp_path, capsys):
    """Through ``dspgd run`` in-process: exit status 2 and one line on stderr naming the
    key, or a correct run (exit 0 with finite Strehls, or exit 1 saying the run diverged)."""
    cfg = tmp_path / "fuzz.toml"
    cfg.write_text(tomli_w.dumps(_hostile_doc(key, value)))
    expected = _outcome(key, value)
    capsys.readouterr()
    code = main(["run", str(cfg), "-o", str(tmp_path / "o"), "-q", "--no-progress"])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    if expected == "refused":
        assert code == 2 and err.startswith("dspgd: error: ") and err.count("\n") == 1, err
        assert not (tmp_path / "o").exists()  # nothing ran
        return
    assert code in (0, 1), (code, err)
    strehl = open_results(tmp_path / "o" / "fuzz.nc")["strehl"].values
    assert np.isfinite(strehl).all() or "non-finite true Strehl" in err
