"""``twinpick bench planning``: our RRT-Connect against OMPL's on pick-and-place queries.

Scenes: the configured table and bin (:func:`robot.scene.build_static_scene`) with 2-4 objects
placed at random, collision-free, settled poses on the table (:meth:`robot.world.World.place_objects`),
each in the collision scenes with its true mesh. Query endpoints are IK solutions
(:meth:`robot.arm.Arm.ik`, seeded from home) of top-down TCP poses: *pre-grasp* 10-15 cm above an
object's top, *lift* 15-25 cm above where the object was grasped, *over the bin* 8-15 cm above its
rim (above the carried object's bottom when carrying), and *home*. Queries mix home -> pre-grasp,
pre-grasp -> over the bin, over the bin -> pre-grasp and lift -> over the bin; in
``CARRY_FRACTION`` of the lift queries the object is attached to the TCP (its true mesh, at the
grasp) and so part of every check. A query is kept only when both endpoints are valid in the
planner's collision model (scene grown by ``planning.collision_margin``).

Planners, on the same queries, interleaved (which goes first alternates), timed with
``time.perf_counter``:

- ``ours``: :func:`robot.motion.plan_motion` — RRT-Connect, shortcutting, TOPPRA and the
  dense re-check; the time is that whole call, up to a verified trajectory.
- ``ompl``: OMPL's ``RRTConnect`` (``setRange(range_rad)``) through ``SimpleSetup``, then
  ``simplifySolution(smooth_time_s)``; the time is ``solve`` plus ``simplifySolution``, up to a
  geometric path (no time parameterisation, no re-check). Same validity checker
  (``model.is_valid``), same timeout. Same edge resolution: OMPL's own motion validator
  interpolates by the L2 distance at a fraction of the space's extent and knows nothing of the
  TCP, so OMPL gets a ``MotionValidator`` that checks exactly our edge states (1 degree per joint
  and 5 mm of TCP motion per step, the end state included, middle first, as ours).
  ``details.ompl_native`` is OMPL with its own ``DiscreteMotionValidator`` at the resolution
  fraction giving 1 degree (L2, so <= 1 degree per joint) and no TCP criterion.

Every output is then re-checked the same way, untimed: each state along the output (ours: the
trajectory's samples; OMPL: the simplified path's edges) at 0.25 degree per joint and 1 mm of TCP
motion against the *exact* scene (no margin); ``collisions_on_recheck`` counts outputs with an
invalid state. ``success_rate`` is the fraction of queries with an output within the timeout;
``median_ms`` and ``p95_ms`` are over all queries (a failure counts with the time it took);
``mean_path_length_rad`` (joint-space L2) over the successes.

``details`` adds per-kind figures, ``direct_edge_fraction`` (queries whose straight joint-space
edge is valid: our planner tries it first, OMPL's does not), ``needs_search`` (the figures on the
other queries), ``ours_stage_median_ms`` and ``ours_search_and_smooth`` (ours timed up to the
smoothed geometric path, as OMPL is), ``ompl_native`` and the failures with their reasons.
"""
from __future__ import annotations

import os
import platform
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from app.record import write_json_atomic
from robot.arm import top_down
from robot.collision import CollisionScene, RobotCollisionModel
from robot.motion import dense_check, plan_motion, problem_for, using_scene
from robot.objects import ObjectModel, builtin_object_set
from robot.planning import PlanningProblem, bisection_order, edge_valid, interpolate, path_length
from robot.world import World

QUERIES_PER_SCENE = 10
OBJECTS_PER_SCENE = (2, 4)  # inclusive range
KINDS = ("home->pregrasp", "pregrasp->bin", "bin->pregrasp", "lift->bin")
CARRY_FRACTION = 0.5  # of lift->bin queries carry the object
PREGRASP_HEIGHT = (0.10, 0.15)  # m above the object's top
LIFT_HEIGHT = (0.15, 0.25)  # m above the grasp
BIN_CLEARANCE = (0.08, 0.15)  # m above the rim (of the carried object's bottom, when carrying)
BIN_INSET = 0.04  # m, TCP kept this far inside the bin's inner walls (x, y)
GRASP_DEPTH = 0.03  # m, TCP below the object's top at the grasp (at most half its height)
ENDPOINT_TRIES = 40  # IK samples per endpoint
METRICS = ("success_rate", "median_ms", "p95_ms", "mean_path_length_rad", "collisions_on_recheck")


@dataclass
class Query:
    """One planning query: joint endpoints (n,) rad, and the object carried (attached to the TCP
    at ``T_tcp_object`` (4, 4)), if any."""

    scene: int
    kind: str
    start: np.ndarray
    goal: np.ndarray
    carried: str | None = None
    T_tcp_object: np.ndarray | None = None


@dataclass
class Outcome:
    """What one planner gave for one query."""

    success: bool
    ms: float
    path: np.ndarray | None
    reason: str
    collides: bool = False  # the output failed the dense exact re-check
    stages_ms: dict | None = None  # ours: time per stage (robot.motion.plan_motion's timings)


def default_models(out: Path) -> list[ObjectModel]:
    """The built-in shapes written into ``out/assets`` (``--objects DIR`` chooses another set)."""
    return builtin_object_set(Path(out) / "assets")


# --------------------------------------------------------------------------- scenes and queries
class _SceneSampler:
    """Endpoint poses and IK solutions in one placed scene."""

    def __init__(self, world: World, objects: dict[str, tuple], rng: np.random.Generator):
        self.world, self.objects, self.rng = world, objects, rng
        self.home = world.arm.spec.home.astype(float)

    def ik(self, T: np.ndarray) -> np.ndarray | None:
        """Joint values (n,) putting the TCP at ``T`` (4, 4), IK seeded from home, or None."""
        q, _, _ = self.world.arm.ik(T, q_seed=self.home, rng=self.rng)
        return q

    def _object_box(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        mesh, T = self.objects[name]
        v = mesh.vertices @ T[:3, :3].T + T[:3, 3]
        return v.min(0), v.max(0)

    def pregrasp(self, name: str) -> np.ndarray:
        lo, hi = self._object_box(name)
        c = (lo + hi) / 2
        z = hi[2] + self.rng.uniform(*PREGRASP_HEIGHT)
        return top_down([c[0], c[1], z], self.rng.uniform(-np.pi / 2, np.pi / 2))

    def grasp_and_lift(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(grasp, lift) TCP poses (4, 4) of a top-down grasp of the object."""
        lo, hi = self._object_box(name)
        c = (lo + hi) / 2
        z = hi[2] - min(GRASP_DEPTH, (hi[2] - lo[2]) / 2)
        yaw = self.rng.uniform(-np.pi / 2, np.pi / 2)
        return top_down([c[0], c[1], z], yaw), top_down([c[0], c[1], z + self.rng.uniform(*LIFT_HEIGHT)], yaw)

    def over_bin(self, hang: float = 0.0) -> np.ndarray:
        """Above the bin's rim; ``hang`` (m): how far a carried object reaches below the TCP."""
        s = self.world.scene
        half = s.bin_inner_extents[:2] / 2 - BIN_INSET
        local = np.array([self.rng.uniform(-half[0], half[0]), self.rng.uniform(-half[1], half[1]),
                          s.bin_inner_extents[2] + hang + self.rng.uniform(*BIN_CLEARANCE), 1.0])
        p = (s.T_world_bin @ local)[:3]
        return top_down(p, self.rng.uniform(-np.pi, np.pi))


def _endpoint(make: Callable[[], np.ndarray], sampler: _SceneSampler, model: RobotCollisionModel) -> np.ndarray | None:
    """IK of a freshly drawn pose from ``make`` that is valid in the planning model, or None."""
    for _ in range(ENDPOINT_TRIES):
        q = sampler.ik(make())
        if q is not None and model.is_valid(q):
            return q
    return None


def _draw_query(kind: str, scene_index: int, sampler: _SceneSampler, model: RobotCollisionModel,
                rng: np.random.Generator) -> Query | None:
    name = list(sampler.objects)[int(rng.integers(len(sampler.objects)))]
    if kind == "lift->bin":
        carry = rng.random() < CARRY_FRACTION
        grasp, lift = sampler.grasp_and_lift(name)
        mesh, T_obj = sampler.objects[name]
        T_tcp_object = np.linalg.inv(grasp) @ T_obj
        hang = 0.0
        if carry:
            hang = grasp[2, 3] - (mesh.vertices @ T_obj[:3, :3].T + T_obj[:3, 3])[:, 2].min()
            model.attach(name, mesh, T_tcp_object)
        try:
            q_lift = sampler.ik(lift)
            if q_lift is None or not model.is_valid(q_lift):
                return None
            goal = _endpoint(lambda: sampler.over_bin(hang), sampler, model)
        finally:
            model.detach()
        if goal is None:
            return None
        return Query(scene_index, kind, q_lift, goal, name if carry else None, T_tcp_object if carry else None)
    home = sampler.home
    pre = _endpoint(lambda: sampler.pregrasp(name), sampler, model)
    if pre is None:
        return None
    if kind == "home->pregrasp":
        return Query(scene_index, kind, home, pre) if model.is_valid(home) else None
    over = _endpoint(sampler.over_bin, sampler, model)
    if over is None:
        return None
    return Query(scene_index, kind, pre, over) if kind == "pregrasp->bin" else Query(scene_index, kind, over, pre)


def build_scenes(config, models: list[ObjectModel], model: RobotCollisionModel, *, queries: int, seed: int,
                 progress: Callable[[str], None] = lambda m: None) -> tuple[list[dict], list[Query]]:
    """Place objects and draw ``queries`` feasible queries, ``QUERIES_PER_SCENE`` per scene.

    Returns
    -------
    scenes : [{"objects": {name: (true mesh (object frame), T_world_object (4, 4))},
               "static": robot.scene.StaticScene}]
    queries : [Query], ``Query.scene`` indexing ``scenes``
    """
    margin = config.planning.collision_margin
    scenes, out = [], []
    k = 0
    while len(out) < queries:
        rng = np.random.default_rng([seed, k])
        n_obj = int(rng.integers(OBJECTS_PER_SCENE[0], OBJECTS_PER_SCENE[1] + 1))
        with World(config) as world:
            names = world.place_objects(models, n_obj, rng)
            objects = {n: (world.objects[n].model.true_mesh(), world.object_pose(n)) for n in names}
            planning = CollisionScene.from_static_scene(world.scene, margin=margin)
            for n, (mesh, T) in objects.items():
                planning.add_mesh(n, mesh, T)
            sampler = _SceneSampler(world, objects, rng)
            want = min(QUERIES_PER_SCENE, queries - len(out))
            drawn, tries = [], 0
            with using_scene(model, planning):
                while len(drawn) < want and tries < 5 * want:
                    tries += 1  # the kinds take turns; a kind that fails is drawn again
                    kind = KINDS[(len(out) + len(drawn)) % len(KINDS)]
                    q = _draw_query(kind, len(scenes), sampler, model, rng)
                    if q is not None:
                        drawn.append(q)
            scenes.append({"objects": objects, "static": world.scene})
        out += drawn
        progress(f"scene {k + 1}: {', '.join(names)}; {len(drawn)} queries ({len(out)}/{queries})")
        k += 1
    return scenes, out


# --------------------------------------------------------------------------- OMPL
def _ompl_setup(problem: PlanningProblem, planning_config, *, native: bool):
    """SimpleSetup with RRTConnect over the problem's joint space; (setup, objects to keep alive)."""
    import ompl.base as ob
    import ompl.geometric as og

    n = problem.dim
    space = ob.RealVectorStateSpace(n)
    bounds = ob.RealVectorBounds(n)
    for i in range(n):
        bounds.setLow(i, float(problem.lower[i]))
        bounds.setHigh(i, float(problem.upper[i]))
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    is_valid = problem.is_valid

    def to_q(s) -> np.ndarray:
        return np.array([s[i] for i in range(n)])

    def valid(s) -> bool:
        return bool(is_valid(to_q(s)))

    ss.setStateValidityChecker(valid)
    si = ss.getSpaceInformation()
    # OMPL steps by the L2 distance: a step of max_step (L2) moves no joint by more than that
    si.setStateValidityCheckingResolution(float(np.min(problem.max_step)) / space.getMaximumExtent())
    keep = [valid]
    if not native:
        class OurEdges(ob.MotionValidator):
            """Our edge rule: the states of robot.planning.interpolate, end state included."""

            def checkMotion(self, s1, s2) -> bool:
                states = interpolate(to_q(s1), to_q(s2), problem)[1:]
                return all(is_valid(states[i]) for i in bisection_order(len(states)))

        mv = OurEdges(si)
        si.setMotionValidator(mv)
        keep.append(mv)
    planner = og.RRTConnect(si)
    planner.setRange(float(planning_config.range_rad))
    ss.setPlanner(planner)
    return ss, space, keep


def ompl_plan(problem: PlanningProblem, start: np.ndarray, goal: np.ndarray, planning_config, *,
              native: bool = False) -> Outcome:
    """OMPL RRTConnect + simplifySolution on one query; the time is solve + simplify (the
    setup, untimed, as our planner's problem construction is)."""
    ss, space, keep = _ompl_setup(problem, planning_config, native=native)
    s, g = space.allocState(), space.allocState()
    for i in range(problem.dim):
        s[i], g[i] = float(start[i]), float(goal[i])
    ss.setStartAndGoalStates(s, g)
    ss.setup()
    t0 = time.perf_counter()
    status = ss.solve(float(planning_config.timeout_s))
    solved = ss.haveExactSolutionPath()
    if solved:
        ss.simplifySolution(float(planning_config.smooth_time_s))
    ms = 1000 * (time.perf_counter() - t0)
    if not solved:
        return Outcome(False, ms, None, f"OMPL: {status}")
    path = ss.getSolutionPath()
    states = np.array([[path.getState(k)[i] for i in range(problem.dim)] for k in range(path.getStateCount())])
    keep.clear()
    return Outcome(True, ms, states, "")


# --------------------------------------------------------------------------- the benchmark
def _path_collides(path: np.ndarray, dense: PlanningProblem) -> bool:
    return not all(edge_valid(a, b, dense) for a, b in zip(path[:-1], path[1:]))


def _stats(rows: list[Outcome], timeout_ms: float) -> dict:
    ms = np.array([r.ms for r in rows], float)
    ok = [r for r in rows if r.success and r.ms <= timeout_ms]
    return {"success_rate": len(ok) / len(rows) if rows else 0.0,
            "median_ms": float(np.median(ms)) if len(ms) else None,
            "p95_ms": float(np.percentile(ms, 95)) if len(ms) else None,
            "mean_path_length_rad": float(np.mean([path_length(r.path) for r in ok])) if ok else None,
            "collisions_on_recheck": int(sum(r.collides for r in ok))}


def _have_ompl() -> bool:
    try:
        import ompl.geometric  # noqa: F401
    except ImportError:
        return False
    return True


def run(config, *, queries: int, seed: int, out: Path, progress: Callable[[str], None] = lambda m: None,
        models: list[ObjectModel] | None = None, with_ompl: bool | None = None, ompl_native: bool = True) -> dict:
    """Run the benchmark; writes (and returns) ``out/planning.json``.

    Parameters
    ----------
    config : app.config.Config (world, robot, objects, planning)
    queries : number of feasible queries (>= 1)
    seed : seeds the scenes, the queries and both planners
    out : output folder
    models : object set (default :func:`default_models`)
    with_ompl : run OMPL (default: when ``import ompl`` works); without it the "ompl" block is all None
    ompl_native : also run OMPL with its own motion validator (``details.ompl_native``)

    Returns
    -------
    dict with "ours" and "ompl" ({success_rate, median_ms, p95_ms, mean_path_length_rad,
    collisions_on_recheck}), "details" (per kind, variants, reasons), "queries", "seed", "machine",
    "config" (the planning section), "seconds".
    """
    if queries < 1:
        raise ValueError(f"--queries must be >= 1, got {queries}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    use_ompl = _have_ompl() if with_ompl is None else with_ompl
    if use_ompl:
        import ompl.util as ou
        ou.setLogLevel(ou.LogLevel.LOG_ERROR)
        ou.RNG.setSeed(int(seed) + 1)  # OMPL seeds once per process: later calls only warn
    models = default_models(out) if models is None else models
    pc = config.planning
    with World(config) as world:
        spec, T_base = world.arm.spec, world.arm.T_world_base
    model = RobotCollisionModel(spec, T_base, CollisionScene())
    scenes, qs = build_scenes(config, models, model, queries=queries, seed=seed, progress=progress)
    variants = ["ours"] + (["ompl"] if use_ompl else []) + (["ompl_native"] if use_ompl and ompl_native else [])
    rows: dict[str, list[Outcome]] = {v: [] for v in variants}
    current = None
    for i, q in enumerate(qs):
        sc = scenes[q.scene]
        if current != q.scene:  # planning and exact scenes of this query's world
            planning = CollisionScene.from_static_scene(sc["static"], margin=pc.collision_margin)
            exact = CollisionScene.from_static_scene(sc["static"])
            for n, (mesh, T) in sc["objects"].items():
                planning.add_mesh(n, mesh, T)
                exact.add_mesh(n, mesh, T)
            current = q.scene
        with using_scene(model, planning):
            if q.carried:
                model.attach(q.carried, sc["objects"][q.carried][0], q.T_tcp_object)
                exact.remove(q.carried)
            try:
                order = variants if i % 2 == 0 else variants[::-1]
                for v in order:
                    rows[v].append(_run_one(v, model, q, pc, exact, seed, i))
            finally:
                if q.carried:
                    model.detach()
                    exact.add_mesh(q.carried, *sc["objects"][q.carried])
        msg = "; ".join(f"{v} {'ok' if rows[v][-1].success else 'FAIL'} {rows[v][-1].ms:.0f} ms"
                        + (" COLLIDES" if rows[v][-1].collides else "") for v in variants)
        progress(f"query {i + 1}/{len(qs)} {q.kind}{' carrying ' + q.carried if q.carried else ''}: {msg}")
    tmo = 1000 * pc.timeout_s
    # the direct edge start -> goal is valid iff our planner (which tries it first) returns it
    direct = [r.success and len(r.path) == 2 for r in rows["ours"]]

    def stats(v: str, keep: Callable[[int], bool] = lambda j: True) -> dict:
        return _stats([r for j, r in enumerate(rows[v]) if keep(j)], tmo)

    result = {v: stats(v) for v in ("ours", "ompl")} if use_ompl else {
        "ours": stats("ours"), "ompl": {k: None for k in METRICS}}
    details = {"scenes": len(scenes), "objects": sorted({n for s in scenes for n in s["objects"]}),
               "carrying_queries": sum(q.carried is not None for q in qs),
               "direct_edge_fraction": float(np.mean(direct)), "per_kind": {}, "needs_search": {}, "failures": {}}
    for v in variants:
        details["per_kind"][v] = {kind: stats(v, lambda j, k=kind: qs[j].kind == k)
                                  for kind in KINDS if any(q.kind == kind for q in qs)}
        details["per_kind"][v]["carrying"] = stats(v, lambda j: qs[j].carried is not None)
        details["needs_search"][v] = stats(v, lambda j: not direct[j])
        details["failures"][v] = [{"query": j, "kind": qs[j].kind, "ms": r.ms, "reason": r.reason}
                                  for j, r in enumerate(rows[v]) if not (r.success and r.ms <= tmo)]
    if "ompl_native" in rows:
        details["ompl_native"] = stats("ompl_native")
    # ours up to the smoothed geometric path only (RRT-Connect + shortcutting), as OMPL's time is
    stages = [r.stages_ms for r in rows["ours"]]
    details["ours_stage_median_ms"] = {k: float(np.median([s[k] for s in stages])) for k in stages[0]}
    geometric = [replace(r, ms=r.stages_ms["search"] + r.stages_ms["smooth"]) for r in rows["ours"]]
    details["ours_search_and_smooth"] = _stats(geometric, tmo)
    details["ours_search_and_smooth"]["needs_search_median_ms"] = _stats(
        [r for r, d in zip(geometric, direct) if not d], tmo)["median_ms"]
    if use_ompl:
        a, b = result["ours"]["median_ms"], result["ompl"]["median_ms"]
        details["median_ratio_ours_ompl"] = a / b if b else None
    result.update({"details": details, "queries": len(qs), "seed": seed, "machine": _machine(),
                   "config": {k: getattr(pc, k) for k in pc.__dataclass_fields__},
                   "seconds": time.perf_counter() - t_start})
    write_json_atomic(out / "planning.json", result)
    return result


def _run_one(variant: str, model: RobotCollisionModel, q: Query, pc, exact: CollisionScene, seed: int,
             i: int) -> Outcome:
    vel, acc = model.spec.max_velocity, model.spec.max_acceleration
    if variant == "ours":
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        res, traj = plan_motion(model, q.start, q.goal, pc, rng=np.random.default_rng([seed, i]),
                                vel_limits=vel, acc_limits=acc, check_scene=exact, timings=timings)
        ms = 1000 * (time.perf_counter() - t0)
        stages = {k: 1000 * v for k, v in timings.items()}
        if traj is None:
            return Outcome(False, ms, None, res.reason, stages_ms=stages)
        issues = dense_check(model, traj, pc, exact, vel * pc.velocity_scale, acc * pc.acceleration_scale)
        return Outcome(True, ms, res.path, "", collides=any("invalid state" in s for s in issues), stages_ms=stages)
    o = ompl_plan(problem_for(model, pc), q.start, q.goal, pc, native=variant == "ompl_native")
    if o.success:
        with using_scene(model, exact):
            o.collides = _path_collides(o.path, problem_for(model, pc, dense=True))
    return o


def _machine() -> dict:
    info = {"platform": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count(),
            "processor": platform.processor() or platform.machine()}
    try:
        from importlib.metadata import version
        info["ompl"] = version("ompl")
    except Exception:  # noqa: BLE001 - version lookup is informative only
        pass
    return info


def format_table(result: dict) -> str:
    """The printed table: both planners, and the median time ratio."""
    head = f"{'planner':14s}{'success':>9s}{'median ms':>11s}{'p95 ms':>9s}{'path rad':>10s}{'collisions':>12s}"
    lines = [f"Planning: {result.get('queries', '?')} pick-and-place queries (seed {result.get('seed', '?')})", head]
    blocks = [("ours", result["ours"]), ("ompl", result["ompl"])]
    if result.get("details", {}).get("ompl_native"):
        blocks.append(("ompl native*", result["details"]["ompl_native"]))

    def f(x, fmt):
        return "—" if x is None else format(x, fmt)

    for name, b in blocks:
        sr = None if b["success_rate"] is None else 100 * b["success_rate"]
        lines.append(f"{name:14s}{f(sr, '8.1f') + '%':>9s}{f(b['median_ms'], '.0f'):>11s}{f(b['p95_ms'], '.0f'):>9s}"
                     f"{f(b['mean_path_length_rad'], '.2f'):>10s}{f(b['collisions_on_recheck'], 'd'):>12s}")
    if len(blocks) > 2:
        lines.append("* OMPL's own motion validator (1 degree L2 resolution, no TCP criterion)")
    d = result.get("details", {})
    if d.get("median_ratio_ours_ompl") is not None:
        lines.append(f"median time ours / ompl: {d['median_ratio_ours_ompl']:.2f}")
    if d.get("ours_stage_median_ms"):
        st = ", ".join(f"{k} {v:.0f}" for k, v in d["ours_stage_median_ms"].items())
        lines.append(f"ours, median ms per stage: {st}; direct edge valid in {100 * d['direct_edge_fraction']:.0f} %")
    ns = d.get("needs_search", {})
    if ns.get("ours", {}).get("median_ms") is not None:
        parts = [f"{v} {b['median_ms']:.0f}" for v, b in ns.items()]
        parts.append(f"ours search + smooth only {d['ours_search_and_smooth']['needs_search_median_ms']:.0f}")
        lines.append("queries whose direct edge is blocked, median ms: " + ", ".join(parts))
    return "\n".join(lines)
