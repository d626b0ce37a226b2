"""History: to_xarray (units, long_name, dims), save/load round trip through a real NetCDF
file, and plot (the drawn mean is the mean over realizations)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import xarray as xr  # noqa: E402

from dspgd import History, Pupil, StaticAberration, System, build, run_loop, zernike_screens  # noqa: E402


@pytest.fixture(scope="module")
def history() -> History:
    pupil = Pupil(n_pix=32)
    static, _ = zernike_screens(pupil, 6.0, batch=3, seed=2, target_rms=1.0)
    plant, controller = build(
        "dspgd2-pdi", StaticAberration(static), System().with_(n_pix=32, n_actuators=4)
    )
    return run_loop(plant, controller, iterations=6, seed=0)


def test_to_xarray_dims_units_and_values(history):
    ds = history.to_xarray()
    assert ds.attrs["Conventions"].startswith("CF-")
    assert ds["strehl"].dims == ("realization", "iteration")
    assert ds["frames"].dims == ("iteration",)
    assert ds["final_commands"].dims == ("realization", "actuator")
    assert ds.sizes == {"realization": 3, "iteration": 7, "actuator": 16}
    for name in ds.data_vars:
        assert ds[name].attrs["units"] and ds[name].attrs["long_name"], name
    assert ds["residual_rms"].attrs["units"] == "rad"
    np.testing.assert_array_equal(ds["strehl"].values, history.strehl)
    assert ds.attrs["controller"] == history.attrs["controller"]


def test_save_and_load_round_trip(history, tmp_path):
    path = tmp_path / "history.nc"
    history.save(path)
    with xr.open_dataset(path) as ds:  # an ordinary NetCDF file for any reader
        assert ds["strehl"].attrs["long_name"].startswith("Strehl")
    back = History.load(path)
    for name, a in history.arrays().items():
        np.testing.assert_array_equal(getattr(back, name), a)
    np.testing.assert_array_equal(back.frames, history.frames)
    np.testing.assert_array_equal(back.final_commands, history.final_commands)
    assert back.attrs["seed"] == 0 and back.iterations == history.iterations


def test_plot_draws_the_mean_and_a_band(history, tmp_path):
    ax = history.plot()
    line = ax.get_lines()[0]
    np.testing.assert_allclose(line.get_ydata(), history.strehl.mean(axis=0), rtol=1e-12)
    labels = ax.get_legend_handles_labels()[1]
    assert any("3 realizations (fewer than 10" in t for t in labels)
    ax2 = history.plot("residual_rms", x="frames")
    np.testing.assert_array_equal(ax2.get_lines()[0].get_xdata(), history.frames)
    assert ax2.get_ylabel().endswith("(rad)")
    ax.figure.savefig(tmp_path / "h.png")
    assert (tmp_path / "h.png").stat().st_size > 5000
    plt.close("all")


def test_plot_rejects_unknown_quantity(history):
    with pytest.raises(ValueError, match="quantity = 'nope'"):
        history.plot("nope")


@pytest.mark.parametrize("quantity", ["strehl", "fitting_limit_now", "residual_rms"])
def test_plot_keeps_its_labels_inside_the_figure(quantity):
    import matplotlib

    matplotlib.use("Agg")
    b, n = 3, 5
    rng = np.random.default_rng(0)
    h = History(
        strehl=rng.uniform(0.2, 0.9, (b, n + 1)), strehl_on_axis=rng.uniform(0.2, 0.9, (b, n + 1)),
        metric=rng.uniform(0.2, 0.9, (b, n + 1)), residual_rms=rng.uniform(0.1, 1, (b, n + 1)),
        eta=np.full((b, n + 1), np.nan), eta_step=np.full((b, n + 1), np.nan),
        frames=np.arange(n + 1) * 2, fitting_limit_now=rng.uniform(0.8, 0.9, (b, n + 1)),
    )  # fmt: skip
    ax = h.plot(quantity)
    fig = ax.figure
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    for label in (ax.yaxis.label, ax.xaxis.label):
        box = label.get_window_extent(renderer)
        assert box.y0 >= fig.bbox.y0 - 0.5 and box.y1 <= fig.bbox.y1 + 0.5, quantity
        assert box.x0 >= fig.bbox.x0 - 0.5 and box.x1 <= fig.bbox.x1 + 0.5, quantity
