"""A fixed reference workload: how fast this host runs the runner's kind of compute, now.

The benchmarks' compute figures are wall-clock times, and a shared host's speed varies: on this
project's development machine one code's median compute per object came out 1.87 s and 2.42 s an
hour apart (the same rounds, the same outcomes), and an IK micro-benchmark 2.6 and 4.8 ms. Timed
before and after a benchmark's rounds (``bench pick`` records both in ``pick.json``,
``machine.reference_ms``), this workload says how fast the host ran meanwhile, so that figures
of two runs are compared with the host's speed beside them.

The workload is what the runner spends its planning and validation on: collision checks of the
robot against the static scene (:meth:`robot.collision.RobotCollisionModel.is_valid` at seeded
random configurations) and damped-least-squares IK (:class:`robot.ik.BatchIK`) to seeded top-down
hand poses over the workspace; deterministic, ~0.1-0.3 s.
"""
from __future__ import annotations

import time

import numpy as np

from robot.arm import base_pose, load_robot_spec, top_down
from robot.collision import CollisionScene, RobotCollisionModel
from robot.ik import BatchIK
from robot.motion import finite_limits
from robot.scene import build_static_scene

#: collision checks and IK solves (of 8 targets, 80 iterations) per repeat
CHECKS, SOLVES = 1000, 20


def reference_ms(config, repeats: int = 3) -> float:
    """The median over ``repeats`` of the workload's wall time (ms), for ``config``'s robot and
    world (module notes)."""
    if not (isinstance(repeats, int) and repeats >= 1):
        raise ValueError(f"repeats must be a positive integer, got {repeats!r}")
    spec = load_robot_spec(config.robot.name)
    scene = build_static_scene(config.world)
    model = RobotCollisionModel(spec, base_pose(config, spec, scene.table_height),
                                CollisionScene.from_static_scene(scene))
    ik = BatchIK(model.kinematics, spec)
    rng = np.random.default_rng(0)
    lo, hi = finite_limits(model)
    Q = rng.uniform(lo, hi, (CHECKS, len(lo)))
    w = config.world
    targets = np.array([top_down([rng.uniform(*w.workspace_x), rng.uniform(*w.workspace_y),
                                  scene.table_height + rng.uniform(0.05, 0.25)], rng.uniform(-np.pi, np.pi))
                        for _ in range(8)])
    seeds = np.repeat(np.asarray(spec.home, float)[None], len(targets), 0)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        for q in Q:
            model.is_valid(q)
        for _ in range(SOLVES):
            ik.solve(targets, seeds, 80, stall_window=0)  # the workload as first defined
        times.append(1000 * (time.perf_counter() - t))
    return float(np.median(times))
