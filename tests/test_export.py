"""dspgd export RESULTS.nc --fits: real FITS files read back with astropy; the PSF checked
against Parseval and the on-axis intensity computed here from the residual map."""

from __future__ import annotations

import numpy as np
import pytest

fits = pytest.importorskip("astropy.io.fits")

from dspgd.cli import main  # noqa: E402
from dspgd.experiments.io import open_results, parse_config  # noqa: E402
from dspgd.optics.pupil import Pupil  # noqa: E402

TOML = """
[experiment]
name = "tiny"
methods = ["spgd", "dspgd2-pdi"]
realizations = 2
iterations = 3
residual_maps = 2
[pupil]
n_pix = 32
[mirror]
n_actuators = 4
[[configuration]]
label = "4x4"
[[configuration]]
label = "8x8 R=0.1"
set = { "mirror.n_actuators" = 8, "noise.metric" = 0.1 }
"""


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    out = tmp_path_factory.mktemp("export")
    (out / "tiny.toml").write_text(TOML)
    assert main(["run", str(out / "tiny.toml"), "-o", str(out / "run"), "-q", "--no-progress"]) == 0
    return out / "run" / "tiny.nc"


def test_export_writes_one_fits_per_curve_with_the_config(results, tmp_path, capsys):
    assert main(["export", str(results), "--fits", "-o", str(tmp_path / "fits")]) == 0
    files = sorted((tmp_path / "fits").glob("*.fits"))
    assert [f.name for f in files] == [
        "tiny_dspgd2-pdi_4x4.fits", "tiny_dspgd2-pdi_8x8_R_0.1.fits",
        "tiny_spgd_4x4.fits", "tiny_spgd_8x8_R_0.1.fits",
    ]  # fmt: skip
    assert capsys.readouterr().out.count(".fits") == 4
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


def test_export_in_metres_of_opd(results, tmp_path):
    assert (
        main(["export", str(results), "--fits", "-o", str(tmp_path), "--wavelength", "1.6e-6"]) == 0
    )
    ds = open_results(results)
    res = ds["residual"].isel({ds["strehl"].dims[0]: 1, ds["strehl"].dims[1]: 0}).values
    with fits.open(tmp_path / "tiny_dspgd2-pdi_4x4.fits") as hdul:
        assert hdul["RESIDUAL"].header["BUNIT"] == "m"
        assert hdul["RESIDUAL"].header["WAVELEN"] == pytest.approx(1.6e-6)
        np.testing.assert_allclose(hdul["RESIDUAL"].data, res * 1.6e-6 / (2 * np.pi), rtol=1e-6)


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
