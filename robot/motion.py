"""Motion planning against the FCL collision model: the glue between
:class:`robot.collision.RobotCollisionModel` and the pure planner of :mod:`robot.planning`.

Two resolutions, two scenes
---------------------------
The planner checks states against the model as it stands — its scene grown by
``planning.collision_margin`` (``CollisionScene(margin=...)``), the gripper drive and any attached
object — and edges at the *planning* resolution: at most ``max_joint_step_deg`` per joint and
``max_ee_step_m`` of TCP motion between checked states, both coarser where the scene is grown by
more than ``max_ee_step_m`` (the carry margin), by the margin over the step
(:func:`margin_coarsening`, at most 4x), so that the clearance kept between checked states is the
same fraction of the margin. Every output trajectory is then re-checked
at the *dense* resolution (``recheck_joint_step_deg``, ``recheck_ee_step_m``) against the **exact**
scene (margin 0, passed as ``check_scene``), and one failing that re-check is never returned.

Why planning with the margin makes the exact re-check pass: between two checked states a robot
point moves along a short, nearly straight chord. If both ends keep the clearance ``m`` to an
obstacle, a chord of length ``d`` keeps at least ``sqrt(m^2 - d^2 / 4)`` (the worst case is an
obstacle vertex; to a face the clearance never drops below ``m``): it cannot reach the exact
surface while ``d <= 2 m``. With 5 mm of TCP motion per step and a 5 mm margin, points near the
TCP move about 5 mm per step, half of the 10 mm that would be needed. What is left to the re-check:
points far from the TCP that a wrist rotation swings further, the margin's approximation at sharp
mesh edges (vertices pushed along vertex normals), and self-collision and the attached object
against the arm, which have no margin. (Measured on 300 pick-and-place queries, the exact re-check
never failed; re-checking against the margin scene instead failed 5 % of first attempts on
queries reaching into the bin.) When the re-check fails, :func:`plan_motion` smooths the
planner's path again with edges checked twice as finely (re-planning only if that path is itself
invalid at the finer resolution, within what is left of the timeout), up to ``DENSE_ATTEMPTS``
times in all, and otherwise fails with the re-check's reason.

Stages: :func:`robot.planning.rrt_connect` -> :func:`~robot.planning.shortcut` ->
:func:`~robot.planning.time_parameterize` (corner blends checked at the planning resolution) ->
:func:`dense_check`. This is :func:`robot.planning.plan` with the dense, exact re-check in place of
its re-check at the planning resolution, which cost about a third of the time of an easy query
(measured: 35 of ~100 ms) and finds nothing the dense one does not.

Usage::

    scene = CollisionScene.from_static_scene(world.scene, margin=cfg.planning.collision_margin)
    exact = CollisionScene.from_static_scene(world.scene)  # the same bodies, margin 0
    model = RobotCollisionModel(spec, world.arm.T_world_base, scene)
    result, traj = plan_motion(model, q_start, q_goal, cfg.planning, rng=rng, vel_limits=spec.max_velocity,
                               acc_limits=spec.max_acceleration, check_scene=exact)
    if traj is None:
        print(result.reason)
"""
from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import replace
from typing import Iterator

import numpy as np

from robot.collision import CollisionScene, RobotCollisionModel
from robot.planning import (PlanningProblem, PlanResult, Trajectory, check_trajectory, edge_valid, rrt_connect,
                            shortcut, time_parameterize)

#: Smoothing attempts of :func:`plan_motion` (each with edges checked 2x finer than the last)
#: before a trajectory failing the dense re-check becomes a failure.
DENSE_ATTEMPTS = 3


def finite_limits(model: RobotCollisionModel) -> tuple[np.ndarray, np.ndarray]:
    """The model's joint limits (rad), continuous joints (±inf) sampled in [-pi, pi]."""
    lo, hi = model.lower.astype(float), model.upper.astype(float)
    return np.where(np.isfinite(lo), lo, -np.pi), np.where(np.isfinite(hi), hi, np.pi)


#: Largest factor by which a wide margin coarsens the planning resolution (:func:`margin_coarsening`).
MAX_COARSENING = 4.0


def margin_coarsening(planning_config, margin: float) -> float:
    """How much coarser than ``max_joint_step_deg`` / ``max_ee_step_m`` the planning resolution
    may be in a scene grown by ``margin`` (m): ``margin / max_ee_step_m``, between 1 and
    :data:`MAX_COARSENING`.

    Between two checked states a point moving a chord of length ``d`` keeps at least
    ``sqrt(m^2 - d^2 / 4)`` of the clearance ``m`` both ends keep (module notes). At the default
    (5 mm steps, a 5 mm margin) that is 87 % of the margin; a TCP step equal to the margin keeps
    the same fraction at any margin. The carry margin (4 cm) thus plans at 2 cm TCP steps and 4 deg
    joint steps: points 15 cm further out than the TCP (a carried object's far end) move about
    3 cm per step and keep 3.7 of the 4 cm. The dense, exact re-check is unchanged."""
    return float(np.clip(margin / planning_config.max_ee_step_m, 1.0, MAX_COARSENING))


def _steps(planning_config, dense: bool, refine: int, margin: float = 0.0) -> tuple[float, float]:
    """(joint step rad, TCP step m) of a resolution; the planning one coarsened for ``margin``
    (m, :func:`margin_coarsening`)."""
    if not (isinstance(refine, (int, np.integer)) and refine >= 1):
        raise ValueError(f"refine must be an integer >= 1, got {refine!r}")
    c = planning_config
    joint_deg = c.recheck_joint_step_deg if dense else c.max_joint_step_deg
    ee_step = c.recheck_ee_step_m if dense else c.max_ee_step_m
    coarse = 1.0 if dense else margin_coarsening(c, margin)
    return float(np.deg2rad(joint_deg)) * coarse / refine, ee_step * coarse / refine


def problem_for(model: RobotCollisionModel, planning_config, *, dense: bool = False,
                refine: int = 1) -> PlanningProblem:
    """The planning problem of a collision model: its limits, its validity checker and an edge
    resolution.

    Parameters
    ----------
    model : RobotCollisionModel
        ``is_valid`` checks against whatever scene (and attachment) the model holds at query time.
    planning_config : PlanningConfig
    dense : bool
        False: the planning resolution (``max_joint_step_deg`` per joint, ``max_ee_step_m`` of TCP
        motion per checked step; both coarser in a scene grown by more than ``max_ee_step_m``, see
        :func:`margin_coarsening`); True: the re-check resolution (``recheck_joint_step_deg``,
        ``recheck_ee_step_m``).
    refine : int >= 1
        Divide both step sizes by this factor.

    Returns
    -------
    PlanningProblem
        Limits (n,) rad, ``is_valid = model.is_valid``, ``max_step`` rad, ``edge_extra(a, b) =
        model.tcp_step_count(a, b, ee_step)``.
    """
    joint_step, ee_step = _steps(planning_config, dense, refine, model.scene.margin)
    lower, upper = finite_limits(model)

    def edge_extra(a: np.ndarray, b: np.ndarray) -> int:
        return model.tcp_step_count(a, b, ee_step)

    return PlanningProblem(lower, upper, model.is_valid, joint_step, edge_extra)


@contextmanager
def using_scene(model: RobotCollisionModel, scene: CollisionScene) -> Iterator[RobotCollisionModel]:
    """Let ``model`` check against ``scene`` inside the block, then put its own scene back."""
    saved = model.scene
    model.scene = scene
    try:
        yield model
    finally:
        model.scene = saved


def dense_states(model: RobotCollisionModel, positions: np.ndarray, joint_step: float,
                 ee_step: float) -> tuple[np.ndarray, np.ndarray]:
    """Every state along the polyline ``positions`` (k, n) at a resolution, batched.

    The same states as :func:`robot.planning.interpolate` with ``max_step = joint_step`` (rad) and
    ``edge_extra = model.tcp_step_count(., ., ee_step)`` (m) on each edge — that edge's
    ``max(ceil(max_i |dq_i| / joint_step), tcp steps, 1)`` steps — with the TCP path lengths of
    all edges from one batched forward-kinematics call instead of one call per edge.

    Returns
    -------
    states : (S, n) float, ``positions[0]`` first, each edge's end state included
    owner : (S,) int, the edge (0 .. k-2) each state lies on (0 for the first state)
    """
    q = np.asarray(positions, float)
    if len(q) < 2:
        return q.copy(), np.zeros(len(q), dtype=np.intp)
    a, b = q[:-1], q[1:]
    span = np.abs(b - a).max(1)
    steps = np.ceil(span / joint_step).astype(np.intp)
    tcp = model.tcp_step_counts(a, b, ee_step)
    steps = np.maximum(np.maximum(steps, tcp), 1)
    owner = np.repeat(np.arange(len(a)), steps)
    first = np.repeat(np.cumsum(steps) - steps, steps)
    frac = (np.arange(len(owner)) - first + 1) / steps[owner]
    states = a[owner] + frac[:, None] * (b - a)[owner]
    ends = frac == 1.0
    states[ends] = b[owner[ends]]
    return np.vstack([q[:1], states]), np.concatenate([[0], owner])


def _coarse_to_fine(k: int) -> np.ndarray:
    """0 .. k-1 ordered by the largest power of two dividing each index (0 first): a sparse sweep
    first, then ever finer, so a collision anywhere is found after few checks."""
    i = np.arange(k)
    low = np.where(i == 0, np.iinfo(np.int64).max, i & -i)
    return np.argsort(-low, kind="stable")


def dense_check(model: RobotCollisionModel, traj: Trajectory, planning_config, check_scene: CollisionScene,
                vel_limits: np.ndarray, acc_limits: np.ndarray) -> list[str]:
    """:func:`robot.planning.check_trajectory` at the dense resolution against ``check_scene``
    (normally the exact scene); returns the problems found ([] = ok).

    Shapes, times, rest and the velocity and acceleration limits (rad/s, rad/s^2) are checked by
    ``check_trajectory``; the states between the samples are those of :func:`dense_states`,
    checked coarse to fine. A collision is reported with the colliding pairs.
    """
    if model.attached is not None and model.attached in check_scene:
        raise ValueError(f"the check scene holds {model.attached!r}, which the model carries: "
                         "remove it from the check scene while it is attached")
    lower, upper = finite_limits(model)
    samples_only = PlanningProblem(lower, upper, lambda q: True, max_step=np.inf)
    issues = check_trajectory(traj, samples_only, vel_limits, acc_limits)
    if any(s.startswith("inconsistent shapes") or s.startswith("non-finite") for s in issues):
        return issues
    states, owner = dense_states(model, traj.positions, *_steps(planning_config, True, 1))
    t = traj.times
    with using_scene(model, check_scene):
        for i in _coarse_to_fine(len(states)):
            if not model.is_valid(states[i]):
                e = int(owner[i])
                pairs = model.collisions(states[i]) if model.within_limits(states[i]) else "outside the joint limits"
                where = f"at t={t[0]:.3f} s" if i == 0 else f"between t={t[e]:.3f} s and t={t[e + 1]:.3f} s"
                issues.append(f"invalid state (collision or outside limits) {where}: {pairs}")
                break
    return issues


def plan_motion(model: RobotCollisionModel, start: np.ndarray, goal: np.ndarray, planning_config, *,
                rng: np.random.Generator, vel_limits: np.ndarray, acc_limits: np.ndarray,
                check_scene: CollisionScene | None = None,
                timings: dict[str, float] | None = None) -> tuple[PlanResult, Trajectory | None]:
    """Plan a collision-free, time-parameterised motion from ``start`` to ``goal``.

    RRT-Connect with the config's ``timeout_s`` and ``range_rad``, shortcutting
    (``smooth_iterations``, ``smooth_time_s``), TOPPRA within ``velocity_scale`` /
    ``acceleration_scale`` of the limits sampled every ``dt``, and the dense re-check against
    ``check_scene`` (see the module notes for the resolutions, the margin and the retries).

    Parameters
    ----------
    model : RobotCollisionModel
        Holding the planning scene (with margin), the gripper drive and any attached object.
    start, goal : (n,) float, rad
    planning_config : PlanningConfig
    rng : np.random.Generator
    vel_limits, acc_limits : (n,) float, the robot's limits (rad/s, rad/s^2) before scaling
    check_scene : CollisionScene, optional
        The scene of the dense re-check: the planning scene's bodies with margin 0 (building
        BVHs costs tens of ms per object, so keep one beside the planning scene). Default: the
        model's own scene, which is stricter (the margin must hold between checked states too).
    timings : dict, optional
        Filled with the seconds spent per stage, summed over attempts: "search" (RRT-Connect),
        "smooth" (shortcutting), "time_parameterize", "recheck".

    Returns
    -------
    (PlanResult, Trajectory or None)
        ``result.path`` is the smoothed geometric path (k, n); on failure the trajectory is None
        and ``result.reason`` says why (invalid start or goal, timeout, failed re-check).
        ``planning_time_s`` covers every stage and attempt, ``n_checks`` the planning checks.
    """
    t0 = time.perf_counter()
    c = planning_config
    vel = np.asarray(vel_limits, float) * c.velocity_scale
    acc = np.asarray(acc_limits, float) * c.acceleration_scale
    check_scene = model.scene if check_scene is None else check_scene
    count = [0]

    def counting(q: np.ndarray) -> bool:
        count[0] += 1
        return model.is_valid(q)

    def problem(refine: int) -> PlanningProblem:
        return replace(problem_for(model, c, refine=refine), is_valid=counting)

    def elapsed() -> float:
        return time.perf_counter() - t0

    spent = {} if timings is None else timings
    spent.clear()
    spent.update(dict.fromkeys(("search", "smooth", "time_parameterize", "recheck"), 0.0))
    mark = [t0]

    def lap(stage: str) -> None:
        now = time.perf_counter()
        spent[stage] += now - mark[0]
        mark[0] = now

    prob = problem(1)
    res = rrt_connect(start, goal, prob, rng=rng, timeout_s=c.timeout_s, range_rad=c.range_rad)
    lap("search")
    if not res.success:
        return replace(res, planning_time_s=elapsed(), n_checks=count[0]), None
    raw, reason = res.path, ""
    for attempt in range(DENSE_ATTEMPTS):
        fine = problem(2**attempt) if attempt else prob
        if attempt:  # the planner's path at the finer resolution, else a new one
            if not all(edge_valid(a, b, fine) for a, b in zip(raw[:-1], raw[1:])):
                res = rrt_connect(start, goal, fine, rng=rng, timeout_s=max(c.timeout_s - elapsed(), 0.0),
                                  range_rad=c.range_rad)
                if not res.success:
                    reason += f"; re-planning with {2**attempt}x finer edge checks: {res.reason}"
                    break
                raw = res.path
            lap("search")
        path = shortcut(raw, fine, rng=rng, iterations=c.smooth_iterations,
                        time_budget_s=min(c.smooth_time_s, max(c.timeout_s - elapsed(), 0.0)))
        lap("smooth")
        traj = time_parameterize(path, vel, acc, dt=c.dt, problem=fine)
        lap("time_parameterize")
        issues = dense_check(model, traj, c, check_scene, vel, acc)
        lap("recheck")
        if not issues:
            return PlanResult(True, path, "", elapsed(), res.n_nodes, count[0]), traj
        reason = (reason + "; " if reason else "") + f"attempt {attempt + 1}: " + "; ".join(issues[:2])
    return PlanResult(False, None, "dense re-check failed: " + reason, elapsed(), res.n_nodes, count[0]), None
