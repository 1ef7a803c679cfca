"""The orchestrator: the task runner's loop, and the only place that orders the stages.

``run_session`` builds the world (reality) and the twin (belief), then:

1. **capture** a frame (``frames/<fid>/``) and **perceive** every object on the table
   (:func:`app.perceive.perceive`); the prompt selects the *targets* among them
   (:func:`perception.segmentation.prompt.select`); every registered object, target or not,
   becomes a twin body (:func:`robot.bodies.make_body`) so that grasps and motions avoid it.
   With the camera over the bin (``camera.bin_camera``, ``beside`` > 0) and the arm at home, the
   table beside the bin is perceived too from that camera's frame
   (:func:`app.beside_bin.perceive_beside_bin`: objects that fell out of the bin or off the hand
   over its wall lie there, outside the main camera's view; what lies across the wall or was
   perceived by the main camera too is left out); those objects' ``perception.json`` names the
   bin camera's frame (``003_bin``), and they are tracked and picked like the others.
2. **choose** the next target: not yet placed, fewer than ``run.max_attempts_per_object``
   grasp attempts that moved the robot (a push is none), not yet attempted on its current perception *in the current
   scene*, and not *blocked* (another body rests on it: overlapping footprints, its bottom at or
   above this one's top less 1 cm), and not lying in the bin already (:func:`lying_in_bin`); of
   those clear of every neighbour by ``run.big_first_gap``, one longer than the bin is wide first
   (``run.long_first``: it fits only along the bin's length, which others break up), then the
   biggest (bin packing: large ones fill the floor), then the rest, most free-standing first (largest horizontal gap to its
   nearest neighbour). A failed object
   waits while others are tried; one whose push toward the middle had no room for its whole
   length (a neighbour where it would go) and was left undone goes after all the others
   (:func:`app.pick.push_aside`'s ``wait``), until they are picked or tried in the scene. A grasp
   that missed the object or lost it in the lift is remembered with its track: valid grasps like it
   are tried after the others on later attempts (three misses of one grasp had ended a lying
   mustard's attempts). An attempt that fails before the robot moves (no grasp clears
   the neighbours, none reachable, no plan) says as much about the scene as about the object: it
   counts against ``run.max_dry_attempts`` only while the scene stays as it is, and the object is
   tried again once the robot has changed the scene (any attempt that moved it), on its current
   perception or a new one. When every remaining target has been
   tried in the current scene, the runner looks again (a new frame, perceived anew: new object
   ids, so each object folder records one attempt) and retries.
3. **attempt** it (:func:`app.pick.attempt`: grasps validated in the twin, motions planned
   against the twin, steps executed in the world, the gripper observed).
4. **observe**: a new frame after anything moved, and with it one of the camera over the bin (``camera.bin_camera``,
   ``frames/<fid>_bin/``): a claimed placement whose object that camera does not show arriving in
   the bin (:meth:`Runner._bin_seen`: its colours, in parts reaching inside the walls, at least
   ``run.bin_seen_fraction`` of its smallest silhouette, their middle inside the bin's volume: within
   the walls (their tops included: what leans on one from inside), at most ``run.bin_seen_above_rim`` (8 cm) over the rim, where the truth counts an
   object's URDF origin up to 5 cm over it and the seen middle lies higher,
   :func:`perception.change.resting_centre`) is revised to no placement and everything is
   perceived again (:meth:`Runner._not_seen_in_bin`), unless that camera saw part of it arrive
   (``run.bin_hidden_fraction``, its middle within the walls and below the rim) and the new
   perception does not see it on the table: then it lies hidden in the bin (:meth:`Runner._check_hidden`); a drop on the way that it shows in the bin,
   the object gone from the table, is revised to placed (without that camera, the change in the
   main camera's part of the bin is recorded with the outcome). After a claimed placement, when nothing else in
   the workspace changed (:func:`perception.change.changed_region`, the placed object's mask
   ignored), the twin keeps that body in the bin (where it was let go, dropped straight down onto
   what lies there); otherwise (a miss, a drop, a nudged neighbour) everything is perceived again,
   and a claimed placement whose object shows up on the table again is revised
   (:meth:`Runner._check_placement`; not where the camera over the bin saw it arrive: the two
   frames are taken together, so a look-alike newly seen on the table is another object), as is a drop during the transfer whose object is gone from
   the table while the bin shows it (without the camera over the bin: the main camera's part of the
   bin changed by ``run.bin_drop_pixels``; :meth:`Runner._check_drop`). A new perception matches objects to the earlier ones by
   position (``run.match_distance``), so attempts count per physical object.
5. Repeat until no target is left to try in a scene perceived since the robot last changed it
   (else it looks once more: an object taken for a fragment of a neighbour shows once that one
   has gone), or ``run.max_attempts`` / ``run.max_frames``.

Object ids are per perception (``obj_000``, ``obj_001``, ... over the run): perceiving again gives
new ids; ``perception.json`` names its frame and its *track* (the physical object). Every failure
(nothing detected, a failed registration or body, no valid grasp, a planning failure, a miss, a
drop, a collision) is an ``outcome.json`` with its reason and an event; nothing but the end (or
Ctrl-C, which leaves a readable record marked "aborted") stops the run.

Outcomes and the truth
----------------------
The runner's judgement (``outcome.json`` ``placed``) is what the robot observed
(:mod:`app.pick`). The world's truth is read only here and only for evaluation: after each attempt
the true objects inside the bin (their base-link origin in the bin's inner volume up to 5 cm above
the rim, :meth:`robot.scene.StaticScene.inside_bin`, as the record tools' ``eval_session.py``
counts them), and which true object the attempt was on: the one the gripper closed on (the world
body both fingers pushed on), else the one whose centroid is nearest the perceived object —
``outcome.json`` ``truth`` — and at the end
``summary.json`` counts both, listing every disagreement.

summary.json: ``attempts`` (pick attempts: grasps sought for a target), ``successes`` (placed, as
the runner judged, without a collision: Table III's success), ``success_rate``, ``claimed_placed``
(the runner's placements, collisions or not), ``truth_successes`` (attempts after which their object
truly lay in the bin), ``collisions``, ``percent_cleared`` (true objects in the bin / objects placed
on the table, %), ``disagreements`` (attempts whose claimed placement differs from the truth),
``makespan_s`` = ``compute_s`` +
``motion_s`` (compute: perception, twin bodies, grasps and planning; motion: the executed steps'
simulated duration at the robot's limits), ``compute_per_object_s`` (per attempt: its share of its
frame's perception, plus its grasps and planning — the RRT plans, the place's choice and the
time parameterisation of the straight paths it executes — and observing its outcome), ``twin_per_object_s`` (its share of building
the frame's twin bodies, apart: the convex decomposition dominates it), per-stage timings (mean,
std, median, n; ms).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Literal

import numpy as np

from app.beside_bin import hangs_over_wall, object_bounds, perceive_beside_bin
from app.perceive import PerceivedObject, perceive, record_perceived, same_colour, workspace_bounds
from app.pick import TRANSFER_STOPPED, AttemptResult, MotionPlanner, attempt, grasp_in_object
from app.place import bin_view, footprint_rect, smallest_silhouette
from app.record import WORLD_STATE, SessionWriter, bin_frame_id, frame_id, object_id
from app.workers import Workers
from app.stats import describe
from grasping.gripper import GripperModel
from grasping.samplers import SAMPLERS
from grasping.validation import GraspValidator
from perception.change import arrived, changed_region, colour_signature, resting_centre
from perception.params import spec
from perception.segmentation.prompt import select
from perception.transforms import pose_dict, transform_points
from robot.bodies import BodyError, make_body, refined
from robot.execution import ExecutionConfig
from robot.objects import builtin_object_set, load_object_set
from robot.steps import steps_to_record
from robot.twin import Twin
from robot.world import World


@dataclass(frozen=True)
class RunConfig:
    """The task runner's loop."""

    prompt: str = field(default="", metadata=spec(doc="objects to pick (segmentation prompt; empty: all); --prompt overrides"))
    max_attempts_per_object: int = field(default=3, metadata=spec("", 1, 100, "attempts that moved the robot (a grasp tried; a push is not one) on one physical object before it is skipped"))
    max_dry_attempts: int = field(default=3, metadata=spec("", 1, 100, "attempts on one object that fail before the robot moves (no grasp, no plan) while the scene stays as it is; the object is tried again once the robot changed the scene"))
    max_attempts_per_object_in_all: int = field(default=8, metadata=spec("", 1, 1000, "attempts of any kind on one physical object before it is skipped"))
    max_attempts: int = field(default=0, metadata=spec("", 0, 10000, "attempts in all (0: max_attempts_per_object_in_all x objects on the table)"))
    max_frames: int = field(default=0, metadata=spec("", 0, 10000, "frames captured at most (0: 2 x max_attempts + 2)"))
    grasp_candidates: int = field(default=64, metadata=spec("", 1, 10000, "grasps sampled per attempt"))
    sample_collision_free: bool = field(default=True, metadata=spec(doc="the sampler keeps only grasps whose gripper clears the twin (neighbours, bin, table), checked as it samples; false: the first grasp_candidates by score, checked afterwards"))
    physics_fallback: bool = field(default=True, metadata=spec(doc="where no grasp passes the physics trial, try those that gripped and held best in it (the trial is pessimistic); false: give up"))
    grasp_options: int = field(default=3, metadata=spec("", 1, 100, "valid grasps tried (best first) until the motion to one plans"))
    approach_speed_scale: float = field(default=0.5, metadata=spec("", 0.01, 1.0, "approach, lift and retreat at this fraction of the robot's limits"))
    path_blend_rad: float = field(default=0.01, metadata=spec("rad", 0.0, 0.2, "corners of the validated approach and lift paths are blended by at most this (0: rest at every state)"))
    carry_margin: float = field(default=0.04, metadata=spec("m", 0.0, 0.2, "clearance to the scene while carrying (the object may sit in the hand off the grasp the twin assumes: a hammer held by its handle turns 10-25 deg about the fingers, its head 3-8 cm lower)"))
    place_clearance: float = field(default=0.06, metadata=spec("m", 0.0, 0.5, "the carried object's lowest point above the bin's rim (or where it would rest) where the transfer ends; the descent lowers it from there (more than carry_margin)"))
    place_wall_gap: float = field(default=0.02, metadata=spec("m", 0.0, 0.2, "the carried footprint is kept this far inside the bin's walls, so that it can be lowered in (the descent keeps the planning margin to them); where nothing fits so, 5 mm (the descent stops short of the walls and lets it go higher)"))
    place_planner: Literal["heightmap", "centre"] = field(default="heightmap", metadata=spec(doc="where a carried object goes in the bin: heightmap: deepest first, then into a corner, over the twin's height map of the bin (app.place); centre: the middle first, then the sides and corners, over the rim"))
    follow_bin_view: bool = field(default=True, metadata=spec(doc="with the camera over the bin: the twin's bodies in the bin are lowered to what it sees under them before each attempt, and place_observed's height map is what it sees of the whole bin (false: what the main camera sees of it)"))
    place_observed: bool = field(default=True, metadata=spec(doc="heightmap: where the last frame sees into the bin, the height map is what it sees there rather than the twin's bodies (let go and dropped straight down, they stand higher than what settled); the camera over the bin's frame with run.follow_bin_view, else the main camera's (about 60 % of the bin)"))
    place_top_weight: float = field(default=1.0, metadata=spec("", 0.0, 100.0, "heightmap: m of cost per metre the placed object's top would stand above the rim (the pile later objects come down on)"))
    place_centre_limit: float = field(default=0.04, metadata=spec("m", 0.0, 1.0, "heightmap: a place whose object's centre would rest more than this above the rim is taken only where nothing else fits (out of the bin's volume)"))
    place_corner_weight: float = field(default=0.1, metadata=spec("", 0.0, 10.0, "heightmap: m of rest height one metre of footprint distance from the nearest walls (along x plus along y) costs"))
    place_room_weight: float = field(default=0.0, metadata=spec("", 0.0, 100.0, "heightmap: m of cost per square metre a place takes from the largest free rectangle of the bin's floor (a pocket beside what lies there costs nothing; cutting the free floor in two costs most: what comes later, a hammer along the bin, keeps its room); 0: not counted (the default: at 1 the benches came out as without it)"))
    place_from_back: bool = field(default=True, metadata=spec(doc="heightmap: the corners counted are those of the bin's long wall away from the robot (the bin fills from its back); false: any corner"))
    topple_above: float = field(default=0.03, metadata=spec("m", 0.0, 0.5, "heightmap: an object that would stand more than this above the bin's rim is also offered pushed over after its release (put down standing, pushed at the fingers along the closing axis, it tips over and lies); 0: never"))
    place_cell: float = field(default=0.015, metadata=spec("m", 0.002, 0.05, "heightmap: cell size of the bin's height map"))
    max_extra_lift: float = field(default=0.15, metadata=spec("m", 0.0, 0.5, "when the lifted object still meets something in the twin, it is lifted up to this much higher (in two tries) before the transfer"))
    release_height: float = field(default=0.015, metadata=spec("m", 0.0, 0.5, "the hand lowers the object into the bin until its lowest point is this far above the floor (or the walls stop it)"))
    release_rise: float = field(default=0.08, metadata=spec("m", 0.0, 0.5, "after the release the hand rises straight up this far before it turns home"))
    place_yaws: int = field(default=8, metadata=spec("", 1, 90, "hand turns about the vertical tried over the bin (per half turn)"))
    match_distance: float = field(default=0.05, metadata=spec("m", 0.001, 1.0, "a newly perceived object within this (horizontally) of an earlier one is the same object"))
    change_threshold: float = field(default=0.015, metadata=spec("m", 0.001, 0.5, "a depth change above this is a change of the scene"))
    change_min_pixels: int = field(default=150, metadata=spec("px", 1, None, "a connected change this large (outside the placed object) means the scene changed: perceive again"))
    reuse_tolerance: float = field(default=0.005, metadata=spec("m", 0.0, 0.1, "perceiving again, an object whose mesh bounds lie within this of an earlier object's keeps that twin body"))
    carry_speed_scale: float = field(default=0.5, metadata=spec("", 0.05, 1.0, "the transfer, carrying the object, at this fraction of the planning speed limits (hard accelerations shake objects loose)"))
    bin_drop_pixels: int = field(default=1500, metadata=spec("px", 0, 1000000, "after a drop during the transfer, an object no longer seen on the table while the camera's part of the bin changed this much fell into the bin: claimed placed (0: never)"))
    bin_seen_above_rim: float = field(default=0.08, metadata=spec("m", 0.0, 0.5, "the middle the camera over the bin sees of an arrived object may lie this far over the rim and it is in the bin (the truth counts its URDF origin up to 5 cm over it; the seen middle lies higher: the dev set's drill and chips can have their origins at their bottoms. Over 492 recorded arrivals in ten benches, 3 were seen 5-8 cm over the rim, all in the bin by the truth; none was seen 8-10 cm over it)"))
    bin_seen_fraction: float = field(default=0.4, metadata=spec("", 0.0, 10.0, "with the camera over the bin (camera.bin_camera): after an attempt, an object is in the bin when that camera saw at least this fraction of its smallest silhouette (the registered mesh seen along its oriented box's axes, from the camera) arrive there in its colours, in parts reaching inside the walls, their middle inside the bin (within its walls, at most run.bin_seen_above_rim over its rim): a claimed placement it does not show is revised, a drop on the way it shows is claimed placed (0: only the main camera judges)"))
    bin_hidden_fraction: float = field(default=0.1, metadata=spec("", 0.0, 10.0, "a claimed placement the camera over the bin does not show (fewer than run.bin_seen_fraction) is in the bin after all, hidden under or behind what lies there, when that camera saw at least this fraction of its smallest silhouette arrive in its colours, their middle within the walls and below the rim, and the next perception does not see it on the table (over the records, 8 of 8 so, all truly in; the one truly out, a hammer, had its middle over the rim; 0: never)"))
    fell_out_tolerance: float = field(default=0.3, metadata=spec("", 0.0, 1.0, "after a claimed placement, an object newly seen on the table with the placed one's colour and its sorted oriented-box extents within this fraction of the placed one's is that object, not in the bin: the claim is revised"))
    blocked_overlap: float = field(default=0.01, metadata=spec("m", 0.0, 0.2, "an object is blocked when another body's bottom lies above its top less this, their footprints overlapping"))
    push_distance: float = field(default=0.08, metadata=spec("m", 0.0, 0.3, "where no grasp on an object is valid (out of reach, boxed in by a wall or neighbours), the closed hand pushes (or drags) it this far toward the workspace's middle, up to run.max_pushes times per object, and it is tried again (0: never)"))
    big_first_by: Literal["volume", "footprint"] = field(default="volume", metadata=spec(doc="what biggest means for big_first_gap: volume: the bounding box's; footprint: its two largest extents' product (the area it covers lying flat)"))
    big_first_gap: float = field(default=0.03, metadata=spec("m", 0.0, 1.0, "targets clear of every neighbour by at least this are taken biggest first (bounding box volume: they fill the bin's floor before the small ones), before the rest, most free-standing first (0: all most free-standing first)"))
    long_first: bool = field(default=True, metadata=spec(doc="of the targets clear of every neighbour by run.big_first_gap, one whose footprint is longer than the bin is wide (less run.place_wall_gap at each wall) fits in it only along its length: it is taken before the biggest, before they break up that length (false: the biggest first)"))
    drop_mass_factor: float = field(default=3.0, metadata=spec("", 1.0, 100.0, "after an object fell from the hand (lift or transfer), the twin's guess of its mass is raised by this for its next attempts: their physics trial asks for a firmer hold (1: never)"))
    drag_press: float = field(default=0.01, metadata=spec("m", 0.0, 0.05, "where the hand cannot push an object from behind (out of reach, a neighbour there), it presses its closed fingertips this far into the object's top and drags it instead (0: never)"))
    max_pushes: int = field(default=3, metadata=spec("", 0, 10, "pushes (or drags) per object at most: one may not bring it far enough"))
    push_min_offset: float = field(default=0.1, metadata=spec("m", 0.0, 1.0, "objects whose centre lies nearer the workspace's middle than this are not pushed (a push would not bring them within reach)"))
    perception_workers: int = field(default=0, metadata=spec("", 0, 64, "processes that perceive a frame's objects side by side (depth, generation, registration; the same results): 0: one per CPU core, at most 4; 1: in the runner's process. Model backends (depth_anything_v2, hunyuan3d) always run in the runner's process"))


# --------------------------------------------------------------------------- helpers
def lying_in_bin(objects: list[PerceivedObject], scene) -> set[int]:
    """Indices of the registered objects whose mesh centre lies in the calibrated bin (its inner
    volume to 5 cm over the rim, :meth:`robot.scene.StaticScene.inside_bin`), or that lie across
    its wall from inside (:func:`app.beside_bin.hangs_over_wall`): placed already (the camera sees
    one sticking out of it); obstacles, not targets — picking one would only move it within the bin."""
    return {i for i, p in enumerate(objects)
            if p.ok and (scene.inside_bin(np.asarray(p.registered.mesh.bounds, float).mean(axis=0))
                         or hangs_over_wall(p, scene))}


def robot_info(world: World) -> dict:
    """session.json's "robot" entry."""
    spec_ = world.arm.spec
    return {"name": spec_.name, "urdf": str(spec_.urdf), "arm_joints": list(spec_.arm_joints),
            "T_world_base": world.arm.T_world_base.tolist(), "home": spec_.home.tolist(),
            "tcp_offset": spec_.tcp_offset.tolist()}


def oriented_extents(mesh) -> np.ndarray:
    """(3,) a mesh's oriented-bounding-box extents, ascending: its size however it is turned (the
    world-axis box where it has no oriented one: a degenerate hull, too few or coplanar points)."""
    try:
        return np.sort(mesh.bounding_box_oriented.primitive.extents)
    except Exception:
        return np.sort(mesh.extents)


def same_size(a, b, tolerance: float) -> bool:
    """Whether two meshes' :func:`oriented_extents` agree within ``tolerance`` (a fraction of
    ``b``'s): the size of an object however it is turned (the world-axis boxes of a 33 cm hammer
    on the table and fallen out of the bin, turned otherwise, were 21 and 15 cm wide; it was not
    recognised, and both its placements were claimed)."""
    sa, sb = oriented_extents(a), oriented_extents(b)
    return bool(np.all(np.abs(sa - sb) <= tolerance * sb))


@dataclass
class Track:
    """A physical object as the runner knows it across perceptions."""

    id: int
    xy: np.ndarray
    attempts: int = 0  # of any kind
    executed: int = 0  # attempts that moved the robot
    dry: int = 0  # attempts that failed before the robot moved, in the scene ``dry_scene``
    dry_scene: int = -1  # the scene (Runner.sequence: executed attempts so far) of those
    pushed: int = 0  # times pushed toward the middle (run.push_distance, at most run.max_pushes)
    waiting: bool = False  # its last attempt left a short push undone for neighbours: tried after the others
    failed_grasps: list = field(default_factory=list)  # app.pick.grasp_in_object of grasps that missed it or lost it in the lift
    heavier: float = 1.0  # the twin's mass guess is raised by this after drops (run.drop_mass_factor)
    placed: bool = False
    gone: bool = False
    object_id: str | None = None  # its current perception (twin body name), if registered
    target: bool = True
    history: list = field(default_factory=list)


class _TruthJudge:
    """The world's truth, for evaluation only: which true objects lie in the bin, and which true
    object a perceived one is."""

    def __init__(self, world: World):
        self.world = world
        self._local = {}

    def _centroid(self, name: str) -> np.ndarray:
        if name not in self._local:
            self._local[name] = np.asarray(self.world.objects[name].model.true_mesh().centroid, float)
        T = self.world.object_pose(name)
        return T[:3, :3] @ self._local[name] + T[:3, 3]

    def in_bin(self) -> set[str]:
        """The true objects whose base-link origin lies in the bin's inner volume (up to 5 cm
        above its rim): the criterion of the record tools' eval_session.py, so that both count
        the same objects (an object leaning on a wall may have its centroid over the wall)."""
        return {n for n in self.world.objects if self.world.scene.inside_bin(self.world.object_pose(n)[:3, 3])}

    def margin(self, name: str | None) -> float | None:
        """How far (m) the true object's base-link origin lies inside the volume :meth:`in_bin`
        counts (negative: outside it; :meth:`robot.scene.StaticScene.bin_margin`): how near its
        verdict stands to turning. None for no object."""
        if name is None or name not in self.world.objects:
            return None
        return self.world.scene.bin_margin(self.world.object_pose(name)[:3, 3])

    def distances(self, point) -> dict[str, float]:
        """Horizontal distance (m) of every true object's centroid from ``point``."""
        return {n: float(np.linalg.norm(self._centroid(n)[:2] - np.asarray(point)[:2])) for n in self.world.objects}

    def held(self, res: AttemptResult) -> str | None:
        """The true object the gripper closed on in the attempt (the world body both fingers
        pushed on), or None: which object a pick moved, where the perceived one sat between two
        (an under-segmented pair is attributed to whichever centroid is nearer)."""
        for step, outcome in zip(res.steps, res.outcomes):
            body = outcome.details.get("holding_body") if step.name == "close" else None
            if body is not None:
                return next((n for n, o in self.world.objects.items() if o.body == int(body)), None)
        return None


#: m, a twin body in the bin standing this much higher than the camera over the bin sees there is lowered
BIN_BODY_TOLERANCE = 0.01


# --------------------------------------------------------------------------- the runner
class Runner:
    """State of one run (see the module notes); :func:`run_session` drives it."""

    def __init__(self, config, world: World, twin: Twin, rec: SessionWriter, rng: np.random.Generator,
                 prompt: str, progress: Callable[[str], None], bin_rng: np.random.Generator | None = None,
                 workers: Workers | None = None):
        self.config, self.world, self.twin, self.rec, self.rng = config, world, twin, rec, rng
        self.workers = workers  # processes perceiving a frame's objects side by side (None: this one)
        # the camera over the bin's noise draws apart: with it or without, the run is the same
        self.bin_rng = bin_rng if bin_rng is not None else np.random.default_rng(2)
        self.bin_frame = self.bin_render = None  # the last frame of the camera over the bin and its render (None: there is none)
        self.bin_contents = None  # (N, 3) bin-frame points of what that frame shows in the bin (with run.follow_bin_view)
        self.prompt, self.progress = prompt, progress
        self.rc: RunConfig = config.run
        self.exec_cfg: ExecutionConfig = config.execution
        self.tracks: list[Track] = []
        self.perceived: dict[str, PerceivedObject] = {}
        self.colours: dict[str, np.ndarray] = {}  # object id -> its colours (perception.change.colour_signature)
        self.silhouettes: dict[str, float] = {}  # object id -> its smallest silhouette, m^2 (app.place.smallest_silhouette)
        self.beside_bin: set[str] = set()  # object ids perceived beside the bin, by the camera over it
        self.bin_frame_home = False  # the arm stood at home when the last frame over the bin was taken
        self.n_objects = 0
        self.n_frames = 0
        self.sequence = 0
        self.frame = None
        self.attempted: set[tuple[str, int]] = set()  # (object id, scene) attempted: each once per scene
        self.perceived_in: dict[str, tuple[str, int]] = {}  # object id -> (its frame, its perception seed)
        self.last_outcome: tuple[str, dict] | None = None  # the last attempt's (object id, outcome.json)
        self.in_bin: set[str] = set()  # twin bodies the robot placed in the bin, where it let them go
        self.bodies: dict[str, tuple] = {}  # object id -> (TwinBody, mesh bounds (2, 3))
        self.body_from: dict[str, str] = {}  # object id -> the earlier object whose body it reuses
        self.refined: set[Path] = set()  # URDFs of bodies decomposed again (finer) for a grasp
        self.weighed: dict[str, float] = {}  # twin body -> the factor its mass was raised by (Track.heavier)
        w = config.world
        self._middle = np.array([np.mean(w.workspace_x), np.mean(w.workspace_y)])  # where pushes go
        self.frame_cost_ms: dict[str, dict] = {}  # per object id: its share of perception and bodies
        self.attempt_rows: list[dict] = []
        self.stage_ms: dict[str, list[float]] = {}
        self.compute_s = 0.0
        self.motion_s = 0.0
        self.judge = _TruthJudge(world)
        t = time.perf_counter()
        vcfg = config.grasping.validation  # a pick runs its physics trials one at a time (app.pick.held_in_turn)
        self.validator = GraspValidator(twin.arm.spec, twin.arm.T_world_base, vcfg,
                                        GripperModel.for_robot(twin.arm.spec.name), execution=config.execution)
        self.planner = MotionPlanner(twin, config.planning, config.collision)
        self.setup_s = time.perf_counter() - t

    # ---- stages
    def _stage(self, name: str, ms: float) -> None:
        self.stage_ms.setdefault(name, []).append(float(ms))

    def capture(self) -> str:
        fid = frame_id(self.n_frames)
        self.n_frames += 1
        frame, render = self.world.capture(self.rng, fid)
        self.rec.write_frame(fid, frame.rgb, frame.depth, frame.K, frame.T_world_camera)
        if self.world.bin_camera is not None:  # and into the bin, at the same moment
            bfid = bin_frame_id(fid)
            self.bin_frame, self.bin_render = self.world.capture_bin(self.bin_rng, bfid)
            self.bin_frame_home = bool(np.allclose(self.world.arm.q(), self.world.arm.spec.home, atol=0.05))
            b = self.bin_frame
            self.rec.write_frame(bfid, b.rgb, b.depth, b.K, b.T_world_camera, camera="bin")
        self.rec.write_truth(self.world.truth(relative_to=self.rec.root))
        self.rec.event("camera", "frame", frame=fid, **({"bin_frame": self.bin_frame.frame_id} if self.bin_frame is not None else {}))
        self.frame, self.render, self.fid = frame, render, fid
        # what the camera over the bin sees in it (bin frame points), and what the place planner's
        # height map takes: that, or what the main camera sees of the bin
        self.bin_contents = (bin_view(self.world.scene, self.bin_frame.points_world()[0])
                             if self.rc.follow_bin_view and self.bin_frame is not None else None)
        if self.rc.place_observed:
            self.twin.bin_view = (self.bin_contents if self.bin_contents is not None
                                  else bin_view(self.world.scene, frame.points_world()[0]))
        return fid

    def perceive_all(self) -> None:
        """Perceive the current frame; rebuild the twin's bodies and match the tracks."""
        previous = {name: self.bodies[name] for name in self.twin.names if name not in self.in_bin}
        for name in previous:  # the bodies placed in the bin stay (the camera does not perceive it)
            self.twin.remove_body(name)
        for tr in self.tracks:
            tr.object_id = None
        self.perceived_scene = self.sequence
        t0 = time.perf_counter()
        seed = int(self.rng.integers(2**31))
        result = perceive(self.frame, self.config, "", seed=seed, truth=self.render.body,
                          exclude_ids=self._not_objects(), workers=self.workers)
        # and the table beside the bin, where objects fallen out of it lie, from the camera over it
        seen = [(p, self.fid) for p in result.objects]
        beside = self._perceive_beside_bin(seed, result.objects)
        if beside is not None:
            seen += [(p, self.bin_frame.frame_id) for p in beside.objects]
        perception_ms = 1000 * (time.perf_counter() - t0)
        objects = [p for p, _ in seen]
        dets = [p.detection for p in objects]
        targets = set(range(len(dets)))
        if self.prompt.strip():
            try:
                chosen, msg = select(dets, self.prompt)
                ids = {id(d) for d in chosen}
                targets = {i for i, d in enumerate(dets) if id(d) in ids}
            except (ValueError, KeyError, AttributeError) as e:
                msg = f"prompt selection failed ({e}); every object is a target"
            self.rec.event("segmentation", "prompt", frame=self.fid, prompt=self.prompt, message=msg,
                           targets=len(targets))
        in_bin = lying_in_bin(objects, self.twin.scene)
        if in_bin & targets:
            self.rec.event("segmentation", "in_bin", frame=self.fid, objects=len(in_bin & targets))
        targets -= in_bin
        message = result.message + (f"; {beside.message} ({len(beside.objects)} kept)" if beside is not None else "")
        self.progress(f"frame {self.fid}: {len(objects)} objects perceived in {perception_ms:.0f} ms ({message})")
        self._stage("perception", perception_ms)
        body_ms = 0.0
        ids = []
        frames = {self.fid: self.frame, **({self.bin_frame.frame_id: self.bin_frame} if beside is not None else {})}
        for i, (p, fid) in enumerate(seen):
            oid = object_id(self.n_objects)
            self.n_objects += 1
            ids.append(oid)
            self.perceived[oid] = p
            self.perceived_in[oid] = (fid, seed)
            if i >= len(result.objects):
                self.beside_bin.add(oid)
            self.colours[oid] = colour_signature(frames[fid].rgb[p.detection.mask])
            if p.ok:
                t = time.perf_counter()
                bounds = np.asarray(p.registered.mesh.bounds)
                same = next((o for o, (b, ob) in previous.items()
                             if np.abs(ob - bounds).max() <= self.rc.reuse_tolerance), None)
                try:
                    if same is not None:  # seen before where it was: its body serves (no decomposition)
                        body = previous.pop(same)[0]
                        self.body_from[oid] = same
                    else:
                        body = make_body(p.registered.mesh, self.rec.object_dir(oid) / "body", oid,
                                         self.config.bodies)
                    self.twin.add_body(oid, body)
                    self.bodies[oid] = (body, bounds)
                except (BodyError, ValueError) as e:
                    p.reason = f"twin body failed: {e}"
                    self.rec.event("twin", "body_failed", object=oid, reason=str(e))
                body_ms += 1000 * (time.perf_counter() - t)
        self._stage("twin", body_ms)
        for oid in ids:  # each object's share of its frame
            self.frame_cost_ms[oid] = {"perception": perception_ms / max(len(ids), 1),
                                       "twin": body_ms / max(len(ids), 1)}
        self.compute_s += (perception_ms + body_ms) / 1000
        tracks = self._match(ids, targets)
        n_main = len(result.objects)  # fragment_of: an index among its own frame's objects
        for oid in ids:
            p = self.perceived[oid]
            fid = self.perceived_in[oid][0]
            track = tracks[oid]
            host = None if p.fragment_of is None else ids[p.fragment_of + (n_main if oid in self.beside_bin else 0)]
            record_perceived(self.rec, oid, fid, p, track=track,
                             target=track is not None and self.tracks[track].target,
                             body_from=self.body_from.get(oid), seed=seed,
                             fragment_of=host)
            self.rec.event("perception", "object", object=oid, frame=fid, ok=p.ok, reason=p.reason,
                           label=p.detection.label, track=tracks[oid])
        self.reference = (self.frame, {oid: self.perceived[oid].detection.mask for oid in ids
                                       if oid not in self.beside_bin})

    def _renew(self, track: Track) -> None:
        """Give the track's perception, attempted before in an earlier scene, a new object id for
        its next attempt, so that each object folder records one attempt: its perception.json is
        written again under the new id (its frame and seed as they were, ``renewed_from`` the old
        id, ``body_from`` the folder holding the twin body it keeps)."""
        old = track.object_id
        new = object_id(self.n_objects)
        self.n_objects += 1
        p = self.perceived[new] = self.perceived[old]
        self.colours[new] = self.colours[old]
        if old in self.beside_bin:
            self.beside_bin.add(new)
        body, bounds = self.bodies.pop(old)
        self.twin.remove_body(old)
        self.twin.add_body(new, body)
        self.bodies[new] = (body, bounds)
        self.body_from[new] = self.body_from.get(old, old)
        self.frame_cost_ms[new] = {"perception": 0.0, "twin": 0.0}  # counted with its first attempt
        if old not in self.beside_bin:  # a mask in the main camera's frames
            self.reference[1][new] = self.reference[1].get(old, p.detection.mask)
        fid, seed = self.perceived_in[new] = self.perceived_in[old]
        track.object_id = new
        track.history.append(new)
        record_perceived(self.rec, new, fid, p, track=track.id, target=track.target, body_from=self.body_from[new],
                         seed=seed, fragment_of=None, renewed_from=old)
        self.rec.event("perception", "object", object=new, frame=fid, ok=p.ok, reason=p.reason,
                       label=p.detection.label, track=track.id, renewed_from=old)

    def _not_objects(self) -> set[int]:
        """The world's bodies that are no objects (table, bin, robot): what the oracle
        segmentation, a debugging backend reading the simulator's masks, leaves out."""
        return set(self.world.static_ids.values()) | {self.world.arm.body}

    def _perceive_beside_bin(self, seed: int, main: list[PerceivedObject]):
        """The objects on the table beside the bin in the last frame of the camera over it
        (:func:`app.beside_bin.perceive_beside_bin`; those the main camera perceived too left
        out), or None: no such camera, ``camera.bin_camera.beside`` 0, the arm was not at home
        (it would stand in that view) or nothing stands there."""
        if self.bin_frame is None or self.config.camera.bin_camera.beside <= 0 or not self.bin_frame_home:
            return None
        avoid = [b for b in map(object_bounds, main) if b is not None]
        result, notes = perceive_beside_bin(self.bin_frame, self.config, self.twin.scene, seed=seed, avoid=avoid,
                                            truth=self.bin_render.body, exclude_ids=self._not_objects(),
                                            workers=self.workers)
        if result is None:
            return None
        self.rec.event("perception", "beside_bin", frame=self.bin_frame.frame_id, objects=len(result.objects),
                       left_out=notes)
        return result

    def _position(self, oid: str) -> np.ndarray:
        p = self.perceived[oid]
        if p.registered is not None:
            return np.asarray(p.registered.mesh.bounds.mean(0), float)
        if p.points is not None and len(p.points):
            return np.asarray(p.points, float).mean(0)
        pts, _ = self.frame.points_world(p.detection.mask)
        return pts.mean(0) if len(pts) else np.full(3, np.nan)

    def _match(self, ids: list[str], targets: set[int]) -> dict[str, int]:
        """Match perceived objects to tracks by horizontal position; unmatched ones are new.
        Returns object id -> track id (None for a fragment of another object)."""
        out = {}
        open_tracks = [t for t in self.tracks if not (t.placed or t.gone)]
        taken = set()
        seen = set()
        for i, oid in enumerate(ids):
            if self.perceived[oid].fragment_of is not None:  # a piece of another object: no track
                out[oid] = None
                continue
            xy = self._position(oid)[:2]
            best, dist = None, self.rc.match_distance
            for t in open_tracks:
                if t.id in taken or not np.all(np.isfinite(xy)):
                    continue
                d = float(np.linalg.norm(t.xy - xy))
                if d <= dist:
                    best, dist = t, d
            if best is None:
                best = Track(len(self.tracks), xy)
                self.tracks.append(best)
            taken.add(best.id)
            best.xy = xy
            best.target = i in targets
            best.object_id = oid if self.perceived[oid].ok and oid in self.twin else None
            best.history.append(oid)
            seen.add(best.id)
            out[oid] = best.id
        for t in open_tracks:
            if t.id not in seen:
                t.gone = True
                self.rec.event("twin", "track_gone", track=t.id)
        return out

    def _blocked(self, oid: str) -> bool:
        b = self.perceived[oid].registered.mesh.bounds
        for other in self.twin.names:
            if other == oid or other in self.in_bin:
                continue
            ob = self.perceived[other].registered.mesh.bounds
            overlap = np.all(np.minimum(b[1, :2], ob[1, :2]) > np.maximum(b[0, :2], ob[0, :2]))
            if overlap and ob[0, 2] >= b[1, 2] - self.rc.blocked_overlap:
                return True
        return False

    def _has_attempts_left(self, t: Track) -> bool:
        """Whether the track may be tried (again) in the current scene (module notes, 2.)."""
        rc = self.rc
        dry = t.dry if t.dry_scene == self.sequence else 0
        return (t.target and not (t.placed or t.gone) and t.executed < rc.max_attempts_per_object
                and dry < rc.max_dry_attempts and t.attempts < rc.max_attempts_per_object_in_all)

    def _count_attempt(self, t: Track, moved: bool, pushed: bool = False) -> None:
        if pushed:  # a push readies a grasp: bounded by run.max_pushes (and all attempts), not by grasps
            return
        if moved:
            t.executed += 1
        else:
            t.dry, t.dry_scene = (t.dry + 1 if t.dry_scene == self.sequence else 1), self.sequence

    def candidates(self) -> list[Track]:
        out = [t for t in self.tracks if self._has_attempts_left(t)
               and (t.object_id, self.sequence) not in self.attempted]

        def key(t: Track):
            if t.object_id is None:
                return (True, True, True, True, 0.0)
            # free-standing objects first: grasps meet fewer neighbours, and taking them frees space;
            # of those clear of every neighbour by run.big_first_gap, one longer than the bin is wide
            # first (it fits only along the bin), then the biggest (they fill the bin's floor,
            # lying, before the small ones that fit in the gaps and on top); a long one taken from
            # among its neighbours knocked them over (a hammer, first from a table of eight)
            gap = self._clearance(t.object_id)
            if self.rc.big_first_gap > 0 and gap >= self.rc.big_first_gap:
                if self.rc.long_first and self._footprint_length(t.object_id) > self._bin_width():
                    return (False, t.waiting, self._blocked(t.object_id), False, -np.inf)
                e = np.sort(self.perceived[t.object_id].registered.mesh.extents)
                size = float(np.prod(e if self.rc.big_first_by == "volume" else e[1:]))
                return (False, t.waiting, self._blocked(t.object_id), False, -size)
            return (False, t.waiting, self._blocked(t.object_id), True, -round(gap, 2))
        return sorted(out, key=key)

    def _footprint_length(self, oid: str) -> float:
        """The long side (m) of the smallest rectangle around the registered mesh's footprint: in the
        bin it keeps the hand's turn of its grasp, lying as it lies on the table."""
        return footprint_rect(self.perceived[oid].registered.mesh.vertices)[1]

    def _bin_width(self) -> float:
        """The bin's inner width (its short side, m) less run.place_wall_gap at each wall."""
        return float(min(self.twin.scene.bin_inner_extents[:2])) - 2 * self.rc.place_wall_gap

    def _clearance(self, oid: str) -> float:
        """Horizontal gap (m) between this body's bounding box and the nearest other body's."""
        b = self.bodies[oid][1]
        gaps = [float(np.max(np.maximum(ob[0, :2] - b[1, :2], b[0, :2] - ob[1, :2])))
                for other, (_, ob) in self.bodies.items() if other != oid and other in self.twin
                and other not in self.in_bin]
        return min(gaps, default=1.0)

    # ---- one attempt
    def _clear_bin_beliefs(self) -> None:
        """Drop bin bodies the arm now stands in or next to (within the planning margin, which
        would make every plan from here fail): it is there, so they are not (they fell or settled
        otherwise than where they were let go)."""
        if not self.in_bin:
            return
        q = self.world.arm.q()
        hit = {name for pair in self.planner.colliding(self.twin, q, only=self.in_bin,
                                                       margin=self.planner.config.collision_margin) for name in pair}
        for oid in sorted(self.in_bin & hit):
            self.twin.remove_body(oid)
            self.in_bin.discard(oid)
            self.rec.event("twin", "removed", object=oid, reason="the arm stands where it was believed to lie")

    def _lower_bin_bodies(self) -> None:
        """With ``run.follow_bin_view`` and the camera over the bin: the twin's bodies in the bin
        stand where they were let go, dropped straight down onto convex parts, higher than what
        settled (a hammer predicted 20 cm up rests at 10); one whose top stands more than
        ``BIN_BODY_TOLERANCE`` over what that camera last saw under it (the 90th percentile of the
        heights inside its footprint, less 1 cm at each side) is lowered to that, never below the
        bin's floor. What it sees there may be another object lying on it: a body is never raised."""
        view = self.bin_contents
        if view is None or not len(view) or not self.in_bin:
            return
        to_bin = np.linalg.inv(self.twin.scene.T_world_bin)
        for oid in sorted(self.in_bin):
            T = self.twin.body_pose(oid)
            local = transform_points(to_bin @ T, np.asarray(self.twin.collision_mesh(oid).vertices))
            lo, hi = local[:, :2].min(0) + 0.01, local[:, :2].max(0) - 0.01
            under = view[np.all((view[:, :2] >= lo) & (view[:, :2] <= hi), axis=1), 2]
            if len(under) < 20:
                continue
            drop = min(float(local[:, 2].max() - np.percentile(under, 90)), float(local[:, 2].min()))
            if drop > BIN_BODY_TOLERANCE:
                T = T.copy()
                T[:3, 3] -= drop * self.twin.scene.T_world_bin[:3, 2]
                self.twin.set_body_pose(oid, T)
                self.rec.event("twin", "lowered", object=oid, by_m=drop, pose=pose_dict(T))

    def _can_refine(self, oid: str) -> bool:
        """Whether ``oid``'s twin body may be decomposed again, finer: not done already (a reused
        body may have been), and a finer decomposition exists (:func:`robot.bodies.refined`)."""
        body = self.bodies[oid][0]
        return body.urdf not in self.refined and refined(self.config.bodies, body) is not None

    def _refine(self, oid: str) -> str | None:
        """Decompose ``oid``'s twin body again, finer (:meth:`robot.twin.Twin.decompose_finer`),
        into its own folder; a note of what changed, or None when there is nothing finer to do."""
        body, bounds = self.bodies[oid]
        t = time.perf_counter()
        try:
            new = self.twin.decompose_finer(oid, self.perceived[oid].registered.mesh,
                                            self.rec.object_dir(oid) / "body", self.config.bodies)
        except (BodyError, ValueError) as e:
            new, reason = None, str(e)
        else:
            reason = "nothing finer: the finer decomposition fell back or has no more parts"
        ms = 1000 * (time.perf_counter() - t)
        self._stage("twin", ms)
        self.compute_s += ms / 1000
        self.refined.add(body.urdf)
        if new is None:
            self.rec.event("twin", "refine_failed", object=oid, reason=reason, ms=ms)
            return None
        self.bodies[oid] = (new, bounds)
        self.refined.add(new.urdf)
        self.rec.event("twin", "refined", object=oid, n_convex=[body.n_convex, new.n_convex], ms=ms)
        return (f"decomposed again at CoACD threshold {self.config.bodies.refine_threshold:g}: {body.n_convex} -> "
                f"{new.n_convex} convex parts ({ms:.0f} ms)")

    def _weigh(self, oid: str, factor: float) -> None:
        """Raise the twin body's mass (and inertia) to ``factor`` times its guess (density), once
        per body: the physics trial of the next grasps asks for a firmer hold."""
        done = self.weighed.get(oid, 1.0)
        if oid not in self.twin or factor == done:
            return
        body = self.twin.body_id(oid)
        dyn = self.twin.client.getDynamicsInfo(body, -1)
        mass, inertia = dyn[0], dyn[2]
        k = factor / done
        self.twin.client.changeDynamics(body, -1, mass=mass * k, localInertiaDiagonal=[v * k for v in inertia])
        self.weighed[oid] = factor
        self.rec.event("twin", "heavier", object=oid, factor=factor, mass_kg=mass * k)

    def attempt(self, track: Track, others_left: bool = False) -> AttemptResult:
        """One attempt on ``track``; ``others_left``: other targets are ready in this scene (a
        short push then waits for them, :func:`app.pick.push_aside`)."""
        oid = track.object_id
        self._clear_bin_beliefs()
        self._lower_bin_bodies()
        track.attempts += 1
        before = self.judge.in_bin()
        distances = self.judge.distances(track.xy)  # before anything moves
        truth_name = min(distances, key=distances.get, default=None)
        truth_dist = distances.get(truth_name, np.inf)
        seq = self.sequence
        self.rec.event("pick", "attempt", object=oid, track=track.id, attempt=track.attempts, sequence=seq)
        name, sampler_fn, scfg = (self.config.grasping.sampler, SAMPLERS[self.config.grasping.sampler],
                                  getattr(self.config.grasping, self.config.grasping.sampler))
        mesh = self.perceived[oid].registered.mesh
        bin_before = self.bin_frame
        self._weigh(oid, track.heavier)
        # the physics state the attempt starts from: replay --verify re-executes the steps from it.
        # The world goes on from it reloaded (not with its own contact history, which the saved
        # state lacks), as the replay does, so the attempt is a function of what was saved.
        state_path = self.world.save_state(self.rec.object_dir(oid) / WORLD_STATE)
        self.world.reload(state_path)
        try:
            res = attempt(self.world, self.twin, oid, planner=self.planner, validator=self.validator,
                          sampler=sampler_fn, sampler_config=scfg, mesh_world=mesh, run_config=self.rc,
                          execution_config=self.exec_cfg, rng=self.rng, progress=self.progress,
                          # only where it can help: the check for hidden grasps meshes the target exactly
                          refine=(lambda: self._refine(oid)) if self._can_refine(oid) else None,
                          push_toward=(None if track.pushed >= self.rc.max_pushes or not self.rc.push_distance
                                       else self._middle),
                          # a short push waits while others may be picked first and make room
                          push_wait=others_left,
                          failed_grasps=track.failed_grasps)
        except KeyboardInterrupt:
            raise
        except Exception as e:  # a bug or an unforeseen input must not end the run: record it
            res = AttemptResult(reason=f"error: {type(e).__name__}: {e}")
        pushed = any(st.name == "push_aside" for st in res.steps)
        if pushed:
            track.pushed += 1
        track.waiting = res.push_waits
        if res.grasp is not None and res.reason.startswith(("missed", "dropped during the lift")):
            track.failed_grasps.append(grasp_in_object(res.grasp.grasp.T_world_tcp, mesh))
        fell = res.reason.startswith(("dropped during the lift", "dropped during the transfer"))
        if fell and self.rc.drop_mass_factor > 1:
            track.heavier *= self.rc.drop_mass_factor  # it fell from the hand: heavier than the twin thought
        for k, v in res.timings_ms.items():
            self._stage(k, v)
        if not res.steps:
            state_path.unlink(missing_ok=True)  # nothing moved: the next attempt's state serves
        if res.steps:  # the robot moved: look at the scene (the twin is updated by observe())
            self.capture()
            res.frame_after = self.fid
            t = time.perf_counter()  # what the frames show of the outcome: compute, as perception is
            res.bin_seen = self._bin_seen(oid, bin_before) if self.rc.bin_seen_fraction > 0 else None
            if res.bin_seen is None:
                # without the camera over the bin: the main camera sees half the bin, and a drop that
                # grazes it can change it as much as one that lands in it: judged by only for a drop
                # during the transfer whose object is gone from the table (_check_drop)
                res.bin_change_px = self._bin_change()
            res.timings_ms["observation"] = 1000 * (time.perf_counter() - t)
            self._stage("observation", res.timings_ms["observation"])
        share = self.frame_cost_ms.get(oid, {})
        self.compute_s += res.compute_ms / 1000  # its frame's perception was counted with the frame
        self.motion_s += res.motion_s
        held = self.judge.held(res)
        if held is not None:  # the object the hand took, rather than the nearest one
            truth_name, truth_dist = held, distances.get(held, truth_dist)
        after = self.judge.in_bin()
        new_in_bin = sorted(after - before)
        truth_placed = truth_name in new_in_bin
        truth_margin = self.judge.margin(truth_name)
        res.timings_ms = {**share, **res.timings_ms}
        compute_ms = res.compute_ms  # now with its share of the frame's perception
        self._record_attempt(oid, track, res, seq, truth_name, truth_dist, new_in_bin, truth_placed, truth_margin)
        row = {"object": oid, "track": track.id, "attempt": track.attempts, "sequence": seq if res.steps else None,
               "picked": res.picked, "placed": res.placed, "reason": res.reason, "truth_object": truth_name,
               "truth_placed": truth_placed, "truth_margin_m": truth_margin, "new_in_bin": new_in_bin,
               "agree": res.placed == truth_placed,
               "compute_ms": compute_ms, "twin_ms": share.get("twin", 0.0), "motion_s": res.motion_s,
               "timings_ms": dict(res.timings_ms),
               "executed": bool(res.steps), "collisions": list(res.collisions),
               "success": res.placed and not res.collisions}
        self.attempt_rows.append(row)
        self._count_attempt(track, moved=bool(res.steps), pushed=pushed)
        if res.steps:
            self.sequence += 1
        if res.placed:
            track.placed = True
        verdict = "placed" if res.placed else f"failed: {res.reason}"
        self.progress(f"{oid} (object {track.id}, attempt {track.attempts}): {verdict}; truth: "
                      f"{'in the bin' if truth_placed else 'not in the bin'}; compute {compute_ms:.0f} ms, "
                      f"motion {res.motion_s:.1f} s")
        return res

    def _record_attempt(self, oid, track, res: AttemptResult, seq, truth_name, truth_dist, new_in_bin,
                        truth_placed, truth_margin) -> None:
        rec = self.rec
        g = res.grasp
        rec.write_object_json(oid, "grasp.json", {
            "grasp": None if g is None else {**g.record(), "q_pregrasp": g.q_pregrasp, "q_grasp": g.q_grasp,
                                             "q_lift": g.q_lift},
            "sampler": self.config.grasping.sampler, "n_candidates": res.n_candidates,
            "n_valid": sum(r.valid for r in res.grasp_results),
            "candidates": [r.record() for r in res.grasp_results],
            "timings_ms": {k: res.timings_ms.get(k, 0.0) for k in ("sampling", "validation")}})
        if res.steps:
            rec.write_object_json(oid, "trajectory.json", {
                "sequence": seq, "robot": self.world.arm.spec.name, "world_state": WORLD_STATE,
                "frame_after": res.frame_after,
                "joint_names": list(self.world.arm.spec.arm_joints),
                "q_start": res.q_start, "gripper_start": res.gripper_start, "gripper_command": res.gripper_command,
                "steps": steps_to_record(res.steps, res.outcomes), "planned": res.planned,
                "motion_s": res.motion_s})
        self.last_outcome = (oid, {
            "picked": res.picked, "placed": res.placed, "reason": res.reason, "track": track.id,
            "attempt": track.attempts, "sequence": seq if res.steps else None, "collisions": res.collisions,
            "notes": res.notes, "motion_s": res.motion_s, "timings_ms": res.timings_ms,
            "bin_change_px": res.bin_change_px,
            **({"bin_seen": res.bin_seen} if res.bin_seen is not None else {}),
            **({"place_predicted": res.place_predicted} if res.place_predicted is not None else {}),
            **({"dropped_at": {"tcp": [float(v) for v in res.dropped_at],
                               "object_xy": np.asarray(res.dropped_box, float).tolist()}}
               if res.dropped_at is not None else {}),
            "truth": {"object": truth_name, "distance_m": truth_dist, "in_bin": truth_placed,
                      "margin_m": None if truth_margin is None else round(truth_margin, 4),
                      "new_in_bin": new_in_bin, "agree": res.placed == truth_placed}})
        rec.write_object_json(oid, "outcome.json", self.last_outcome[1])
        rec.event("pick", "outcome", object=oid, track=track.id, picked=res.picked, placed=res.placed,
                  reason=res.reason, truth_in_bin=truth_placed)

    def _bin_change(self) -> int:
        """Largest connected depth change inside the bin's inner volume (where the current frame
        sees into it) between the frame before the attempt and the current one, px."""
        before = self.reference[0]
        sc = self.world.scene
        inner = sc.bin_inner_extents
        box = np.array([[-inner[0] / 2, -inner[1] / 2, 0.005], [inner[0] / 2, inner[1] / 2, inner[2] + 0.05]])
        # where the after frame sees into the bin: an object fallen in front of it hides its inside
        # (the before frame's view of it changes) without anything having come to lie there
        change = changed_region(before.depth, self.frame.depth, self.frame.K, self.frame.T_world_camera, box,
                                threshold=self.rc.change_threshold, T_box_world=np.linalg.inv(sc.T_world_bin),
                                after_only=True)
        return change.largest_blob

    def _bin_seen(self, oid: str, before) -> dict | None:
        """What the camera over the bin saw arrive in the bin of ``oid``'s colours between the frame
        ``before`` the attempt and its last one (:func:`perception.change.arrived`), beside what
        the object would show at least: its smallest silhouette (the registered mesh seen along
        its oriented box's axes, :func:`app.place.smallest_silhouette`), seen from the camera's
        height over the rim, times ``run.bin_seen_fraction``. (Its oriented box's smallest face
        asked too much of what fills its box partly: a drill lying on its side in the bin, seen
        whole, showed 0.32 of it, against 0.4 asked.) None without that camera (or a frame before)."""
        after = self.bin_frame
        if before is None or after is None:
            return None
        sc = self.world.scene
        inner = sc.bin_inner_extents
        box = np.array([[-inner[0] / 2, -inner[1] / 2, 0.005], [inner[0] / 2, inner[1] / 2, inner[2] + 0.2]])
        got = arrived(before.depth, after.depth, before.rgb, after.rgb, after.K, after.T_world_camera, box, self.colours[oid],
                      T_box_world=np.linalg.inv(sc.T_world_bin), threshold=self.rc.change_threshold)
        mesh = self.perceived[oid].registered.mesh
        ext = oriented_extents(mesh)
        if oid not in self.silhouettes:
            self.silhouettes[oid] = smallest_silhouette(mesh)
        z = float(after.T_world_camera[2, 3] - sc.table_height - inner[2])
        face_px = float(self.silhouettes[oid] * after.K[0, 0] * after.K[1, 1] / max(z, 0.1) ** 2)
        need = int(np.ceil(self.rc.bin_seen_fraction * face_px))
        sig = self.colours[oid]
        seen = {"pixels": got.pixels, "needed": need, "across_wall": got.across, "changed_px": got.changed,
                "hues_deg": [int(360 * i / len(sig[:-1])) for i in np.flatnonzero(sig[:-1])], "grey": bool(sig[-1])}
        centre = resting_centre(got, float(ext[0]))
        # a middle over a wall's top is an object's leaning on it from inside (or lying across it):
        # one outside the bin has its middle beyond the wall's outer face by half its thickness
        inside = centre is not None and sc.inside_bin_local(centre, self.rc.bin_seen_above_rim, over_walls=True)
        if centre is not None:
            seen["centre_m"] = np.round(centre, 4).tolist()
        seen["in_bin"] = bool(got.pixels + got.across >= need and inside)
        return seen

    def _seen_out(self, seen: dict) -> str:
        """Why the camera over the bin does not show an object in it (``seen`` from :meth:`_bin_seen`)."""
        px = seen["pixels"] + seen["across_wall"]
        if px < seen["needed"] or "centre_m" not in seen:
            return (f"the camera over the bin saw {px} px of its colours arrive in it, fewer than the "
                    f"{seen['needed']} px asked of its smallest silhouette")
        x, y, z = seen["centre_m"]
        lo, hi = self.world.scene.bin_inner_box(self.rc.bin_seen_above_rim, over_walls=True)
        if not (lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1]):
            return (f"the camera over the bin sees its middle at ({x:.3f}, {y:.3f}) m from the bin's centre, "
                    f"beyond its wall")
        if z < lo[2]:
            return f"the camera over the bin sees its middle {-z:.3f} m under the bin's floor"
        rim = float(self.world.scene.bin_inner_extents[2])
        return (f"the camera over the bin sees its middle {z - rim:.3f} m over the rim, "
                f"more than {self.rc.bin_seen_above_rim} m: on the pile, out of the bin's volume")

    def _to_bin(self, oid: str, res: AttemptResult) -> None:
        """A placed object's twin body stays in the bin, where the robot let it go lowered straight
        down onto the bin or the bodies in it (:meth:`robot.twin.Twin.drop`): an obstacle for the
        next transfers and descents (the camera does not perceive the bin)."""
        if oid not in self.twin:
            return
        if res.T_world_released is None:
            self.twin.remove_body(oid)
            self.rec.event("twin", "removed", object=oid, frame=self.fid)
            return
        self.twin.set_body_pose(oid, res.T_world_released)
        # let go above what it was lowered onto (the descent ends where the walls stop the hand, or
        # where what lies in the bin stops it), it fell: straight down onto the bin or its bodies
        fell = self.twin.drop(oid, onto=self.in_bin)
        self.in_bin.add(oid)
        self.rec.event("twin", "in_bin", object=oid, frame=self.fid, pose=pose_dict(self.twin.body_pose(oid)),
                       released=pose_dict(res.T_world_released), fell_m=fell)

    def observe(self, track: Track, res: AttemptResult) -> None:
        """After the robot moved (the new frame is taken): perceive again unless only the placed
        object left."""
        prev_frame, masks = self.reference
        unseen = res.placed and res.bin_seen is not None and not res.bin_seen["in_bin"]
        if unseen:
            self._not_seen_in_bin(track, res)
        if res.placed:
            change = changed_region(prev_frame.depth, self.frame.depth, self.frame.K, self.frame.T_world_camera,
                                    workspace_bounds(self.config) + np.array([[0, 0, 0.01], [0, 0, 0]]),
                                    threshold=self.rc.change_threshold, ignore=masks.get(track.object_id))
            self.rec.event("twin", "change", frame=self.fid, pixels=change.n_pixels, largest=change.largest_blob)
            if change.largest_blob < self.rc.change_min_pixels:
                self._to_bin(track.object_id, res)
                self.reference = (self.frame, masks)
                track.object_id = None
                return
            self.progress(f"frame {self.fid}: the scene changed beyond the placed object "
                          f"({change.largest_blob} px): perceiving again")
            self._to_bin(track.object_id, res)
        placed_oid = track.object_id
        known = {t.id: t.gone for t in self.tracks}
        self.perceive_all()
        if unseen:
            self._check_hidden(track, placed_oid, res, known)
        elif res.placed and not (res.bin_seen is not None and res.bin_seen["in_bin"]):
            self._check_placement(track, placed_oid, known)
        elif res.picked and (res.left_on_way_home
                             or res.reason.startswith(("dropped during the transfer", TRANSFER_STOPPED))):
            self._check_drop(track, placed_oid, res, known)

    def _not_seen_in_bin(self, track: Track, res: AttemptResult) -> None:
        """A claimed placement the camera over the bin does not show (:meth:`_bin_seen`): it fell
        out, or lies across the wall. The claim is revised (the attempt row, outcome.json with
        ``revised``, an event); it is perceived again where it lies (a new track where the main
        camera sees it)."""
        oid, seen = track.object_id, res.bin_seen
        reason = f"not in the bin: {self._seen_out(seen)}"
        self._revise(track, oid, placed=False, reason=reason, row_reason=reason, outcome_reason=reason)
        res.placed = False
        track.placed = False

    def _hidden(self, seen: dict) -> bool:
        """Whether what the camera over the bin saw (``seen``, :meth:`_bin_seen`), too little for an
        arrival, still shows the object let go there: ``run.bin_hidden_fraction`` of its smallest
        silhouette, their middle within the walls and below the rim (held by them)."""
        if self.rc.bin_hidden_fraction <= 0 or "centre_m" not in seen:  # (seen exists only where bin_seen_fraction > 0)
            return False
        need = np.ceil(seen["needed"] * self.rc.bin_hidden_fraction / self.rc.bin_seen_fraction)
        return (seen["pixels"] + seen["across_wall"] >= need
                and self.world.scene.inside_bin_local(np.asarray(seen["centre_m"], float), 0.0, over_walls=True))

    def _check_hidden(self, track: Track, oid: str, res: AttemptResult, known: dict[int, bool]) -> None:
        """After a claimed placement the camera over the bin did not show (:meth:`_not_seen_in_bin`)
        and a new perception: when that camera saw part of it arrive (:meth:`_hidden`) and the
        object is not on the table (its track gone, and no new one of its colour and size,
        :meth:`_seen_again`), it lies in the bin, under or behind what was there (a banana under the
        pile, a drill pushed over behind a cracker box showed 0.1-0.3 of their smallest silhouettes).
        The claim is revised to placed again (a success where nothing was touched), and its twin body
        goes into the bin where it was let go, as a placement's does (:meth:`_to_bin`)."""
        seen = res.bin_seen
        if not self._hidden(seen) or not track.gone or self._seen_again(track, oid, known) is not None:
            return
        px = seen["pixels"] + seen["across_wall"]
        reason = (f"in the bin, hidden under what lies there: the camera over the bin saw {px} px of its colours "
                  f"arrive, its middle below the rim, and it is not seen on the table")
        row = self.attempt_rows[-1]
        self._revise(track, oid, placed=True, reason=reason, row_reason=res.reason, outcome_reason=res.reason,
                     was_reason=row["reason"], success=not row["collisions"])
        res.placed = True
        track.placed, track.gone = True, False
        if oid not in self.twin and oid in self.bodies:
            self.twin.add_body(oid, self.bodies[oid][0])
            self._to_bin(oid, res)

    def _check_placement(self, track: Track, oid: str, known: dict[int, bool]) -> None:
        """After a claimed placement and a new perception: an object that appeared on the table
        where none was (a new track, while no known one went missing: not a neighbour pushed away)
        with the placed object's colour and size (:func:`same_size` within ``run.fell_out_tolerance``)
        is the placed object, fallen out of the bin or let go before it. Not asked where the
        camera over the bin saw the object arrive there (in both records where that camera showed
        it in and a look-alike appeared on the table, the look-alike was another object: a banana
        uncovered by the mustard bottle's pick, and the truth had the placed one in). The claim is revised (the
        attempt row, outcome.json with ``revised``, an event); the twin's bin body goes; the
        object is tried again as the new track."""
        t = self._seen_again(track, oid, known)
        if t is not None:
            xy = np.round(np.asarray(t.xy, float), 3).tolist()
            reason = f"not in the bin: seen on the table at {xy} after the release (as {t.object_id}, object {t.id})"
            self._revise(track, oid, placed=False, reason=reason, row_reason=reason, outcome_reason=reason,
                         seen_as=t.object_id)
            if oid in self.in_bin:
                self.in_bin.discard(oid)
                self.twin.remove_body(oid)
            track.placed, track.gone = False, True

    def _seen_again(self, track: Track, oid: str, known: dict[int, bool]) -> Track | None:
        """The track that appeared on the table where none was (not in ``known``, while no known
        one went missing: not a neighbour pushed away) with the colour and size of ``oid``
        (:func:`same_size`, ``run.fell_out_tolerance``): the object itself, seen again."""
        if any(t.gone and not known[t.id] for t in self.tracks if t.id in known and t.id != track.id):
            return None
        placed = self.perceived[oid]
        for t in self.tracks:
            if t.id in known or t.object_id is None:
                continue
            p = self.perceived[t.object_id]
            if same_colour(p, placed) and same_size(p.registered.mesh, placed.registered.mesh,
                                                    self.rc.fell_out_tolerance):
                return t
        return None

    def _check_drop(self, track: Track, oid: str, res: AttemptResult, known: dict[int, bool]) -> None:
        """After a drop during the transfer (or a transfer stopped on the way, the object let go
        there) and a new perception: when the object is no longer on the table (its track gone,
        and no new one of its colour and size, :meth:`_seen_again`) and the camera over the bin
        shows it arrive there (:meth:`_bin_seen`), it fell into the bin on the way, as did one
        wedged in the open hand after the release that was gone from it at home. Without that
        camera: when the part of the bin the main camera sees changed by at least
        ``run.bin_drop_pixels`` (drops truly in the bin changed it by 0–1236 px, drops outside by
        0–1157 px: it cannot tell), and always for one gone from the open hand at home (in the
        records, three of three). The claim is revised to placed (the attempt row,
        outcome.json with ``revised``, an event) and the object is not tried again; the attempt
        stays no success (a drop). It is no body of the twin (where it lies is not known)."""
        if not track.gone or self._seen_again(track, oid, known) is not None:  # it fell on the table
            return
        seen = res.bin_seen
        if seen is not None:  # the camera over the bin tells
            if not seen["in_bin"]:
                return
            way = "on the way home (wedged in the open hand after the release)" if res.left_on_way_home else "during the transfer"
            across = f" (and {seen['across_wall']} px across its wall)" if seen.get("across_wall") else ""
            reason = (f"fell into the bin {way}: not seen on the table, and the camera over the bin saw "
                      f"{seen['pixels']} px of its colour arrive in it{across}")
        elif res.left_on_way_home:  # let go over the bin, wedged in the open hand, and gone from it at home
            reason = "fell into the bin on the way home (wedged in the open hand after the release; not seen on the table)"
        elif not self.rc.bin_drop_pixels or (res.bin_change_px or 0) < self.rc.bin_drop_pixels:
            return
        else:
            reason = f"fell into the bin during the transfer (not seen on the table; the bin changed by {res.bin_change_px} px)"
        # the row keeps the drop as its reason (in the bin, but no success); outcome.json, a
        # placement, has none and notes the revision
        self._revise(track, oid, placed=True, reason=reason, row_reason=res.reason, outcome_reason="",
                     was_reason=res.reason)
        track.placed, track.gone = True, False

    def _revise(self, track: Track, oid: str, *, placed: bool, reason: str, row_reason: str, outcome_reason: str,
                was_reason: str | None = None, success: bool = False, **event) -> None:
        """Revise the last attempt's claim to ``placed`` after a new perception (module notes,
        4.): its attempt row, its outcome.json (``revised``: the claim it had, by this frame; a
        placement notes ``reason``), an event and a progress line."""
        row = self.attempt_rows[-1]
        row.update(placed=placed, success=success, reason=row_reason, agree=row["truth_placed"] == placed)
        last_oid, outcome = self.last_outcome or (None, None)
        if last_oid == oid:
            revised = {"placed": not placed, **({"reason": was_reason} if was_reason is not None else {}),
                       "by_frame": self.fid}
            outcome.update(placed=placed, reason=outcome_reason, revised=revised)
            if placed:
                outcome["notes"] = [*outcome.get("notes", []), reason]
            outcome["truth"]["agree"] = outcome["truth"]["in_bin"] == placed
            self.rec.write_object_json(oid, "outcome.json", outcome)
        self.rec.event("pick", "revised", object=oid, track=track.id, placed=placed, reason=reason, frame=self.fid,
                       **event)
        self.progress(f"{oid}: {reason}")

    # ---- the summary
    def summary(self, status: str) -> dict:
        rows = self.attempt_rows
        n_table = len(self.world.objects)
        in_bin = self.judge.in_bin()
        success = sum(r["success"] for r in rows)
        claimed = sum(r["placed"] for r in rows)
        truth = sum(r["truth_placed"] for r in rows)
        disagreements = [{k: r[k] for k in ("object", "track", "attempt", "placed", "truth_placed", "reason",
                                            "truth_object", "truth_margin_m", "new_in_bin")}
                         for r in rows if not r["agree"]]
        return {
            "status": status, "attempts": len(rows), "successes": success,
            "success_rate": success / len(rows) if rows else None, "claimed_placed": claimed,
            "truth_successes": truth, "collisions": sum(bool(r["collisions"]) for r in rows),
            "objects_on_table": n_table, "objects_in_bin": sorted(in_bin),
            "percent_cleared": 100.0 * len(in_bin) / n_table if n_table else None,
            "disagreements": disagreements, "agreement": (len(rows) - len(disagreements)) / len(rows) if rows else None,
            "makespan_s": self.compute_s + self.motion_s, "compute_s": self.compute_s, "motion_s": self.motion_s,
            "compute_per_object_s": describe([r["compute_ms"] / 1000 for r in rows]),
            "twin_per_object_s": describe([r["twin_ms"] / 1000 for r in rows]),
            "frames": self.n_frames, "objects_perceived": self.n_objects,
            "tracks": [{"track": t.id, "attempts": t.attempts, "placed": t.placed, "gone": t.gone,
                        "objects": t.history} for t in self.tracks],
            "failures": [{k: r[k] for k in ("object", "track", "attempt", "reason")} for r in rows if not r["success"]],
            "stages_ms": {k: describe(v) for k, v in self.stage_ms.items()},
            "setup_s": self.setup_s,
        }

    def _retry_left(self) -> bool:
        return any(self._has_attempts_left(t) for t in self.tracks)

    def run(self, place_next: Callable[[], bool] = lambda: False) -> None:
        """The loop; ``place_next()`` puts the next batch of objects on the table once no target
        is left (``objects.batch``), returning False when there is none."""
        rc = self.rc
        self.capture()
        self.perceive_all()
        n_table = self.config.objects.n_objects
        max_attempts = rc.max_attempts or rc.max_attempts_per_object_in_all * max(n_table, len(self.tracks), 1)
        max_frames = rc.max_frames or 2 * max_attempts + 2
        while len(self.attempt_rows) < max_attempts and self.n_frames < max_frames:
            cands = self.candidates()
            ready = [t for t in cands if t.object_id is not None]
            if not cands:
                if self._retry_left() or self.perceived_scene != self.sequence:
                    # what is left failed on this perception, or the robot has changed the scene
                    # since it was perceived (an object taken for a fragment of a neighbour shows
                    # once that one is gone): look again
                    self.capture()
                    self.perceive_all()
                    continue
                if place_next():  # the next batch of objects
                    self.capture()
                    self.perceive_all()
                    continue
                self.rec.event("pick", "end", reason="no target left to try")
                break
            if not ready:  # targets seen but not registered: look again (new sensor noise)
                for t in cands:
                    t.attempts += 1
                    self._count_attempt(t, moved=False)
                    self.rec.event("pick", "not_registered", track=t.id, attempt=t.attempts,
                                   reason=self.perceived[t.history[-1]].reason)
                self.capture()
                self.perceive_all()
                continue
            track = ready[0]
            if any(oid == track.object_id for oid, _ in self.attempted):
                self._renew(track)
            self.attempted.add((track.object_id, self.sequence))
            res = self.attempt(track, others_left=len(ready) > 1)
            self.rec.write_summary(self.summary("running"))
            if res.steps:
                self.observe(track, res)
        else:
            self.rec.event("pick", "end", reason="attempt or frame limit reached",
                           attempts=len(self.attempt_rows), frames=self.n_frames)


def run_session(config, out: Path, *, seed: int, objects: Path | None = None, gui: bool = False,
                prompt: str | None = None, progress: Callable[[str], None] = lambda msg: None) -> Path:
    """Build the world, place the objects and run the pick-and-place loop, recording everything
    into ``out`` (a new session folder); returns ``out``.

    An exception or Ctrl-C leaves the record readable and marked "aborted" (summary.json written
    with what was done).
    """
    rng = np.random.default_rng(seed)
    out = Path(out)
    # load the object set before creating the record, so a bad --objects leaves nothing behind
    models = load_object_set(objects) if objects is not None else None
    prompt = config.run.prompt if prompt is None else prompt
    # the workers start first: their imports overlap building the world
    with Workers(config.run.perception_workers).start() as workers, World(config, gui=gui) as world, \
            Twin(config) as twin:
        with SessionWriter(out, seed=seed, config=config.to_dict(), robot=robot_info(world),
                           camera=world.camera.info()) as rec:
            if models is None:
                models = builtin_object_set(out / "assets")
                progress(f"built-in object set written to {out / 'assets'} ({len(models)} shapes)")
            rec.event("world", "start", n_objects=config.objects.n_objects,
                      objects=str(objects) if objects else "builtin", prompt=prompt)
            n, batch = config.objects.n_objects, config.objects.batch or config.objects.n_objects
            order = []  # every model once before any repeats, over all batches
            while len(order) < n:
                order += list(rng.permutation(len(models)))
            order = order[:n]
            # later batches from their own stream: the scenes do not depend on what the runner did
            # (its sampling, planning), so runs with other settings see the same objects in the same poses
            batch_rng = np.random.default_rng([seed, 1])

            def place_next() -> bool:
                """Place the next batch of objects on the table; False when all are placed."""
                done = len(world.objects)
                if done >= n:
                    return False
                chosen = [models[k] for k in order[done:done + batch]]
                progress(f"placing {len(chosen)} objects ({done + len(chosen)} of {n})")
                names = world.place_objects(chosen, len(chosen), rng if done == 0 else batch_rng, progress=progress)
                rec.event("world", "placed", names=names)
                return True

            place_next()
            runner = Runner(config, world, twin, rec, rng, prompt, progress, bin_rng=np.random.default_rng([seed, 2]),
                            workers=workers)
            status = "aborted"
            try:
                runner.run(place_next)
                status = "complete"
            finally:
                if workers.broken:  # the run went on in this process
                    rec.event("perception", "workers_failed", reason=workers.broken)
                    progress(f"perception workers given up ({workers.broken}); perceived in the runner's process")
                world.record_poses("final")
                rec.write_truth(world.truth(relative_to=out))
                summary = runner.summary(status)
                rec.write_summary(summary)
                rec.event("world", "end", status=status)
    s = summary
    progress(f"record complete: {out} — {s['successes']} of {s['attempts']} attempts succeeded "
             f"(truth: {s['truth_successes']}; {s['percent_cleared']:.0f} % of the objects in the bin), "
             f"makespan {s['makespan_s']:.1f} s")
    return out
