"""Figures: every built-in experiment renders in PNG, PDF and SVG with nothing clipped (checked
on the saved image: its outer margin is blank), the paper's method names in the legends, a
visible note under 10 realizations, the frames axis, and residual maps on one shared, robust
colour scale in metres across the pupil."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.image as mpimg  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from dspgd.config.io import load_config  # noqa: E402
from dspgd.paper import figures  # noqa: E402
from dspgd.paper.figures import PAPER_NAMES, plot_experiment  # noqa: E402
from dspgd.paper.registry import builtin_path, paper_names  # noqa: E402
from dspgd.study.experiment import run_experiment  # noqa: E402
from dspgd.study.netcdf_store import open_results

TINY = """
[experiment]
name = "tiny"
title = "A deliberately long title that would be cut off at both edges of a narrow figure"
methods = ["spgd", "dspgd2-pdi"]
realizations = 3
iterations = 3
residual_maps = 2
quantities = ["strehl", "eta"]
[pupil]
n_pix = 32
[mirror]
n_actuators = 4
[[configuration]]
label = "4x4"
[[configuration]]
label = "R=0.1"
set = { "noise.metric" = 0.1 }
"""


def assert_not_clipped(png) -> np.ndarray:
    """The saved image's outer 3-pixel frame is blank white: no text, line or title touches or
    crosses the canvas edge (a clipped element would reach it)."""
    img = mpimg.imread(png)[..., :3]
    frame = np.concatenate(
        [img[:3].reshape(-1, 3), img[-3:].reshape(-1, 3),
         img[:, :3].reshape(-1, 3), img[:, -3:].reshape(-1, 3)]
    )  # fmt: skip
    assert frame.min() > 0.99, f"{png}: something reaches the edge of the canvas"
    return img


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("figs")
    (out / "tiny.toml").write_text(TINY)
    cfg = load_config(out / "tiny.toml")
    return run_experiment(cfg, out / "run", progress=False, log=lambda m: None)


def test_curves_png_300_dpi_not_clipped(tiny, tmp_path):
    path = plot_experiment(tiny, tmp_path / "tiny.png")
    img = assert_not_clipped(path)
    assert img.shape[1] > 2000  # 2 panels x 4.6 in at 300 dpi


@pytest.mark.parametrize("fmt, magic", [("pdf", b"%PDF"), ("svg", b"<?xml")])
def test_vector_formats(tiny, tmp_path, fmt, magic):
    path = plot_experiment(tiny, tmp_path / "tiny.png", format=fmt)
    assert path.suffix == f".{fmt}" and path.read_bytes()[:5].startswith(magic)


def test_bad_format_is_refused(tiny, tmp_path):
    with pytest.raises(ValueError, match="format = 'gif'"):
        plot_experiment(tiny, tmp_path / "tiny.gif")


def test_legends_use_the_papers_names_and_note_few_realizations(tiny, tmp_path):
    with matplotlib.rc_context({"svg.fonttype": "none"}):  # keep text as text in the SVG
        svg = plot_experiment(tiny, tmp_path / "t.svg").read_text()
    assert PAPER_NAMES["dspgd2-pdi"] in svg and PAPER_NAMES["spgd"] in svg
    assert "dspgd2-pdi" not in svg
    assert "only 3 realizations (&lt; 10): indicative" in svg


def test_frames_axis_plots_against_frames(tiny):
    fig = figures._curves(tiny, ["strehl"], "single", plt, "frames")
    ax = fig.axes[0]
    mdim, cdim = figures._dims(tiny)
    frames = tiny["frames"].isel({mdim: 1, cdim: 0}).values
    pdi = PAPER_NAMES["dspgd2-pdi"]  # the registry label, its mirror, then the configuration
    line = next(ln for ln in ax.get_lines()
                if ln.get_label().startswith(pdi + " (") and "[4x4" in ln.get_label())  # fmt: skip
    np.testing.assert_array_equal(line.get_xdata(), frames)
    assert "frames" in ax.get_xlabel()
    plt.close(fig)


def test_residual_maps_share_one_robust_scale_in_metres(tiny):
    ds = tiny.copy()
    ds.attrs = {**ds.attrs, "config": ds.attrs["config"].replace('plot = "curves"', "")}
    fig = figures._residual_maps(ds, plt, wavelength=1.0e-6)
    images = [im for ax in fig.axes for im in ax.get_images()]
    assert len(images) == 4  # 2 methods x 2 maps
    mdim, cdim = figures._dims(ds)
    res = ds["residual"].isel({cdim: 0}).values * 1.0e-6 / (2 * np.pi)
    expected = np.percentile(np.abs(res[np.isfinite(res)]), 99)
    for im in images:
        assert im.get_clim() == pytest.approx((-expected, expected), rel=1e-9)
        assert im.get_extent() == pytest.approx([-0.4, 0.4, -0.4, 0.4])  # D = 0.8 m
    assert "(m)" in fig.axes[-1].get_ylabel()  # the one colour bar
    plt.close(fig)


@pytest.fixture(scope="module")
def paper_tiny(paper_reduced):
    """Every built-in experiment's results and figure (the session's reduced paper run)."""
    return paper_reduced


@pytest.mark.slow
@pytest.mark.parametrize("name", paper_names())
def test_every_builtin_figure_renders_unclipped(paper_tiny, tmp_path, name):
    ds = open_results(paper_tiny / f"{name}.nc")
    assert_not_clipped(paper_tiny / f"{name}.png")  # the one the CLI wrote
    for fmt in ("pdf", "svg"):
        assert plot_experiment(ds, tmp_path / f"{name}.png", format=fmt).stat().st_size > 5000
    cfg = load_config(builtin_path(name))
    if cfg["experiment"]["plot"] == "curves":
        assert_not_clipped(plot_experiment(ds, tmp_path / f"{name}-frames.png", x="frames"))


def test_report_warns_under_ten_realizations(tiny, tmp_path):
    from dspgd.paper.report import write_report
    from dspgd.study.netcdf_store import write_results

    ds = tiny.copy()
    ds.attrs = {
        **ds.attrs,
        "config": ds.attrs["config"].replace('name = "tiny"', 'name = "fig11a"'),
    }
    write_results(tmp_path / "fig11a.nc", ds)  # the claims of Fig. 11(a) judged on 3 realizations
    text = write_report(tmp_path).read_text()
    assert "> **Caveat:** only 3 realizations (< 10): indicative." in text
    assert "1 figure(s) from fewer than 10 realizations" in text
    verdicts = [ln for ln in text.splitlines() if ln.count("**") >= 2 and ln.startswith("| §")]
    assert verdicts and all("(3 realizations: indicative)" in ln for ln in verdicts)


def test_each_curve_names_the_mirror_it_drives_and_its_fitting_limit_is_marked(tmp_path):
    from dspgd.config.io import parse_config
    from dspgd.study.experiment import run_experiment

    cfg = parse_config(
        '[experiment]\nname = "mirrors"\nmethods = ["dspgd2-pdi", "dspgd2-sh"]\n'
        "realizations = 2\niterations = 2\n[pupil]\nn_pix = 32\n[mirror]\nn_actuators = 4\n"
    )
    ds = run_experiment(cfg, tmp_path)
    fig = figures._curves(ds, ["strehl"], "single", plt, "iteration")
    ax = fig.axes[0]
    labels = [ln.get_label() for ln in ax.get_lines() if not ln.get_label().startswith("_")]
    assert labels == [f"{PAPER_NAMES['dspgd2-pdi']} (4 x 4)",
                      f"{PAPER_NAMES['dspgd2-sh']} (5 x 5 Fried)"]  # fmt: skip
    # one dotted line per curve at its fitting limit
    dotted = sorted(ln.get_ydata()[0] for ln in ax.get_lines() if ln.get_linestyle() == ":")
    limits = sorted(float(ds["fitting_limit"].isel(method_name=i, configuration=0).mean())
                    for i in range(2))  # fmt: skip
    np.testing.assert_allclose(dotted, limits)
    plt.close(fig)
