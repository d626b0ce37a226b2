"""A study's own settings ([scaling], [bandwidth]) are bounded like every other config value:
a non-finite or 400-digit number is one line with the value cut, for both studies."""

from __future__ import annotations

import math

import pytest

from dspgd.config.settings import check_number, check_numbers
from dspgd.errors import ConfigError
from dspgd.paper import registry
from dspgd.paper.bandwidth import load_plan as bandwidth_plan
from dspgd.paper.scaling import load_plan as scaling_plan


@pytest.mark.parametrize("value", [math.inf, math.nan, 10**400, -(10**400), True, "3"])
def test_a_number_that_cannot_be_one_is_refused_in_one_line(value):
    with pytest.raises(ConfigError) as err:
        check_number("study.x", value, 0.0)
    text = str(err.value)
    assert text.startswith("study.x = ") and "\n" not in text and len(text) < 200
    assert check_number("study.x", 2.5, 0.0, maximum=3.0) == 2.5


def test_lists_are_finite_distinct_and_sorted():
    assert check_numbers("study.n", [16, 8, 12], 2, integer=True) == [8, 12, 16]
    for bad in ([8, 8], [], [8, math.inf], [8, 10**30], [1]):
        with pytest.raises(ConfigError, match="non-empty list of distinct"):
            check_numbers("study.n", bad, 2, integer=bad != [8, math.inf])


@pytest.mark.parametrize(
    ("name", "load"), [("scaling", scaling_plan), ("bandwidth", bandwidth_plan)]
)
def test_a_huge_setting_in_a_study_file_is_one_cut_line(name, load, tmp_path):
    text = registry.study_path(name).read_text()
    key = "bootstrap = " if name == "scaling" else None
    if key is None:  # the bandwidth study's first numeric setting of its table
        lines = text.splitlines()
        start = lines.index("[bandwidth]")
        i = next(k for k in range(start + 1, len(lines))
                 if "=" in lines[k] and lines[k].split("=")[1].strip()[:1].isdigit())  # fmt: skip
        key = lines[i].split("=")[0].strip() + " = "
    lines = text.splitlines()
    i = next(k for k, line in enumerate(lines) if line.startswith(key))
    lines[i] = key + "1" * 400
    path = tmp_path / "study.toml"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ConfigError) as err:
        load(path)
    text = str(err.value)
    assert "\n" not in text and "(400 digits)" in text and len(text) < 300
