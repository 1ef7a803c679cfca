"""The orchestrator: the only place that orders the stages.

For now a run builds the world, places the objects, captures a frame and writes the session
record; later stages (perception, twin, grasps, planning, execution) join this loop.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from app.record import SessionWriter, frame_id
from robot.objects import builtin_object_set, load_object_set
from robot.world import World


def robot_info(world: World) -> dict:
    """session.json's "robot" entry."""
    spec = world.arm.spec
    return {"name": spec.name, "urdf": str(spec.urdf), "arm_joints": list(spec.arm_joints),
            "T_world_base": world.arm.T_world_base.tolist(), "home": spec.home.tolist(),
            "tcp_offset": spec.tcp_offset.tolist()}


def run_session(config, out: Path, *, seed: int, objects: Path | None = None, gui: bool = False,
                progress: Callable[[str], None] = lambda msg: None) -> Path:
    """Build the world, capture frame 000 and write a complete record into ``out``.

    An exception or Ctrl-C leaves the record readable and marked "aborted".
    """
    rng = np.random.default_rng(seed)
    out = Path(out)
    # load the object set before creating the record, so a bad --objects leaves nothing behind
    models = load_object_set(objects) if objects is not None else None
    with World(config, gui=gui) as world:
        with SessionWriter(out, seed=seed, config=config.to_dict(), robot=robot_info(world),
                           camera=world.camera.info()) as rec:
            if models is None:
                models = builtin_object_set(out / "assets")
                progress(f"built-in object set written to {out / 'assets'} ({len(models)} shapes)")
            rec.event("world", "start", n_objects=config.objects.n_objects,
                      objects=str(objects) if objects else "builtin")
            progress(f"placing {config.objects.n_objects} objects from {len(models)} models")
            names = world.place_objects(models, config.objects.n_objects, rng, progress=progress)
            rec.event("world", "placed", names=names)
            fid = frame_id(0)
            frame, _ = world.capture(rng, fid)
            rec.write_frame(fid, frame.rgb, frame.depth, frame.K, frame.T_world_camera)
            rec.write_truth(world.truth(relative_to=out))
            rec.event("camera", "frame", frame=fid)
            progress(f"captured frame {fid} ({frame.shape[1]}x{frame.shape[0]})")
            world.record_poses("final")
            rec.write_truth(world.truth(relative_to=out))
            rec.event("world", "end")
    progress(f"record complete: {out}")
    return out
