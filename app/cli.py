"""The ``twinpick`` command line: ``twinpick run`` (later also sandbox, replay, bench)."""
from __future__ import annotations

import argparse
import sys
import time
from datetime import datetime
from pathlib import Path

from app.config import ConfigError, load_config
from app.record import RecordError

EPILOG = "Settings: config.yaml at the project root; override with --config FILE and --set section.key=value."


class Progress:
    """Timestamped progress lines on stderr."""

    def __init__(self, quiet: bool = False):
        self.t0 = time.perf_counter()
        self.quiet = quiet

    def __call__(self, msg: str) -> None:
        if not self.quiet:
            print(f"[{time.perf_counter() - self.t0:7.2f} s] {msg}", file=sys.stderr, flush=True)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, metavar="FILE", help="a YAML file of settings over config.yaml")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one setting, e.g. --set camera.noise.enabled=false (repeatable)")
    p.add_argument("--seed", type=int, default=0, help="seed of every random choice (default 0)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="twinpick", description="Single-view meshes, a PyBullet digital twin and pick-and-place.", epilog=EPILOG)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    run = sub.add_parser("run", help="build the world, capture a frame and write a session record",
                         description="Build the simulated world with objects on the table, capture an RGB-D frame "
                                     "and write a twinpick-session/1 record.", epilog=EPILOG)
    run.add_argument("--objects", type=Path, metavar="DIR",
                     help="object set: one subfolder per object with model.urdf (default: built-in household shapes)")
    run.add_argument("--n-objects", type=int, metavar="N", help="objects on the table (default objects.n_objects)")
    run.add_argument("--out", type=Path, metavar="DIR", help="session folder (default: a new timestamped folder under sessions/)")
    run.add_argument("--gui", action="store_true", help="open the PyBullet window where a display exists")
    _common(run)
    run.set_defaults(func=cmd_run)
    return parser


def _session_dir(out: Path | None, root: str) -> Path:
    if out is not None:
        return out
    return Path(root) / datetime.now().strftime("%Y%m%d-%H%M%S")


def cmd_run(args) -> int:
    from app.orchestrator import run_session

    overrides = list(args.set)
    if args.n_objects is not None:
        overrides.append(f"objects.n_objects={args.n_objects}")
    config = load_config(args.config, overrides)
    out = _session_dir(args.out, config.session.out_root)
    progress = Progress(args.quiet)
    path = run_session(config, out, seed=args.seed, objects=args.objects, gui=args.gui, progress=progress)
    print(path)
    return 0


def main(argv: list[str] | None = None) -> int:
    from robot.objects import ObjectSetError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, RecordError, ObjectSetError) as e:
        print(f"twinpick: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("twinpick: interrupted; the record is marked aborted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
