"""Joint-space motion planning: RRT-Connect, shortcutting, time parameterisation.

Pure functions over numpy arrays, in the style of caelan's motion-planners: the robot and its
world enter only through the state validity checker ``PlanningProblem.is_valid`` (the FCL
collision model plugs in there), so the same code runs on a 2-D toy and on the arm. Nothing
here imports a simulator or OMPL. Vocabulary as OMPL: a *state* is a joint vector ``q`` (n,) in
rad; the *validity checker* says whether a state is collision-free and within limits; an *edge*
(motion) is valid when every state interpolated along it at the problem's resolution is valid;
a *planner* solves a *problem* (start, goal) within a timeout.
"""
from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Callable

import numpy as np
import toppra
import toppra.algorithm
import toppra.constraint
import toppra.exceptions
import toppra.interpolator
from scipy.interpolate import PPoly

#: Default edge-checking resolution (config: "at most 1 degree per joint per step").
DEFAULT_MAX_STEP_RAD = float(np.deg2rad(1.0))


@dataclass
class PlanningProblem:
    """Joint space, validity checker and edge-checking resolution of a planning problem.

    Attributes
    ----------
    lower, upper : np.ndarray, shape (n,)
        Joint limits (rad), ``lower < upper``.
    is_valid : callable ``(q: (n,) array) -> bool``
        State validity checker: True iff ``q`` is collision-free and within limits. Must not
        modify its argument.
    max_step : np.ndarray (n,) or float
        Edge-checking resolution per joint (rad): consecutive checked states along an edge
        differ by at most this much in every joint. Default 1 degree.
    edge_extra : callable ``(a: (n,), b: (n,)) -> int`` or None
        Optional extra lower bound on the number of interpolation steps of the edge a -> b,
        for resolution criteria that are not per joint, e.g. "at most 5 mm of end-effector
        motion per step": return ``ceil(ee_distance(a, b) / 0.005)``. The edge then uses
        ``max(per-joint steps, edge_extra(a, b), 1)`` steps.
    """

    lower: np.ndarray
    upper: np.ndarray
    is_valid: Callable[[np.ndarray], bool]
    max_step: np.ndarray | float = DEFAULT_MAX_STEP_RAD
    edge_extra: Callable[[np.ndarray, np.ndarray], int] | None = None

    def __post_init__(self) -> None:
        self.lower = np.asarray(self.lower, dtype=float).reshape(-1)
        self.upper = np.asarray(self.upper, dtype=float).reshape(-1)
        if self.lower.shape != self.upper.shape or np.any(self.lower >= self.upper):
            raise ValueError("joint limits must have equal shapes and satisfy lower < upper")
        step = np.asarray(self.max_step, dtype=float)
        self.max_step = np.broadcast_to(step, self.lower.shape).copy()
        if np.any(self.max_step <= 0):
            raise ValueError("max_step must be positive")

    @property
    def dim(self) -> int:
        """Number of joints n."""
        return self.lower.shape[0]


@dataclass
class PlanResult:
    """Outcome of a planner call: ``path`` (k, n) rad on success, else None and a ``reason``.

    ``planning_time_s`` is wall-clock time, ``n_nodes`` the tree size (both trees), ``n_checks``
    the number of validity-checker calls.
    """

    success: bool
    path: np.ndarray | None
    reason: str
    planning_time_s: float
    n_nodes: int
    n_checks: int


def _counting(problem: PlanningProblem) -> tuple[PlanningProblem, list[int]]:
    """A copy of ``problem`` whose validity checker counts its calls in ``counter[0]``."""
    counter = [0]

    def is_valid(q: np.ndarray) -> bool:
        counter[0] += 1
        return bool(problem.is_valid(q))

    return replace(problem, is_valid=is_valid), counter


# --------------------------------------------------------------------------- edges
@lru_cache(maxsize=512)
def bisection_order(k: int) -> np.ndarray:
    """Indices 0..k-1 in bisection order: middle first, then the middles of the halves, ..."""
    order, queue = [], deque([(0, k - 1)])
    while queue:
        lo, hi = queue.popleft()
        if lo <= hi:
            mid = (lo + hi) // 2
            order.append(mid)
            queue.extend(((lo, mid - 1), (mid + 1, hi)))
    out = np.array(order, dtype=np.intp)
    out.setflags(write=False)  # shared through the cache
    return out


def _first_invalid(states: np.ndarray, problem: PlanningProblem) -> int | None:
    """Index of an invalid state of ``states`` (k, n) checked in bisection order, or None."""
    for i in bisection_order(len(states)):
        if not problem.is_valid(states[i]):
            return int(i)
    return None


def interpolate(a: np.ndarray, b: np.ndarray, problem: PlanningProblem) -> np.ndarray:
    """States along the straight joint-space edge a -> b at the problem resolution.

    Returns
    -------
    np.ndarray, shape (steps + 1, n)
        Includes both ends, ``steps = max(ceil(max_i |b_i - a_i| / max_step_i),
        edge_extra(a, b), 1)``.
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    steps = int(np.ceil(np.max(np.abs(b - a) / problem.max_step)))
    if problem.edge_extra is not None:
        steps = max(steps, int(problem.edge_extra(a, b)))
    out = a + np.linspace(0.0, 1.0, max(steps, 1) + 1)[:, None] * (b - a)
    out[-1] = b
    return out


def edge_valid(a: np.ndarray, b: np.ndarray, problem: PlanningProblem) -> bool:
    """True iff every state of ``interpolate(a, b)`` (ends included) is valid (bisection order)."""
    return _first_invalid(interpolate(a, b, problem), problem) is None


def _polyline_states(points: np.ndarray, problem: PlanningProblem) -> tuple[np.ndarray, np.ndarray]:
    """All states of the edges of ``points`` (m, n), each once, and the edge index of each."""
    parts, owner = [points[:1]], [np.zeros(1, dtype=np.intp)]
    for i in range(len(points) - 1):
        s = interpolate(points[i], points[i + 1], problem)[1:]
        parts.append(s)
        owner.append(np.full(len(s), i, dtype=np.intp))
    return np.vstack(parts), np.concatenate(owner)


def path_length(path: np.ndarray) -> float:
    """Sum of the L2 joint-space lengths (rad) of the segments of ``path`` (k, n)."""
    return float(np.linalg.norm(np.diff(np.asarray(path, dtype=float), axis=0), axis=1).sum())


# --------------------------------------------------------------------------- RRT-Connect
class _Tree:
    """Search tree on preallocated, doubling numpy arrays (nodes (cap, n), parent indices)."""

    def __init__(self, root: np.ndarray) -> None:
        self.nodes = np.empty((256, root.shape[0]))
        self.parents = np.empty(256, dtype=np.intp)
        self.nodes[0], self.parents[0], self.size = root, -1, 1

    def add(self, q: np.ndarray, parent: int) -> int:
        if self.size == len(self.nodes):
            self.nodes = np.concatenate([self.nodes, np.empty_like(self.nodes)])
            self.parents = np.concatenate([self.parents, np.empty_like(self.parents)])
        self.nodes[self.size], self.parents[self.size] = q, parent
        self.size += 1
        return self.size - 1

    def nearest(self, q: np.ndarray) -> int:
        d = self.nodes[: self.size] - q
        return int(np.argmin(np.einsum("ij,ij->i", d, d)))

    def branch(self, i: int) -> np.ndarray:
        """States from the root to node i, shape (depth, n)."""
        idx = []
        while i >= 0:
            idx.append(i)
            i = int(self.parents[i])
        return self.nodes[idx[::-1]]


def _extend(tree: _Tree, q: np.ndarray, step: float, problem: PlanningProblem,
            near: int | None = None) -> tuple[int | None, bool]:
    """EXTEND: move from the nearest node (or ``near``) toward q by at most ``step`` (L2).

    Returns (new node index or None if trapped, whether q was reached).
    """
    near = tree.nearest(q) if near is None else near
    q_near = tree.nodes[near]
    dist = float(np.linalg.norm(q - q_near))
    if dist == 0.0:
        return near, True
    reached = dist <= step
    q_new = q if reached else q_near + (q - q_near) * (step / dist)
    if _first_invalid(interpolate(q_near, q_new, problem)[1:], problem) is not None:
        return None, False
    return tree.add(q_new, near), reached


def rrt_connect(start: np.ndarray, goal: np.ndarray, problem: PlanningProblem, *,
                rng: np.random.Generator, timeout_s: float = 5.0,
                range_rad: float | None = None) -> PlanResult:
    """Solve a query with bidirectional RRT-Connect (Kuffner & LaValle 2000).

    The direct edge start -> goal is tried first. Then the trees rooted at start and goal
    alternate: EXTEND one toward a uniform random state by at most ``range_rad`` (joint-space
    **L2** distance, as is the nearest-neighbour metric), then CONNECT the other greedily toward
    the new node (repeated EXTEND until reached or trapped).

    Parameters
    ----------
    start, goal : np.ndarray, shape (n,)
        States (rad).
    rng : np.random.Generator
        Random states; a fixed seed gives a deterministic result (unless the timeout is hit).
    timeout_s : float
        Wall-clock budget (s).
    range_rad : float, optional
        Maximum EXTEND length (rad, L2). Default as OMPL: 0.2 x the L2 diagonal of the limits.

    Returns
    -------
    PlanResult
        On success ``path`` (k, n) from start to goal, every edge valid at the resolution.
    """
    t0 = time.perf_counter()
    prob, checks = _counting(problem)
    start, goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)

    def result(path: np.ndarray | None, reason: str, n_nodes: int) -> PlanResult:
        elapsed = time.perf_counter() - t0
        return PlanResult(path is not None, path, reason, elapsed, n_nodes, checks[0])

    for name, q in (("start", start), ("goal", goal)):
        if q.shape != (prob.dim,):
            return result(None, f"{name} state has shape {q.shape}, expected ({prob.dim},)", 0)
        bad = np.flatnonzero((q < prob.lower) | (q > prob.upper))
        if bad.size:
            j = int(bad[0])
            return result(None, f"{name} state is invalid: outside the joint limits (joint {j}: "
                          f"{q[j]:.4f} not in [{prob.lower[j]:.4f}, {prob.upper[j]:.4f}])", 0)
        if not prob.is_valid(q):
            return result(None, f"{name} state is invalid (in collision or outside limits)", 0)
    if _first_invalid(interpolate(start, goal, prob)[1:-1], prob) is None:
        return result(np.stack([start, goal]), "", 2)

    step = float(range_rad) if range_rad else 0.2 * float(np.linalg.norm(prob.upper - prob.lower))
    trees = [_Tree(start), _Tree(goal)]
    a, b = 0, 1
    while time.perf_counter() - t0 < timeout_s:
        new, _ = _extend(trees[a], rng.uniform(prob.lower, prob.upper), step, prob)
        if new is not None:
            q_new, near, reached = trees[a].nodes[new], None, False
            while True:  # CONNECT: the last added node is the next starting point
                near, reached = _extend(trees[b], q_new, step, prob, near)
                if near is None or reached:
                    break
            if reached:
                path = np.vstack([trees[a].branch(new), trees[b].branch(near)[::-1][1:]])
                return result(path if a == 0 else path[::-1], "", trees[0].size + trees[1].size)
        a, b = b, a
    n_nodes = trees[0].size + trees[1].size
    return result(None, f"timeout after {timeout_s:.2f} s ({n_nodes} nodes)", n_nodes)


# --------------------------------------------------------------------------- smoothing
def _dedup(path: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    """Drop consecutive (near-)duplicate states."""
    keep = np.concatenate([[True], np.linalg.norm(np.diff(path, axis=0), axis=1) > eps])
    return path[keep]


def _prune(path: np.ndarray, problem: PlanningProblem, deadline: float) -> np.ndarray:
    """Greedy waypoint removal: from each kept state jump to the farthest directly reachable one."""
    out, i, last = [path[0]], 0, len(path) - 1
    while i < last:
        j = last
        while j > i + 1 and (time.perf_counter() > deadline or _first_invalid(
                interpolate(path[i], path[j], problem)[1:-1], problem) is not None):
            j -= 1
        out.append(path[j])
        i = j
    return np.array(out)


def shortcut(path: np.ndarray, problem: PlanningProblem, *, rng: np.random.Generator,
             iterations: int = 100, time_budget_s: float = 1.0) -> np.ndarray:
    """Shorten a valid path (k, n) by waypoint pruning and random partial shortcuts.

    A greedy pass first connects each kept waypoint to the farthest later one with a valid
    edge. Then ``iterations`` times: two random points on the path (uniform in arc length,
    also inside segments) are joined if that edge is shorter than the portion it replaces and
    ``edge_valid``. A final greedy pass follows. Endpoints are kept exactly; the length never
    increases. ``time_budget_s`` (s) caps the wall-clock time; the result is always valid.
    Returns the new path, shape (k', n).
    """
    deadline = time.perf_counter() + time_budget_s
    path = _dedup(np.asarray(path, dtype=float))
    if len(path) < 3:
        return path.copy()
    path = _prune(path, problem, deadline)
    for _ in range(iterations):
        if len(path) < 3 or time.perf_counter() > deadline:
            break
        seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        s1, s2 = np.sort(rng.uniform(0.0, cum[-1], 2))
        i, j = np.minimum(np.searchsorted(cum, [s1, s2], side="right") - 1, len(path) - 2)
        if i == j:
            continue
        q1 = path[i] + (path[i + 1] - path[i]) * ((s1 - cum[i]) / seg[i])
        q2 = path[j] + (path[j + 1] - path[j]) * ((s2 - cum[j]) / seg[j])
        if np.linalg.norm(q2 - q1) < (s2 - s1) - 1e-9 and edge_valid(q1, q2, problem):
            path = _dedup(np.vstack([path[: i + 1], q1, q2, path[j + 1:]]))
    return _prune(path, problem, deadline)


# --------------------------------------------------------------------------- trajectories
@dataclass
class Trajectory:
    """Sampled joint trajectory: ``times`` (k,) s from 0, strictly increasing; ``positions``
    (k, n) rad; ``velocities`` (k, n) rad/s; ``accelerations`` (k, n) rad/s^2; ``method``
    "toppra" or "trapezoid" (the fallback, see :func:`time_parameterize`)."""

    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    method: str = "toppra"

    @property
    def duration(self) -> float:
        """Duration (s)."""
        return float(self.times[-1])

    def sample(self, t: float) -> np.ndarray:
        """Position (n,) at time t (s), linear between samples, clamped to [0, duration]."""
        if len(self.times) == 1:
            return self.positions[0].copy()
        t = min(max(float(t), 0.0), self.duration)
        i = min(int(np.searchsorted(self.times, t, side="right")) - 1, len(self.times) - 2)
        w = (t - self.times[i]) / (self.times[i + 1] - self.times[i])
        return self.positions[i] + w * (self.positions[i + 1] - self.positions[i])

    def to_dict(self) -> dict:
        """JSON-ready plain lists: times, positions, velocities, accelerations; and method."""
        return {"times": self.times.tolist(), "positions": self.positions.tolist(),
                "velocities": self.velocities.tolist(),
                "accelerations": self.accelerations.tolist(), "method": self.method}

    @classmethod
    def from_dict(cls, d: dict) -> Trajectory:
        """Inverse of :meth:`to_dict`."""
        return cls(*(np.asarray(d[key], dtype=float) for key in
                     ("times", "positions", "velocities", "accelerations")),
                   method=d.get("method", "toppra"))


class _PPolyPath(toppra.interpolator.AbstractGeometricPath):
    """toppra geometric path backed by a piecewise-quadratic scipy PPoly q(s)."""

    def __init__(self, pp: PPoly) -> None:
        self._d = [pp, pp.derivative(1), pp.derivative(2)]

    def __call__(self, s, order: int = 0):
        return self._d[order](s)

    @property
    def dof(self) -> int:
        return self._d[0].c.shape[2]

    @property
    def path_interval(self) -> np.ndarray:
        return np.array([self._d[0].x[0], self._d[0].x[-1]])


def _blended_ppoly(pts: np.ndarray, d: np.ndarray) -> PPoly:
    """Arc-length path through ``pts`` (m, n) with corner j rounded by a quadratic Bezier that
    starts/ends ``d[j]`` before/after the corner on the two segments (C1, |q'| = 1 on lines)."""
    u = np.diff(pts, axis=0)
    lengths = np.linalg.norm(u, axis=1)
    u /= lengths[:, None]
    breaks, coefs = [0.0], []
    for k in range(len(u)):
        straight = lengths[k] - d[k] - d[k + 1]
        if straight > 1e-12:
            coefs.append([np.zeros_like(u[k]), u[k], pts[k] + d[k] * u[k]])
            breaks.append(breaks[-1] + straight)
        if d[k + 1] > 0:  # blend of corner k+1: q = A + u1 s + (u2 - u1) s^2 / (4d), s in [0, 2d]
            coefs.append([(u[k + 1] - u[k]) / (4 * d[k + 1]), u[k], pts[k + 1] - d[k + 1] * u[k]])
            breaks.append(breaks[-1] + 2 * d[k + 1])
    return PPoly(np.transpose(np.array(coefs), (1, 0, 2)), np.array(breaks))


def _blend_points(pts: np.ndarray, j: int, d: float, problem: PlanningProblem) -> np.ndarray:
    """States along the blend of corner j of ``pts``, spaced at about the resolution."""
    pp = _blended_ppoly(pts[j - 1: j + 2], np.array([0.0, d, 0.0]))
    s0 = float(np.linalg.norm(pts[j] - pts[j - 1])) - d  # where the blend starts
    m = int(np.ceil(2 * d / np.min(problem.max_step))) + 1
    return pp(np.linspace(s0, s0 + 2 * d, m + 1))


def _corner_blends(path: np.ndarray, blend: float, problem: PlanningProblem | None) -> np.ndarray:
    """Blend distance (rad) per waypoint (0 = come to rest there); blends are validity-checked
    against ``problem`` (if given) and halved up to 3 times, then dropped."""
    d = np.zeros(len(path))
    seg = np.diff(path, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    for j in range(1, len(path) - 1):
        u1, u2 = seg[j - 1] / lengths[j - 1], seg[j] / lengths[j]
        dj = min(blend, 0.45 * lengths[j - 1], 0.45 * lengths[j])
        if np.linalg.norm(u1 + u2) < 0.2:  # near reversal: rest there instead
            continue
        for _ in range(4 if problem is not None else 1):
            if problem is None or _first_invalid(_polyline_states(
                    _blend_points(path, j, dj, problem), problem)[0], problem) is None:
                d[j] = dj
                break
            dj /= 2
    return d


#: TOPPRA grid: straight segments get points at most 1/GRID_STRAIGHT of the piece's length apart,
#: at least 4 each; a blend gets from 4 (a corner nearly straight on, as along the IK'd approach
#: and lift) to GRID_BLEND points, by how far it turns (GRID_BLEND at a quarter turn or more: |q'|
#: varies along it). Against 400 and a fixed 32, on 60 random paths: the same limits held (99 %
#: of them, the headroom given), 0.2 % longer durations, 1.8x faster (29 -> 16 ms a piece).
GRID_STRAIGHT, GRID_BLEND = 50, 16


@lru_cache(maxsize=64)
def _constraints(vel: tuple, acc: tuple) -> tuple:
    """TOPPRA's joint velocity and acceleration constraints for these limits, built once (each
    build formats its limits into a message: a sixth of a short piece's time)."""
    return (toppra.constraint.JointVelocityConstraint(np.array(vel)),
            toppra.constraint.JointAccelerationConstraint(np.array(acc)))


def _toppra_piece(pts, d, vel, acc, dt):
    """Rest-to-rest TOPPRA along the blended path through ``pts``; (t, q, qd, qdd) or None."""
    pp = _blended_ppoly(pts, d)
    x = pp.x
    h = x[-1] / GRID_STRAIGHT
    quad = pp.c[0]  # q'' / 2 per piece: zero on the straight segments
    curved = np.any(quad != 0, axis=1)
    turn = 2 * np.linalg.norm(quad, axis=1) * np.diff(x)  # |u2 - u1| across a blend
    n_blend = np.clip(np.ceil(GRID_BLEND * turn / (np.pi / 2)), 4, GRID_BLEND).astype(int)
    grid = [np.linspace(x[i], x[i + 1], max(n_blend[i] if curved[i] else 4,
                                            int(np.ceil((x[i + 1] - x[i]) / h))) + 1)
            for i in range(len(x) - 1)]
    eps = 1e-4 * min(np.diff(x).min(), h) / 4
    # a grid point just left of every junction: both one-sided q'' get constrained
    grid = np.unique(np.concatenate(grid + [x[1:-1] - eps]))
    constraints = list(_constraints(tuple(map(float, vel)), tuple(map(float, acc))))
    try:
        algo = toppra.algorithm.TOPPRA(constraints, _PPolyPath(pp), gridpoints=grid,
                                       parametrizer="ParametrizeConstAccel")
        traj = algo.compute_trajectory(0, 0)
    except (ValueError, ArithmeticError, toppra.exceptions.ToppraError):
        traj = None
    if traj is None or not np.isfinite(traj.duration) or traj.duration <= 0:
        return None
    t = np.linspace(0.0, traj.duration, max(1, int(np.ceil(traj.duration / dt))) + 1)
    q, qd, qdd = traj(t), traj(t, 1), traj(t, 2)
    q[0], q[-1], qd[0], qd[-1] = pts[0], pts[-1], 0.0, 0.0
    return t, q, qd, qdd


def _trapezoid_piece(p0, p1, vel, acc, dt):
    """Rest-to-rest trapezoidal (or triangular) velocity profile along the segment p0 -> p1."""
    length = float(np.linalg.norm(p1 - p0))
    u = (p1 - p0) / length
    nz = np.abs(u) > 1e-12
    v = float(np.min(vel[nz] / np.abs(u[nz])))
    a = float(np.min(acc[nz] / np.abs(u[nz])))
    ta = min(v / a, np.sqrt(length / a))
    v = a * ta
    tc = (length - v * ta) / v
    t = np.linspace(0.0, 2 * ta + tc, max(1, int(np.ceil((2 * ta + tc) / dt))) + 1)
    r = t[-1] - t
    s = np.select([t < ta, r > ta], [0.5 * a * t**2, 0.5 * a * ta**2 + v * (t - ta)],
                  length - 0.5 * a * r**2)
    sd = np.select([t < ta, r > ta], [a * t, v * np.ones_like(t)], a * r)
    sdd = np.select([t < ta, r > ta], [a, 0.0], -a) * np.ones_like(t)
    q = p0 + s[:, None] * u
    q[-1] = p1
    return t, q, sd[:, None] * u, sdd[:, None] * u


def _concat(pieces, method: str) -> Trajectory:
    times, cols, offset = [], [[], [], []], 0.0
    for i, (t, *vals) in enumerate(pieces):
        first = 0 if i == 0 else 1  # the previous piece ended at the same state, at rest
        times.append(t[first:] + offset)
        for c, v in zip(cols, vals):
            c.append(v[first:])
        offset += t[-1]
    return Trajectory(np.concatenate(times), *(np.vstack(c) for c in cols), method=method)


def time_parameterize(path: np.ndarray, vel_limits: np.ndarray, acc_limits: np.ndarray, *,
                      dt: float = 0.01, blend: float = 0.1, problem: PlanningProblem | None = None,
                      limit_scale: float = 0.99) -> Trajectory:
    """Time-optimal rest-to-rest trajectory along a path, with TOPPRA.

    Staying on the checked path: a spline through the waypoints would overshoot between them,
    and a piecewise-linear path can only be followed exactly through a corner by stopping
    there. So the geometric path is the straight segments themselves, with each interior
    corner either rounded by a quadratic Bezier blend from ``blend`` rad (L2, at most 45 % of
    each adjacent segment) before the corner to as far after it (C1; inside the triangle of
    the two segments; at most ``blend / 2`` from the corner), or, where that blend is not valid
    (checked against ``problem`` at its resolution, halved up to 3 times), not rounded: the
    motion comes to rest exactly at the corner. It is parameterised by arc length s (|dq/ds| = 1
    on the segments) as a piecewise-quadratic ``scipy.interpolate.PPoly``, and TOPPRA (joint
    velocity and acceleration constraints, grid points on both sides of every junction,
    constant-acceleration output ``q(t) = path(s(t))``) runs on each rest-to-rest piece, so the
    samples lie exactly on that path. Without ``problem`` blends are unchecked (use ``blend=0``
    or :func:`check_trajectory`). If TOPPRA fails, the whole path falls back to a trapezoidal
    velocity profile per segment, stopping at every waypoint (``method="trapezoid"``).

    Parameters
    ----------
    path : np.ndarray, shape (k, n)
        Waypoints (rad); consecutive duplicates are ignored.
    vel_limits, acc_limits : np.ndarray, shape (n,)
        Symmetric joint velocity (rad/s) and acceleration (rad/s^2) limits.
    dt : float
        Sampling step (s): each rest-to-rest piece is sampled uniformly at a step <= dt.
    blend : float
        Corner blend distance (rad); 0 stops at every waypoint.
    problem : PlanningProblem, optional
        Validity checker and resolution for checking the blends.
    limit_scale : float
        Fraction of the limits given to the parameteriser (headroom for discretisation).

    Returns
    -------
    Trajectory
        Starting and ending at rest at ``path[0]`` and ``path[-1]``.
    """
    path = _dedup(np.asarray(path, dtype=float))
    vel = limit_scale * np.asarray(vel_limits, dtype=float)
    acc = limit_scale * np.asarray(acc_limits, dtype=float)
    if len(path) == 1:
        z = np.zeros_like(path)
        return Trajectory(np.zeros(1), path.copy(), z, z.copy())
    d = _corner_blends(path, blend, problem) if blend > 0 else np.zeros(len(path))
    cuts = [0, *np.flatnonzero(d[1:-1] == 0) + 1, len(path) - 1]
    pieces = []
    for i0, i1 in zip(cuts[:-1], cuts[1:]):
        dp = d[i0: i1 + 1].copy()
        dp[0] = dp[-1] = 0.0
        piece = _toppra_piece(path[i0: i1 + 1], dp, vel, acc, dt)
        if piece is None:
            return _concat([_trapezoid_piece(path[i], path[i + 1], vel, acc, dt)
                            for i in range(len(path) - 1)], "trapezoid")
        pieces.append(piece)
    return _concat(pieces, "toppra")


def _limit_issue(what: str, values: np.ndarray, limit: np.ndarray, tol: float,
                 times: np.ndarray, unit: str) -> str | None:
    excess = np.abs(values) / limit
    if excess.size == 0 or excess.max() <= 1.0 + tol:
        return None
    i, j = np.unravel_index(int(np.argmax(excess)), excess.shape)
    return (f"{what} limit exceeded: joint {j} |{values[i, j]:.4f}| > {limit[j]:.4f} {unit} "
            f"at t={times[i]:.3f} s")


def check_trajectory(traj: Trajectory, problem: PlanningProblem, vel_limits: np.ndarray,
                     acc_limits: np.ndarray, *, tol: float = 1e-3) -> list[str]:
    """Re-check a trajectory at its own sampling; returns the problems found ([] = ok).

    Checks: shapes and finiteness; times start at 0 and increase; starts and ends at rest;
    every sample and every state of each sample-to-sample edge at the problem resolution is
    valid; stored and finite-difference velocities and accelerations are within the limits
    times ``1 + tol``.
    """
    t, q, v, a = traj.times, traj.positions, traj.velocities, traj.accelerations
    n = problem.dim
    if q.ndim != 2 or q.shape != (len(t), n) or v.shape != q.shape or a.shape != q.shape:
        return [f"inconsistent shapes: times {t.shape}, positions {q.shape}, velocities "
                f"{v.shape}, accelerations {a.shape} (n={n})"]
    if not all(np.all(np.isfinite(x)) for x in (t, q, v, a)):
        return ["non-finite values in the trajectory"]
    issues = []
    times_ok = t[0] == 0.0 and bool(np.all(np.diff(t) > 0))
    if not times_ok:
        issues.append("times must start at 0 and strictly increase")
    vel, acc = np.asarray(vel_limits, dtype=float), np.asarray(acc_limits, dtype=float)
    if max(np.abs(v[0]).max(), np.abs(v[-1]).max()) > 1e-6 * max(1.0, vel.max()):
        issues.append("trajectory does not start and end at rest")
    dts = np.diff(t)[:, None]
    candidates = [_limit_issue("velocity", v, vel, tol, t, "rad/s"),
                  _limit_issue("acceleration", a, acc, tol, t, "rad/s^2")]
    if len(t) > 1 and times_ok:
        vfd = np.diff(q, axis=0) / dts
        candidates.append(_limit_issue("finite-difference velocity", vfd, vel, tol, t, "rad/s"))
        afd = 2 * np.diff(vfd, axis=0) / (dts[1:] + dts[:-1])
        candidates.append(_limit_issue("finite-difference acceleration", afd, acc, tol, t[1:],
                                       "rad/s^2"))
    issues += [c for c in candidates if c]
    states, owner = _polyline_states(q, problem)
    bad = _first_invalid(states, problem)
    if bad is not None:
        i = int(owner[bad])
        where = (f"at t={t[0]:.3f} s" if bad == 0
                 else f"between t={t[i]:.3f} s and t={t[i + 1]:.3f} s")
        issues.append(f"invalid state (collision or outside limits) {where}")
    return issues


def _refined(problem: PlanningProblem, factor: int) -> PlanningProblem:
    """The problem with an edge-checking resolution ``factor`` times finer."""
    extra = problem.edge_extra
    return replace(problem, max_step=problem.max_step / factor,
                   edge_extra=None if extra is None else (lambda a, b: factor * int(extra(a, b))))


def plan(start: np.ndarray, goal: np.ndarray, problem: PlanningProblem, *,
         rng: np.random.Generator, vel_limits: np.ndarray, acc_limits: np.ndarray,
         timeout_s: float = 5.0, range_rad: float | None = None, smooth_iterations: int = 100,
         smooth_time_s: float = 1.0, dt: float = 0.01, blend: float = 0.1, max_attempts: int = 4
         ) -> tuple[PlanResult, Trajectory | None]:
    """Plan start -> goal: rrt_connect -> shortcut -> time_parameterize -> check_trajectory.

    Edge checks are discrete, so an edge grazing an obstacle (shortcuts like to) can clip it
    between two checked states; the re-check, sampling other states, then finds that. So on a
    failed check ``plan`` retries, up to ``max_attempts`` in all, with the planning stages
    checking edges 2, 4, 8, ... times finer: the shortcut and time parameterisation are redone
    from the planner's path, which is only re-planned (within what is left of ``timeout_s``) if
    it is itself invalid at the finer resolution. The re-check always uses ``problem`` as given.
    Only a trajectory that passed :func:`check_trajectory` is returned; otherwise the result is
    a failure naming the first problems and the trajectory is None.

    Returns
    -------
    (PlanResult, Trajectory or None)
        ``result.path`` is the shortened geometric path. ``planning_time_s`` and ``n_checks``
        cover all stages and attempts; ``n_nodes`` is that of the last planner call.
    """
    t0 = time.perf_counter()
    prob, checks = _counting(problem)
    res = rrt_connect(start, goal, prob, rng=rng, timeout_s=timeout_s, range_rad=range_rad)
    if not res.success:
        return replace(res, n_checks=checks[0]), None
    raw, issues, note = res.path, [], ""
    for attempt in range(max_attempts):
        fine = _refined(prob, 2**attempt) if attempt else prob
        if attempt and _first_invalid(_polyline_states(raw, fine)[0], fine) is not None:
            res = rrt_connect(start, goal, fine, rng=rng, range_rad=range_rad,
                              timeout_s=timeout_s - (time.perf_counter() - t0))
            if not res.success:
                note = f" (re-planning with {2**attempt}x finer edge checks: {res.reason})"
                break
            raw = res.path
        path = shortcut(raw, fine, rng=rng, iterations=smooth_iterations,
                        time_budget_s=smooth_time_s)
        traj = time_parameterize(path, vel_limits, acc_limits, dt=dt, blend=blend, problem=fine)
        issues = check_trajectory(traj, prob, vel_limits, acc_limits)
        if not issues:
            elapsed = time.perf_counter() - t0
            return PlanResult(True, path, "", elapsed, res.n_nodes, checks[0]), traj
    return PlanResult(False, None, "trajectory check failed: " + "; ".join(issues[:3]) + note,
                      time.perf_counter() - t0, res.n_nodes, checks[0]), None
