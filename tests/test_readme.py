"""The README is short, leads with the two commands a new user runs, and its quickstart runs as
written and prints what it says."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"

#: the two commands that must come first and stay true on a fresh machine
MAIN_JOB = (
    "python3 -m venv .venv && . .venv/bin/activate && pip install . && "
    "dspgd paper fig11b -o dspgd-out"
)
TESTS = (
    'python3 -m venv .venv && . .venv/bin/activate && pip install -q ".[test]" && python -m pytest'
)


def _blocks(language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_is_short_and_leads_with_the_two_commands():
    text = README.read_text()
    assert len(text.splitlines()) <= 90
    first = re.search(r"```(\w*)\n(.*?)```", text, flags=re.S)
    assert first.group(1) == "bash"  # the first code a reader meets is the install
    commands = [line for line in first.group(2).splitlines() if line and line[0] != "#"]
    assert commands == [MAIN_JOB, TESTS]


def test_readme_figure_is_committed():
    figures = re.findall(r"!\[[^\]]*\]\(([^)]+\.png)\)", README.read_text())
    assert len(figures) == 1 and (ROOT / figures[0]).is_file()


def test_readme_links_point_to_files():
    for target in re.findall(r"\]\(([^)#:]+)\)", README.read_text()):
        assert (ROOT / target).exists(), target


def test_readme_main_job_is_a_built_in_experiment():
    """`dspgd paper fig11b` names a built-in experiment with the stated defaults (50 screens)."""
    from dspgd.config import load_config
    from dspgd.paper.registry import builtin_path

    experiment = load_config(builtin_path("fig11b"))["experiment"]
    assert experiment["realizations"] == 50 and "fig11b" in README.read_text()


@pytest.mark.slow
def test_readme_quickstart_runs_and_prints_what_it_says(capsys):
    (block,) = _blocks("python")
    assert len(block.strip().splitlines()) <= 12
    exec(compile(block, str(README), "exec"), {})  # noqa: S102
    printed = capsys.readouterr().out.strip().splitlines()
    claimed = block.strip().splitlines()[-1].lstrip("# ").split(";  ")
    assert [line.split(":")[0] for line in printed] == [line.split(":")[0] for line in claimed]
    # the numbers as printed, within 0.02: another CPU's FFT rounds its last bits otherwise,
    # which SPGD amplifies (docs/benchmarks.md)
    numbers = [[float(x) for x in re.findall(r"\d\.\d+", line)] for line in printed]
    stated = [[float(x) for x in re.findall(r"\d\.\d+", line)] for line in claimed]
    assert len(numbers[0]) == 3 and all(
        abs(a - b) <= 0.02 for row, srow in zip(numbers, stated, strict=True)
        for a, b in zip(row, srow, strict=True)
    )  # fmt: skip
    spgd, dspgd2 = numbers
    assert dspgd2[1] > 0.9 > spgd[2] > spgd[0]  # DSPGD2 converges in 10 iterations, SPGD not in 40
