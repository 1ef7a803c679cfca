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
    run = sub.add_parser("run", help="pick and place every object into the bin, recording a session",
                         description="Build the simulated world with objects on the table; then, until no prompted "
                                     "object is left: capture an RGB-D frame, perceive the objects, build the twin, "
                                     "validate grasps, plan and execute the pick and the placement in the bin, observe "
                                     "the outcome. Writes a twinpick-session/1 record with summary.json.", epilog=EPILOG)
    run.add_argument("--objects", type=Path, metavar="DIR",
                     help="object set: one subfolder per object with model.urdf (default: built-in household shapes)")
    run.add_argument("--n-objects", type=int, metavar="N", help="objects on the table (default objects.n_objects)")
    run.add_argument("--prompt", metavar="TEXT", help="which objects to pick, e.g. 'the red one', 'largest' "
                                                      "(default run.prompt: all)")
    run.add_argument("--out", type=Path, metavar="DIR", help="session folder (default: a new timestamped folder under sessions/)")
    run.add_argument("--gui", action="store_true", help="open the PyBullet window where a display exists")
    _common(run)
    run.set_defaults(func=cmd_run)

    sb = sub.add_parser("sandbox", help="sample and validate grasps on one object in the twin",
                        description="Put one object on the table in the twin, sample grasps, validate each (FCL "
                                    "collision, IK reachability, a physics trial), print a ranked table, write "
                                    "OUT/grasps.json (every candidate) and OUT/grasps.png.", epilog=EPILOG)
    src = sb.add_mutually_exclusive_group(required=True)
    src.add_argument("--object", type=Path, metavar="DIR", help="an object folder holding model.urdf")
    src.add_argument("--mesh", type=Path, metavar="FILE", help="a mesh file in metres (placed resting on the table)")
    src.add_argument("--session", type=Path, metavar="S", help="a session record (with --object-id)")
    sb.add_argument("--object-id", metavar="K", help="the perceived object of --session, e.g. obj_000")
    sb.add_argument("--candidates", type=int, default=64, metavar="N", help="grasps sampled (default 64)")
    sb.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    _common(sb)
    sb.set_defaults(func=cmd_sandbox)

    from app import replay
    replay.add_parser(sub)

    bench = sub.add_parser("bench", help="benchmarks that print the paper's tables and write JSON",
                           description="Benchmarks measured against the simulator's truth.", epilog=EPILOG)
    bsub = bench.add_subparsers(dest="bench", required=True, metavar="BENCH")
    bp = bsub.add_parser("perception", help="Tables I and II: per-stage time, Chamfer and F-scores",
                         description="For each object and trial a scene with that object alone at a random pose, "
                                     "captured and perceived (a session record each under OUT/single/), then scenes "
                                     "of 2-3 touching objects (OUT/cluttered/). Writes OUT/perception.json and "
                                     "prints Tables I and II. Ablations through --set, e.g. "
                                     "--set generation.backend=hull.", epilog=EPILOG)
    bp.add_argument("--objects", type=Path, metavar="DIR", help="object set (default: built-in shapes)")
    bp.add_argument("--trials", type=int, default=10, metavar="N", help="trials per object (default 10)")
    bp.add_argument("--clutter-scenes", type=int, metavar="N", help="cluttered scenes (default: one per object)")
    bp.add_argument("--hard-trials", type=int, default=3, metavar="N",
                    help="trials of each hard case: strawberry-sized, thin flat, dark, at the image border (default 3)")
    bp.add_argument("--prompt", default="", help="segmentation prompt (default: all objects)")
    bp.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    _common(bp)
    bp.set_defaults(func=cmd_bench_perception)

    bl = bsub.add_parser("planning", help="RRT-Connect vs OMPL's RRTConnect on pick-and-place queries",
                         description="Random feasible start-goal pairs from pick-and-place scenes (pre-grasp, lift, "
                                     "over the bin, among object meshes and the bin walls), planned by ours and by "
                                     "OMPL's RRTConnect with the same validity checker, range and resolution, in the "
                                     "same run; every output re-checked densely. Writes OUT/planning.json.",
                         epilog=EPILOG)
    bl.add_argument("--objects", type=Path, metavar="DIR", help="object set (default: built-in shapes)")
    bl.add_argument("--queries", type=int, default=100, metavar="N", help="queries (default 100)")
    bl.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    _common(bl)
    bl.set_defaults(func=cmd_bench_planning)

    bg = bsub.add_parser("grasp", help="twin-validated grasps executed on the true objects in the world",
                         description="For each object at random poses, the best twin-validated grasp is executed "
                                     "in the world on the true object (same pose) and judged by whether it lifts. "
                                     "Writes OUT/grasp.json and prints twin-world agreement, lift success and "
                                     "validation time with and without the physics trial.", epilog=EPILOG)
    bg.add_argument("--objects", type=Path, metavar="DIR", help="object set (default: built-in shapes)")
    bg.add_argument("--trials", type=int, default=10, metavar="N", help="poses per object (default 10)")
    bg.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    _common(bg)
    bg.set_defaults(func=cmd_bench_grasp)

    bk = bsub.add_parser("pick", help="Table III: pick-and-place success and makespan over rounds of objects",
                         description="R rounds of the task runner, each with N objects placed at random (a session "
                                     "record each under OUT/sessions/). Prints the share of objects truly in the bin, "
                                     "the success rate, the runner's agreement with the truth, makespan per 10 "
                                     "objects and compute per object; writes OUT/pick.json. Ablation rows through "
                                     "--set, e.g. --set generation.backend=hull or --set grasping.sampler=centroid.",
                         epilog=EPILOG)
    bk.add_argument("--objects", type=Path, metavar="DIR", help="object set (default: built-in shapes)")
    bk.add_argument("--rounds", type=int, default=5, metavar="R", help="rounds (default 5)")
    bk.add_argument("--n-objects", type=int, default=8, metavar="N", help="objects per round (default 8)")
    bk.add_argument("--batch", type=int, default=0, metavar="K",
                    help="objects on the table at a time, the next K placed once none is left to try (default: all)")
    bk.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    _common(bk)
    bk.set_defaults(func=cmd_bench_pick)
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
    path = run_session(config, out, seed=args.seed, objects=args.objects, gui=args.gui, prompt=args.prompt,
                       progress=progress)
    print(path)
    return 0


def _models(objects: Path | None, out: Path):
    from robot.objects import builtin_object_set, load_object_set
    return load_object_set(objects) if objects is not None else builtin_object_set(out / "assets")


def cmd_bench_perception(args) -> int:
    from app.bench import perception as bench

    config = load_config(args.config, args.set)
    progress = Progress(args.quiet)
    models = _models(args.objects, args.out)
    progress(f"perception benchmark: {len(models)} objects x {args.trials} trials -> {args.out}")
    result = bench.run(config, models, trials=args.trials, seed=args.seed, out=args.out, prompt=args.prompt,
                       clutter_scenes=args.clutter_scenes, hard_trials=args.hard_trials, progress=progress)
    label = ", ".join(args.set) or "defaults"
    print(bench.format_tables(result["single"], f"Single objects ({label})"))
    if result["cluttered"]:
        print(bench.format_tables(result["cluttered"], f"Touching / occluding objects ({label})"))
    if result["hard"]:
        print(bench.format_tables(result["hard"], f"Hard cases ({label})"))
    print(f"\nwritten {args.out / 'perception.json'} ({result['seconds']:.0f} s)")
    return 0


def cmd_sandbox(args) -> int:
    from app.sandbox import SandboxError, format_table, run_sandbox

    if args.session is not None and not args.object_id:
        raise SandboxError("--session needs --object-id K (e.g. obj_000)")
    config = load_config(args.config, args.set)
    result = run_sandbox(config, object_dir=args.object, mesh=args.mesh, session=args.session,
                         object_id=args.object_id, candidates=args.candidates, seed=args.seed, out=args.out,
                         progress=Progress(args.quiet))
    print(format_table(result))
    print(f"\nwritten {args.out / 'grasps.json'} and {args.out / 'grasps.png'}")
    return 0


def cmd_bench_grasp(args) -> int:
    from app.bench import grasp as bench

    config = load_config(args.config, args.set)
    models = _models(args.objects, args.out)
    result = bench.run(config, models, trials=args.trials, seed=args.seed, out=args.out, progress=Progress(args.quiet))
    print(bench.format_table(result))
    print(f"\nwritten {args.out / 'grasp.json'}")
    return 0


def cmd_bench_pick(args) -> int:
    from app.bench import pick as bench

    config = load_config(args.config, args.set)
    progress = Progress(args.quiet)
    if args.objects is not None:  # a bad --objects fails before any round starts
        from robot.objects import load_object_set
        load_object_set(args.objects)
    result = bench.run(config, args.objects, rounds=args.rounds, n_objects=args.n_objects, seed=args.seed,
                       out=args.out, label=", ".join(args.set), batch=args.batch, progress=progress)
    print(bench.format_table(result))
    print(f"\nwritten {args.out / 'pick.json'}")
    return 0


def cmd_bench_planning(args) -> int:
    from app.bench import planning as bench

    config = load_config(args.config, args.set)
    progress = Progress(args.quiet)
    models = _models(args.objects, args.out)
    result = bench.run(config, queries=args.queries, seed=args.seed, out=args.out, progress=progress, models=models)
    print(bench.format_table(result))
    print(f"\nwritten {args.out / 'planning.json'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    from app.sandbox import SandboxError
    from perception.models import BackendUnavailable
    from robot.bodies import BodyError
    from robot.objects import ObjectSetError
    from robot.world import PlacementError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, RecordError, ObjectSetError, SandboxError, BodyError, BackendUnavailable,
            PlacementError) as e:
        print(f"twinpick: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("twinpick: interrupted; the record is marked aborted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
