"""``dspgd bench``: calibrate, run, flat, serve-virtual.

Exit status: 0 done; 1 a fault during the run (the mirror went to flat, the last good
commands were saved); 2 a bad config or unreachable device, found before anything moved;
130 interrupted (SIGINT; 143 SIGTERM, 129 SIGHUP: the mirror went to flat).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``bench`` and its subcommands to a ``subparsers`` object of argparse."""
    p = subparsers.add_parser("bench", help="close the loop on a lab bench (or a virtual one)")
    sub = p.add_subparsers(dest="bench_command", required=True)
    c = sub.add_parser("calibrate", help="register the sensor on the mirror by pokes")
    c.add_argument("config", type=Path, help="BENCH.toml")
    r = sub.add_parser("run", help="run the closed loop")
    r.add_argument("config", type=Path, help="BENCH.toml")
    r.add_argument("--method", default=None, help="override [control] method")
    r.add_argument("--iterations", type=int, default=None, help="override [control] iterations")
    r.add_argument("-o", "--output", type=Path, default=Path("bench-out"), help="output folder")
    r.add_argument("--resume", action="store_true", help="continue the run log in the folder")
    r.add_argument(
        "--dry-run",
        action="store_true",
        help="exercise the devices without closing the loop (mirror stays flat)",
    )
    f = sub.add_parser("flat", help="send the mirror to flat")
    f.add_argument("config", type=Path, help="BENCH.toml")
    s = sub.add_parser("serve-virtual", help="serve a virtual bench on 127.0.0.1")
    s.add_argument("config", type=Path, help="VIRTUAL.toml")
    s.add_argument("--port", type=int, default=None, help="override [virtual] port")
    s.add_argument("--dir", type=Path, default=Path("."), help="folder for the server logs")
    return p


def command(args) -> int:
    """Run a parsed ``dspgd bench ...`` command; returns the exit status."""
    from dspgd.errors import ConfigError, DeviceLost

    try:
        if args.bench_command == "serve-virtual":
            from dspgd.bench.virtual import serve

            return serve(args.config, args.port, args.dir)
        from dspgd.bench import run
        from dspgd.bench.config import load_bench

        cfg = load_bench(args.config)
        if args.bench_command == "calibrate":
            cal = run.calibrate(cfg)
            print(
                f"dspgd bench calibrate: {cal.kind}, {cal.n_actuators} actuators, saved "
                f"{cfg.calibration.file}"
            )
            return 0
        if args.bench_command == "flat":
            run.flat(cfg)
            print("dspgd bench flat: mirror flat")
            return 0
        if args.iterations is not None and args.iterations < 1:
            raise ConfigError(f"--iterations {args.iterations}: must be >= 1")
        return run.run(cfg, args.output, args.method, args.iterations, args.resume, args.dry_run)
    except (ConfigError, DeviceLost) as exc:
        print(f"dspgd bench: {exc}", file=sys.stderr)
        return 2
    except ImportError as exc:
        print(
            f"dspgd bench: {exc}: install the bench extra (pip install '.[bench]')", file=sys.stderr
        )
        return 2


def main(argv: list[str] | None = None) -> int:
    """``python -m dspgd.cli.bench ...`` (the same as ``dspgd bench ...``)."""
    parser = argparse.ArgumentParser(prog="dspgd")
    add_parser(parser.add_subparsers(dest="command", required=True))
    return command(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
