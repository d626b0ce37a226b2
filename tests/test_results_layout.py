"""The results file of ``dspgd run`` as a user reads it: the final mirror commands (their
padded layout, units and positions, checked by rebuilding each saved residual map from the
commands, the screen and a mirror built from the stored positions alone), and the CF
attributes that cf_xarray reads, in the NetCDF results and in a sweep's Zarr store."""

from __future__ import annotations

import numpy as np
import pytest

from dspgd.config.build import aberration_from, system_from
from dspgd.config.io import parse_config
from dspgd.config.schema import point_config
from dspgd.optics.deformable_mirror import DeformableMirror
from dspgd.study.netcdf_store import open_results

#: Actuators of each method's mirror, by configuration: N x N centred (spgd, dspgd2-pdi),
#: (N + 1) x (N + 1) Fried (wfc), N = 4 and 8.
COUNTS = {"spgd": (16, 64), "dspgd2-pdi": (16, 64), "wfc": (25, 81)}


@pytest.fixture(scope="module")
def ds(tiny_results):
    return open_results(tiny_results)


def test_final_commands_are_padded_to_the_largest_mirror(ds):
    q = ds["final_commands"]
    assert q.dims == ("method_name", "configuration", "realization", "actuator")
    assert ds.sizes["actuator"] == 81  # the 9 x 9 Fried mirror of the WFC at N = 8
    assert q.attrs["units"] == "rad" and "mirror commands" in q.attrs["long_name"]
    assert ds["actuator_x"].attrs["units"] == "m" and ds["actuator_y"].attrs["units"] == "m"
    for method, counts in COUNTS.items():
        for label, n in zip(ds["configuration"].values, counts, strict=True):
            point = ds.sel(method_name=method, configuration=label)
            assert int(np.isfinite(point["actuator_x"]).sum()) == n, (method, label)
            c = point["final_commands"].values
            assert np.isfinite(c[:, :n]).all() and np.isnan(c[:, n:]).all(), (method, label)
            assert np.abs(c[:, :n]).max() > 0  # three iterations moved every mirror


@pytest.mark.parametrize("method", sorted(COUNTS))
def test_final_commands_rebuild_the_saved_residual_maps(ds, method):
    """screen + mirror phase of the stored commands, piston removed, is the stored residual
    (float32), with the mirror built from the stored actuator positions only."""
    resolved = parse_config(ds.attrs["config"])
    for i, label in enumerate(ds["configuration"].values):
        point = ds.sel(method_name=method, configuration=label)
        x = point["actuator_x"].values
        n = int(np.isfinite(x).sum())
        side = int(round(np.sqrt(n)))
        pitch = float(x[1] - x[0])
        cfg = point_config(resolved, method, i)
        system = system_from(cfg)
        dm = DeformableMirror(system.pupil, side, cfg["mirror"]["coupling"], pitch=pitch)
        # row-major (x fastest), centred on the optical axis
        np.testing.assert_allclose(dm.actuator_xy[:, 0], x[:n], atol=1e-12)
        np.testing.assert_allclose(dm.actuator_xy[:, 1], point["actuator_y"].values[:n], atol=1e-12)
        r = [int(v) for v in point["map_realization"].values]
        screen = aberration_from(cfg, system, r).phase(np.array([0]))[:, 0]
        commands = point["final_commands"].sel(realization=r).values[:, :n]
        phase = screen + dm.phase(commands.astype(np.float32))
        mask = system.pupil.mask
        phase -= phase[:, mask].mean(axis=1)[:, None, None]
        stored = point["residual"].values
        assert np.isnan(stored[:, ~mask]).all()
        np.testing.assert_allclose(phase[:, mask], stored[:, mask], atol=1e-5, rtol=0)


def test_cf_xarray_finds_the_axes_and_the_realization(ds):
    cf_xarray = pytest.importorskip("cf_xarray", minversion="0.10")
    assert cf_xarray  # registers the .cf accessor
    assert ds.attrs["Conventions"] == "CF-1.10"
    assert ds.cf.axes == {"X": ["x"], "Y": ["y"]}
    assert ds.cf.standard_names == {"realization": ["realization"]}
    assert {"X", "Y", "realization"} <= set(ds.cf.keys())
    assert ds.cf["realization"].name == "realization"
    assert ds.cf["X"].attrs["long_name"].startswith("pupil pixel column")
    for name in ("iteration", "realization", "method_name", "configuration", "y", "x",
                 "map_realization", "actuator"):  # fmt: skip
        assert ds[name].attrs.get("long_name"), name
    for name in ds.data_vars:
        assert ds[name].attrs.get("units") and ds[name].attrs.get("long_name"), name
    # a per-realization statistic through the CF name of the realization axis
    mean = ds["strehl"].cf.mean("realization")
    np.testing.assert_array_equal(mean.values, ds["strehl"].mean("realization").values)


def test_cf_xarray_reads_a_sweep_store(tmp_path):
    pytest.importorskip("cf_xarray", minversion="0.10")
    pytest.importorskip("zarr")
    from dspgd.config.sweep import parse_sweep
    from dspgd.study.zarr_store import open_store, prepare

    sweep = parse_sweep(
        '[experiment]\nname = "s"\nmethods = ["spgd"]\niterations = 3\n[pupil]\nn_pix = 32\n'
        '[sweep]\nrealizations = 2\n[sweep.axes]\n"mirror.n_actuators" = [4, 8]\n'
    )
    assert prepare(tmp_path / "s.zarr", sweep)  # created whole, no task run
    with open_store(tmp_path / "s.zarr") as store:
        assert store.attrs["Conventions"] == "CF-1.10"
        assert store.cf.standard_names == {"realization": ["realization"]}
        assert store["iteration"].attrs["units"] == "1"
        axis = store["mirror.n_actuators"].attrs["long_name"]
        assert axis.startswith("mirror.n_actuators: actuators across")
        for name in store.data_vars:
            assert store[name].attrs.get("units") and store[name].attrs.get("long_name"), name
        assert "final_commands" not in store  # not swept: see dspgd.quantities
        assert store.attrs["checksum_scheme"] == 2  # task checksums bound to their task
        assert store.attrs["content_digest"].startswith("dspgd-sha256-v1:")


def test_results_and_parts_carry_their_content_digest(ds, tiny_results):
    """The global attribute ``content_digest``: the scheme and a SHA-256 over the content as
    it reads back (recomputed here from the Dataset, without the attribute)."""
    import hashlib

    from dspgd.study.integrity import DIGEST_ATTR, dataset_digest
    from dspgd.study.netcdf_store import NetCDFStore

    stored = ds.attrs[DIGEST_ATTR]
    scheme, _, hexdigest = stored.partition(":")
    assert scheme == "dspgd-sha256-v1" and len(hexdigest) == 64
    assert stored == dataset_digest(ds)  # open_results checked it; the attribute is skipped
    parts = sorted((tiny_results.parent / "tiny.parts").glob("*.nc"))
    assert len(parts) == 6 and NetCDFStore(tiny_results.parent, "tiny").verify() == []
    for part in parts:  # the .sha256 beside each part: the SHA-256 of its bytes
        sha = part.with_name(part.name + ".sha256").read_text().split()
        assert sha == [hashlib.sha256(part.read_bytes()).hexdigest(), part.name]


def test_the_gains_each_curve_used_are_in_the_results(tmp_path):
    from dspgd._compat import tomllib
    from dspgd.config.io import load_config, parse_config
    from dspgd.methods import get_method
    from dspgd.study.experiment import run_experiment

    text = (
        '[experiment]\nname = "gains"\nmethods = ["spgd", "modal-sensorless"]\n'
        "realizations = 2\niterations = 2\n[pupil]\nn_pix = 32\n[mirror]\nn_actuators = 4\n"
        "[gains.spgd]\ngamma = 32.0\n"
        '[[configuration]]\nlabel = "base"\n'
        '[[configuration]]\nlabel = "hot"\nset = { "gains.spgd.gamma" = 96.0 }\n'
    )
    ds = run_experiment(parse_config(text), tmp_path)
    gamma = ds["gain_gamma"].sel(method_name="spgd").values
    assert list(gamma) == [32.0, 96.0]  # per configuration, the gain in force
    tau = get_method("spgd").gain("tau").default
    assert list(ds["gain_tau"].sel(method_name="spgd").values) == [tau, tau]  # its default
    assert np.isnan(ds["gain_gamma"].sel(method_name="modal-sensorless").values).all()
    bias = get_method("modal-sensorless").gain("bias")
    assert ds["gain_bias"].sel(method_name="modal-sensorless").values[0] == bias.default
    assert ds["gain_bias"].attrs["units"] == (bias.units or "1")
    # resolved.toml lists every gain in force, and reproduces the same numbers
    resolved = tomllib.loads((tmp_path / "gains.resolved.toml").read_text())
    assert resolved["gains"]["spgd"] == {"gamma": 32.0, "tau": tau}
    assert set(resolved["gains"]["modal-sensorless"]) == set(
        get_method("modal-sensorless").gain_names
    )
    again = run_experiment(load_config(tmp_path / "gains.resolved.toml"), tmp_path / "again")
    np.testing.assert_array_equal(again["strehl"].values, ds["strehl"].values)
