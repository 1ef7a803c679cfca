"""Grasp validation in the twin: a chain of checks per candidate, cheap ones first, every result kept.

Checks (in this order; a candidate stops at its first failure and the later checks stay None)
----------------------------------------------------------------------------------------------
1. **collision** (FCL, no IK; :class:`~grasping.gripper.GripperModel`) -- the open hand at the
   grasp against the table, the bin, the other twin bodies (a :class:`robot.collision.CollisionScene`
   grown by ``collision_margin``) and the target (its convex parts from the twin, solid, exact);
   the hand closed to the grasp width (the pads on the object) against all but the target (the
   xArm's fingertips move ~12 mm forward as it closes); the open hand at the pre-grasp against
   everything.
2. **reachable** (batched damped-least-squares IK on :class:`robot.kinematics.RobotKinematics`,
   all candidates at once, and :class:`robot.collision.RobotCollisionModel`) -- IK within the
   joint limits with an FK residual <= ``ik_position_tolerance`` and ``ik_rotation_tolerance_deg``
   for the pre-grasp (seeded from home, then ``ik_restarts`` random seeds each, solved together; where none reaches it,
   the same ``short_standoff`` back along the approach instead), for each TCP pose of
   the straight approach from the pre-grasp to the grasp (every ``approach_step``, each seeded
   from the previous) and for each pose of the straight lift (``lift_height`` up); no joint may
   jump more than ``max_joint_jump_deg`` between consecutive states (an IK branch switch would not
   be a straight approach). Then every approach state must be valid (limits, self-collision, the
   scene) in a robot collision model whose scene holds the table, the bin, the other bodies and
   the target, all grown by ``collision_margin``, with the open gripper. **Allowed**: the two
   finger links may touch the target at the final grasp state only (the IK residual and the
   margin can put a pad on it); every other link, and the fingers at every other state, must be
   clear of it. The lift states are checked against the scene without the target (it moves with
   the hand; the carried object itself is not checked, a 10 cm lift straight up rarely meets
   anything).
3. **physics** (the twin's PyBullet, inside :meth:`robot.twin.Twin.saved`, so the twin is put
   back; the other twin bodies are set aside for it, since check 1 covered them and registered
   meshes of touching objects may overlap) -- the target's mass (and inertia) is set to :meth:`GraspValidator.trial_mass`: the twin
   body's mass times ``trial_mass_scale``, clipped to ``[trial_mass_min, trial_mass_max]``, and its
   friction to ``trial_friction`` (0: its own); both are restored after it. The arm is reset to the
   grasp configuration with the gripper open; the gripper closes **as a pick does**,
   :func:`robot.execution.close_gripper` with the validator's
   :class:`~robot.execution.ExecutionConfig` (it must report holding the target); the arm follows
   the IK lift path with :func:`robot.execution.follow_path` (time-parameterised at the robot's
   limits, as executed), then shakes (``shake_cycles`` periods at ``shake_frequency``: the TCP
   circles horizontally with radius ``shake_amplitude`` while twisting ``shake_angle_deg`` about
   the approach, commanded every physics step). It **holds** when, after the lift and again after
   the shake, the object touches both fingers and has moved less than ``hold_tolerance`` relative
   to the TCP since the gripper closed.

Bounded time: checks 1 and 2 take ~0.1-0.4 s for 64 candidates. The physics trial (~200 physics
steps and one lift parameterisation, ~80 ms) runs only for candidates that passed 1 and 2, in
score order, at most ``physics_trials`` of them, and stops once ``physics_stop_after`` have held
(10: a pick needs 1; 0: no early stop). Candidates left untried get ``physics = None``,
``valid = False`` and a reason saying so. With ``physics=False`` (or ``physics_trials = 0``) the
trial is skipped and ``valid`` means checks 1 and 2 passed.

Calibration (``twinpick bench grasp --objects ../shared/assets/ycb --trials 10``, grasps executed in
the world with the same :mod:`robot.execution` primitives): a twin body's mass is volume x 500
kg/m^3, off by 0.2x (the hammer: 0.13 kg in the twin, 0.67 true) to 2.6x (the chips can: 0.53
against 0.21), and its friction 0.8 against the world's 0.5-1.0; what the twin cannot know is
covered by a heavy trial in a plausible range -- 3x the twin's mass within [0.3, 0.9] kg, the
body's own friction -- and a 20 mm slip tolerance (the world's lift test allows 20 mm too). A
sweep over 146 executions (the 8 best reachable candidates of 21 seed-0 trials; mass x1 / 0.3 /
0.6 / 1.0 / 1.5 kg, friction 0.4 / 0.5 / own, tolerance 5-200 mm) put the old setting (x2,
friction 0.5, 10 mm) at 58 % agreement, precision 1.00, recall 0.48; 0.6 kg / own / 20 mm at
80 %, 1.00, 0.76; 1 kg and more rejected most grasps that lift. Over the dev set (seed 0, 80
trials; best valid grasp and best physics-rejected one executed per trial) the twin and the world
agree on 73 % of 112 executions (53 % of 88 before) and 65 of the 67 best valid grasps lift (the
two that do not: the power drill lying on its side, 0.9 kg true against a 0.87 kg trial); 28 of 45
rejected grasps still lifted (40 of 59 before): the trial stays pessimistic, by design.

Usage::

    validator = GraspValidator.for_twin(twin, ValidationConfig())      # builds the models once
    results = validator.validate(grasps, twin, "obj_000")              # in the order given
    best = next((r for r in results if r.valid), None)
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from grasping.grasp import Grasp
from perception.params import spec as _spec
from grasping.gripper import GripperModel
from perception.transforms import invert, pose_dict
from robot.collision import CollisionScene, RobotCollisionModel
from robot.execution import ExecutionConfig, close_gripper, follow_path
from robot.ik import ROT_WEIGHT, BatchIK

__all__ = ["ValidationConfig", "GraspResult", "GraspResults", "GraspValidator", "CollisionCheck", "BatchIK",
           "validate", "CHECKS"]

#: The checks, in the order they run; each result's ``checks`` has these keys.
CHECKS = ("collision", "reachable", "physics")


@dataclass(frozen=True)
class ValidationConfig:
    """Parameters of grasp validation (see the module notes for what each check does)."""

    collision_margin: float = field(default=0.001, metadata=_spec("m", 0.0, 0.05, "the table, bin and other bodies (and the target, for the arm's approach) are grown by this clearance"))
    lift_height: float = field(default=0.10, metadata=_spec("m", 0.0, 0.5, "straight lift after the grasp"))
    approach_step: float = field(default=0.01, metadata=_spec("m", 0.001, 0.1, "TCP spacing of the IK'd states along the approach and the lift"))
    ik_position_tolerance: float = field(default=0.005, metadata=_spec("m", 1e-5, 0.05, "largest FK position residual accepted"))
    ik_rotation_tolerance_deg: float = field(default=2.0, metadata=_spec("deg", 0.01, 20.0, "largest FK rotation residual accepted"))
    ik_iterations: int = field(default=80, metadata=_spec("", 1, 1000, "damped-least-squares iterations from a distant seed (from the previous state: a quarter)"))
    short_standoff: float = field(default=0.04, metadata=_spec("m", 0.0, 0.5, "where no IK reaches a grasp's pre-grasp, it is tried this far back along the approach instead (a tilted approach at the edge of the reach: its pre-grasp lies further out than the grasp); 0: never"))
    ik_restarts: int = field(default=4, metadata=_spec("", 0, 100, "random seeds tried for the pre-grasp after the home configuration"))
    max_joint_jump_deg: float = field(default=30.0, metadata=_spec("deg", 1.0, 360.0, "largest joint change between consecutive approach or lift states"))
    physics_trials: int = field(default=24, metadata=_spec("", 0, 1000, "physics trials at most per validation, in score order"))
    physics_stop_after: int = field(default=10, metadata=_spec("", 0, 1000, "stop the trials once this many held (0: no early stop)"))
    trial_mass_scale: float = field(default=3.0, metadata=_spec("", 0.1, 20.0, "the target's mass (and inertia) is scaled by this during the trial, then clipped to [trial_mass_min, trial_mass_max]: a twin body's density is a guess (500 kg/m^3 by default; household objects span ~200-2500)"))
    trial_mass_min: float = field(default=0.3, metadata=_spec("kg", 0.0, 20.0, "the trial's mass is at least this"))
    trial_mass_max: float = field(default=0.9, metadata=_spec("kg", 0.0, 20.0, "and at most this (0: no cap)"))
    trial_friction: float = field(default=0.0, metadata=_spec("", 0.0, 5.0, "the target's lateral friction during the trial, at most its own (0: its own; the calibrated setting: the mass carries the pessimism)"))
    shake_amplitude: float = field(default=0.01, metadata=_spec("m", 0.0, 0.1, "radius of the TCP's horizontal circles while shaking"))
    shake_angle_deg: float = field(default=8.0, metadata=_spec("deg", 0.0, 90.0, "amplitude of the TCP's twist about the approach axis while shaking"))
    shake_frequency: float = field(default=4.0, metadata=_spec("Hz", 0.1, 20.0, "shake frequency: peak acceleration amplitude x (2 pi f)^2 (0.63 g at 1 cm, 4 Hz)"))
    shake_cycles: int = field(default=1, metadata=_spec("", 0, 20, "shake periods"))
    settle_time: float = field(default=0.05, metadata=_spec("s", 0.0, 5.0, "simulated time held still after the lift and after the shake"))
    hold_tolerance: float = field(default=0.020, metadata=_spec("m", 0.001, 0.2, "largest object displacement relative to the TCP that still counts as held"))
    seed: int = field(default=0, metadata=_spec("", 0, None, "seed of the IK restarts"))

    def __post_init__(self) -> None:
        from dataclasses import fields
        for f in fields(self):
            v, lo, hi = getattr(self, f.name), f.metadata.get("lo"), f.metadata.get("hi")
            if (lo is not None and v < lo) or (hi is not None and v > hi):
                raise ValueError(f"ValidationConfig.{f.name} = {v} is outside [{lo}, {hi}]")


# --------------------------------------------------------------------------- results
@dataclass
class GraspResult:
    """The validation of one candidate.

    Attributes
    ----------
    grasp : Grasp
    checks : {"collision", "reachable", "physics"} -> bool, or None when not reached (an earlier
        check failed, physics disabled or its trial limit reached)
    reason : str, why it failed (or "" / a note when valid)
    q_pregrasp, q_grasp, q_lift : (n,) rad joint configurations when found
    approach : (k + 1, n) joint path pre-grasp -> grasp (TCP every ``approach_step``), when found
    lift_path : (j + 1, n) joint path grasp -> lift, when found
    info : dict, diagnostics (IK residuals, contacts, physics displacements)
    """

    grasp: Grasp
    checks: dict = field(default_factory=lambda: dict.fromkeys(CHECKS))
    reason: str = ""
    q_pregrasp: np.ndarray | None = None
    q_grasp: np.ndarray | None = None
    q_lift: np.ndarray | None = None
    approach: np.ndarray | None = None
    lift_path: np.ndarray | None = None
    info: dict = field(default_factory=dict)
    physics_enabled: bool = True

    @property
    def valid(self) -> bool:
        c = self.checks
        if not (c["collision"] and c["reachable"]):
            return False
        return bool(c["physics"]) if self.physics_enabled else c["physics"] is not False

    def fail(self, check: str, reason: str) -> None:
        self.checks[check] = False
        self.reason = reason

    def record(self) -> dict:
        """The sandbox's record: ``{"pose", "width", "score", "valid", "checks", "reason"}``."""
        return {"pose": pose_dict(self.grasp.T_world_tcp), "width": float(self.grasp.width),
                "score": float(self.grasp.score), "valid": self.valid, "checks": dict(self.checks),
                "reason": self.reason}

    def to_dict(self) -> dict:
        """The full record: :meth:`record` plus the grasp, the configurations and diagnostics."""
        def arr(a):
            return None if a is None else np.asarray(a, float).tolist()
        return {**self.record(), "grasp": self.grasp.to_dict(), "q_pregrasp": arr(self.q_pregrasp),
                "q_grasp": arr(self.q_grasp), "q_lift": arr(self.q_lift), "approach": arr(self.approach),
                "lift_path": arr(self.lift_path), "info": _plain(self.info)}


class GraspResults(list):
    """The list of :class:`GraspResult` (in the order of the candidates) with the validation's
    timing: ``seconds`` (wall time of the call) and ``timings_ms`` per check ("setup",
    "collision", "reachability", "physics"), plus ``physics_trials`` run."""

    def __init__(self, items=()):
        super().__init__(items)
        self.seconds = 0.0
        self.timings_ms: dict = {}
        self.physics_trials = 0

    @property
    def valid(self) -> list[GraspResult]:
        return [r for r in self if r.valid]


def _plain(x):
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    return x


# --------------------------------------------------------------------------- the validator
class CollisionCheck:
    """:meth:`GraspValidator.collision_free`: check (1) as a callable ``grasp -> bool``, keeping the
    scenes it checks against and each grasp's result (``verdicts``, by ``id(grasp)``; the results
    keep their grasps alive) for :meth:`GraspValidator.validate`. ``seconds``: the time spent in
    it, building the scenes included (validation work done while sampling)."""

    def __init__(self, validator: "GraspValidator", target: str, scenes: tuple, seconds: float = 0.0):
        self.validator, self.target, self.scenes = validator, target, scenes
        self.verdicts: dict[int, GraspResult] = {}
        self.seconds = seconds

    def __call__(self, grasp: Grasp) -> bool:
        t = time.perf_counter()
        r = GraspResult(grasp)
        self.validator._collision(r, self.scenes[0], self.scenes[2])
        self.verdicts[id(grasp)] = r
        self.seconds += time.perf_counter() - t
        return bool(r.checks["collision"])


class GraspValidator:
    """The models grasp validation needs, built once per robot and mount.

    Parameters
    ----------
    spec : robot.arm.RobotSpec; T_world_base : (4, 4) the robot's mount
    config : ValidationConfig
    gripper : GripperModel (default :meth:`GripperModel.for_robot` of ``spec.name``)
    execution : robot.execution.ExecutionConfig the physics trial closes the gripper and lifts with
        (:func:`robot.execution.close_gripper`, :func:`robot.execution.follow_path`): pass the one
        the grasp will be executed with
    """

    def __init__(self, spec, T_world_base: np.ndarray, config: ValidationConfig = ValidationConfig(),
                 gripper: GripperModel | None = None, execution: ExecutionConfig | None = None):
        t0 = time.perf_counter()
        self.spec, self.config = spec, config
        self.execution = execution or ExecutionConfig()
        self.gripper = gripper or GripperModel.for_robot(spec.name)
        self.model = RobotCollisionModel(spec, T_world_base, CollisionScene(config.collision_margin))
        self.ik = BatchIK(self.model.kinematics, spec)
        self.setup_seconds = time.perf_counter() - t0

    @classmethod
    def for_twin(cls, twin, config: ValidationConfig = ValidationConfig(),
                 execution: ExecutionConfig | None = None) -> "GraspValidator":
        return cls(twin.arm.spec, twin.arm.T_world_base, config, execution=execution)

    # ------------------------------------------------------------------ scenes
    def scenes(self, twin, target: str) -> tuple[CollisionScene, CollisionScene, dict]:
        """(environment without the target, environment with it, both grown by the margin; the
        target's exact convex FCL objects by name) from the twin's current state."""
        m = self.config.collision_margin
        env, full = twin.collision_scenes((m, m), exclude=(target,))
        full.add_mesh(target, twin.collision_mesh(target), twin.body_pose(target))
        target_objs = {target: twin.fcl_objects()[target]}
        return env, full, target_objs

    def collision_free(self, twin, target: str) -> "CollisionCheck":
        """Check (1) alone, as a sampler's ``is_collision_free``: whether a grasp's open gripper at
        the grasp and the pre-grasp, and the gripper closing to its width, stay clear of the
        target and everything else in the twin (scenes built once, from the twin's state now), so
        that a sampler in clutter returns grasps that do not meet the neighbours. Pass it on to
        :meth:`validate` (``checked=``): the scenes and the verdicts are reused, not redone."""
        t = time.perf_counter()
        scenes = self.scenes(twin, target)
        return CollisionCheck(self, target, scenes, time.perf_counter() - t)

    def hidden_by_decomposition(self, results: Sequence[GraspResult], mesh_world, target: str) -> list[GraspResult]:
        """The candidates check (1) rejected only for meeting the target's own convex parts whose
        open gripper, at the grasp and at the pre-grasp, clears the target's mesh ``mesh_world``
        (world frame, the mesh the body was made from): grasps the decomposition hides, e.g. a
        waist the convex hull of its part fills. Decomposing the body finer may free them."""
        hidden = [r for r in results if r.checks["collision"] is False and r.info.get("collision_contacts")
                  and all(body == target for _, body in r.info["collision_contacts"])]
        if not hidden:
            return []
        exact = CollisionScene()
        exact.add_mesh(target, mesh_world, np.eye(4))
        return [r for r in hidden
                if not any(self.gripper.in_collision(T, exact) for T in (r.grasp.T_world_tcp, r.grasp.pregrasp()))]

    # ------------------------------------------------------------------ the chain
    def validate(self, grasps: Sequence[Grasp], twin, target_name: str, *, physics: bool = True,
                 progress: Callable[[str], None] | None = None,
                 checked: "CollisionCheck | None" = None) -> GraspResults:
        """Run the chain on every candidate (see the module notes); results in the given order.
        ``checked``: the :meth:`collision_free` check the grasps were sampled with, from the twin
        as it still is; its scenes and check (1) verdicts are taken over.

        Raises
        ------
        KeyError naming the target when the twin has no such body.
        """
        cfg = self.config
        t0 = time.perf_counter()
        if target_name not in twin:
            raise KeyError(f"validate: the twin has no body {target_name!r}; it has {twin.names}")
        if twin.arm.spec.name != self.spec.name or not np.allclose(twin.arm.T_world_base,
                                                                    self.model.kinematics.T_world_base):
            raise ValueError(f"validate: the validator was built for {self.spec.name} at another mount than the "
                             f"twin's {twin.arm.spec.name}")
        if checked is not None and (checked.validator is not self or checked.target != target_name):
            raise ValueError(f"validate: the collision check given is for {checked.target!r} with another validator")
        physics = bool(physics) and cfg.physics_trials > 0
        prior = {} if checked is None else checked.verdicts
        results = GraspResults(prior[id(g)] if id(g) in prior else GraspResult(g) for g in grasps)
        timings = {}
        t = time.perf_counter()
        env, full, target_objs = self.scenes(twin, target_name) if checked is None else checked.scenes
        timings["setup"] = _ms(t)

        t = time.perf_counter()
        for r in results:
            r.physics_enabled = physics
            if r.checks["collision"] is None:
                self._collision(r, env, target_objs)
        timings["collision"] = _ms(t)

        t = time.perf_counter()
        self._reachability([r for r in results if r.checks["collision"]], env, full, target_name)
        timings["reachability"] = _ms(t)

        t = time.perf_counter()
        trials = 0
        if physics:
            passed = sorted((r for r in results if r.checks["reachable"]), key=lambda r: -r.grasp.score)
            held = 0
            for r in passed:
                stop = trials >= cfg.physics_trials or (cfg.physics_stop_after and held >= cfg.physics_stop_after)
                if stop:
                    why = (f"physics_trials limit ({cfg.physics_trials})" if trials >= cfg.physics_trials
                           else f"{held} held already (physics_stop_after)")
                    r.reason = f"physics trial not run: {why}"
                    continue
                trials += 1
                self._physics(r, twin, target_name)
                held += bool(r.checks["physics"])
                if progress:
                    progress(f"physics trial {trials}: {'held' if r.checks['physics'] else r.reason}")
        timings["physics"] = _ms(t)
        results.timings_ms = timings
        results.physics_trials = trials
        results.seconds = time.perf_counter() - t0
        return results

    def physics_trial(self, r: GraspResult, twin, target_name: str) -> bool:
        """Check (3) on one result of :meth:`validate` run with ``physics=False`` that passed (1) and
        (2): the trial ``validate`` would run in its turn (the twin is put back after it); the
        result counts its physics from then on (``physics_enabled``). For a caller that needs only
        the first grasps that hold, in an order of its own (the pick), rather than every trial
        up to ``physics_stop_after``. Returns whether it held."""
        if not (r.checks["collision"] and r.checks["reachable"]):
            raise ValueError(f"physics_trial: the grasp did not pass the collision and reachability checks ({r.reason})")
        if target_name not in twin:
            raise KeyError(f"physics_trial: the twin has no body {target_name!r}; it has {twin.names}")
        r.physics_enabled = True
        self._physics(r, twin, target_name)
        return bool(r.checks["physics"])

    # ------------------------------------------------------------------ 1. collision
    def _collision(self, r: GraspResult, env: CollisionScene, target_objs: dict) -> None:
        g, hand = r.grasp, self.gripper
        steps = (("at grasp", g.T_world_tcp, None, target_objs),
                 ("closing", g.T_world_tcp, hand.drive_for_opening(g.width), None),
                 ("at pre-grasp", g.pregrasp(), None, target_objs))
        for where, T, drive, bodies in steps:
            if hand.in_collision(T, env, drive=drive, bodies=bodies):
                hits = hand.contacts(T, env, drive=drive, bodies=bodies)
                r.info["collision_contacts"] = [list(h) for h in hits]
                names = ", ".join(sorted({b for _, b in hits}))
                r.fail("collision", f"gripper hits {names} {where}" if where != "closing"
                       else f"closing gripper hits {names}")
                return
        r.checks["collision"] = True

    # ------------------------------------------------------------------ 2. reachability
    def _line(self, T0: np.ndarray, T1: np.ndarray) -> np.ndarray:
        """TCP poses from ``T0`` to ``T1`` (same orientation) every ``approach_step``."""
        k = max(1, int(math.ceil(np.linalg.norm(T1[:3, 3] - T0[:3, 3]) / self.config.approach_step)))
        out = np.repeat(T0[None], k + 1, axis=0)
        out[:, :3, 3] = T0[:3, 3] + np.linspace(0, 1, k + 1)[:, None] * (T1[:3, 3] - T0[:3, 3])
        return out

    def _poses(self, r: GraspResult) -> tuple[np.ndarray, np.ndarray]:
        """TCP poses of the approach (pre-grasp -> grasp) and of the lift (grasp -> lift)."""
        g = r.grasp
        return self._line(g.pregrasp(), g.T_world_tcp), self._line(g.T_world_tcp, g.lift(self.config.lift_height))

    def _solve_pregrasps(self, T: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """IK of the TCP poses ``T`` (m, 4, 4) seeded from home, then, for those still beyond the
        tolerances, ``ik_restarts`` random seeds each, solved together: the first seed that
        reaches the pose, else the lowest residual. Returns (m, n) configurations, (m,) position
        and rotation residuals."""
        cfg, ik = self.config, self.ik
        pos_tol, rot_tol = cfg.ik_position_tolerance, math.radians(cfg.ik_rotation_tolerance_deg)
        Q, pe, re = ik.solve(T, np.repeat(self.spec.home[None], len(T), axis=0), cfg.ik_iterations)
        miss = np.flatnonzero((pe > pos_tol) | (re > rot_tol))
        k = cfg.ik_restarts
        if not (len(miss) and k):
            return Q, pe, re
        lo, hi = np.maximum(ik.lower, -np.pi), np.minimum(ik.upper, np.pi)
        seeds = rng.uniform(lo, hi, (k, len(miss), len(lo)))  # restart j of miss i: seeds[j, i]
        q2, pe2, re2 = ik.solve(np.tile(T[miss], (k, 1, 1)), seeds.reshape(-1, len(lo)), cfg.ik_iterations)
        q2, pe2, re2 = q2.reshape(k, len(miss), -1), pe2.reshape(k, -1), re2.reshape(k, -1)
        reached = (pe2 <= pos_tol) & (re2 <= rot_tol)
        pick = np.where(reached.any(axis=0), np.argmax(reached, axis=0), np.argmin(pe2 + ROT_WEIGHT * re2, axis=0))
        cols = np.arange(len(miss))
        q2, pe2, re2 = q2[pick, cols], pe2[pick, cols], re2[pick, cols]  # each miss's chosen restart
        better = reached[pick, cols] | (pe2 + ROT_WEIGHT * re2 < pe[miss] + ROT_WEIGHT * re[miss])
        sel = miss[better]
        Q[sel], pe[sel], re[sel] = q2[better], pe2[better], re2[better]
        return Q, pe, re

    def _reachability(self, results: list[GraspResult], env: CollisionScene, full: CollisionScene,
                      target: str) -> None:
        if not results:
            return
        cfg, ik = self.config, self.ik
        pos_tol, rot_tol = cfg.ik_position_tolerance, math.radians(cfg.ik_rotation_tolerance_deg)
        jump = math.radians(cfg.max_joint_jump_deg)
        rng = np.random.default_rng(cfg.seed)
        paths = [self._poses(r) for r in results]

        # pre-grasp: from home, then random restarts for the misses
        Q, pe, re = self._solve_pregrasps(np.array([a[0] for a, _ in paths]), rng)
        miss = np.flatnonzero((pe > pos_tol) | (re > rot_tol))
        if len(miss) and 0 < cfg.short_standoff < min(results[i].grasp.approach_offset for i in miss):
            # near the edge of the reach a tilted approach's pre-grasp lies further out than the grasp:
            # come in from closer (the approach line is checked for collisions as any other)
            T_short = np.array([results[i].grasp.pregrasp(cfg.short_standoff) for i in miss])
            q2, pe2, re2 = self._solve_pregrasps(T_short, rng)
            for k, i in enumerate(miss):
                if pe2[k] <= pos_tol and re2[k] <= rot_tol:
                    Q[i], pe[i], re[i] = q2[k], pe2[k], re2[k]
                    paths[i] = (self._line(T_short[k], results[i].grasp.T_world_tcp), paths[i][1])
                    results[i].info["standoff"] = cfg.short_standoff
        alive = []
        for i, r in enumerate(results):
            r.info["ik_pregrasp"] = {"position_error": float(pe[i]), "rotation_error_deg": math.degrees(re[i])}
            if pe[i] <= pos_tol and re[i] <= rot_tol:
                alive.append(i)
            else:
                r.fail("reachable", f"no IK for pre-grasp ({_off(pe[i], re[i])})")

        # approach then lift: every state seeded from the previous, all candidates together
        start = {i: Q[i] for i in alive}
        for part, what in ((0, "approach"), (1, "lift")):
            tracked, fails = ik.track([paths[i][part] for i in alive], np.array([start[i] for i in alive]),
                                      max(8, cfg.ik_iterations // 4), pos_tol, rot_tol, jump)
            still = []
            for i, path, f in zip(alive, tracked, fails):
                n_steps = len(paths[i][part]) - 1
                if f is None:
                    setattr(results[i], "approach" if part == 0 else "lift_path", path)
                    start[i] = path[-1]
                    still.append(i)
                elif f.kind == "ik":
                    results[i].fail("reachable", _ik_reason(part, f.step, n_steps, f.position_error, f.rotation_error))
                else:
                    results[i].fail("reachable", f"{what} IK jumps {math.degrees(f.jump):.0f} deg at "
                                                 f"{100 * f.step / n_steps:.0f} %")
            alive = still
        for i in alive:
            r = results[i]
            r.q_pregrasp, r.q_grasp, r.q_lift = r.approach[0], r.approach[-1], r.lift_path[-1]
            pe, re = ik.errors(np.array([r.q_grasp, r.q_lift]), np.array([r.grasp.T_world_tcp, paths[i][1][-1]]))
            r.info["ik_grasp"] = {"position_error": float(pe[0]), "rotation_error_deg": math.degrees(re[0])}
            r.info["ik_lift"] = {"position_error": float(pe[1]), "rotation_error_deg": math.degrees(re[1])}

        # collision along the approach (grasp state first, then the pre-grasp, then the rest)
        model = self.model
        model.set_gripper(self.gripper.open_drive)
        saved = model.scene
        try:
            for i in alive:
                r = results[i]
                reason = self._path_collision(r.approach, full, target, final_allowed=True, what="approach")
                if reason is None:
                    reason = self._path_collision(r.lift_path[1:], env, target, final_allowed=False, what="lift",
                                                  offset=1, total=len(r.lift_path) - 1)
                if reason is not None:
                    r.fail("reachable", reason)
                else:
                    r.checks["reachable"] = True
        finally:
            model.scene = saved

    def path_collision(self, path: np.ndarray, scene: CollisionScene, *, drive: float, what: str) -> str | None:
        """Why the joint path (k, n) with the gripper at ``drive`` meets ``scene`` (one of
        :meth:`scenes`, grown by ``collision_margin``), or None where every state is clear: the
        check of the validated approaches, for other straight moves near the table (a push)."""
        model = self.model
        saved = model.scene
        model.set_gripper(drive)
        try:
            return self._path_collision(path, scene, "", final_allowed=False, what=what)
        finally:
            model.scene = saved
            model.set_gripper(self.gripper.open_drive)

    def _path_collision(self, path: np.ndarray, scene: CollisionScene, target: str, *, final_allowed: bool,
                        what: str, offset: int = 0, total: int | None = None) -> str | None:
        """The reason the first invalid state of ``path`` (k, n) fails, or None when all are valid."""
        model = self.model
        model.scene = scene
        k = len(path)
        total = k - 1 if total is None else total
        order = [k - 1, 0] + [j for j in _bisection(k) if j not in (0, k - 1)] if k > 1 else [0]
        for j in order:
            last = final_allowed and j == k - 1
            if last:
                for f in self.gripper.finger_links:
                    model.allow(f, target)
            try:
                ok = model.is_valid(path[j])
                pairs = [] if ok else model.collisions(path[j])
            finally:
                if last:
                    for f in self.gripper.finger_links:
                        model.disallow(f, target)
            if not ok:
                where = f"{100 * (j + offset) / max(total, 1):.0f} %"
                if not pairs:
                    return f"{what} leaves the joint limits at {where}"
                bodies = sorted({b for p in pairs for b in p if b in scene})
                if bodies:
                    return f"{what} collides with {', '.join(bodies)} at {where}"
                return f"{what} self-collision ({'/'.join(pairs[0])}) at {where}"
        return None

    # ------------------------------------------------------------------ 3. physics
    def trial_mass(self, mass: float) -> float:
        """The target's mass (kg) during the trial, from the twin body's ``mass`` (kg)."""
        cfg = self.config
        m = max(cfg.trial_mass_scale * mass, cfg.trial_mass_min)
        return min(m, cfg.trial_mass_max) if cfg.trial_mass_max > 0 else m

    def _physics(self, r: GraspResult, twin, target: str) -> None:
        cfg = self.config
        body = twin.body_id(target)
        fingers = [twin.arm.link_index[f] for f in self.gripper.finger_links]
        shake = self._shake_configurations(r, twin.config.world.time_step)
        dyn = twin.client.getDynamicsInfo(body, -1)
        mass, friction, inertia = dyn[0], dyn[1], dyn[2]
        scale = self.trial_mass(mass) / mass
        trial_friction = min(friction, cfg.trial_friction) if cfg.trial_friction > 0 else friction
        twin.client.changeDynamics(body, -1, mass=mass * scale, lateralFriction=trial_friction,
                                   localInertiaDiagonal=[v * scale for v in inertia])
        info: dict = {"mass": mass * scale, "friction": trial_friction}
        try:
            self._trial(r, twin, target, body, fingers, shake, info)
        finally:
            twin.client.changeDynamics(body, -1, mass=mass, lateralFriction=friction, localInertiaDiagonal=inertia)

    def _trial(self, r: GraspResult, twin, target: str, body: int, fingers: list[int], shake: np.ndarray,
               info: dict) -> None:
        cfg, ex, arm = self.config, self.execution, twin.arm
        g = arm.spec.gripper
        settle = max(1, int(round(cfg.settle_time / twin.config.world.time_step)))
        with twin.saved():
            # the other bodies aside: the trial tests the grip (the collision checks covered the
            # neighbours), and registered meshes of touching objects can overlap by millimetres,
            # which would wedge the target in the twin and fail grasps that lift in the world
            for k, other in enumerate(n for n in twin.names if n != target):
                twin.client.resetBasePositionAndOrientation(twin.body_id(other), [10.0 + 2.0 * k, 10.0, 1.0],
                                                            [0.0, 0.0, 0.0, 1.0])
            arm.reset(r.q_grasp, g.open)
            arm.command(r.q_grasp)
            arm.command_gripper(g.open, ex.gripper_force or g.force)
            z0 = twin.body_pose(target)[2, 3]
            closed = close_gripper(twin, ex)
            info["fraction_closed"] = closed.fraction_closed
            touching = self._touching(twin, body, fingers)
            if not (closed.holding and closed.holding_body == body and all(touching)):
                missing = [f for f, t in zip(self.gripper.finger_links, touching) if not t]
                r.info["physics"] = {**info, "touching": touching}
                r.fail("physics", "nothing gripped after closing" if not any(touching)
                       else f"not gripped after closing (no contact on {', '.join(missing)})" if missing
                       else f"not gripped after closing (the gripper closed to {closed.fraction_closed:.0%})")
                return
            T0 = self._tcp_object(twin, target)
            follow_path(twin, r.lift_path, ex, ignore_bodies=(body,))
            twin.step(settle)
            info["lift_slip"] = _slip(T0, self._tcp_object(twin, target))
            info["lift_rise"] = float(twin.body_pose(target)[2, 3] - z0)
            verdict = self._held(twin, body, fingers, info["lift_slip"])
            if verdict:
                r.info["physics"] = info
                r.fail("physics", f"{verdict} during lift")
                return
            for q in shake:
                arm.command(q)
                twin.step(1)
            arm.command(r.q_lift)
            twin.step(settle)
            info["shake_slip"] = _slip(T0, self._tcp_object(twin, target))
            verdict = self._held(twin, body, fingers, info["shake_slip"])
        r.info["physics"] = info
        if verdict:
            r.fail("physics", f"{verdict} during shake")
        else:
            r.checks["physics"] = True

    def _shake_configurations(self, r: GraspResult, dt: float) -> np.ndarray:
        """(k, n) joint targets, one per physics step, of the shake around ``q_lift``: the TCP
        circles horizontally (radius ``shake_amplitude``, from the lift pose and back) while
        twisting about the approach by ``shake_angle_deg`` sin(wt), ``shake_cycles`` periods at
        ``shake_frequency`` -- small motions, so mapped through the Jacobian's pseudo-inverse."""
        cfg = self.config
        if cfg.shake_cycles == 0 or (cfg.shake_amplitude == 0 and cfg.shake_angle_deg == 0):
            return np.zeros((0, len(r.q_lift)))
        J = self.ik.jacobian(r.q_lift[None])[0]
        axis = self.ik.tcp(r.q_lift[None])[0, :3, 2]
        w = 2 * math.pi * cfg.shake_frequency
        t = np.arange(1, int(round(cfg.shake_cycles / cfg.shake_frequency / dt)) + 1) * dt
        a = cfg.shake_amplitude
        twist = math.radians(cfg.shake_angle_deg) * np.sin(w * t)
        X = np.zeros((len(t), 6))
        X[:, 0], X[:, 1] = a * np.sin(w * t), a * (1 - np.cos(w * t))
        X[:, 3:] = twist[:, None] * axis
        dq = X @ np.linalg.pinv(J).T
        return np.clip(r.q_lift + dq, self.ik.lower, self.ik.upper)

    @staticmethod
    def _touching(twin, body: int, fingers: list[int]) -> list[bool]:
        arm = twin.arm
        return [bool(twin.client.getContactPoints(bodyA=arm.body, bodyB=body, linkIndexA=f)) for f in fingers]

    def _tcp_object(self, twin, target: str) -> np.ndarray:
        arm = twin.arm
        T_tcp = arm.link_pose(arm.ee_index) @ arm.T_ee_tcp
        return invert(T_tcp) @ twin.body_pose(target)

    def _held(self, twin, body: int, fingers: list[int], slip: float) -> str:
        """"" when held, else what went wrong."""
        touching = self._touching(twin, body, fingers)
        if not any(touching):
            return "dropped"
        if slip > self.config.hold_tolerance:
            return f"slipped {slip * 1000:.0f} mm"
        if not all(touching):
            return "lost contact with a finger"
        return ""


def validate(grasps: Sequence[Grasp], twin, target_name: str, config: ValidationConfig = ValidationConfig(), *,
             physics: bool = True, validator: GraspValidator | None = None,
             progress: Callable[[str], None] | None = None,
             execution: ExecutionConfig | None = None) -> GraspResults:
    """Validate ``grasps`` of the twin body ``target_name`` (see the module notes).

    ``validator`` reuses models built before (building them takes ~0.5 s: robot collision
    meshes, exclusions, the gripper); without it one is built for the twin's robot, ``config``
    and ``execution`` (default :class:`robot.execution.ExecutionConfig`).
    Returns the results in the order of ``grasps``, with ``seconds`` and ``timings_ms``.
    """
    if validator is None:
        validator = GraspValidator.for_twin(twin, config, execution)
    elif validator.config != config:
        raise ValueError("validate: the validator was built with another ValidationConfig")
    return validator.validate(grasps, twin, target_name, physics=physics, progress=progress)


# --------------------------------------------------------------------------- helpers
def _off(pe: float, re: float) -> str:
    if not np.isfinite(pe):
        return "no solution"
    parts = [f"{pe * 1000:.0f} mm"]
    if math.degrees(re) >= 0.5:
        parts.append(f"{math.degrees(re):.1f} deg")
    return ", ".join(parts) + " off"


def _ik_reason(part: int, step: int, n_steps: int, pe: float, re: float) -> str:
    if part == 0:
        if step == n_steps:
            return f"no IK for grasp ({_off(pe, re)})"
        return f"no IK on the approach at {100 * step / n_steps:.0f} % ({_off(pe, re)})"
    if step == n_steps:
        return f"no IK for lift ({_off(pe, re)})"
    return f"no IK on the lift at {100 * step / n_steps:.0f} % ({_off(pe, re)})"


def _bisection(k: int) -> list[int]:
    """0..k-1 in coarse-to-fine order (midpoints first)."""
    out, seen, queue = [], set(), [(0, k - 1)]
    while queue:
        a, b = queue.pop(0)
        if b - a < 2:
            continue
        c = (a + b) // 2
        if c not in seen:
            seen.add(c)
            out.append(c)
        queue += [(a, c), (c, b)]
    return out + [j for j in range(k) if j not in seen]


def _slip(T0: np.ndarray, T1: np.ndarray) -> float:
    """Displacement (m) of the object's frame origin relative to the TCP between two readings."""
    return float(np.linalg.norm(T1[:3, 3] - T0[:3, 3]))


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1000.0
