"""Results as FITS files: one per curve, with the config in the headers (``dspgd export``).

One FITS file per curve (method x configuration), ``<experiment>_<method>_<configuration>.fits``,
written into the output folder (by default the folder of the results file), whole and never
through a link (:func:`dspgd.files.write_with`). ``<configuration>`` is the label made safe for
a file name (non-ASCII letters transliterated, other characters ``_``); when two labels give
the same name (``"a b"`` and ``"a/b"``, or names differing only in case) or a label is longer
than :data:`MAX_LABEL` characters, the names of those labels end in ``+<index>`` (the
configuration's index in the results, from 0), e.g. ``tiny_spgd_a_b+0.fits``,
``tiny_spgd_a_b+1.fits``: no file overwrites another. Each file has


* ``PRIMARY``: no data; the header holds the experiment (``EXPERIM``, ``FIGURE``, ``METHOD``,
  ``CONFLAB``, ``CONFIDX``, ``NREAL``, ``NITER``, ``SEED``, ``DSPGDVER``) and every scalar of
  the resolved
  config as ``HIERARCH DSPGD <SECTION> <KEY>`` cards, with the configuration's own settings
  applied (e.g. ``HIERARCH DSPGD MIRROR ACTUATORS = 16``);
* ``CONFIG``: a table with one column ``LINE``, the resolved config as TOML, line by line
  (``"\\n".join(lines)`` is re-loadable with :func:`dspgd.config.io.parse_config`; non-ASCII
  characters in its strings as TOML ``\\uXXXX`` escapes);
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

FITS headers are ASCII: text values (``CONFLAB``, the ``HIERARCH`` strings, the title) hold
non-ASCII characters, quotes and backslashes as JSON escapes (``"\\u00e9"``; the true label
is ``json.loads('"' + CONFLAB + '"')``), a long label continues over ``CONTINUE`` cards.
A file that is not a dspgd results file (no ``config``, no ``strehl`` on ``(method_name,
configuration, realization, iteration)``) is refused in one line, before any file is written.

FITS stores the first numpy axis last (``NAXIS1`` is the fastest, ``x``). astropy is needed
(``pip install 'dspgd[fits]'``).
"""

from __future__ import annotations

import json
import re
import unicodedata
from pathlib import Path

import numpy as np

from dspgd._compat import tomllib
from dspgd.errors import ConfigError
from dspgd.files import check_path, write_with

#: Longest configuration label kept whole in a file name (longer ones: cut, with the index).
MAX_LABEL = 60

#: Variables exported as one image each, when present.
QUANTITY_EXTENSIONS = (
    "strehl", "strehl_on_axis", "strehl_peak", "metric", "residual_rms", "eta", "eta_step",
    "frames", "fitting_limit", "final_wrapped_rms", "final_step_fraction",
)  # fmt: skip


def _safe(text: str) -> str:
    """A file-name-safe version of a method or configuration label: letters transliterated
    to ASCII (``é`` -> ``e``), any other run of characters outside ``A-Za-z0-9._-`` -> ``_``
    (never ``+``, which :func:`file_names` keeps for the index)."""
    plain = unicodedata.normalize("NFKD", text).encode("ascii", "ignore").decode()
    return re.sub(r"[^A-Za-z0-9._-]+", "_", plain).strip("_.") or "_"


def file_names(experiment: str, methods: list[str], labels: list[str]) -> list[list[str]]:
    """The FITS file names ``[method][configuration]`` (see the module docstring): distinct,
    also where the file system ignores case."""
    safe = [_safe(label) for label in labels]
    folded = [s.casefold() for s in safe]
    parts = [
        f"{s[:MAX_LABEL]}+{j}" if len(s) > MAX_LABEL or folded.count(folded[j]) > 1 else s
        for j, s in enumerate(safe)
    ]
    names = [[f"{_safe(experiment)}_{_safe(m)}_{p}.fits" for p in parts] for m in methods]
    flat = [n.casefold() for row in names for n in row]
    for i, row in enumerate(names):  # a method id and a label that run together
        for j, n in enumerate(row):
            if flat.count(n.casefold()) > 1:
                row[j] = (
                    f"{_safe(experiment)}_{_safe(methods[i])}_{safe[j][:MAX_LABEL]}+{i}.{j}.fits"
                )
    return names


def _ascii(text: str) -> str:
    """``text`` as printable ASCII for a FITS header: JSON escapes (reversible)."""
    return json.dumps(str(text), ensure_ascii=True)[1:-1]


def _ascii_toml(text: str) -> str:
    """The TOML ``text`` with its non-ASCII characters as ``\\uXXXX`` escapes (valid in the
    basic strings the config writer uses; checked by loading both)."""
    if text.isascii():
        return text
    out = "".join(
        c if c.isascii() else (f"\\u{ord(c):04x}" if ord(c) < 0x10000 else f"\\U{ord(c):08x}")
        for c in text
    )
    try:
        if tomllib.loads(out) == tomllib.loads(text):
            return out
    except ValueError:
        pass
    return text.encode("ascii", "backslashreplace").decode("ascii")


def _checked_config(ds, results: Path) -> dict:
    """The resolved config of the results ``ds``, or one :class:`ConfigError`: a file that
    is not a dspgd results file is refused before anything is written."""
    what = f"results {str(results)!r}: not a dspgd results file"
    if "config" not in ds.attrs or "strehl" not in ds:
        raise ConfigError(f"{what} (no config)")
    try:
        cfg = tomllib.loads(str(ds.attrs["config"]))
    except ValueError:
        raise ConfigError(f"{what} (its config attribute is not TOML)") from None
    exp = cfg.get("experiment")
    if not isinstance(exp, dict) or not isinstance(exp.get("name"), str):
        raise ConfigError(f"{what} (its config has no [experiment] name)")
    dims = tuple(ds["strehl"].dims)
    if (
        len(dims) != 4
        or dims[2:] != ("realization", "iteration")
        or any(d not in ds.coords for d in dims[:2])
    ):
        raise ConfigError(
            f"{what} (strehl has dims {dims}, expected (method_name, configuration, "
            "realization, iteration))"
        )
    return cfg


def _flatten(table: dict, prefix: tuple[str, ...] = ()) -> dict[tuple[str, ...], object]:
    out = {}
    for k, v in table.items():
        if isinstance(v, dict):
            out.update(_flatten(v, (*prefix, k)))
        else:
            out[(*prefix, k)] = v
    return out


def _card_value(v):
    if isinstance(v, float) and not np.isfinite(v):
        return str(v)  # FITS headers hold no inf or NaN: their text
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

    from dspgd.study.integrity import check_writable_folder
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
    cfg = _checked_config(ds, results)
    exp = cfg["experiment"]
    mdim, cdim = _dims(ds)
    methods = [str(m) for m in ds[mdim].values]
    labels = [str(c) for c in ds[cdim].values]
    names = file_names(exp["name"], methods, labels)
    out = check_writable_folder(results.parent if outdir is None else Path(outdir), "-o")
    for row in names:  # a planted link or a folder in the way: one line, nothing written
        for name in row:
            if check_path(out / name).exists() and not overwrite:
                raise ConfigError(f"{str(out / name)!r}: exists (and overwrite is off)")
    toml_lines = _ascii_toml(str(ds.attrs["config"])).splitlines()
    psf_maker = _psf_maker(cfg) if psf and "residual" in ds else None
    written = []
    for i, method in enumerate(methods):
        for j, label in enumerate(labels):
            point = ds.isel({mdim: i, cdim: j})
            hdus = [_primary(fits, ds, exp, method, label, _point_config(cfg, label))]
            hdus[0].header["CONFIDX"] = (j, "index of the configuration in the results")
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
            hdul = fits.HDUList(hdus)
            path = write_with(out / names[i][j], lambda tmp, h=hdul: h.writeto(tmp, overwrite=True),
                              kept=f"the {len(written)} files before it are written")  # fmt: skip
            written.append(path)
    return written


def _primary(fits, ds, exp: dict, method: str, label: str, flat: dict):
    h = fits.Header()
    h["ORIGIN"] = ("dspgd", "software that wrote this file")
    h["DSPGDVER"] = (_ascii(ds.attrs.get("dspgd_version", "?")), "dspgd version of the run")
    h["EXPERIM"] = (_ascii(exp["name"]), "experiment name")
    h["FIGURE"] = (_ascii(exp.get("figure") or ""), "figure of the paper (Fu et al.)")
    h["METHOD"] = (_ascii(method), "controller (method id)")
    h["CONFLAB"] = (_ascii(label), "configuration label (JSON escapes)")
    h["NREAL"] = (int(ds.sizes["realization"]), "realizations (phase screens)")
    h["NITER"] = (int(ds.sizes["iteration"]) - 1, "controller iterations")
    h["SEED"] = (int(exp.get("seed", 0)), "master random seed")
    for key, value in flat.items():
        if key[0] == "experiment" and key[1] in ("title", "methods", "quantities"):
            continue
        card = "HIERARCH DSPGD " + " ".join(k.upper() for k in key)
        v = _card_value(value)
        if isinstance(v, str):
            v = _ascii(v)
        if isinstance(v, str) and len(card) + len(v) > 70:
            v = v[: max(0, 66 - len(card))]  # a HIERARCH card cannot CONTINUE
        h[card] = v
    title = _ascii(exp.get("title", ""))
    if title:
        h.add_comment(title)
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
    h["METHOD"] = (_ascii(method), "controller (method id)")
    h["CONFLAB"] = (_ascii(label), "configuration label (JSON escapes)")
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
