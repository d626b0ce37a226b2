"""``dspgd show STORE``: what a sweep store holds, its figure, and ``--verify`` of any store
(a Zarr store, or the NetCDF results and parts of ``dspgd run`` / ``dspgd paper``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_parser(sub) -> None:
    """Add ``dspgd show`` to the argparse sub-parsers ``sub``."""
    show = sub.add_parser(
        "show", help="summarise a sweep store: axes, completion, final Strehl per grid point",
        description="Print what the sweep store STORE holds: its axes and their values, how "
        "many tasks and realizations are written, and per grid point the mean true Strehl "
        "at the start and at the end (± std over realizations) and the iterations the mean "
        "curve takes to reach --level.",
    )  # fmt: skip
    show.add_argument(
        "store", type=Path, help="Zarr store written by `dspgd sweep` (with --verify also a "
        "`dspgd run`/`paper` output folder or results file)",
    )  # fmt: skip
    show.add_argument(
        "--level",
        type=float,
        default=0.8,
        help="Strehl level for the 'iterations to' column (default 0.8)",
    )
    show.add_argument(
        "--plot",
        type=Path,
        default=None,
        metavar="OUT.png",
        help="also draw the mean Strehl against iteration per grid point (.png, .pdf, .svg)",
    )
    show.add_argument(
        "--verify",
        action="store_true",
        help="check every written task against its checksum; exit 1 if any is bad "
        "(rerun `dspgd sweep` to recompute those)",
    )


def command(args: argparse.Namespace) -> int:
    """Run ``dspgd show``; returns the exit status."""
    from dspgd.errors import ConfigError
    from dspgd.files import check_path
    from dspgd.study.integrity import check_writable_folder
    from dspgd.study.show import PLOT_FORMATS, plot, summary
    from dspgd.study.zarr_store import open_store, store_problem, verify

    if args.plot is not None:  # checked before any work
        if args.plot.suffix.lower() not in PLOT_FORMATS:
            suffix = args.plot.suffix or "(none)"
            raise ConfigError(f"--plot {str(args.plot)!r}: unknown figure format {suffix!r} "
                              f"(allowed: {', '.join(PLOT_FORMATS)})")  # fmt: skip
        check_writable_folder(args.plot.parent, "--plot folder")
        check_path(args.plot)  # a link or a folder there: one line, before any work
    if not (0 <= args.level <= 1):
        raise ConfigError(f"--level = {args.level}: must be a Strehl ratio in [0, 1]")
    if args.verify and is_experiment_output(args.store):
        return _verify_experiment_output(args.store)
    with open_store(args.store, check=not args.verify) as ds:  # one line if not a store
        why = store_problem(ds)
    if args.verify:
        good, bad = verify(args.store)
        for line in bad:
            print(f"dspgd: bad: {line}", file=sys.stderr)
        if why == "no content digest":
            print(f"dspgd: note: {args.store}: no content digest of its coordinates and "
                  "attributes (written by an older dspgd); its tasks are checked",
                  file=sys.stderr)  # fmt: skip
        print(f"verified {good} written tasks of {args.store}; {len(bad)} bad")
        return 1 if bad else 0
    print(summary(args.store, level=args.level))
    if args.plot is not None:
        print(f"wrote {plot(args.store, args.plot)}")
    return 0


def is_experiment_output(path: Path) -> bool:
    """A results file, or an output folder of ``dspgd run``/``paper`` (not a Zarr store)."""
    if path.suffix == ".nc" and path.is_file():
        return True
    return (
        path.is_dir()
        and not (path / "zarr.json").exists()
        and (any(path.glob("*.parts")) or any(path.glob("*.nc")))
    )


def _verify_experiment_output(path: Path) -> int:
    """``dspgd show --verify`` of NetCDF results: every part's SHA-256, key and content
    digest, every results file's fletcher32 checksums and content digest."""
    from dspgd.study.netcdf_store import NetCDFStore, verify_netcdf

    files = [path] if path.is_file() else sorted(p for p in path.glob("*.nc")
                                                 if not p.name.startswith("."))  # fmt: skip
    bad = [f"{f}: {why}" for f in files if (why := verify_netcdf(f))]
    n = len(files)
    if path.is_dir():
        for parts in sorted(path.glob("*.parts")):
            store = NetCDFStore(path, parts.name.removesuffix(".parts"))
            n += len(list(parts.glob("*.nc")))
            bad += store.verify()
    for line in bad:
        print(f"dspgd: bad: {line}", file=sys.stderr)
    print(f"verified {n - len(bad)} of {n} NetCDF files in {path}; {len(bad)} bad")
    return 1 if bad else 0
