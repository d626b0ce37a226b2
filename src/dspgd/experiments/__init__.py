"""The paper's experiments as config files, and the machinery to run, store, plot and judge
them (``dspgd run`` / ``dspgd paper``)."""

from dspgd.experiments.io import config_to_toml, load_config, open_results, parse_config
from dspgd.experiments.runner import QUANTITIES, Point, points, run_experiment, run_point
from dspgd.experiments.schema import SCHEMA, ConfigError, resolve

__all__ = [
    "QUANTITIES",
    "SCHEMA",
    "ConfigError",
    "Point",
    "config_to_toml",
    "load_config",
    "open_results",
    "parse_config",
    "points",
    "resolve",
    "run_experiment",
    "run_point",
]
