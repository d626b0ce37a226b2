"""``dspgd export``: a results file as FITS files, one per curve (:mod:`dspgd.study.fits`)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(subparsers) -> None:
    """Add ``dspgd export`` to the argparse sub-parsers ``subparsers``."""
    p = subparsers.add_parser(
        "export", help="export a results file (.nc) to FITS",
        description="Write the curves, final residual maps, their PSFs and the final mirror "
        "commands of RESULTS (a NetCDF file from `dspgd run` or `dspgd paper`) as FITS files, "
        "one per method and configuration (<experiment>_<method>_<configuration>.fits; labels "
        "that would give the same name, or longer than 60 characters, end in +<index>), with "
        "the config in the headers (ASCII: other characters as JSON escapes). Files are "
        "written whole and never through a link. Needs astropy (pip install 'dspgd[fits]').",
    )  # fmt: skip
    p.add_argument("results", type=Path, help="results file (NetCDF)")
    p.add_argument("--fits", action="store_true", help="write FITS (the only format so far)")
    p.add_argument(
        "-o", "--outdir", type=Path, default=None,
        help="output folder (default: the folder of RESULTS)",
    )  # fmt: skip
    p.add_argument(
        "--wavelength", type=float, default=None, metavar="METRES",
        help="residual maps in metres of OPD and mirror commands in metres of surface at "
        "this wavelength (default: radians)",
    )  # fmt: skip
    p.add_argument("--no-psf", action="store_true", help="leave the PSFs out")


def command(args: argparse.Namespace) -> int:
    """Run ``dspgd export``; returns the exit status (bad input raises ``ConfigError``)."""
    from dspgd.errors import ConfigError
    from dspgd.study.fits import export_fits

    if not args.fits:
        raise ConfigError("export: no format chosen; allowed: --fits")
    paths = export_fits(args.results, args.outdir, args.wavelength, psf=not args.no_psf)
    for path in paths:
        print(path)
    return 0
