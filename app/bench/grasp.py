"""``twinpick bench grasp``: do grasps validated in the twin lift the true object in the world?

Per object and trial, with perfect perception (the sandbox's setting):

1. **World**: the true object (its URDF, :class:`robot.world.World`) is placed at a random,
   settled pose on the table (:meth:`~robot.world.World.place_objects`: upright or lying, per
   ``objects.upright_probability``); its base-link pose there is the truth.
2. **Twin**: a body made from the object's true visual mesh at that pose
   (:func:`robot.bodies.make_body`, :class:`robot.twin.Twin`).
3. **Grasps**: the configured sampler on the same mesh, ``candidates`` of them, with the gripper's
   measured dimensions, sampled as the task runner samples them (with ``run.sample_collision_free``
   only candidates whose gripper clears the twin are kept, checked while sampling); validated in
   the twin twice, timed: without the physics trial, then with it (:mod:`grasping.validation`; the
   collision checks done while sampling count as validation time; the models are built once for
   the whole run, their setup is timed apart).
4. **Execution in the world**: the best twin-validated grasp (first valid in score order) and,
   for agreement, the best-scoring candidate that failed only the physics trial (if any), with the
   primitives a pick uses (:mod:`robot.execution`, ``config.execution`` when the config has it):
   the arm is reset to the pre-grasp configuration, the gripper open;
   :func:`~robot.execution.follow_path` along the IK approach, :func:`~robot.execution.close_gripper`,
   ``follow_path`` along the IK lift (``lift_height``, 10 cm), :func:`~robot.execution.hold`
   ``HOLD_SECONDS``. It **lifts** when the object's z rose by at least ``LIFT_SUCCESS_FRACTION``
   of the lift (8 of 10 cm) and it still touches both fingers; the robot's own judgement
   (:func:`~robot.execution.gripper_state`) is recorded beside it. The world is restored
   (``saveState`` / ``restoreState``) after each execution.

Figures: **lift success** = lifted / trials with a valid grasp (and over all trials);
**twin-world agreement** = executed candidates whose physics verdict in the twin matches the
world's outcome; validation time (median, p95) with and without the physics trial; valid
candidates per trial. An **unseen** mesh (the built-in soup can's visual mesh, never in the dev
set) is validated once to count the candidates passing every check.
"""
from __future__ import annotations

import copy
import dataclasses
import os
import platform
import time
from pathlib import Path
from typing import Callable

import numpy as np

from app.record import write_json_atomic
from app.sandbox import body_config, execution_config, resting_pose, sampler_of, validation_config
from grasping.gripper import GripperModel
from grasping.validation import GraspResult, GraspValidator
from perception.transforms import invert, pose_dict, transform_points
from robot.bodies import make_body
from robot.execution import ExecutionConfig, close_gripper, follow_path, gripper_state, hold
from robot.objects import ObjectModel
from robot.shapes import BUILTIN_SHAPES, visual_mesh
from robot.twin import Twin
from robot.world import World

#: s, the lifted object is held this long before it is judged.
HOLD_SECONDS = 1.0
#: the object must rise this fraction of the lift height.
LIFT_SUCCESS_FRACTION = 0.8
CANDIDATES = 64
UNSEEN_SHAPE = "soup_can"


def execute(world: World, name: str, result: GraspResult, lift_height: float,
            exec_cfg: ExecutionConfig = ExecutionConfig(), hold_seconds: float = HOLD_SECONDS) -> dict:
    """Execute a validated grasp on the world's object ``name`` with :mod:`robot.execution`'s
    primitives, as a pick does; the world is restored afterwards.

    The arm is reset to the pre-grasp configuration, the gripper open; :func:`follow_path` along
    the IK approach, :func:`close_gripper`, :func:`follow_path` along the IK lift (contacts with the
    object expected throughout), :func:`hold` ``hold_seconds``. Returns {"lifted": bool, "rise": m,
    "touching": [bool, bool], "holding": the robot's own judgement after the close and after the
    hold, "offset_tcp": (3,) object origin in the TCP frame after the hold, m, "approach", "lift":
    the motions' reasons ("" when they succeeded)}.
    """
    arm, client = world.arm, world.client
    g = arm.spec.gripper
    body = world.objects[name].body
    fingers = [arm.link_index[f] for f in GripperModel.for_robot(arm.spec.name).finger_links]
    state = client.saveState()
    try:
        arm.reset(result.q_pregrasp, g.open)
        arm.command(result.q_pregrasp)
        arm.command_gripper(g.open, exec_cfg.gripper_force or g.force)
        z0 = world.object_pose(name)[2, 3]
        approach = follow_path(world, result.approach, exec_cfg, ignore_bodies=(body,))
        closed = close_gripper(world, exec_cfg)
        lift = follow_path(world, result.lift_path, exec_cfg, ignore_bodies=(body,))
        hold(world, hold_seconds)
        after = gripper_state(world, exec_cfg)
        T_obj = world.object_pose(name)
        rise = float(T_obj[2, 3] - z0)
        touching = [bool(client.getContactPoints(bodyA=arm.body, bodyB=body, linkIndexA=f)) for f in fingers]
        T_tcp = arm.link_pose(arm.ee_index) @ arm.T_ee_tcp
        offset = transform_points(invert(T_tcp), T_obj[None, :3, 3])[0]
    finally:
        client.restoreState(stateId=state)
        client.removeState(state)
        arm.command(arm.q())  # PyBullet's state holds no motor targets: hold what was restored
        arm.command_gripper(g.open, exec_cfg.gripper_force or g.force)
    lifted = rise >= LIFT_SUCCESS_FRACTION * lift_height and all(touching)
    return {"lifted": bool(lifted), "rise": rise, "touching": touching,
            "holding": [closed.holding and closed.holding_body == body, after.holding and after.holding_body == body],
            "fraction_closed": closed.fraction_closed, "offset_tcp": offset.tolist(),
            "approach": approach.reason, "lift": lift.reason}


def _stats(values: list[float]) -> dict:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], float)
    if not len(v):
        return {"median": None, "p95": None, "mean": None, "n": 0}
    return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)), "mean": float(v.mean()), "n": len(v)}


def _sample(config, twin: Twin, validator: GraspValidator, name: str, mesh, rng, candidates: int):
    """The configured sampler's candidates, as the task runner samples them: checked against the
    twin while sampling when ``run.sample_collision_free`` (:meth:`GraspValidator.collision_free`).
    Returns (grasps, the collision check or None, sampling seconds less the check's own)."""
    _, sampler, scfg = sampler_of(config)
    free = validator.collision_free(twin, name) if config.run.sample_collision_free else None
    t = time.perf_counter()
    grasps = sampler(mesh, scfg, validator.gripper.params(), rng=rng, table_height=twin.scene.table_height,
                     n=candidates, is_collision_free=free)
    seconds = time.perf_counter() - t - (free.seconds if free else 0.0)
    return grasps, free, max(seconds, 0.0)


def _trial(world: World, twin: Twin, validator: GraspValidator, model: ObjectModel, rng, folder: Path,
           config, candidates: int) -> dict:
    name = world.place_objects([model], 1, rng)[0]
    try:
        T_world_link = world.object_pose(name)
        mesh = model.true_mesh().apply_transform(T_world_link)
        bcfg = body_config(config)
        body = first = make_body(mesh, folder, name, bcfg)
        twin.add_body(name, body)
        refined_note = None
        try:
            grasps, free, sample_s = _sample(config, twin, validator, name, mesh, rng, candidates)
            quick = validator.validate(grasps, twin, name, physics=False, checked=free)
            n_quick, quick_s = len(quick.valid), quick.seconds + (free.seconds if free else 0.0)
            full = validator.validate(grasps, twin, name, physics=True)  # every check again, timed whole
            full_s = full.seconds + (free.seconds if free else 0.0)
            checked = list(free.verdicts.values()) if free is not None else list(full)
            t = time.perf_counter()
            # as the task runner does: where the convex parts hid grasps the mesh has, decompose finer
            finer = (twin.decompose_finer(name, mesh, folder, bcfg)
                     if not full.valid and validator.hidden_by_decomposition(checked, mesh, name) else None)
            if finer is not None:
                body = finer
                refined_note = {"n_convex": [first.n_convex, body.n_convex], "ms": 1000 * (time.perf_counter() - t)}
                grasps, free, s2 = _sample(config, twin, validator, name, mesh, rng, candidates)
                quick = validator.validate(grasps, twin, name, physics=False, checked=free)
                n_quick = len(quick.valid)
                full = validator.validate(grasps, twin, name, physics=True)
                sample_s += s2
                quick_s += quick.seconds + (free.seconds if free else 0.0)
                full_s += full.seconds + (free.seconds if free else 0.0)
        finally:
            twin.remove_body(name)
        row = {"object": model.name, "pose": pose_dict(T_world_link), "n_candidates": len(grasps),
               "sampling_ms": sample_s * 1000, "validation_ms": quick_s * 1000, "validation_physics_ms": full_s * 1000,
               "physics_trials": full.physics_trials, "n_pass_collision_reach": n_quick, "n_valid": len(full.valid),
               "scene_checked_sampling": free is not None,
               "body": {"n_convex": body.n_convex, "mass": body.mass, "decomposition": body.decomposition},
               "refined": refined_note, "executions": []}
        by_score = sorted(full, key=lambda r: -r.grasp.score)
        best = next((r for r in by_score if r.valid), None)
        foil = next((r for r in by_score if r.checks["physics"] is False), None)
        row["best"] = None if best is None else {**best.record(), "info": best.info.get("physics")}
        for role, r in (("best", best), ("physics_failed", foil)):
            if r is None:
                continue
            outcome = execute(world, name, r, validator.config.lift_height, validator.execution)
            row["executions"].append({"role": role, "twin_physics": bool(r.checks["physics"]),
                                      "reason": r.reason, "score": r.grasp.score, **outcome})
        row["lifted"] = None if best is None else row["executions"][0]["lifted"]
        return row
    finally:
        world.remove_object(name)


def _unseen(config, twin: Twin, validator: GraspValidator, seed: int, folder: Path, candidates: int) -> dict:
    """Validate the built-in soup can's visual mesh (not in the dev set) once, every candidate
    through the physics trial (no trial limit: the count is not capped at ``physics_trials``)."""
    rng = np.random.default_rng([seed, 999])
    local = visual_mesh(BUILTIN_SHAPES[UNSEEN_SHAPE])
    mesh = local.copy().apply_transform(resting_pose(local, rng, config.world, twin.scene.table_height))
    twin.add_body(UNSEEN_SHAPE, make_body(mesh, folder, UNSEEN_SHAPE, body_config(config)))
    try:
        every = copy.copy(validator)  # the same models, no limit on the physics trials
        every.config = dataclasses.replace(validator.config, physics_trials=candidates, physics_stop_after=0)
        grasps, free, _ = _sample(config, twin, every, UNSEEN_SHAPE, mesh, rng, candidates)
        res = every.validate(grasps, twin, UNSEEN_SHAPE, physics=True, checked=free)
    finally:
        twin.remove_body(UNSEEN_SHAPE)
    return {"object": UNSEEN_SHAPE, "n_candidates": len(grasps), "n_valid": len(res.valid),
            "physics_trials": res.physics_trials, "seconds": res.seconds}


def run(config, models: list[ObjectModel], *, trials: int, seed: int, out: Path,
        progress: Callable[[str], None] = lambda m: None, candidates: int = CANDIDATES) -> dict:
    """Run the benchmark (see the module notes); returns and writes ``out/grasp.json``."""
    if not (isinstance(trials, int) and trials >= 1):
        raise ValueError(f"--trials {trials!r}: expected a positive integer")
    if not models:
        raise ValueError("bench grasp: no objects")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rows = []
    with World(config) as world, Twin(config) as twin:
        validator = GraspValidator(twin.arm.spec, twin.arm.T_world_base, validation_config(config),
                                   GripperModel.for_robot(twin.arm.spec.name), execution_config(config))
        progress(f"validator models built in {validator.setup_seconds:.2f} s")
        for i, model in enumerate(models):
            for t in range(trials):
                rng = np.random.default_rng([seed, i, t])
                row = _trial(world, twin, validator, model, rng, out / "bodies" / f"{model.name}_{t:02d}", config,
                             candidates)
                row["trial"] = t
                rows.append(row)
                ex = "; ".join(f"{e['role']}: {'lifted' if e['lifted'] else 'not lifted'} ({e['rise'] * 100:.1f} cm)"
                               for e in row["executions"]) or "no valid grasp"
                progress(f"{model.name} {t + 1}/{trials}: {row['n_valid']} valid of {row['n_candidates']}, "
                         f"validation {row['validation_ms']:.0f} / {row['validation_physics_ms']:.0f} ms; {ex}")
        unseen = _unseen(config, twin, validator, seed, out / "bodies" / UNSEEN_SHAPE, candidates)
        progress(f"unseen {UNSEEN_SHAPE}: {unseen['n_valid']} of {unseen['n_candidates']} pass every check")
    result = {"summary": summarise(rows), "per_object": {m.name: summarise([r for r in rows if r["object"] == m.name])
                                                         for m in models},
              "unseen": unseen, "rows": rows, "trials": trials, "seed": seed, "candidates": candidates,
              "validator_setup_s": validator.setup_seconds, "config": config.to_dict(),
              "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                          "load_avg": list(os.getloadavg()) if hasattr(os, "getloadavg") else None},
              "seconds": time.perf_counter() - t0}
    write_json_atomic(out / "grasp.json", result)
    return result


def summarise(rows: list[dict]) -> dict:
    """Lift success, agreement, timing and counts over trial rows."""
    with_valid = [r for r in rows if r["lifted"] is not None]
    lifted = sum(bool(r["lifted"]) for r in with_valid)
    ex = [e for r in rows for e in r["executions"]]
    agree = sum(e["twin_physics"] == e["lifted"] for e in ex)
    return {"trials": len(rows), "with_valid_grasp": len(with_valid), "lifted": lifted,
            "lift_success": lifted / len(with_valid) if with_valid else None,
            "lift_success_all_trials": lifted / len(rows) if rows else None,
            "executions": len(ex), "agreement": agree / len(ex) if ex else None,
            "physics_failed_executed": sum(e["role"] == "physics_failed" for e in ex),
            "physics_failed_lifted": sum(e["role"] == "physics_failed" and e["lifted"] for e in ex),
            "validation_ms": _stats([r["validation_ms"] for r in rows]),
            "validation_physics_ms": _stats([r["validation_physics_ms"] for r in rows]),
            "n_valid": _stats([r["n_valid"] for r in rows]),
            "n_pass_collision_reach": _stats([r["n_pass_collision_reach"] for r in rows])}


def format_table(result: dict) -> str:
    """The benchmark's table: per object and overall."""
    def pct(x):
        return "—" if x is None else f"{100 * x:.0f} %"

    def ms(s):
        return "—" if s["median"] is None else f"{s['median']:.0f} / {s['p95']:.0f}"

    head = (f"{'object':20s}{'trials':>7s}{'valid≥1':>8s}{'lifted':>7s}{'lift %':>8s}{'agree':>8s}"
            f"{'valid/64':>9s}{'val ms (no phys) med/p95':>26s}{'val ms (phys) med/p95':>23s}")
    lines = ["Grasp benchmark — best twin-validated grasp executed on the true object (perfect perception)", head]
    rows = list(result["per_object"].items()) + [("ALL", result["summary"])]
    for name, s in rows:
        nv = "—" if s["n_valid"]["median"] is None else f"{s['n_valid']['median']:.0f}"
        lines.append(f"{name:20s}{s['trials']:>7d}{s['with_valid_grasp']:>8d}{s['lifted']:>7d}"
                     f"{pct(s['lift_success']):>8s}{pct(s['agreement']):>8s}{nv:>9s}"
                     f"{ms(s['validation_ms']):>26s}{ms(s['validation_physics_ms']):>23s}")
    s, u = result["summary"], result["unseen"]
    lines.append(f"twin-world agreement over {s['executions']} executions (best valid + best physics-rejected "
                 f"per trial): {pct(s['agreement'])}; physics-rejected grasps that lifted in the world: "
                 f"{s['physics_failed_lifted']} of {s['physics_failed_executed']}")
    lines.append(f"unseen mesh ({u['object']}): {u['n_valid']} of {u['n_candidates']} candidates pass every check "
                 f"({u['physics_trials']} physics trials, {u['seconds']:.2f} s)")
    lines.append(f"targets: lift ≥ 95 % of trials: {pct(s['lift_success_all_trials'])} ({s['lifted']} of "
                 f"{s['trials']}; a trial without a valid grasp counts as a failure; {pct(s['lift_success'])} of "
                 f"the {s['with_valid_grasp']} with one); 64 candidates ≤ 1 s without physics: "
                 f"median {ms(s['validation_ms'])} ms; ≤ 3 s with: {ms(s['validation_physics_ms'])} ms; "
                 f"unseen ≥ 10 of 64: {u['n_valid']}")
    return "\n".join(lines)
