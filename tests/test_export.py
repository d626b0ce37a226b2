"""dspgd export RESULTS.nc --fits: real FITS files read back with astropy; the PSF checked
against Parseval and the on-axis intensity computed here from the residual map."""

from __future__ import annotations

import numpy as np
import pytest

fits = pytest.importorskip("astropy.io.fits")

from dspgd.cli.main import main  # noqa: E402
from dspgd.config.io import parse_config  # noqa: E402
from dspgd.optics.pupil import Pupil  # noqa: E402
from dspgd.study.netcdf_store import atomic_to_netcdf, netcdf_encoding, open_results  # noqa: E402

#: The results variables of the final mirror commands (absent from files of older versions).
COMMAND_VARIABLES = ["final_commands", "actuator_x", "actuator_y"]


@pytest.fixture(scope="module")
def results(tiny_results):
    """The shared tiny results file (conftest.TINY_EXPERIMENT): spgd, dspgd2-pdi and wfc on a
    4x4 and an 8x8 R=0.1 configuration."""
    return tiny_results


def test_export_writes_one_fits_per_curve_with_the_config(results, tmp_path, capsys):
    assert main(["export", str(results), "--fits", "-o", str(tmp_path / "fits")]) == 0
    files = sorted((tmp_path / "fits").glob("*.fits"))
    assert [f.name for f in files] == [
        "tiny_dspgd2-pdi_4x4.fits", "tiny_dspgd2-pdi_8x8_R_0.1.fits",
        "tiny_spgd_4x4.fits", "tiny_spgd_8x8_R_0.1.fits",
        "tiny_wfc_4x4.fits", "tiny_wfc_8x8_R_0.1.fits",
    ]  # fmt: skip
    assert capsys.readouterr().out.count(".fits") == 6
    ds = open_results(results)
    with fits.open(tmp_path / "fits" / "tiny_spgd_8x8_R_0.1.fits") as hdul:
        h = hdul[0].header
        assert h["METHOD"] == "spgd" and h["CONFLAB"] == "8x8 R=0.1" and h["EXPERIM"] == "tiny"
        assert h["NREAL"] == 2 and h["NITER"] == 3
        assert h["DSPGD MIRROR N_ACTUATORS"] == 8  # the configuration's setting applied
        assert h["DSPGD NOISE METRIC"] == 0.1 and h["DSPGD PUPIL N_PIX"] == 32
        text = "\n".join(hdul["CONFIG"].data["LINE"])
        assert parse_config(text) == parse_config(ds.attrs["config"])
        strehl = ds["strehl"].isel({ds["strehl"].dims[0]: 0, ds["strehl"].dims[1]: 1}).values
        np.testing.assert_array_equal(hdul["STREHL"].data, strehl)
        assert hdul["STREHL"].header["BUNIT"] == "1"
        assert hdul["STREHL"].header["DIMNAME1"] == "iteration"
        res = ds["residual"].isel({ds["strehl"].dims[0]: 0, ds["strehl"].dims[1]: 1}).values
        np.testing.assert_array_equal(hdul["RESIDUAL"].data, res)  # NaN outside the pupil too
        assert hdul["RESIDUAL"].header["BUNIT"] == "rad"
        assert hdul["RESIDUAL"].header["CDELT1"] == pytest.approx(0.8 / 32)
        psf = hdul["PSF"].data
    assert psf.shape == (2, 64, 64)  # padding 2
    pupil = Pupil(32, 0.8)
    n = pupil.n_valid
    # Parseval: sum |FFT(A e^{i phi})|^2 = Q^2 sum A^2, normalised by (sum A)^2
    np.testing.assert_allclose(psf.sum(axis=(1, 2)), 64**2 / n, rtol=1e-4)
    phase = np.nan_to_num(res)
    on_axis = np.abs(np.exp(1j * phase[:, pupil.mask]).sum(axis=1)) ** 2 / n**2
    np.testing.assert_allclose(psf[:, 32, 32], on_axis, rtol=1e-4)


def test_export_in_metres_of_opd_and_of_mirror_surface(results, tmp_path):
    assert (
        main(["export", str(results), "--fits", "-o", str(tmp_path), "--wavelength", "1.6e-6"]) == 0
    )
    ds = open_results(results)
    res = ds["residual"].isel({ds["strehl"].dims[0]: 1, ds["strehl"].dims[1]: 0}).values
    with fits.open(tmp_path / "tiny_dspgd2-pdi_4x4.fits") as hdul:
        assert hdul["RESIDUAL"].header["BUNIT"] == "m"
        assert hdul["RESIDUAL"].header["WAVELEN"] == pytest.approx(1.6e-6)
        np.testing.assert_allclose(hdul["RESIDUAL"].data, res * 1.6e-6 / (2 * np.pi), rtol=1e-6)
    flat = _point(ds, "wfc", "4x4")["final_commands"].values[:, :25]
    with fits.open(tmp_path / "tiny_wfc_4x4.fits") as hdul:
        h = hdul["COMMANDS"].header
        assert h["BUNIT"] == "m" and h["WAVELEN"] == pytest.approx(1.6e-6)
        # reflection: surface = OPD / 2 = lambda / (4 pi) per radian of phase
        per_radian = 1.2732395447351627e-07  # 1.6e-6 m / (4 pi), by hand
        np.testing.assert_allclose(hdul["COMMANDS"].data.reshape(2, 25), flat * per_radian,
                                   rtol=1e-12)  # fmt: skip


#: (method, configuration) -> actuators across: centred N x N, the WFC's Fried (N+1) x (N+1)
ACROSS = {
    ("spgd", "4x4"): 4, ("spgd", "8x8 R=0.1"): 8,
    ("wfc", "4x4"): 5, ("wfc", "8x8 R=0.1"): 9,
}  # fmt: skip


def _point(ds, method, label):
    return ds.sel(method_name=method, configuration=label)


@pytest.fixture(scope="module")
def exported(results, tmp_path_factory):
    """The FITS files of ``results`` in radians, without PSFs (one export for the module)."""
    out = tmp_path_factory.mktemp("fits-rad")
    assert main(["export", str(results), "--fits", "-o", str(out), "--no-psf"]) == 0
    return out


@pytest.mark.parametrize("method, label", sorted(ACROSS))
def test_commands_hdu_in_radians_on_the_actuator_grid(results, exported, method, label):
    point = _point(open_results(results), method, label)
    n = ACROSS[method, label]
    name = f"tiny_{method}_{label.replace(' ', '_').replace('=', '_')}.fits"
    with fits.open(exported / name) as hdul:
        hdu = hdul["COMMANDS"]
        h = hdu.header
        assert hdu.data.shape == (2, n, n)  # (realization, row y, column x)
        assert h["BUNIT"] == "rad" and "WAVELEN" not in h
        assert h["METHOD"] == method and h["CONFLAB"] == label
        assert h["NACT"] == n * n and h["NACTSIDE"] == n and h["ACTLAYOU"] == "grid"
        assert h["DIMNAME3"] == "realization" and h["REALIZ"] == "0,1"
        # the values of the results file, row-major on the grid, without its NaN padding
        flat = point["final_commands"].values
        np.testing.assert_array_equal(hdu.data.reshape(2, n * n), flat[:, : n * n])
        assert np.isnan(flat[:, n * n :]).all()
        # the WCS puts pixel (i, j) on the stored actuator centre (metres on the pupil)
        pitch = 0.8 / (n if method != "wfc" else n - 1)  # D/N, the Fried mirror's too
        assert h["CDELT1"] == pytest.approx(pitch) and h["CUNIT1"] == "m"
        k = np.arange(1, n + 1)
        x = (k - h["CRPIX1"]) * h["CDELT1"] + h["CRVAL1"]
        y = (k - h["CRPIX2"]) * h["CDELT2"] + h["CRVAL2"]
        np.testing.assert_allclose(np.tile(x, n), point["actuator_x"].values[: n * n], atol=1e-12)
        np.testing.assert_allclose(np.repeat(y, n), point["actuator_y"].values[: n * n], atol=1e-12)


def test_old_results_without_commands_open_verify_and_export(results, tmp_path, capsys):
    ds = open_results(results)
    old = ds.drop_vars([*COMMAND_VARIABLES, "actuator"])
    path = tmp_path / "old.nc"
    atomic_to_netcdf(old, path, netcdf_encoding(old))  # as an older dspgd wrote it
    back = open_results(path)
    assert "final_commands" not in back and "actuator" not in back.dims
    np.testing.assert_array_equal(back["strehl"].values, ds["strehl"].values)
    assert main(["show", str(path), "--verify"]) == 0
    assert "verified 1 of 1 NetCDF files" in capsys.readouterr().out
    assert main(["export", str(path), "--fits", "-o", str(tmp_path / "fits"), "--no-psf"]) == 0
    with fits.open(tmp_path / "fits" / "tiny_spgd_4x4.fits") as hdul:
        names = [hdu.name for hdu in hdul]
        assert "COMMANDS" not in names and "RESIDUAL" in names and "STREHL" in names


@pytest.mark.parametrize(
    "argv, message",
    [
        (["export", "missing.nc", "--fits"], "results 'missing.nc': no such file"),
        (["export", "{results}"], "no format chosen; allowed: --fits"),
        (["export", "{results}", "--fits", "--wavelength", "-1"], "wavelength=-1.0: must be > 0"),
    ],
)
def test_bad_export_input_is_one_line_and_status_2(results, tmp_path, capsys, argv, message):
    argv = [a.format(results=results) for a in argv] + ["-o", str(tmp_path / "x")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err
    assert not (tmp_path / "x").exists() or not any((tmp_path / "x").iterdir())


# --- hostile labels and files -----------------------------------------------------------------

HOSTILE = """
[experiment]
name = "hostile"
methods = ["spgd"]
realizations = 1
iterations = 2
[pupil]
n_pix = 16
[mirror]
n_actuators = 4
[[configuration]]
label = "a b"
[[configuration]]
label = "a/b"
set = { "noise.metric" = 0.2 }
[[configuration]]
label = "Réglage fin — ü"
set = { "noise.metric" = 0.05 }
[[configuration]]
label = "A B"
set = { "noise.metric" = 0.1 }
"""


@pytest.fixture(scope="module")
def hostile(tmp_path_factory):
    """Results of labels that collide as file names, differ only in case, or are not ASCII."""
    out = tmp_path_factory.mktemp("hostile")
    (out / "hostile.toml").write_text(HOSTILE)
    assert main(["run", str(out / "hostile.toml"), "-o", str(out), "-q", "--no-progress"]) == 0
    return out / "hostile.nc"


def _label(header) -> str:
    import json

    return json.loads(f'"{header["CONFLAB"]}"')


def test_labels_that_collide_give_distinct_files_with_the_true_label(hostile, tmp_path, capsys):
    from dspgd._compat import tomllib

    assert main(["export", str(hostile), "--fits", "-o", str(tmp_path), "--no-psf"]) == 0
    printed = capsys.readouterr().out.split()
    names = ["hostile_spgd_a_b+0.fits", "hostile_spgd_a_b+1.fits",
             "hostile_spgd_Reglage_fin_u.fits", "hostile_spgd_A_B+3.fits"]  # fmt: skip
    assert [p.rsplit("/", 1)[-1] for p in printed] == names
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(names)  # none overwritten
    ds = open_results(hostile)
    labels = [str(c) for c in ds["configuration"].values]
    for j, name in enumerate(names):
        with fits.open(tmp_path / name) as hdul:
            h = hdul[0].header
            assert _label(h) == labels[j] and h["CONFIDX"] == j
            assert _label(hdul["COMMANDS"].header) == labels[j]
            np.testing.assert_array_equal(hdul["STREHL"].data, ds["strehl"].values[0, j])
            cfg = tomllib.loads("\n".join(hdul["CONFIG"].data["LINE"]))
            assert [c["label"] for c in cfg["configuration"]] == labels  # the TOML, ASCII
            assert all(str(card).isascii() for card in h.cards)
    assert not np.array_equal(ds["strehl"].values[0, 0], ds["strehl"].values[0, 1])


def test_a_300_character_label_is_shortened_with_its_index(hostile, tmp_path):
    from dspgd.study.netcdf_store import write_results

    ds = open_results(hostile)
    long = "λ" + "x" * 299
    labels = [str(c) for c in ds["configuration"].values]
    ds = ds.assign_coords(configuration=[long, *labels[1:]])
    ds.attrs["config"] = ds.attrs["config"].replace('label = "a b"', f'label = "{long}"')
    path = tmp_path / "long.nc"
    write_results(path, ds)
    out = tmp_path / "fits"
    assert main(["export", str(path), "--fits", "-o", str(out), "--no-psf"]) == 0
    first = sorted(out.glob("*+0.fits"))
    assert [p.name for p in first] == [f"hostile_spgd_{'x' * 60}+0.fits"]  # λ: no ASCII form
    with fits.open(first[0]) as hdul:
        assert _label(hdul[0].header) == long  # over CONTINUE cards
        assert hdul[0].header["CONFIDX"] == 0


def _foreign(path, **attrs):
    import xarray as xr

    ds = xr.Dataset({"strehl": ("time", np.linspace(0.1, 0.9, 5))}, attrs=attrs)
    ds.to_netcdf(path, engine="netcdf4")
    return path


@pytest.mark.parametrize(
    "attrs, needle",
    [
        ({}, "not a dspgd results file (no config)"),
        ({"config": "not = [toml"}, "its config attribute is not TOML"),
        ({"config": 'title = "x"'}, "its config has no [experiment] name"),
        ({"config": '[experiment]\nname = "x"'}, "strehl has dims ('time',)"),
    ],
)
def test_a_foreign_netcdf_with_a_strehl_variable_is_one_line(tmp_path, capsys, attrs, needle):
    path = _foreign(tmp_path / "foreign.nc", **attrs)
    assert main(["export", str(path), "--fits", "-o", str(tmp_path / "fits")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("dspgd: error: ") and err.count("\n") == 1 and needle in err, err
    assert not (tmp_path / "fits").exists()


def test_an_output_that_is_a_file_or_a_planted_link_is_one_line(results, tmp_path, capsys):
    (tmp_path / "file").write_text("not a folder")
    assert main(["export", str(results), "--fits", "-o", str(tmp_path / "file")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "exists and is not a folder" in err
    victim = tmp_path / "victim"
    victim.write_text("precious\n")
    out = tmp_path / "out"
    out.mkdir()
    (out / "tiny_spgd_4x4.fits").symlink_to(victim)
    assert main(["export", str(results), "--fits", "-o", str(out), "--no-psf"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "tiny_spgd_4x4.fits': is a symbolic link" in err
    assert victim.read_text() == "precious\n"
    assert [p.name for p in out.iterdir()] == ["tiny_spgd_4x4.fits"]  # checked before any write
