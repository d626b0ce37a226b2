"""Results as FITS files: one per curve, with the config in the headers (``dspgd export``).

One FITS file per curve (method x configuration), ``<experiment>_<method>_<configuration>.fits``,
written into the output folder (by default the folder of the results file), with

* ``PRIMARY``: no data; the header holds the experiment (``EXPERIM``, ``FIGURE``, ``METHOD``,
  ``CONFLAB``, ``NREAL``, ``NITER``, ``SEED``, ``DSPGDVER``) and every scalar of the resolved
  config as ``HIERARCH DSPGD <SECTION> <KEY>`` cards, with the configuration's own settings
  applied (e.g. ``HIERARCH DSPGD MIRROR ACTUATORS = 16``);
* ``CONFIG``: a table with one column ``LINE``, the resolved config as TOML, line by line
  (``"\\n".join(lines)`` is re-loadable with :func:`dspgd.config.io.parse_config`);
* one image per recorded quantity (``STREHL``, ``METRIC``, ``RESIDUAL_RMS``, ...), shape
  ``(realization, iteration)`` (``FRAMES``: ``(iteration,)``), ``BUNIT`` from the results file;
* ``RESIDUAL``: the final residual maps of the saved realizations, ``(map, y, x)``, in radians
  of phase, or in metres of OPD when a wavelength is given; NaN outside the pupil; ``CDELT``
  in metres on the pupil;
* ``PSF``: the point-spread functions of those residuals, ``(map, Q, Q)``, normalised to the
  diffraction-limited peak (so the maximum is the Strehl ratio), ``CDELT`` in lambda/D, the
  optical axis at pixel ``Q/2 + 1`` (FITS counts from 1);
* ``COMMANDS``: the final mirror commands of every realization on the mirror's actuator grid,
  ``(realization, N, N)`` (row ``i`` along y, column ``j`` along x, as the mirror flattens
  them, actuator ``n = i*N + j``), in radians of mirror phase per actuator (``BUNIT = 'rad'``),
  or in metres of mirror surface when a wavelength is given (``BUNIT = 'm'``; reflection:
  surface = OPD / 2 = ``lambda / (4 pi)`` per radian,
  :meth:`dspgd.units.Wavelength.phase_to_surface`); ``CDELT`` the actuator pitch in metres
  on the pupil, the optical axis at ``CRPIX``; header ``METHOD``, ``CONFLAB``, ``NACT``
  (actuators), ``NACTSIDE`` (``N``), ``ACTLAYOU`` and ``PITCH``. Left out for results files
  written before dspgd recorded the commands.

FITS stores the first numpy axis last (``NAXIS1`` is the fastest, ``x``). astropy is needed
(``pip install 'dspgd[fits]'``).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from dspgd._compat import tomllib

#: Variables exported as one image each, when present.
QUANTITY_EXTENSIONS = (
    "strehl", "strehl_on_axis", "strehl_peak", "metric", "residual_rms", "eta", "eta_step",
    "frames", "fitting_limit", "final_wrapped_rms", "final_step_fraction",
)  # fmt: skip


def _safe(text: str) -> str:
    """A file-name-safe version of a method or configuration label."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_") or "_"


def _flatten(table: dict, prefix: tuple[str, ...] = ()) -> dict[tuple[str, ...], object]:
    out = {}
    for k, v in table.items():
        if isinstance(v, dict):
            out.update(_flatten(v, (*prefix, k)))
        else:
            out[(*prefix, k)] = v
    return out


def _card_value(v):
    if isinstance(v, (bool, int, float, str)):
        return v
    return str(v)  # lists: their Python text


def _point_config(cfg: dict, label: str) -> dict[tuple[str, ...], object]:
    """The flattened config of the configuration ``label``: base values, then its ``set``."""
    flat = {k: v for k, v in _flatten(cfg).items() if k[0] not in ("configuration", "overrides")}
    for c in cfg.get("configuration", []):
        if str(c.get("label")) == label:
            for dotted, value in (c.get("set") or {}).items():
                flat[tuple(dotted.split("."))] = value
    return flat


def _dims(ds):
    """Names of the method and configuration dimensions (first two of ``strehl``)."""
    dims = ds["strehl"].dims
    return dims[0], dims[1]


def export_fits(
    results: str | Path,
    outdir: str | Path | None = None,
    wavelength: float | None = None,
    psf: bool = True,
    overwrite: bool = True,
) -> list[Path]:
    """Write the FITS files of the results file ``results`` (see the module docstring).

    Parameters
    ----------
    results : str or pathlib.Path
        A results file written by ``dspgd run`` / ``dspgd paper`` (NetCDF).
    outdir : str or pathlib.Path, optional
        Output folder (default: the folder of ``results``); created if missing.
    wavelength : float, optional
        Wavelength in metres: residual maps in metres of OPD and mirror commands in metres
        of mirror surface instead of radians (the config has no wavelength: dspgd computes
        in radians at one unnamed wavelength).
    psf : bool, optional
        Also compute and write the PSFs of the residual maps (default True).
    overwrite : bool, optional
        Replace existing files (default True).

    Returns
    -------
    list of pathlib.Path
        The files written, one per method and configuration.
    """
    from astropy.io import fits

    from dspgd.errors import ConfigError
    from dspgd.study.netcdf_store import open_results
    from dspgd.units import Wavelength

    results = Path(results)
    if not results.is_file():
        raise ConfigError(f"results {str(results)!r}: no such file")
    wl = None
    if wavelength is not None:
        try:
            wl = Wavelength(wavelength)
        except ValueError as err:
            raise ConfigError(str(err)) from None
    try:
        ds = open_results(results)
    except (OSError, ValueError) as err:
        raise ConfigError(f"results {str(results)!r}: not a dspgd results file ({err})") from None
    if "config" not in ds.attrs or "strehl" not in ds:
        raise ConfigError(f"results {str(results)!r}: not a dspgd results file (no config)")
    cfg = tomllib.loads(ds.attrs["config"])
    exp = cfg["experiment"]
    mdim, cdim = _dims(ds)
    out = results.parent if outdir is None else Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    toml_lines = ds.attrs["config"].splitlines()
    psf_maker = _psf_maker(cfg) if psf and "residual" in ds else None
    written = []
    for i, method in enumerate(str(m) for m in ds[mdim].values):
        for j, label in enumerate(str(c) for c in ds[cdim].values):
            point = ds.isel({mdim: i, cdim: j})
            hdus = [_primary(fits, ds, exp, method, label, _point_config(cfg, label))]
            lines = np.array(toml_lines or [""])
            hdus.append(
                fits.BinTableHDU.from_columns(
                    [
                        fits.Column(
                            name="LINE", format=f"{max(1, max(map(len, lines)))}A", array=lines
                        )
                    ],
                    name="CONFIG",
                )  # fmt: skip
            )
            for q in QUANTITY_EXTENSIONS:
                if q in point:
                    hdus.append(_quantity_hdu(fits, point[q], q))
            if "residual" in point and point["residual"].size:
                res = np.asarray(point["residual"].values, dtype=np.float32)
                hdus.append(_residual_hdu(fits, res, point, cfg, wl))
                if psf_maker is not None:
                    hdus.append(_psf_hdu(fits, psf_maker(res), cfg))
            if "final_commands" in point:
                hdus.append(_commands_hdu(fits, point, method, label, wl))
            path = out / f"{_safe(exp['name'])}_{_safe(method)}_{_safe(label)}.fits"
            fits.HDUList(hdus).writeto(path, overwrite=overwrite)
            written.append(path)
    return written


def _primary(fits, ds, exp: dict, method: str, label: str, flat: dict):
    h = fits.Header()
    h["ORIGIN"] = ("dspgd", "software that wrote this file")
    h["DSPGDVER"] = (str(ds.attrs.get("dspgd_version", "?")), "dspgd version of the run")
    h["EXPERIM"] = (str(exp["name"]), "experiment name")
    h["FIGURE"] = (str(exp.get("figure") or ""), "figure of the paper (Fu et al.)")
    h["METHOD"] = (method, "controller (method id)")
    h["CONFLAB"] = (label, "configuration label")
    h["NREAL"] = (int(ds.sizes["realization"]), "realizations (phase screens)")
    h["NITER"] = (int(ds.sizes["iteration"]) - 1, "controller iterations")
    h["SEED"] = (int(exp.get("seed", 0)), "master random seed")
    for key, value in flat.items():
        if key[0] == "experiment" and key[1] in ("title", "methods", "quantities"):
            continue
        card = "HIERARCH DSPGD " + " ".join(k.upper() for k in key)
        v = _card_value(value)
        if isinstance(v, str) and len(card) + len(v) > 70:
            v = v[: max(0, 66 - len(card))]  # a HIERARCH card cannot CONTINUE
        h[card] = v
    title = str(exp.get("title", ""))
    if title:
        h.add_comment(f"{title}")
    return fits.PrimaryHDU(header=h)


def _quantity_hdu(fits, var, name: str):
    a = np.asarray(var.values)
    if a.dtype.kind == "f":
        a = a.astype(np.float64)
    hdu = fits.ImageHDU(a, name=name.upper())
    units = var.attrs.get("units")
    if units is not None:
        hdu.header["BUNIT"] = (str(units), "unit of the data")
    long_name = var.attrs.get("long_name")
    if long_name:
        hdu.header["LONGNAME"] = str(long_name)[:68]
    for k, d in enumerate(reversed(var.dims), start=1):
        hdu.header[f"DIMNAME{k}"] = (str(d), f"dimension along NAXIS{k}")
    return hdu


def _pupil_geometry(cfg: dict) -> tuple[int, float]:
    p = cfg.get("pupil", {})
    return int(p.get("n_pix", 128)), float(p.get("diameter", 0.8))


def _residual_hdu(fits, res: np.ndarray, point, cfg: dict, wl):
    n_pix, diameter = _pupil_geometry(cfg)
    data = res if wl is None else wl.phase_to_opd(res).astype(np.float32)
    hdu = fits.ImageHDU(data, name="RESIDUAL")
    h = hdu.header
    h["BUNIT"] = ("rad", "phase") if wl is None else ("m", "optical path difference")
    if wl is not None:
        h["WAVELEN"] = (float(wl.metres), "[m] wavelength of the phase-to-OPD conversion")
    pitch = diameter / res.shape[-1]
    for ax in (1, 2):
        h[f"CTYPE{ax}"] = ("X" if ax == 1 else "Y", "pupil coordinate")
        h[f"CUNIT{ax}"] = "m"
        h[f"CDELT{ax}"] = pitch
        h[f"CRPIX{ax}"] = (res.shape[-1] + 1) / 2  # the optical axis between the middle pixels
        h[f"CRVAL{ax}"] = 0.0
    h["DIAMETER"] = (diameter, "[m] pupil diameter")
    dim = next((d for d in point["residual"].dims if d not in ("y", "x")), None)
    if dim is not None and dim in point.coords:
        h["MAPREAL"] = (
            ",".join(str(int(r)) for r in point[dim].values),
            "realization of each map (third axis)",
        )
    return hdu


def _commands_hdu(fits, point, method: str, label: str, wl):
    """The ``COMMANDS`` image of one point (a Dataset of one method and configuration):
    ``(realization, N, N)`` on the actuator grid, in rad, or in m of surface with ``wl`` (a
    :class:`~dspgd.units.Wavelength`); a mirror that is not square stays ``(realization,
    actuator)``."""
    x = np.asarray(point["actuator_x"].values, dtype=np.float64)
    y = np.asarray(point["actuator_y"].values, dtype=np.float64)
    n = int(np.isfinite(x).sum())  # the padding past this mirror's actuators is NaN
    side = int(round(np.sqrt(n)))
    commands = np.asarray(point["final_commands"].values, dtype=np.float64)[:, :n]
    if wl is not None:
        commands = np.asarray(wl.phase_to_surface(commands), dtype=np.float64)
    grid = side * side == n and n > 1
    data = commands.reshape(-1, side, side) if grid else commands
    hdu = fits.ImageHDU(data, name="COMMANDS")
    h = hdu.header
    if wl is None:
        h["BUNIT"] = ("rad", "mirror phase per actuator")
    else:
        h["BUNIT"] = ("m", "mirror surface (reflection: OPD / 2)")
        h["WAVELEN"] = (float(wl.metres), "[m] wavelength of the conversion")
    h["METHOD"] = (method, "controller (method id)")
    h["CONFLAB"] = (label, "configuration label")
    h["NACT"] = (n, "actuators of the mirror")
    if grid:
        h["NACTSIDE"] = (side, "actuators across the square grid (N)")
        h["ACTLAYOU"] = ("grid", "NxN row-major, n = i*N + j, row i along y")
        pitch = float(x[1] - x[0])
        h["PITCH"] = (pitch, "[m] actuator pitch on the pupil")
        for ax, first in ((1, x[0]), (2, y[0])):
            h[f"CTYPE{ax}"] = ("X" if ax == 1 else "Y", "pupil coordinate")
            h[f"CUNIT{ax}"] = "m"
            h[f"CDELT{ax}"] = pitch
            h[f"CRPIX{ax}"] = 1 - float(first) / pitch  # the optical axis
            h[f"CRVAL{ax}"] = 0.0
        dims = ("actuator column (x)", "actuator row (y)", "realization")
    else:
        h["ACTLAYOU"] = ("list", "actuator n along NAXIS1")
        dims = ("actuator", "realization")
    for k, d in enumerate(dims, start=1):
        h[f"DIMNAME{k}"] = (d, f"dimension along NAXIS{k}")
    h["REALIZ"] = (
        ",".join(str(int(r)) for r in point["realization"].values),
        "realization along the last NAXIS",
    )
    return hdu


def _psf_maker(cfg: dict):
    from dspgd.optics.far_field import FarField
    from dspgd.optics.pupil import Pupil

    n_pix, diameter = _pupil_geometry(cfg)
    padding = int(cfg.get("metric", {}).get("padding", 2))
    ff = FarField(Pupil(n_pix, diameter), padding=padding)

    def make(res: np.ndarray) -> np.ndarray:
        return np.asarray(ff.psf(np.nan_to_num(res, nan=0.0)), dtype=np.float32)

    make.padding = padding
    return make


def _psf_hdu(fits, psf: np.ndarray, cfg: dict):
    padding = int(cfg.get("metric", {}).get("padding", 2))
    hdu = fits.ImageHDU(psf, name="PSF")
    h = hdu.header
    h["BUNIT"] = ("1", "intensity / diffraction-limited peak")
    h["PADDING"] = (padding, "zero-padding factor of the FFT")
    q = psf.shape[-1]
    for ax in (1, 2):
        h[f"CTYPE{ax}"] = ("X" if ax == 1 else "Y", "focal-plane angle in lambda/D")
        h[f"CDELT{ax}"] = (1.0 / padding, "[lambda/D] pixel")
        h[f"CRPIX{ax}"] = q // 2 + 1
        h[f"CRVAL{ax}"] = 0.0
    return hdu
