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
    assert printed == claimed
