"""One pick-and-place attempt: grasps for a twin body, the motions planned against the twin, the
steps executed in the world, and what the robot observed.

Order of an attempt (:func:`attempt`):

1. **grasps** — the configured sampler on the target's registered mesh, validated in the twin
   (:class:`grasping.validation.GraspValidator`): collision and reachability for all, then the
   physics trial one grasp at a time, as the next is needed (:func:`held_in_turn`), in score
   order, those like a grasp that failed on the object before (``failed_grasps``) last. Where none is
   valid and some were rejected only by the target body's convex parts, not by its mesh (a hull
   filling a waist), the body is decomposed again finer (``bodies.refine_threshold``) and the
   grasps sampled and validated again, once.
2. **to_pregrasp** — RRT-Connect from the arm's configuration to the first valid grasp's
   pre-grasp configuration whose plan succeeds (at most ``grasp_options`` tried), against the
   twin's bodies, the table and the bin (:class:`MotionPlanner`).
3. **approach** — the validated straight approach (IK states pre-grasp -> grasp), timed at
   ``approach_speed_scale`` of the robot's limits; **close** — the gripper with force until the
   drive stops; **lift** — the validated straight lift.
4. The robot observes its gripper (:func:`robot.execution.gripper_state`): not holding after the
   close or the lift is a **miss** / **drop**: open, back along the approach, home.
5. **transfer** — the target's twin mesh attached to the hand where the grasp holds it, a place
   configuration over the bin (:func:`place_configuration`: the hand's orientation at the grasp
   turned about the vertical, over the spot of the bin where the object would rest deepest, then
   nearest a corner, as the twin's height map of the bin tells (:mod:`app.place`); the carried
   mesh's lowest point ``place_clearance`` above the rim, or above what it would rest on), planned
   with the object attached; the gripper's
   state observed again on arrival (a drop during transfer); a transfer that stopped on the way
   (a following error) while holding is planned again from there, once, and otherwise the object
   is let go where it stands (:data:`TRANSFER_STOPPED`: never a placement). After such a drop or
   let-go, a load on the open hand at home (:func:`robot.execution.hand_load`: the object hangs
   in it) sends the hand **free_hand_up** and **free_hand** over the bin, where it closes and
   opens to shake the object off there, then home; **lower_into_bin** — straight down
   until the carried mesh is ``release_height`` above the bin's floor or a state would meet the
   walls, planned past what the twin has in the bin (a belief: where it was let go, dropped
   straight down, not where it settled) and executed as a guarded move that stops where the object or the hand touches down
   (``execution.touchdown_force``): the object is put down, not dropped; **open** (release);
   **push_over** — where the place pose stands a tall object up (more than ``run.topple_above``
   over the rim) with room beside it, the open hand moves straight along its closing axis, the
   trailing finger pushes the object's top and it tips over its bottom edge to lie there (the
   twin's body is turned over that edge before it is dropped);
   **rise** — straight back up and ``release_rise`` more, clear of what lies in the bin; still
   holding there, the hand opens again, and an object still wedged across the open fingers is
   shaken off over the bin by **turn_wrist** (:data:`WRIST_TURNS`); **home** —
   planned back with nothing attached.

Every executed step is kept (:class:`robot.steps.Step` with its outcome) for the record and for
``replay --verify``. A planning failure before anything moved leaves the world untouched.
The runner's **claim**: placed when the gripper still held the object over the bin, released it
there and came up without it (its fingers touch nothing after the rise). Collisions — a contact of the robot, while moving between poses, with a
body it does not hold — are recorded apart; a successful attempt is placed without one. The world's truth is judged elsewhere (the orchestrator) and never read here.
"""
from __future__ import annotations

import itertools
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from grasping.validation import GraspResult, GraspResults, GraspValidator
from perception.transforms import invert, transform_points
from app.beside_bin import beside_bin_bounds
from app.place import MAP_REACH, PlacePose, aligned_yaws, bin_map, footprint_rect, place_poses, surface_points
from robot.collision import CollisionScene, RobotCollisionModel
from robot.execution import ExecutionConfig, GripperState, gripper_state, hand_load, path_trajectory
from robot.motion import plan_motion
from robot.arm import top_down
from robot.planning import Trajectory
from robot.steps import Step, StepOutcome, execute_step, total_duration

#: the reason's start of an attempt whose transfer stopped on the way, the object let go there
TRANSFER_STOPPED = "transfer stopped short of the bin"
#: rad, a transfer that ended this near its goal without settling there arrived (the load pressing
#: on what lies in the bin), and is lowered from there
ARRIVED_RAD = 0.1
#: Steps during which a robot contact with a body it does not hold counts as a collision.
FREE_MOTION_STEPS = ("to_pregrasp", "to_prepush", "transfer", "lower_into_bin", "rise", "home")


@dataclass
class PlannedMotion:
    """A planned motion: the trajectory or None, and what the planner said."""

    trajectory: Trajectory | None
    reason: str
    seconds: float


class MotionPlanner:
    """RRT-Connect (:func:`robot.motion.plan_motion`) against the twin: a collision model of the
    robot built once, scenes built per query from the twin's bodies (with the planning margin, and
    exact for the dense re-check).

    Parameters
    ----------
    twin : robot.twin.Twin (its robot spec and mount, static scene)
    planning_config : app.config.PlanningConfig; collision_config : robot.collision.CollisionConfig
    """

    def __init__(self, twin, planning_config, collision_config):
        self.config = planning_config
        self.spec = twin.arm.spec
        self.model = RobotCollisionModel(self.spec, twin.arm.T_world_base, CollisionScene(),
                                         config=collision_config)

    def scenes(self, twin, exclude=(), margin: float | None = None) -> tuple[CollisionScene, CollisionScene]:
        """(planning scene grown by ``margin`` (default ``planning.collision_margin``), exact scene):
        table, bin and every twin body but ``exclude``."""
        margin = self.config.collision_margin if margin is None else margin
        planning, exact = twin.collision_scenes((margin, 0.0), exclude)
        return planning, exact

    def scene(self, twin, exclude=(), margin: float | None = None) -> CollisionScene:
        """The planning scene of :meth:`scenes` alone (state checks need no exact twin)."""
        return twin.collision_scenes((self.config.collision_margin if margin is None else margin,), exclude)[0]

    @contextmanager
    def _configured(self, scene: CollisionScene, drive: float | None = None, attach=None):
        """The collision model checking against ``scene``, the gripper at ``drive`` (default open),
        ``attach = (name, mesh, T_tcp_object)`` carried inside the block."""
        model = self.model
        model.scene = scene
        model.set_gripper(self.spec.gripper.open if drive is None else drive)
        if attach is not None:
            model.attach(*attach)
        try:
            yield model
        finally:
            if attach is not None:
                model.detach()

    def plan(self, twin, start, goal, *, rng, exclude=(), drive: float | None = None,
             attach: tuple[str, object, np.ndarray] | None = None, margin: float | None = None,
             speed_scale: float = 1.0) -> PlannedMotion:
        """Plan start -> goal (rad) among the twin's bodies but ``exclude``, the gripper held at
        ``drive`` (default open), ``attach = (name, mesh in its body frame, T_tcp_object)`` carried,
        the scene grown by ``margin`` (default ``planning.collision_margin``), timed at
        ``speed_scale`` of the planning velocity and acceleration limits."""
        t0 = time.perf_counter()
        planning, exact = self.scenes(twin, exclude, margin)
        with self._configured(planning, drive, attach) as model:
            res, traj = plan_motion(model, np.asarray(start, float), np.asarray(goal, float), self.config, rng=rng,
                                    vel_limits=speed_scale * self.spec.max_velocity,
                                    acc_limits=speed_scale * self.spec.max_acceleration, check_scene=exact)
            reason = res.reason
            for which, q in (("start", start), ("goal", goal)):  # name what an invalid end touches
                if traj is None and f"{which} state is invalid" in reason:
                    pairs = model.collisions(np.asarray(q, float))
                    reason += f"; {which}: " + (", ".join(f"{a}-{b}" for a, b in pairs[:4]) or "outside the limits")
        return PlannedMotion(traj, "" if traj is not None else reason, time.perf_counter() - t0)

    def colliding(self, twin, q: np.ndarray, *, only, margin: float = 0.0) -> list[tuple[str, str]]:
        """Colliding pairs at ``q`` (n,) between the robot (open gripper) and the twin bodies
        named in ``only`` (their geometry grown by ``margin``, m; default exact)."""
        scene = self.scene(twin, exclude=[n for n in twin.names if n not in only], margin=margin)
        with self._configured(scene) as model:
            return [p for p in model.collisions(np.asarray(q, float)) if set(p) & set(only)]

    def valid_in(self, scene: CollisionScene, Q: np.ndarray, *, drive: float | None = None,
                 attach=None) -> np.ndarray:
        """(m,) bool: which configurations (m, n) are valid in ``scene`` (from :meth:`scene`)."""
        with self._configured(scene, drive, attach) as model:
            return np.array([model.is_valid(q) for q in Q], bool)

    def valid_with(self, twin, Q: np.ndarray, *, exclude=(), drive: float | None = None,
                   attach=None, margin: float | None = None) -> np.ndarray:
        """(m,) bool: which configurations (m, n) are valid in the planning scene."""
        return self.valid_in(self.scene(twin, exclude, margin), Q, drive=drive, attach=attach)


#: The stages "compute per object" counts: the attempt's share of its frame's perception (added by
#: the orchestrator), grasp sampling and validation, planning, and the observation of its outcome in
#: the frames after it (the orchestrator's change detection); the twin bodies are counted apart.
COMPUTE_STAGES = ("perception", "sampling", "validation", "planning", "observation")


def compute_ms(timings_ms: dict) -> float:
    """The compute time (ms) of an attempt's ``timings_ms``: the sum over :data:`COMPUTE_STAGES`."""
    return float(sum(timings_ms.get(k, 0.0) for k in COMPUTE_STAGES))


@dataclass
class AttemptResult:
    """What one attempt did.

    picked : the gripper held the object after the lift
    placed : the runner's claim (module notes)
    reason : "" on a placement, else why not (the first failure)
    grasp : the GraspResult used, or None; grasp_results : every candidate's validation
    steps, outcomes : executed steps and their outcomes (same length)
    timings_ms : {"sampling", "validation", "planning"}; motion_s : simulated seconds executed
    collisions : contacts counted as collisions (descriptions)
    """

    picked: bool = False
    placed: bool = False
    reason: str = ""
    grasp: GraspResult | None = None
    grasp_results: list = field(default_factory=list)
    n_candidates: int = 0
    steps: list = field(default_factory=list)
    outcomes: list = field(default_factory=list)
    planned: list = field(default_factory=list)
    timings_ms: dict = field(default_factory=dict)
    collisions: list = field(default_factory=list)
    q_start: np.ndarray | None = None
    gripper_start: float = 0.0
    bin_change_px: int | None = None  # set by the orchestrator from the frame after the attempt
    bin_seen: dict | None = None  # set by the orchestrator: what the camera over the bin saw change
    frame_after: str | None = None  # the frame the orchestrator captured after it
    gripper_command: tuple | None = None  # the gripper's set point (drive, force) when it began
    T_world_released: np.ndarray | None = None  # (4, 4) the object's body pose at the release, as believed
    dropped_at: np.ndarray | None = None  # (3,) the TCP where the gripper lost (or let go of) it short of the bin
    dropped_box: np.ndarray | None = None  # (2, 2) world x, y min and max of the object there, as believed
    place_predicted: dict | None = None  # the chosen place's predicted rest: centre_m, top_m above the bin's floor
    left_on_way_home: bool = False  # wedged in the open hand after the release, gone from it at home
    push_waits: bool = False  # a push was due but neighbours left room for only a short one: it waits for them
    notes: list = field(default_factory=list)

    @property
    def motion_s(self) -> float:
        return total_duration(self.outcomes)

    @property
    def compute_ms(self) -> float:
        """Compute time (ms) in ``timings_ms`` (see :func:`compute_ms`)."""
        return compute_ms(self.timings_ms)


#: m, ``place_planner: centre``: heights tried above the lowest release height over the bin (what
#: lies in it may stick out); the height map gives the release height itself
PLACE_HEIGHTS = (0.0, 0.05, 0.10, 0.15, 0.20, 0.25)
PLACE_BATCH = 48  # candidates IK'd at once, cheapest first


def place_configuration(planner: MotionPlanner, validator: GraspValidator, twin, *, T_world_tcp_grasp,
                        target: str, q_seed: np.ndarray, drive: float, run_config,
                        margin: float | None = None, scene: CollisionScene | None = None
                        ) -> tuple[np.ndarray | None, str, PlacePose | None]:
    """An IK'd, collision-free configuration holding the carried mesh over the bin.

    Candidates: the hand keeps the grasp's orientation turned by a yaw about the vertical (``2 x
    run.place_yaws`` evenly spaced, and the four that set the carried footprint square to the bin's
    walls: :func:`app.place.aligned_yaws`), over the bin where ``run.place_planner`` puts it:
    ``heightmap`` (:func:`heightmap_candidates`) where the object comes to rest deepest in the
    twin's height map of the bin, then nearest a corner; ``centre`` (:func:`centred_candidates`)
    the middle first, then the sides and corners. The footprint keeps ``place_wall_gap`` inside
    the walls (``heightmap``: :data:`TIGHT_WALL_GAP` where nothing fits so). They are IK'd and checked (with the object
    attached, against the twin: the bin, and the bodies placed in it) cheapest first, in batches.
    ``scene``: the planning scene at ``margin`` without the target, where the caller built it
    already (else built here). Returns (q or None, reason, the place pose or None).
    """
    yaws = np.linspace(-np.pi, np.pi, 2 * run_config.place_yaws, endpoint=False)
    # and the turns that set the carried footprint square to the walls (a long one fits only so)
    yaws = np.r_[yaws, aligned_yaws(_carried_points(twin, target), twin.scene.T_world_bin)]
    if run_config.place_planner == "heightmap":
        cands = heightmap_candidates(twin, validator, T_world_tcp_grasp, target, yaws, run_config)
    else:
        cands = centred_candidates(twin, T_world_tcp_grasp, target, yaws, run_config)
    T_tcp_obj = invert(T_world_tcp_grasp) @ twin.body_pose(target)
    attach = (target, twin.collision_mesh(target), T_tcp_obj)
    cfg = validator.config
    if scene is None:  # built once for every batch
        scene = planner.scene(twin, exclude=(target,), margin=margin)
    n_ik = 0
    for k in range(0, len(cands), PLACE_BATCH):
        batch = cands[k:k + PLACE_BATCH]
        targets = np.array([c.T_world_tcp for c in batch])
        seeds = np.repeat(np.asarray(q_seed, float)[None], len(targets), 0)
        Q, pe, re = validator.ik.solve(targets, seeds, cfg.ik_iterations)
        ok = (pe <= cfg.ik_position_tolerance) & (re <= np.deg2rad(cfg.ik_rotation_tolerance_deg))
        idx = np.flatnonzero(ok)
        n_ik += len(idx)
        if not len(idx):
            continue
        valid = planner.valid_in(scene, Q[idx], drive=drive, attach=attach)
        if valid.any():
            best = idx[np.argmax(valid)]
            return Q[best], "", batch[best]
    if not cands:
        return None, ("no room in the bin: its footprint fits nowhere the twin's map of the bin leaves free "
                      f"(even {100 * TIGHT_WALL_GAP:.1f} cm from the walls), at any of {len(yaws)} turns of the hand"), None
    if not n_ik:
        return None, f"no IK solution over the bin for any of {len(cands)} hand poses", None
    return None, f"{n_ik} IK solutions over the bin, all in collision with the object attached", None


def _carried_points(twin, target: str) -> np.ndarray:
    """The target body's convex parts' vertices in the world (what the checks carry, not its mesh)."""
    return transform_points(twin.body_pose(target), np.asarray(twin.collision_mesh(target).vertices))


def centred_candidates(twin, T_world_tcp_grasp, target: str, yaws, run_config) -> list[PlacePose]:
    """``place_planner: centre``: the carried footprint centred on the bin, or pushed toward its
    sides and corners as far as it fits keeping ``place_wall_gap`` to the walls; its lowest point
    ``place_clearance`` above the rim or up to 25 cm higher. Ranked by how far the footprint
    overhangs the inner walls, then by height, offset from the middle and the turn."""
    scene = twin.scene
    T_bin = scene.T_world_bin
    inner = scene.bin_inner_extents
    rim_z = (T_bin @ np.array([0, 0, inner[2], 1.0]))[2]
    pts_tcp = transform_points(invert(T_world_tcp_grasp), _carried_points(twin, target))
    gap = run_config.place_wall_gap
    cands, costs = [], []
    for yaw in yaws:
        R = Rotation.from_euler("z", yaw).as_matrix() @ T_world_tcp_grasp[:3, :3]
        p = pts_tcp @ R.T  # carried points about the TCP, world-oriented
        local = p[:, :2] @ T_bin[:2, :2]  # in the bin's axes
        lo, hi = local.min(0), local.max(0)
        overhang = np.maximum(hi - lo - inner[:2], 0.0).sum()
        # how far the footprint may move off the middle, keeping ``gap`` to the walls: a footprint
        # against a wall could not be lowered in past the rim (the descent keeps a margin to it)
        slack = np.maximum(inner[:2] - (hi - lo) - 2 * gap, 0.0) / 2
        for ox in (0.0, -1.0, 1.0):
            for oy in (0.0, -1.0, 1.0):
                offset = np.array([ox, oy]) * slack
                centre_local = (lo + hi) / 2 - offset
                xy = T_bin[:2, 3] - T_bin[:2, :2] @ centre_local
                for h in PLACE_HEIGHTS:
                    T = np.eye(4)
                    T[:3, :3] = R
                    T[:3, 3] = [xy[0], xy[1], rim_z + run_config.place_clearance + h - p[:, 2].min()]
                    cands.append(T)
                    costs.append(overhang * 10 + h + 0.3 * float(np.linalg.norm(offset)) + abs(yaw) * 1e-3)
    return [PlacePose(cands[k], costs[k]) for k in np.argsort(costs, kind="stable")]


#: m, where nothing fits ``run.place_wall_gap`` inside the walls, the footprint is tried this near them
TIGHT_WALL_GAP = 0.005


@lru_cache(maxsize=8)
def _open_hand_points(gripper) -> np.ndarray:
    """Points on the open hand (TCP frame), once per gripper model (held, so never confused with
    a later one): the hand as it opens over the bin, wider than holding (its fingers must clear the
    walls and the neighbours)."""
    return surface_points(gripper.mesh(drive=gripper.open_drive), minimum=2000)


def heightmap_candidates(twin, validator: GraspValidator, T_world_tcp_grasp, target: str, yaws,
                         run_config) -> list[PlacePose]:
    """``place_planner: heightmap``: deepest first, then into the corners, over the twin's height map
    of the bin (:mod:`app.place`), the hand's fingers and palm counted with the carried object."""
    scene = twin.scene
    centre, half = scene.T_world_bin[:2, 3], scene.bin_inner_extents[:2] / 2 + MAP_REACH
    radius = float(np.linalg.norm(half))  # the map's area, turned with the bin, lies in this circle
    meshes = []
    for n in twin.names:
        if n == target:
            continue
        mesh = twin.collision_mesh(n).copy().apply_transform(twin.body_pose(n))
        lo, hi = mesh.bounds[:, :2]
        if np.linalg.norm(np.clip(centre, lo, hi) - centre) <= radius:  # only what stands near the bin
            meshes.append(mesh)
    hand = _open_hand_points(validator.gripper)
    carried = surface_points(twin.collision_mesh(target).copy().apply_transform(twin.body_pose(target)))

    def poses_at(gap: float) -> list[PlacePose]:
        bmap = bin_map(scene, meshes, cell=run_config.place_cell, gap=gap,
                       observed=twin.bin_view if run_config.place_observed else None)
        return place_poses(scene, bmap, T_world_tcp_grasp, carried, hand, yaws=yaws,
                           clearance=run_config.place_clearance, corner_weight=run_config.place_corner_weight,
                           robot_xy=twin.arm.T_world_base[:2, 3] if run_config.place_from_back else None,
                           topple_above=run_config.topple_above if run_config.topple_above > 0 else None,
                           top_weight=run_config.place_top_weight, centre_limit=run_config.place_centre_limit,
                           room_weight=run_config.place_room_weight)[0]
    poses = poses_at(run_config.place_wall_gap)
    if not poses and run_config.place_wall_gap > TIGHT_WALL_GAP:
        # nothing fits that far from the walls: a long object's perceived mesh may be longer than
        # the object (a 33 cm hammer seen 38 cm long, of the 36 cm the gaps leave); nearer the
        # walls, the descent stops where it would meet them and the object is let go higher
        poses = poses_at(TIGHT_WALL_GAP)
    return poses


def timed_trajectory(spec, path: np.ndarray, speed_scale: float, blend: float, timings: dict) -> Trajectory:
    """:func:`robot.execution.path_trajectory` of a path (a validated straight approach, lift,
    descent, rise or push), its time counted as planning (``timings["planning"]``, ms): the robot
    computes it before it moves, as it does an RRT plan's (which ``MotionPlanner.plan`` counts)."""
    t = time.perf_counter()
    traj = path_trajectory(spec, path, speed_scale, blend)
    timings["planning"] += 1000 * (time.perf_counter() - t)
    return traj


def attempt(world, twin, target: str, *, planner: MotionPlanner, validator: GraspValidator, sampler,
            sampler_config, mesh_world, run_config, execution_config: ExecutionConfig,
            rng: np.random.Generator, progress=lambda m: None,
            refine: Callable[[], str | None] | None = None, push_toward=None,
            push_wait: bool = False, failed_grasps=()) -> AttemptResult:
    """Try to pick the twin body ``target`` and place it in the bin (module notes).

    ``refine``: decomposes the target's twin body again, finer, returning a note (None when it
    cannot); called once when no grasp is valid and some were rejected only by the body's convex
    parts, not by its mesh (:meth:`GraspValidator.hidden_by_decomposition`), then the grasps are
    sampled and validated again, those hidden ones among them (a fresh sample may miss a narrow
    waist that only a few surface samples find). ``push_toward`` (x, y), world: where no grasp is
    valid (or every one sampled met something), the object is pushed that way (:func:`push_aside`)
    and the attempt ends; None: never. ``failed_grasps``: grasps that missed this object or let it
    fall in the lift (:func:`grasp_in_object`, on its earlier perceptions): valid grasps like one
    of them (:func:`like_failed`) are tried after the others."""
    out = AttemptResult()
    arm, spec = world.arm, world.arm.spec
    out.q_start = arm.q()
    out.gripper_command = arm.gripper_command
    out.gripper_start = float(gripper_state(world, execution_config).drive)
    home = spec.home.copy()
    timings = out.timings_ms
    timings.update(sampling=0.0, validation=0.0, planning=0.0)
    scale, blend = run_config.approach_speed_scale, run_config.path_blend_rad

    def timed(path: np.ndarray, corner: float = blend) -> Trajectory:
        return timed_trajectory(spec, path, scale, corner, timings)

    # ---- 1. grasps
    def grasp_step(again=()):
        t = time.perf_counter()
        free = validator.collision_free(twin, target) if run_config.sample_collision_free else None
        grasps = sampler(mesh_world, sampler_config, validator.gripper.params(), rng=rng,
                         table_height=twin.scene.table_height, n=run_config.grasp_candidates,
                         is_collision_free=free)
        grasps = list(grasps) + list(again)  # the grasps a refinement was for, checked on the new body
        timings["sampling"] += 1000 * (time.perf_counter() - t)
        # the physics trials wait for held_in_turn: only the first that hold are needed
        results = validator.validate(grasps, twin, target, physics=False, checked=free) if grasps else GraspResults()
        if grasps:
            timings["validation"] += results.seconds * 1000
        checked = list(free.verdicts.values()) if free is not None else list(results)
        held = held_in_turn(validator, twin, target, results, failed_grasps, mesh_world, timings, out.notes)
        return grasps, results, checked, held, next(held, None)

    grasps, results, checked, held, first = grasp_step()
    if refine is not None and first is None:
        t = time.perf_counter()
        hidden = validator.hidden_by_decomposition(checked, mesh_world, target)
        timings["validation"] += 1000 * (time.perf_counter() - t)
        note = refine() if hidden else None
        if note:
            out.notes.append(f"{len(hidden)} grasps met only the body's convex parts, not its mesh: {note}")
            grasps, results, checked, held, first = grasp_step(again=[r.grasp for r in hidden])
    def plan(start, goal, **kw) -> Trajectory | None:
        m = planner.plan(twin, start, goal, rng=rng, **kw)
        timings["planning"] += m.seconds * 1000
        out.planned.append({"from": np.asarray(start).tolist(), "to": np.asarray(goal).tolist(),
                            "ok": m.trajectory is not None, "reason": m.reason, "seconds": m.seconds})
        return m.trajectory

    held_body: list[int] = []

    def run(step: Step) -> StepOutcome:
        o = execute_step(world, step, execution_config, ignore_bodies=held_body, held=held_body)
        out.steps.append(step)
        out.outcomes.append(o)
        if step.kind == "arm" and step.name in FREE_MOTION_STEPS:
            for c in o.details.get("contacts", []):  # the held body's contacts are ignored by the log
                out.collisions.append(f"{step.name}: robot {c['robot_link']} touched {c['body']}")
        return o

    def go_home(exclude=(), drive=None) -> None:
        traj = plan(arm.q(), home, exclude=exclude, drive=drive)
        if traj is None:  # the straight way back, as a real cell's operator would jog it
            out.notes.append("home: no plan, moved straight")
            traj = timed(np.array([arm.q(), home]), corner=0.0)
        run(Step.arm("home", traj))

    def no_grasp(reason: str, blocked: bool, turn_at=None) -> AttemptResult:
        # the object may be out of reach or boxed in where it lies: push it toward the middle (or
        # turn it, where its grasps lie out of reach at an end pointing away)
        out.reason = reason
        if blocked and push_toward is not None and run_config.push_distance > 0:
            note = push_aside(world, twin, target, mesh_world, push_toward, planner=planner, validator=validator,
                              run_config=run_config, plan=plan, run=run, go_home=go_home, timings=timings,
                              planned=out.planned, wait=push_wait, turn_at=turn_at)
            out.notes.append(note)
            out.push_waits = note.startswith(PUSH_WAITS)
            if out.steps:
                out.reason = f"{reason}; {note}"
        return out

    out.n_candidates = len(grasps)
    if not grasps:  # blocked when candidates were sampled and each met something; else none fits the hand
        return no_grasp("no grasp candidates on the mesh" if checked
                        else f"no grasp candidates on the mesh ({fits_no_hand(mesh_world, validator.gripper)})",
                        blocked=bool(checked))
    out.grasp_results = results
    fallback = []
    if first is None and run_config.physics_fallback:
        fallback = physics_fallback(results)
        if fallback:
            out.notes.append(f"no grasp passed the physics trial ({_why(results)}); tried the "
                             f"{min(len(fallback), run_config.grasp_options)} that held best in it, "
                             f"first: {fallback[0].reason}")
    if first is None and not fallback:
        # every grasp clear of the scene but out of the arm's reach: where they lie at an end, turn it
        unreached = [r.grasp.T_world_tcp[:2, 3] for r in results if r.checks["collision"] and r.checks["reachable"] is False]
        only_reach = bool(unreached) and not any(r.checks["reachable"] for r in results)
        return no_grasp(f"no valid grasp among {len(grasps)} candidates ({_why(results)})", blocked=True,
                        turn_at=np.array(unreached) if only_reach else None)

    # ---- 2. to the pre-grasp of the first valid grasp that plans
    to_pre, tried = None, []
    options = iter(fallback) if first is None else itertools.chain([first], held)
    for r in itertools.islice(options, run_config.grasp_options):
        tried.append(r)
        to_pre = plan(out.q_start, r.q_pregrasp)
        if to_pre is not None:
            out.grasp = r
            break
    held.close()  # the trials not run say so
    if to_pre is None:
        out.grasp = tried[0]
        out.reason = f"planning to the pre-grasp failed for the {len(tried)} best " \
                     f"valid grasps: {out.planned[-1]['reason']}"
        return out
    g = out.grasp
    o = run(Step.arm("to_pregrasp", to_pre))
    if not o.success:
        out.reason = f"to_pregrasp: {o.reason}"
        go_home()
        return out
    run(Step.arm("approach", timed(g.approach)))
    close = run(Step.gripper("close"))
    if not close.holding:
        out.reason = "missed: the gripper closed without holding anything"
        run(Step.gripper("open"))
        run(Step.arm("retreat", timed(g.approach[::-1])))
        go_home(exclude=(target,))
        return out
    if close.details.get("holding_body") is not None:
        held_body.append(int(close.details["holding_body"]))
    run(Step.arm("lift", timed(g.lift_path)))
    state = gripper_state(world, execution_config)
    if not state.holding:
        out.reason = "dropped during the lift"
        run(Step.gripper("open"))
        go_home(exclude=(target,))
        return out
    out.picked = True

    # ---- 5. transfer with the object attached, where the grasp holds it (the robot's belief)
    T_tcp_obj = invert(g.grasp.T_world_tcp) @ twin.body_pose(target)
    q_lift = arm.q()
    attach = (target, twin.collision_mesh(target), T_tcp_obj)

    chosen: list[PlacePose | None] = [None]  # the place pose of the transfer planned

    def plan_transfer(q_from: np.ndarray) -> tuple[Trajectory | None, str]:
        # the carry margin first; where the lifted object is closer than that to something (a tight
        # neighbour, the arm), half of it, then the planning margin
        why = ""
        margins = (run_config.carry_margin, run_config.carry_margin / 2, planner.config.collision_margin)
        for margin in dict.fromkeys(m for m in margins if m >= planner.config.collision_margin):
            t = time.perf_counter()
            # where the lifted object is already nearer something than this, no plan starts: the
            # next margin, without choosing a place for this one (the place map takes ~0.1 s)
            scene = planner.scene(twin, exclude=(target,), margin=margin)  # the place's checks use it too
            free = planner.valid_in(scene, np.asarray(q_from, float)[None], drive=state.drive, attach=attach)[0]
            timings["planning"] += 1000 * (time.perf_counter() - t)
            if not free:
                why = (f"planning the transfer failed: start state is invalid: the lifted object is within "
                       f"{margin} m of something in the twin")
                continue
            t = time.perf_counter()
            q_place, why, pose = place_configuration(planner, validator, twin, T_world_tcp_grasp=g.grasp.T_world_tcp,
                                                     target=target, q_seed=q_from, drive=state.drive,
                                                     run_config=run_config, margin=margin, scene=scene)
            timings["planning"] += 1000 * (time.perf_counter() - t)  # choosing where to place is planning
            if q_place is None:
                continue
            traj = plan(q_from, q_place, exclude=(target,), drive=state.drive, attach=attach, margin=margin,
                        speed_scale=run_config.carry_speed_scale)
            if traj is not None:
                if margin != run_config.carry_margin:
                    out.notes.append(f"transfer planned with a {margin:.3f} m margin (not the carry margin, "
                                     f"{run_config.carry_margin} m)")
                chosen[0] = pose
                return traj, ""
            why = f"planning the transfer failed: {out.planned[-1]['reason']}"
        return None, why

    transfer, why = plan_transfer(q_lift)
    higher = None
    if transfer is None and "start state is invalid" in why:
        # the lifted object still meets something in the twin (a taller neighbour, or meshes that
        # overlap by a perception error): lift higher, then transfer from there
        for extra in (run_config.max_extra_lift / 2, run_config.max_extra_lift):
            up = _straight_up(validator, q_lift, extra)
            if up is None or not planner.valid_with(twin, up[-1:], exclude=(target,), drive=state.drive,
                                                    attach=attach)[0]:
                continue
            t2, w2 = plan_transfer(up[-1])
            if t2 is not None:
                higher, transfer = up, t2
                out.notes.append(f"lifted {extra:.3f} m higher before the transfer")
                break
            why = w2
    if transfer is None:
        out.reason = why
        # put it back down where it was, let go and leave
        run(Step.arm("lower", timed(g.lift_path[::-1])))
        run(Step.gripper("open"))
        run(Step.arm("retreat", timed(g.approach[::-1])))
        go_home(exclude=(target,))
        return out
    if higher is not None:
        run(Step.arm("lift_higher", timed(higher)))
    def lost_here() -> None:
        # where the hand lost it: the TCP and the carried body's footprint as the twin holds it there
        T_tcp = validator.ik.tcp(arm.q()[None])[0]
        pts = transform_points(T_tcp @ T_tcp_obj, np.asarray(attach[1].vertices))
        out.dropped_at, out.dropped_box = T_tcp[:3, 3].copy(), np.array([pts[:, :2].min(0), pts[:, :2].max(0)])

    def carry(traj: Trajectory) -> tuple[StepOutcome, GripperState, str]:
        # watching the gripper: where it loses the object the arm stops there (where it fell from)
        o = run(Step.arm("transfer", traj, carrying=target, until="grip_lost"))
        state = gripper_state(world, execution_config)
        if not state.holding:
            lost_here()
        # short of its end: a following error, or a slip read that the gripper took back; one that
        # only did not settle at the goal (the load pressing on the pile) is there
        arrived = float(o.details.get("final_error_rad", np.inf)) < ARRIVED_RAD
        short = ("" if arrived else o.reason) or \
            ("the gripper read as not holding" if o.details.get("stopped_s") is not None else "")
        return o, state, short

    def free_hand() -> None:
        # lost on the way and the hand is not empty: an object hanging in the open fingers (a hammer
        # hooked over a finger, the arm stuck on its way home) would be seen there and perceived as
        # one, in the way of every plan from there. Straight up, over the bin (carried as the twin
        # had it), the gripper closed and opened to shake it off there, home.
        load = hand_load(world)
        if load < HAND_LOAD_MIN:
            return
        why = f"a load of {load:.1f} N on the open hand"
        up = _straight_up(validator, arm.q(), FREE_HAND_RISE)
        if up is not None and planner.valid_with(twin, up[1:], exclude=(target,)).all():
            run(Step.arm("free_hand_up", timed(up)))
        drive = float(gripper_state(world, execution_config).drive)
        t = time.perf_counter()
        q_bin, whynot, _ = place_configuration(planner, validator, twin, T_world_tcp_grasp=g.grasp.T_world_tcp,
                                               target=target, q_seed=arm.q(), drive=drive, run_config=run_config)
        timings["planning"] += 1000 * (time.perf_counter() - t)
        traj = None if q_bin is None else plan(arm.q(), q_bin, exclude=(target,), drive=drive, attach=attach)
        if traj is None:
            out.notes.append(f"{why}: no way over the bin to shake it off ({whynot or out.planned[-1]['reason']})")
            go_home(exclude=(target,))
            return
        run(Step.arm("free_hand", traj, carrying=target))
        run(Step.gripper("close"))
        run(Step.gripper("open"))
        go_home(exclude=(target,))
        left = hand_load(world)
        out.notes.append(f"{why}: shaken off over the bin" + ("" if left < HAND_LOAD_MIN else
                                                              f", still {left:.1f} N after"))

    o, state, short = carry(transfer)
    if state.holding and short:
        # stopped on the way (a following error: the held object swung into something, or the load
        # was more than the joints could follow), holding it short of the bin: plan again from there
        stopped = short
        again, why = plan_transfer(arm.q())
        if again is not None:
            out.notes.append(f"transfer stopped ({stopped}); planned again from where the arm stood")
            o, state, short = carry(again)
        if state.holding and (short or again is None):
            # not over the bin: let go where it stands (perceived again, as after a drop), never "placed"
            out.reason = f"{TRANSFER_STOPPED}: {short if again is not None else stopped}" + \
                         ("" if again is not None else f"; planning again: {why}")
            lost_here()
            run(Step.gripper("open"))
            go_home(exclude=(target,))
            free_hand()
            return out
    if not state.holding:
        out.reason = "dropped during the transfer" + (f" ({o.reason})" if o.reason else "")
        run(Step.gripper("open"))
        go_home(exclude=(target,))
        free_hand()
        return out
    # down into the bin, so it is put down rather than dropped (a short, repeatable fall)
    q_above = arm.q()
    z_low = _lowest_point(validator, q_above, attach)
    floor = (twin.scene.T_world_bin @ np.array([0.0, 0.0, 0.0, 1.0]))[2]
    # what the twin has in the bin is a belief (where it was let go, dropped straight down), not
    # where it settled: the descent plans past it and stops where the object (or the hand) touches
    # down, as a force sensor tells (keeping the hand clear of those bodies stopped descents early)
    in_bin = tuple(n for n in twin.names if n != target and twin.scene.inside_bin(twin.body_pose(n)[:3, 3]))
    t = time.perf_counter()
    down = descent_into_bin(planner, validator, twin, q_above, target=target, attach=attach, drive=state.drive,
                            depth=z_low - floor - run_config.release_height, ignore=in_bin)
    timings["planning"] += 1000 * (time.perf_counter() - t)
    if down is not None:
        o = run(Step.arm("lower_into_bin", timed(down), carrying=target,
                         until="touchdown"))
    T_release = validator.ik.tcp(arm.q()[None])[0]
    out.T_world_released = T_release @ T_tcp_obj  # where the robot let it go
    run(Step.gripper("open"))
    out.placed = True  # released in the bin, holding it until then
    pose = chosen[0]
    if pose is not None and np.isfinite(pose.centre_z):
        out.place_predicted = {"centre_m": pose.centre_z, "top_m": pose.top_z}
    if pose is not None and pose.push is not None:
        # a tall object stands where it was let go: pushed at the fingers, it tips over its edge
        t = time.perf_counter()
        path = _straight(validator, arm.q(), pose.push)
        if path is not None and not planner.valid_with(twin, path[1:], exclude=(target, *in_bin),
                                                      drive=float(gripper_state(world, execution_config).drive)).all():
            path = None
        timings["planning"] += 1000 * (time.perf_counter() - t)
        if path is None:
            out.notes.append("push over: no free straight path; left standing")
        else:
            run(Step.arm("push_over", timed(path)))
            out.T_world_released = pose.toppled(out.T_world_released, T_release)
            out.notes.append(f"pushed over: {np.linalg.norm(pose.push):.3f} m")
    t = time.perf_counter()
    height = run_config.release_rise + (0.0 if down is None else float(z_low - _lowest_point(validator, arm.q(), attach)))
    rise, risen = _rise(validator, arm.q(), height)
    timings["planning"] += 1000 * (time.perf_counter() - t)
    if rise is not None:  # up and away from what lies in the bin before turning home
        if risen < height:
            out.notes.append(f"rose {risen:.3f} m after the release, not {height:.3f} (out of reach higher)")
        run(Step.arm("rise", timed(rise)))
    after = gripper_state(world, execution_config)
    if _in_hand(after) and rise is not None:
        # came up with it: the opening was stopped (a neighbour in the bin against a finger); clear
        # of them now, over the bin, the hand opens again
        out.notes.append(f"still holding after the rise (the opening stopped at {after.fraction_closed:.2f} "
                         f"closed): opened again")
        run(Step.gripper("open"))
        after = gripper_state(world, execution_config)
        turned, wrist = [], float(arm.q()[-1])
        for turn in (WRIST_TURNS if _in_hand(after) else ()):
            # wedged across the open fingers (a mustard bottle turned in the grasp spans 9.5 cm of
            # the 8.9 cm opening): a quarter turn of the wrist over the bin shakes it off there
            t = time.perf_counter()
            path = _turn_wrist(planner, twin, arm.q(), wrist + turn - float(arm.q()[-1]), exclude=(target, *in_bin),
                               drive=float(after.drive))
            timings["planning"] += 1000 * (time.perf_counter() - t)
            if path is None:
                continue
            run(Step.arm("turn_wrist", timed(path)))
            turned.append(f"{np.rad2deg(turn):+.0f} deg")
            after = gripper_state(world, execution_config)
            if not _in_hand(after):
                out.notes.append(f"wedged in the open hand: turned the wrist {', then '.join(turned)} over the bin, "
                                 f"and it fell")
                break
        else:
            if _in_hand(after):  # every turn tried (or none free), still there
                out.notes.append("wedged in the open hand: " + (f"turned the wrist {', then '.join(turned)} over the "
                                                                  "bin, still held" if turned else
                                                                  "no free wrist turn over the bin"))
    stayed = _in_hand(after)
    if stayed:  # wedged between the open fingers: came up with them
        out.placed = False
        out.reason = "the object stayed in the hand after the release"
    go_home(exclude=(target,))
    if stayed and not gripper_state(world, execution_config).holding:
        # it left the hand on the way, which starts over the bin (where it fell, as far as records
        # tell): judged like a drop by what the next frame shows
        out.left_on_way_home = True
        out.notes.append("it left the hand on the way home")
    if out.collisions:
        out.reason = "collision: " + out.collisions[0]
    return out


#: N on the open hand at home (a wrist force sensor's reading) that is an object hanging in it
HAND_LOAD_MIN = 1.0
#: m the hand rises straight first to free what hangs in it (wedged against what lies below)
FREE_HAND_RISE = 0.1
#: m and rad: a grasp within this of a failed one's position (from the object's centre) and of its
#: approach and closing axes (either way along the closing) is like it
LIKE_FAILED_M = 0.02
LIKE_FAILED_RAD = np.deg2rad(25.0)


def fits_no_hand(mesh_world, gripper) -> str:
    """Why no grasp fits: how the object lies (its height, and the smallest rectangle about its
    footprint) beside the hand's opening -- a cracker box lying flat is 7 cm high and 16 x 21 cm
    across, and the hand opens 8.9 cm."""
    v = np.asarray(mesh_world.vertices, float)
    w, l, _ = footprint_rect(v)
    return (f"none fits the hand: it stands {100 * np.ptp(v[:, 2]):.1f} cm high and {100 * w:.1f} x {100 * l:.1f} cm "
            f"across; the hand opens {100 * gripper.max_opening:.1f} cm")


def grasp_in_object(T_world_tcp: np.ndarray, mesh_world) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A grasp as (TCP offset from the object's bounding-box centre, approach axis, closing axis),
    world: comparable across perceptions of an object that has not moved much (a miss leaves it
    where it lay, or nearly)."""
    T = np.asarray(T_world_tcp, float)
    centre = np.asarray(mesh_world.bounds, float).mean(axis=0)
    return T[:3, 3] - centre, T[:3, 2].copy(), T[:3, 1].copy()


def like_failed(g, failed) -> bool:
    """Whether grasp ``g`` (:func:`grasp_in_object`) is like one of ``failed``."""
    off, a, c = g
    for f_off, f_a, f_c in failed:
        if (np.linalg.norm(off - f_off) <= LIKE_FAILED_M
                and np.arccos(np.clip(a @ f_a, -1.0, 1.0)) <= LIKE_FAILED_RAD
                and np.arccos(np.clip(abs(c @ f_c), 0.0, 1.0)) <= LIKE_FAILED_RAD):
            return True
    return False


#: m, a push may leave an object this far outside the calibrated workspace (perception looks 5 cm beyond it)
PUSH_EDGE = 0.04
#: how push_aside's note begins where it waited rather than push a short way past a neighbour
PUSH_WAITS = "push waits"


def push_ends_seen(config, scene, xy) -> bool:
    """Whether an object pushed to ``xy`` (its body's world x, y) lies where a camera looks for
    objects: the workspace grown by :data:`PUSH_EDGE` (the main camera), or, with the camera over
    the bin looking ``camera.bin_camera.beside`` beside it, the table there (an object fallen
    against the bin's outside, its grasps meeting the wall, is pushed along it, away from it)."""
    w = config.world
    x, y = np.asarray(xy, float)[:2]
    if (w.workspace_x[0] - PUSH_EDGE <= x <= w.workspace_x[1] + PUSH_EDGE
            and w.workspace_y[0] - PUSH_EDGE <= y <= w.workspace_y[1] + PUSH_EDGE):
        return True
    bc = config.camera.bin_camera
    if not (bc.enabled and bc.beside > 0):
        return False
    lo, hi = beside_bin_bounds(config, scene)[:, :2]
    return bool(lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1])


@dataclass
class PushPlan:
    """A push of an object along the table: the closed hand's TCP at the start (4, 4, world; the
    approach straight down, the closing axis along the push, the leading finger's outer face
    ``clearance`` behind the object, or for a drag its fingertips pressed into the object's top),
    the TCP's straight move (3,) and the object's expected displacement (3,)."""

    T_start: np.ndarray
    move: np.ndarray
    shift: np.ndarray
    drag: bool = False  # the hand presses on the object's top (drag_start) rather than behind it
    moves: list | None = None  # a turn (turn_start): the straight moves (3,) of the arc, in order (their sum: move)
    turn: np.ndarray | None = None  # and the object's expected motion (4, 4, world): a turn about its far end

    @property
    def kind(self) -> str:
        """"drag", "turn" or "push": what the notes call it."""
        return "drag" if self.drag else "turn" if self.turn is not None else "push"


def _push_line(mesh_world, toward_xy, distance: float, min_offset: float):
    """What a push or drag of ``mesh_world`` toward ``toward_xy`` (x, y) goes by: (vertices (n, 3),
    the bounding box's centre (3,), the unit direction (2,), the length: ``distance``, short of
    ``min_offset / 2`` before the goal), or None where the centre lies within ``min_offset`` of it."""
    v = np.asarray(mesh_world.vertices, float)
    c = 0.5 * (v.min(0) + v.max(0))
    u = np.asarray(toward_xy, float)[:2] - c[:2]
    gap = float(np.linalg.norm(u))
    if gap < max(min_offset, 1e-6):
        return None
    return v, c, u / gap, min(distance, gap - min_offset / 2)


def push_start(mesh_world, toward_xy, hand_tcp: np.ndarray, table_height: float, *, distance: float,
               min_offset: float, clearance: float = 0.015, tip_clearance: float = 0.006,
               band: float = 0.03) -> PushPlan | None:
    """Where the closed hand (points ``hand_tcp`` (m, 3), TCP frame) starts to push the object
    ``mesh_world`` (world) ``distance`` (m) toward ``toward_xy``: behind it on the line through its
    centre (its back within ``band`` of that line), the fingertips ``tip_clearance`` above the
    table. None where the object's centre is within ``min_offset`` of ``toward_xy`` already; the
    push stops short of that point."""
    line = _push_line(mesh_world, toward_xy, distance, min_offset)
    if line is None:
        return None
    v, c, u, d = line
    w = np.array([-u[1], u[0]])
    along, across = (v[:, :2] - c[:2]) @ u, (v[:, :2] - c[:2]) @ w
    near = np.abs(across) <= band
    back = float(along[near].min() if near.any() else along.min())
    T = _behind(v, c[:2], u, back, hand_tcp, table_height, clearance=clearance, tip_clearance=tip_clearance)
    move = np.r_[u * (clearance + d), 0.0]
    return PushPlan(T, move, np.r_[u * d, 0.0])


def _behind(v: np.ndarray, point_xy, u, back: float, hand_tcp: np.ndarray, table_height: float, *,
            clearance: float, tip_clearance: float) -> np.ndarray:
    """The closed hand's TCP (4, 4, world) ready to push the object (vertices ``v``, world) from
    behind along the unit ``u`` (x, y): the closing axis (TCP y) along ``u``, the leading finger's
    outer face ``clearance`` behind the object's back (``back`` along ``u`` from ``point_xy``), the
    fingertips ``tip_clearance`` above the table. What of the hand comes down beside the object
    (below its top, 1 cm more) leads: the TCP's z points down, a hand point at TCP z ``a`` is ``a``
    below it; either finger may lead."""
    reach = float(v[:, 2].max()) - table_height - tip_clearance + 0.01
    beside = hand_tcp[hand_tcp[:, 2] > hand_tcp[:, 2].max() - reach]
    lead = float(np.max(np.abs(beside[:, 1])))
    T = top_down([0.0, 0.0, 0.0], float(np.arctan2(u[0], -u[1])))
    start = np.asarray(point_xy, float) + np.asarray(u, float) * (back - lead - clearance)
    T[:3, 3] = [start[0], start[1], table_height + tip_clearance + float(hand_tcp[:, 2].max())]
    return T


def drag_start(mesh_world, toward_xy, hand_tcp: np.ndarray, *, distance: float, min_offset: float,
               press: float, top_band: float = 0.006) -> PushPlan | None:
    """Where the closed hand (points ``hand_tcp`` (m, 3), TCP frame) comes down on the object
    ``mesh_world`` (world) to drag it ``distance`` (m) toward ``toward_xy``, pressing on its top:
    the fingertips ``press`` into its top point nearest its centre (of those within ``top_band`` of
    its highest), the closing axis along the drag. The pads' friction on the object beats the
    table's, and the object goes with the hand (for what lies beyond the arm's reach, where the
    hand cannot get behind it to push). None where the object's centre is within ``min_offset``
    of ``toward_xy`` already; the drag stops short of that point."""
    line = _push_line(mesh_world, toward_xy, distance, min_offset)
    if line is None:
        return None
    v, c, u, d = line
    top = v[v[:, 2] >= v[:, 2].max() - top_band]
    p = top[np.argmin(np.linalg.norm(top[:, :2] - c[:2], axis=1))]
    T = top_down([0.0, 0.0, 0.0], float(np.arctan2(u[0], -u[1])))
    T[:3, 3] = [p[0], p[1], p[2] - press + float(hand_tcp[:, 2].max())]
    move = np.r_[u * d, 0.0]
    return PushPlan(T, move, move.copy(), drag=True)


#: a turn (:func:`turn_start`) swings the pushed end this far about the far end (rad); the object
#: follows it by about :data:`TURN_FOLLOW` (a lying mustard bottle in PyBullet: 70-80 deg of 100)
TURN_ANGLE = np.deg2rad(100.0)
TURN_FOLLOW = 0.75
#: an object is long enough to turn where its footprint is this many times longer than wide
TURN_LONG = 1.5
#: m, a turn pushes the end this far in from its tip, about a point this far in from the other
TURN_END_IN = 0.03
#: straight moves the arc is cut into
TURN_SEGMENTS = 5


def turn_start(mesh_world, grasps_xy, robot_xy, hand_tcp: np.ndarray, table_height: float, *,
               clearance: float = 0.015, tip_clearance: float = 0.006, band: float = 0.03) -> PushPlan | None:
    """Where the closed hand (points ``hand_tcp`` (m, 3), TCP frame) turns a long object
    ``mesh_world`` (world) lying on the table whose grasps ``grasps_xy`` (k, 2; world x, y) lie at
    one end pointing away from the robot (base at ``robot_xy``) and out of its reach (a lying mustard
    bottle's neck, grasped only from beyond it, the hand pointing back at the robot): it pushes that
    end sideways along an arc of :data:`TURN_ANGLE` about the other end, toward the robot's side,
    the fingertips ``tip_clearance`` above the table, so that the end comes round within reach. None
    where the object is not long (:data:`TURN_LONG`), the grasps do not lie at an end, or that end
    faces the robot already (within 60 deg)."""
    v = np.asarray(mesh_world.vertices, float)
    g = np.asarray(grasps_xy, float).reshape(-1, 2)
    if not len(g) or len(v) < 3:
        return None
    xy = v[:, :2]
    c = 0.5 * (xy.min(0) + xy.max(0))
    _, vecs = np.linalg.eigh(np.cov((xy - c).T))
    e = vecs[:, 1]  # the long axis
    n = np.array([-e[1], e[0]])
    s, t = (xy - c) @ e, (xy - c) @ n
    mid = 0.5 * (s.min() + s.max())
    c, s = c + mid * e, s - mid  # centred along the axis
    length, width = float(np.ptp(s)), float(np.ptp(t))
    end = float(np.mean((g - c) @ e))
    if length < TURN_LONG * width or abs(end) < length / 4:
        return None
    sign = 1.0 if end > 0 else -1.0
    u = sign * e  # from the middle toward the grasps' end
    to_robot = np.asarray(robot_xy, float)[:2] - c
    to_robot /= max(float(np.linalg.norm(to_robot)), 1e-9)
    if u @ to_robot > 0.5:
        return None
    turn = 1.0 if (u[0] * to_robot[1] - u[1] * to_robot[0]) >= 0 else -1.0  # counter-clockwise toward the robot
    half = length / 2 - TURN_END_IN
    pivot, contact = c - u * half, c + u * half
    tangent = turn * np.array([-u[1], u[0]])  # where the pushed end goes first
    near = np.abs((xy - contact) @ u) <= band
    back = float(np.min(((xy[near] if near.any() else xy) - contact) @ tangent))
    T = _behind(v, contact, tangent, back, hand_tcp, table_height, clearance=clearance, tip_clearance=tip_clearance)
    r = T[:2, 3] - pivot
    angles = turn * TURN_ANGLE * np.arange(TURN_SEGMENTS + 1) / TURN_SEGMENTS
    ca, sa = np.cos(angles), np.sin(angles)
    way = pivot + np.c_[ca * r[0] - sa * r[1], sa * r[0] + ca * r[1]]
    moves = [np.r_[d, 0.0] for d in np.diff(way, axis=0)]
    rot = Rotation.from_euler("z", turn * TURN_ANGLE * TURN_FOLLOW).as_matrix()
    M = np.eye(4)
    M[:3, :3] = rot
    p3 = np.r_[pivot, 0.0]
    M[:3, 3] = p3 - rot @ p3
    centre = np.r_[c, 0.0]
    return PushPlan(T, np.sum(moves, axis=0), transform_points(M, centre[None])[0] - centre, moves=moves, turn=M)


def push_aside(world, twin, target: str, mesh_world, toward_xy, *, planner: MotionPlanner, validator: GraspValidator,
               run_config, plan, run, go_home, timings: dict, planned: list, wait: bool = False,
               turn_at=None) -> str:
    """Push ``target`` along the table toward ``toward_xy`` (:func:`push_start`) with the closed
    hand: planned to above the start, straight down, the straight push, straight up, home. Checked
    in the twin first: the hand's ways (clear of everything, the target but for the push itself),
    and the object where it would be pushed to (clear of the bin and the other bodies). Returns
    what happened, for the attempt's notes; executes nothing when a check fails.

    ``wait``: where a whole push has no room for a neighbour where the object would go (they may
    be picked first) and only a short one is free, nothing is done and the note begins with
    :data:`PUSH_WAITS` (a short push spends one of ``run.max_pushes`` for half the way; a far
    mustard boxed in by two neighbours used up all three and stayed out of reach when they had
    gone).

    ``turn_at`` (k, 2): where the grasps lie that no IK reaches (world x, y); where they lie at one
    end of a long object, pointing away from the robot, it is first turned about its other end
    (:func:`turn_start`) rather than pushed along."""
    t = time.perf_counter()
    hand = validator.gripper
    closed = hand.closed_drive
    pts = np.asarray(hand.mesh(drive=closed).vertices, float)
    lift = 0.08

    def done(note: str) -> str:
        timings["planning"] += 1000 * (time.perf_counter() - t)
        return note

    plans = []  # (push or drag, whether it goes the whole run.push_distance)
    if turn_at is not None and len(turn_at):
        p = turn_start(mesh_world, turn_at, twin.arm.T_world_base[:2, 3], pts, twin.scene.table_height)
        if p is not None:
            plans.append((p, True))
    for goal, dist in _push_goals(mesh_world, toward_xy, twin.arm.T_world_base[:2, 3], run_config.push_distance,
                                  min_offset=run_config.push_min_offset):
        p = push_start(mesh_world, goal, pts, twin.scene.table_height, distance=dist,
                       min_offset=run_config.push_min_offset)
        if p is None:
            continue
        whole = dist >= run_config.push_distance
        plans.append((p, whole))
        if run_config.drag_press > 0:  # where the hand cannot get behind the object (beyond reach, a neighbour)
            plans.append((drag_start(mesh_world, goal, pts, distance=dist, min_offset=run_config.push_min_offset,
                                     press=run_config.drag_press), whole))
    if not plans:
        return done("push: the object lies in the middle already")
    q0 = world.arm.q()
    env, full, _ = validator.scenes(twin, target)  # without and with the target, grown by the validation margin
    whys, best = {}, None
    neighbours = set()  # the twin's bodies where a whole push would put the object
    for p, full_length in plans:
        kind = p.kind
        T_body = twin.body_pose(target).copy()
        if p.turn is not None:
            T_body = p.turn @ T_body
        else:
            T_body[:3, 3] += p.shift
        if not push_ends_seen(twin.config, twin.scene, T_body[:2, 3]):
            whys.setdefault(f"{kind}: it would leave what the cameras look at", None)
            continue
        blocking = twin.meets(target, T_body)
        if full_length:
            neighbours.update(set(blocking) & set(twin.names))
        if wait and neighbours and not full_length:
            return done(f"{PUSH_WAITS}: a whole push has no room ({', '.join(sorted(neighbours))} in the way); "
                        "tried again after the others")
        if blocking:
            whys.setdefault(f"{kind}: no room where it would go ({', '.join(blocking)})", None)
            continue
        found, why = _push_paths(validator, p, q0, lift, env if p.drag else full, env, closed)
        if found is None:
            whys.setdefault(f"{kind}: no free straight {kind} ({why})", None)
            continue
        best = (p, *found)
        break
    if best is None:
        return done("; ".join(whys))
    p = best[0]
    timings["planning"] += 1000 * (time.perf_counter() - t)  # the checks; plan() counts its own time
    verb = p.kind
    to = plan(q0, best[1], drive=closed)
    if to is None:
        return f"{verb}: planning to above the start failed: {planned[-1]['reason'] if planned else ''}"
    spec, scale, blend = world.arm.spec, run_config.approach_speed_scale, run_config.path_blend_rad
    run(Step.gripper("close"))
    o = run(Step.arm("to_prepush", to))
    if o.success:
        run(Step.arm("push_down", timed_trajectory(spec, best[2], scale, blend, timings)))
        run(Step.arm("push_aside", timed_trajectory(spec, best[3], scale, blend, timings)))
        run(Step.arm("push_rise", timed_trajectory(spec, best[4], scale, blend, timings)))
    run(Step.gripper("open"))
    go_home(exclude=(target,))
    if p.turn is not None:
        return (f"turned: its end pushed {np.degrees(TURN_ANGLE):.0f} deg about its other end, toward the robot"
                if o.success
                else f"{verb}: to_prepush: {o.reason}")
    d = float(np.linalg.norm(p.shift))
    how = " (dragged, pressing on its top)" if p.drag else ""
    dest = np.asarray(twin.body_pose(target)[:2, 3] + p.shift[:2])
    return (f"pushed {100 * d:.0f} cm toward ({dest[0]:.2f}, {dest[1]:.2f}){how}" if o.success
            else f"{verb}: to_prepush: {o.reason}")


def _push_goals(mesh_world, toward_xy, robot_xy, distance: float, turn: float = 0.7, min_offset: float = 0.0):
    """(goal (x, y), distance) of the pushes tried, preferred first: toward ``toward_xy`` (the
    workspace's middle), toward the robot (what lies beyond reach comes within it fastest), the
    middle's direction turned ``turn`` rad either way (past a neighbour in the way); each the whole
    ``distance``, then half of it. A turned goal lies as far off as the middle, so the pushes stop
    short of it alike; the robot's at least ``distance`` + ``min_offset`` off, so that an object
    near the middle whose grasps lie out of reach (a lying mustard's neck pointing away) still
    comes nearer."""
    v = np.asarray(mesh_world.vertices, float)
    c = 0.5 * (v[:, :2].min(0) + v[:, :2].max(0))
    to_mid = np.asarray(toward_xy, float)[:2] - c
    gap = float(np.linalg.norm(to_mid))
    if gap < 1e-9:
        return [(np.asarray(toward_xy, float)[:2], distance)]
    u = to_mid / gap
    to_robot = np.asarray(robot_xy, float)[:2] - c
    dirs = [u, to_robot / max(float(np.linalg.norm(to_robot)), 1e-9)]
    for a in (turn, -turn):
        ca, sa = np.cos(a), np.sin(a)
        dirs.append(np.array([ca * u[0] - sa * u[1], sa * u[0] + ca * u[1]]))
    far = [gap, max(gap, distance + min_offset), gap, gap]
    return [(c + w * r, f * distance) for f in (1.0, 0.5) for w, r in zip(dirs, far)]


def _push_paths(validator: GraspValidator, p: PushPlan, q0: np.ndarray, lift: float, down_scene, scene,
                closed: float):
    """The joint paths of a push (:class:`PushPlan`) with the closed hand: ((q above the start,
    down, along, up), None), or (None, why): no IK, or a way that meets ``down_scene`` (coming
    down) or ``scene`` (along and up). Either finger may lead."""
    ik, cfg = validator.ik, validator.config
    why = "no IK above the start"
    for turn in (False, True):
        T = p.T_start.copy()
        if turn:
            T[:3, :3] = T[:3, :3] @ np.diag([-1.0, -1.0, 1.0])
        T_above = T.copy()
        T_above[2, 3] += lift
        q, pe, re = ik.solve(T_above[None], q0[None], cfg.ik_iterations)
        if pe[0] > cfg.ik_position_tolerance or re[0] > np.deg2rad(cfg.ik_rotation_tolerance_deg):
            continue
        down = _straight_up(validator, q[0], -lift, step=0.01)
        along = None
        if down is not None:
            along = down[-1:]
            for move in (p.moves if p.moves is not None else [p.move]):  # a turn: the arc's moves in turn
                seg = _straight(validator, along[-1], move, step=0.01)
                if seg is None:
                    along = None
                    break
                along = np.vstack([along, seg[1:]])
        up = None if along is None else _straight_up(validator, along[-1], lift)
        if up is None:
            why = "no IK along the straight moves"
            continue
        why = (validator.path_collision(down, down_scene, drive=closed, what="down")
               or validator.path_collision(along, scene, drive=closed, what="push")
               or validator.path_collision(up, scene, drive=closed, what="rise"))
        if why is None:
            return (q[0], down, along, up), None
    return None, why


def held_in_turn(validator: GraspValidator, twin, target: str, results, failed_grasps, mesh_world,
                 timings: dict, notes: list):
    """The grasps of ``results`` (validated with ``physics=False``) that hold in the physics trial,
    each trial run when the next grasp is asked for (:meth:`GraspValidator.physics_trial`, its time
    counted as validation): the reachable ones best score first, those like a grasp that failed on
    the object before (``failed_grasps``, :func:`like_failed`) last, at most
    ``physics_trials`` trials. A pick needs only the first that holds and plans; trials past it
    (``physics_stop_after`` of them, run ahead, took a third of the validation) are not run. When
    the generator is closed or runs out, the grasps never tried say why. Every result counts its
    physics (``physics_enabled``): an untried one is not valid."""
    cfg = validator.config
    order = sorted((r for r in results if r.checks["collision"] and r.checks["reachable"]),
                   key=lambda r: -r.grasp.score)
    for r in results:
        r.physics_enabled = cfg.physics_trials > 0
    if failed_grasps and order:
        like = [like_failed(grasp_in_object(r.grasp.T_world_tcp, mesh_world), failed_grasps) for r in order]
        if any(like):
            order = [r for r, k in zip(order, like) if not k] + [r for r, k in zip(order, like) if k]
            notes.append(f"{sum(like)} of {len(order)} reachable grasps like one that failed on it before: "
                         "tried last")
    if cfg.physics_trials <= 0:  # no trials: every reachable grasp is valid
        yield from order
        return
    trials = 0
    try:
        for r in order:
            if trials >= cfg.physics_trials:
                break
            t = time.perf_counter()
            trials += 1
            ok = validator.physics_trial(r, twin, target)
            timings["validation"] += 1000 * (time.perf_counter() - t)
            if ok:
                yield r
    finally:
        results.physics_trials = trials
        limit = trials >= cfg.physics_trials
        for r in order:
            if r.checks["physics"] is None:
                r.reason = (f"physics trial not run: physics_trials limit ({cfg.physics_trials})" if limit
                            else "physics trial not run: a grasp before it held and was planned to, or none was needed")


def physics_fallback(results) -> list:
    """The candidates that passed the collision and reachability checks and failed only the
    physics trial after gripping the object, best first: those that lifted and failed the shake
    (slipped, then dropped), then by how far the object slipped in the hand during the lift. The
    trial is pessimistic on purpose (its mass is a multiple of the twin's guess, and the world's
    transfer does not shake), so where nothing passes, these are the grasps most likely to hold in
    the world; those that never gripped or dropped the object during the lift are left out."""
    def key(r):
        info = r.info.get("physics") or {}
        return (0 if "during shake" in r.reason else 1, 1 if r.reason.startswith("dropped") else 0,
                info.get("lift_slip", np.inf), -r.grasp.score)
    held = [r for r in results if r.checks["collision"] and r.checks["reachable"] and r.checks["physics"] is False
            and "lift_slip" in (r.info.get("physics") or {}) and not r.reason.startswith("dropped during lift")]
    return sorted(held, key=key)


def _straight_up(validator: GraspValidator, q: np.ndarray, height: float, step: float = 0.02) -> np.ndarray | None:
    """IK'd joint path (k, n) moving the TCP straight up by ``height`` (m; negative: down) from
    ``q``, or None where the IK fails or would jump (:meth:`robot.ik.BatchIK.track`)."""
    return _straight(validator, q, np.array([0.0, 0.0, height]), step)


def _rise(validator: GraspValidator, q: np.ndarray, height: float) -> tuple[np.ndarray | None, float]:
    """The straight rise from ``q`` by ``height`` (m), or by the most of it (in quarters) that the IK
    reaches, and the height risen; (None, 0) where not even a quarter is reached. Near the bin's far
    corner a full rise leaves the arm's reach, and the hand that turned home from down in the bin
    instead dragged the can it had just let go over the wall."""
    for f in RISE_FRACTIONS:
        path = _straight_up(validator, q, f * height)
        if path is not None:
            return path, f * height
    return None, 0.0


def _in_hand(state: GripperState) -> bool:
    """Whether the gripper reads as holding something: judged holding, or both fingers pushing on
    one body (an object wedged across the open fingers)."""
    return state.holding_body is not None or state.holding


#: the fractions of the release rise tried, highest first, where the full rise is out of reach
RISE_FRACTIONS = (1.0, 0.75, 0.5, 0.25)
#: rad, the wrist turns tried in order (from where the wrist was after the release: a quarter turn,
#: then a quarter turn the other way) to shake off an object wedged across the open fingers after
#: the release. Replayed on the three wedged objects of the records (two mustard bottles, a
#: cracker box), a quarter turn one way freed all three, the other way one.
WRIST_TURNS = (np.pi / 2, -np.pi / 2)


def _turn_wrist(planner: MotionPlanner, twin, q: np.ndarray, turn: float, *, exclude=(),
                drive: float | None = None, step: float = 0.2) -> np.ndarray | None:
    """The joint path (k, n) turning the arm's last joint (the wrist, about the flange) by ``turn``
    rad from ``q``, the other joints held; None where that leaves the joint limits or a state meets
    the twin's scene (bodies but ``exclude``)."""
    q = np.asarray(q, float)
    goal = q.copy()
    goal[-1] += turn
    if not (planner.model.lower[-1] <= goal[-1] <= planner.model.upper[-1]):
        return None
    n = max(1, int(np.ceil(abs(turn) / step)))
    path = q + np.outer(np.arange(n + 1) / n, goal - q)
    kwargs = {} if drive is None else {"drive": drive}
    return path if planner.valid_with(twin, path[1:], exclude=exclude, **kwargs).all() else None


def _straight(validator: GraspValidator, q: np.ndarray, move: np.ndarray, step: float = 0.02) -> np.ndarray | None:
    """IK'd joint path (k, n) moving the TCP straight by ``move`` (3,) (m, world, orientation
    kept) from ``q``, or None where it is zero or the IK fails or would jump."""
    move = np.asarray(move, float)
    if not np.any(move):
        return None
    T0 = validator.ik.tcp(np.asarray(q, float)[None])[0]
    n = max(1, int(np.ceil(np.linalg.norm(move) / step)))
    line = np.repeat(T0[None], n + 1, axis=0)
    line[:, :3, 3] += np.outer(np.arange(n + 1) / n, move)
    cfg = validator.config
    (path,), _ = validator.ik.track([line], np.asarray(q, float)[None], max(4, cfg.ik_iterations // 4),
                                    cfg.ik_position_tolerance, np.deg2rad(cfg.ik_rotation_tolerance_deg),
                                    np.deg2rad(cfg.max_joint_jump_deg))
    return path


def descent_into_bin(planner: MotionPlanner, validator: GraspValidator, twin, q_above: np.ndarray, *,
                     target: str, attach, drive: float, depth: float, ignore=()) -> np.ndarray | None:
    """The straight descent (k, n) from ``q_above`` down by at most ``depth`` (m), cut before its
    first state in collision (the bin's walls or floor and the twin's bodies but ``ignore``, with
    the carried object; planning margin), or None when not even a 1 cm descent is free."""
    if depth <= 0.01:
        return None
    path = _straight_up(validator, q_above, -depth, step=0.01)
    if path is None:
        return None
    ok = planner.valid_with(twin, path[1:], exclude=(target, *ignore), drive=drive, attach=attach)
    k = len(ok) if ok.all() else int(np.argmin(ok))  # states before the first invalid one
    return path[:k + 1] if k >= 1 else None


def _lowest_point(validator: GraspValidator, q: np.ndarray, attach) -> float:
    """World z (m) of the carried mesh's lowest vertex with the arm at ``q``."""
    _, mesh, T_tcp_obj = attach
    T = validator.ik.tcp(np.asarray(q, float)[None])[0] @ T_tcp_obj
    return float(transform_points(T, np.asarray(mesh.vertices))[:, 2].min())


def _why(results) -> str:
    """The rejection counts by the first check that failed ("untried": physics trial not run)."""
    counts: dict[str, int] = {}
    for r in results:
        key = next((c for c in ("collision", "reachable", "physics") if r.checks[c] is False), "untried")
        counts[key] = counts.get(key, 0) + 1
    return ", ".join(f"{k}: {v}" for k, v in sorted(counts.items(), key=lambda kv: -kv[1]))
