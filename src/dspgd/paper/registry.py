"""The built-in experiments: one TOML config per paper figure, shipped in ``dspgd/configs``
(the repository's ``configs/`` folder is the same files)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from dspgd._compat import tomllib
from dspgd.errors import ConfigError


def config_dir() -> Path:
    """Folder of the built-in configs."""
    return Path(str(resources.files("dspgd") / "configs"))


def figure_order(name: str) -> tuple:
    """Sort key: paper figures by number (``fig4`` < ``fig11a``), then other names."""
    digits = "".join(ch for ch in name if ch.isdigit())
    return (0, int(digits), name) if name.startswith("fig") and digits else (1, 0, name)


def builtin_names() -> list[str]:
    """Names of the built-in experiments in figure order (``fig4``, ``fig6``, ...)."""
    return sorted((p.stem for p in config_dir().glob("*.toml")), key=figure_order)


def paper_names() -> list[str]:
    """The paper's experiments (``fig*``), in figure order: what ``dspgd paper all`` runs.
    The other built-in experiments (studies beyond the paper) run by name."""
    return [n for n in builtin_names() if figure_order(n)[0] == 0]


def study_names() -> list[str]:
    """The built-in studies that are not one experiment config but several sweeps with an
    analysis of their own (``dspgd/configs/studies/*.toml``, e.g. ``scaling``); they run by
    name, ``dspgd paper scaling``, never with ``paper all``."""
    return sorted(p.stem for p in (config_dir() / "studies").glob("*.toml"))


#: The table that marks a study config, by study: a file with a ``[scaling]`` table is the
#: scaling study (``dspgd.paper.scaling``), one with ``[bandwidth]`` the bandwidth study
#: (``dspgd.paper.bandwidth``); each package has ``load_plan`` and ``run_study``.
STUDY_TABLES = ("scaling", "bandwidth")


def study_kind(doc: dict) -> str | None:
    """Which study a parsed TOML document is (the first of :data:`STUDY_TABLES` it has as a
    table), or None for an experiment config."""
    return next((k for k in STUDY_TABLES if isinstance(doc.get(k), dict)), None)


def study_path(name: str) -> Path:
    """Path of the built-in study ``name``."""
    if name not in study_names():
        raise ConfigError(f"study = {name!r}: unknown (allowed: {', '.join(study_names())})")
    return config_dir() / "studies" / f"{name}.toml"


def builtin_path(name: str) -> Path:
    """Path of the built-in config ``name``."""
    if name not in builtin_names():
        raise ConfigError(f"experiment = {name!r}: unknown (allowed: {', '.join(builtin_names())})")
    return config_dir() / f"{name}.toml"


def select(figure: str) -> list[str]:
    """Experiments for a ``dspgd paper`` argument: ``all`` (the paper's figures, not the
    studies beyond it), a name (``fig11a``, a study such as ``beyond``, or one of
    :func:`study_names` such as ``scaling``) or a figure number
    (``11`` gives ``fig11a`` and ``fig11b``, ``4`` or ``fig4`` gives ``fig4``)."""
    if figure == "all":
        return paper_names()
    if figure in builtin_names() or figure in study_names():
        return [figure]
    names = paper_names()
    key = figure.lower().removeprefix("fig").removeprefix(".")
    exact = [n for n in names if n == f"fig{key}"]
    if exact:
        return exact
    found = [n for n in names if n[3:].rstrip("abcdefgh") == key]
    if not found:
        figs = sorted({n[3:] for n in names}, key=figure_order)
        raise ConfigError(
            f"figure = {figure!r}: not a built-in experiment (allowed: all, {', '.join(figs)}"
            + "".join(f", {n}" for n in builtin_names() if n not in names)
            + "".join(f", {n}" for n in study_names())
            + ")"
        )
    return found


def describe(name: str) -> str:
    """One line: name, paper figure and title."""
    path = study_path(name) if name in study_names() else builtin_path(name)
    exp = tomllib.loads(path.read_text())["experiment"]
    fig = f"Fig. {exp['figure']}" if exp.get("figure") else ""
    return f"{name:8s} {fig:9s} {exp.get('title', '')}"
