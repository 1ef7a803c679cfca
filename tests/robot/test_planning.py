"""Tests of robot.planning on 2-D toy worlds and a 6-D joint-space box world (no simulator)."""
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from robot import planning
from robot.planning import (DEFAULT_MAX_STEP_RAD, PlanningProblem, Trajectory, check_trajectory,
                            edge_valid, interpolate, path_length, plan, rrt_connect, shortcut,
                            time_parameterize)

CIRCLES = [((0.3, 0.3), 0.12), ((0.75, 0.7), 0.12), ((0.2, 0.75), 0.1)]
START, GOAL = np.array([0.1, 0.1]), np.array([0.9, 0.9])
VEL, ACC = np.array([1.0, 1.5]), np.array([2.0, 3.0])


def toy_valid(q):
    """[0,1]^2, three discs and a wall x in [0.45, 0.55] with a passage y in [0.47, 0.53]."""
    x, y = q
    if not (0.0 <= x <= 1.0 and 0.0 <= y <= 1.0):
        return False
    if any((x - cx) ** 2 + (y - cy) ** 2 < r * r for (cx, cy), r in CIRCLES):
        return False
    return not (0.45 <= x <= 0.55 and not 0.47 <= y <= 0.53)


@pytest.fixture
def toy():
    return PlanningProblem(np.zeros(2), np.ones(2), toy_valid, max_step=0.01)


def free_problem(n=2, lo=0.0, hi=1.0, **kw):
    return PlanningProblem(np.full(n, lo), np.full(n, hi), lambda q: True, **kw)


def assert_valid_path(path, problem, start, goal):
    np.testing.assert_array_equal(path[0], start)
    np.testing.assert_array_equal(path[-1], goal)
    assert all(problem.is_valid(q) for q in path)
    assert all(edge_valid(a, b, problem) for a, b in zip(path[:-1], path[1:]))


def distance_to_polyline(q, path):
    a, b = path[:-1], path[1:]
    d = b - a
    t = np.clip(np.einsum("ij,ij->i", q - a, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + t[:, None] * d - q, axis=1)))


# --------------------------------------------------------------------------- problem / edges
def test_problem_defaults_and_validation():
    p = free_problem(3)
    np.testing.assert_allclose(p.max_step, np.full(3, np.deg2rad(1.0)))
    assert DEFAULT_MAX_STEP_RAD == pytest.approx(np.deg2rad(1.0)) and p.dim == 3
    with pytest.raises(ValueError):
        PlanningProblem(np.ones(2), np.zeros(2), lambda q: True)
    with pytest.raises(ValueError):
        free_problem(2, max_step=0.0)


def test_interpolate_respects_max_step_and_edge_extra():
    p = free_problem(2, max_step=np.array([0.01, 0.05]))
    a, b = np.array([0.0, 0.0]), np.array([0.1, 0.9])
    states = interpolate(a, b, p)
    np.testing.assert_array_equal(states[0], a)
    np.testing.assert_array_equal(states[-1], b)
    assert np.all(np.abs(np.diff(states, axis=0)) <= p.max_step + 1e-12)
    assert len(states) == 18 + 1  # joint 1 needs ceil(0.9 / 0.05) = 18 steps
    p_extra = free_problem(2, max_step=np.array([0.01, 0.05]), edge_extra=lambda a, b: 50)
    assert len(interpolate(a, b, p_extra)) == 51
    assert len(interpolate(a, a, p)) == 2  # at least one step, both ends


def test_edge_valid_checks_middle_first():
    calls = []

    def only_middle_invalid(q):
        calls.append(q.copy())
        return abs(q[0] - 0.5) > 1e-9

    p = PlanningProblem(np.zeros(1), np.ones(1), only_middle_invalid, max_step=0.1)
    assert not edge_valid(np.array([0.0]), np.array([1.0]), p)
    assert len(calls) == 1  # the collision in the middle is found by the first check
    calls.clear()
    assert edge_valid(np.array([0.0]), np.array([0.4]), p)
    assert len(calls) == 5  # every interpolated state, ends included


# --------------------------------------------------------------------------- RRT-Connect
@pytest.mark.parametrize("seed", range(5))
def test_rrt_connect_through_narrow_passage(toy, seed):
    rng = np.random.default_rng(seed)
    res = rrt_connect(START, GOAL, toy, rng=rng, timeout_s=5.0, range_rad=0.1)
    assert res.success and res.reason == ""
    assert res.n_nodes > 2 and res.n_checks > 0 and res.planning_time_s < 5.0
    assert_valid_path(res.path, toy, START, GOAL)


def test_rrt_connect_is_deterministic_for_a_seed(toy):
    r1 = rrt_connect(START, GOAL, toy, rng=np.random.default_rng(7), timeout_s=5.0, range_rad=0.1)
    r2 = rrt_connect(START, GOAL, toy, rng=np.random.default_rng(7), timeout_s=5.0, range_rad=0.1)
    np.testing.assert_array_equal(r1.path, r2.path)
    assert (r1.n_nodes, r1.n_checks) == (r2.n_nodes, r2.n_checks)


def test_rrt_connect_tries_the_direct_edge_first(toy):
    res = rrt_connect([0.1, 0.1], [0.1, 0.5], toy, rng=np.random.default_rng(0), timeout_s=1.0)
    assert res.success and len(res.path) == 2 and res.n_nodes == 2


@pytest.mark.parametrize("start, goal, expected", [
    ([0.3, 0.3], GOAL, "start state is invalid"),
    (START, [0.75, 0.7], "goal state is invalid"),
    (START, [1.5, 0.5], "goal state is invalid: outside the joint limits"),
    (START, [0.5, 0.5, 0.5], "goal state has shape"),
])
def test_invalid_query_fails_with_reason(toy, start, goal, expected):
    res = rrt_connect(start, goal, toy, rng=np.random.default_rng(0), timeout_s=1.0)
    assert not res.success and res.path is None and expected in res.reason
    result, traj = plan(start, goal, toy, rng=np.random.default_rng(0), vel_limits=VEL,
                        acc_limits=ACC, timeout_s=1.0)
    assert not result.success and traj is None and expected in result.reason


def test_impossible_query_times_out_with_reason():
    def ring(q):  # goal (0.8, 0.2) enclosed by a closed ring
        r = np.hypot(q[0] - 0.8, q[1] - 0.2)
        return bool(np.all((q >= 0) & (q <= 1))) and not 0.05 <= r <= 0.1

    p = PlanningProblem(np.zeros(2), np.ones(2), ring, max_step=0.01)
    t0 = time.perf_counter()
    res = rrt_connect([0.1, 0.9], [0.8, 0.2], p, rng=np.random.default_rng(0), timeout_s=0.5,
                      range_rad=0.1)
    elapsed = time.perf_counter() - t0
    assert not res.success and res.path is None
    assert res.reason.startswith("timeout after 0.50 s (") and f"{res.n_nodes} nodes" in res.reason
    assert 0.5 <= res.planning_time_s <= elapsed < 0.5 + 0.3


# --------------------------------------------------------------------------- shortcut
@pytest.mark.parametrize("seed", range(5))
def test_shortcut_shortens_and_keeps_validity(toy, seed):
    rng = np.random.default_rng(seed)
    raw = rrt_connect(START, GOAL, toy, rng=rng, timeout_s=5.0, range_rad=0.1).path
    short = shortcut(raw, toy, rng=rng, iterations=100, time_budget_s=2.0)
    assert path_length(short) <= path_length(raw) + 1e-12
    assert len(short) <= len(raw)
    assert_valid_path(short, toy, START, GOAL)


def test_shortcut_straightens_a_free_zigzag():
    p = free_problem(2, max_step=0.01)
    zigzag = np.array([[0.0, 0.0], [0.2, 0.8], [0.4, 0.1], [0.6, 0.9], [1.0, 1.0]])
    short = shortcut(zigzag, p, rng=np.random.default_rng(0))
    np.testing.assert_array_equal(short, zigzag[[0, -1]])
    assert path_length(short) == pytest.approx(np.sqrt(2.0))


def test_path_length():
    assert path_length(np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 5.0]])) == pytest.approx(6.0)


# --------------------------------------------------------------------------- time parameterisation
L_PATH = np.array([[0.1, 0.1], [0.9, 0.1], [0.9, 0.9], [0.1, 0.9]])


def finite_differences(traj):
    dt = np.diff(traj.times)[:, None]
    v = np.diff(traj.positions, axis=0) / dt
    return v, 2 * np.diff(v, axis=0) / (dt[1:] + dt[:-1])


@pytest.mark.parametrize("blend", [0.0, 0.1, 0.3])
def test_time_parameterize_respects_limits_and_rests(blend):
    p = free_problem(2, max_step=0.01)
    traj = time_parameterize(L_PATH, VEL, ACC, dt=0.002, blend=blend, problem=p)
    assert traj.method == "toppra"
    v, a = finite_differences(traj)
    assert np.all(np.abs(v) <= VEL * (1 + 1e-3)) and np.all(np.abs(a) <= ACC * (1 + 1e-3))
    assert np.all(np.abs(traj.velocities) <= VEL * (1 + 1e-3))
    assert np.all(np.abs(traj.accelerations) <= ACC * (1 + 1e-3))
    np.testing.assert_allclose(traj.positions[[0, -1]], L_PATH[[0, -1]], atol=1e-12)
    np.testing.assert_allclose(traj.velocities[[0, -1]], 0.0, atol=1e-12)
    assert np.all(np.diff(traj.times) <= 0.002 + 1e-12) and traj.times[0] == 0.0
    assert check_trajectory(traj, p, VEL, ACC) == []
    deviation = max(distance_to_polyline(q, L_PATH) for q in traj.positions)
    if blend == 0.0:
        assert deviation < 1e-9  # exactly on the checked segments, stopping at the corners
    else:
        assert 0.0 < deviation <= blend / 2 * np.sqrt(2) + 1e-9  # rounded corners
    assert traj.duration > 0


def test_blends_near_obstacles_fall_back_to_stopping_at_the_corner():
    def corner_post(q):  # a square filling the inside of the first corner, 0.005 off
        inside = 0.5 <= q[0] <= 0.895 and 0.105 <= q[1] <= 0.5
        return bool(np.all((q >= 0) & (q <= 1))) and not inside

    p = PlanningProblem(np.zeros(2), np.ones(2), corner_post, max_step=0.01)
    traj = time_parameterize(L_PATH, VEL, ACC, dt=0.01, blend=0.3, problem=p)
    assert check_trajectory(traj, p, VEL, ACC) == []
    at_corner = np.flatnonzero(np.linalg.norm(traj.positions - L_PATH[1], axis=1) < 1e-9)
    assert at_corner.size == 1 and np.allclose(traj.velocities[at_corner], 0.0)
    # the second corner is free, so it is rounded: the trajectory never passes through it
    assert np.min(np.linalg.norm(traj.positions - L_PATH[2], axis=1)) > 0.05


@pytest.mark.parametrize("blend", [0.0, 0.1])
def test_time_parameterize_follows_planned_paths(toy, blend):
    for seed in range(3):
        rng = np.random.default_rng(seed)
        raw = rrt_connect(START, GOAL, toy, rng=rng, timeout_s=5.0, range_rad=0.1).path
        traj = time_parameterize(raw, VEL, ACC, dt=0.01, blend=blend, problem=toy)
        deviation = max(distance_to_polyline(q, raw) for q in traj.positions)
        assert deviation <= (1e-9 if blend == 0.0 else blend / 2 * np.sqrt(2))
        np.testing.assert_allclose(traj.positions[[0, -1]], raw[[0, -1]], atol=1e-12)


def test_trapezoid_fallback_when_toppra_fails(monkeypatch):
    monkeypatch.setattr(planning.toppra.algorithm.TOPPRA, "compute_trajectory",
                        lambda self, sd_start=0, sd_end=0: None)
    p = free_problem(2, max_step=0.01)
    traj = time_parameterize(L_PATH, VEL, ACC, dt=0.002, problem=p)
    assert traj.method == "trapezoid"
    assert check_trajectory(traj, p, VEL, ACC) == []
    assert max(distance_to_polyline(q, L_PATH) for q in traj.positions) < 1e-9
    v, a = finite_differences(traj)
    assert np.all(np.abs(v) <= VEL * (1 + 1e-3)) and np.all(np.abs(a) <= ACC * (1 + 1e-3))


def test_single_state_path():
    traj = time_parameterize(np.array([[0.2, 0.3], [0.2, 0.3]]), VEL, ACC)
    assert traj.duration == 0.0 and traj.positions.shape == (1, 2)
    assert check_trajectory(traj, free_problem(2), VEL, ACC) == []


def test_trajectory_dict_round_trip_and_sampling():
    traj = time_parameterize(L_PATH, VEL, ACC, dt=0.01)
    back = Trajectory.from_dict(json.loads(json.dumps(traj.to_dict())))
    assert set(traj.to_dict()) >= {"times", "positions", "velocities", "accelerations"}
    for key in ("times", "positions", "velocities", "accelerations"):
        np.testing.assert_array_equal(getattr(back, key), getattr(traj, key))
    assert back.method == traj.method and back.duration == traj.duration
    np.testing.assert_array_equal(traj.sample(0.0), L_PATH[0])
    np.testing.assert_array_equal(traj.sample(traj.duration + 1.0), L_PATH[-1])
    i = len(traj.times) // 2
    mid = 0.5 * (traj.times[i] + traj.times[i + 1])
    np.testing.assert_allclose(traj.sample(mid), 0.5 * (traj.positions[i] + traj.positions[i + 1]))


def test_check_trajectory_reports_problems(toy):
    p = free_problem(2, max_step=0.01)
    traj = time_parameterize(L_PATH, VEL, ACC, dt=0.01)
    assert check_trajectory(traj, p, VEL, ACC) == []
    issues = check_trajectory(traj, p, 0.5 * VEL, 0.5 * ACC)
    assert any(s.startswith("velocity limit exceeded") for s in issues)
    assert any(s.startswith("acceleration limit exceeded") for s in issues)
    # L_PATH crosses the discs of the toy world
    assert any("invalid state" in s for s in check_trajectory(traj, toy, VEL, ACC))
    moving = Trajectory(traj.times, traj.positions, traj.velocities + 0.1, traj.accelerations)
    assert "trajectory does not start and end at rest" in check_trajectory(moving, p, VEL, ACC)


# --------------------------------------------------------------------------- facade
def test_plan_returns_a_checked_trajectory(toy):
    for seed in range(10):
        result, traj = plan(START, GOAL, toy, rng=np.random.default_rng(seed), vel_limits=VEL,
                            acc_limits=ACC, timeout_s=5.0, range_rad=0.1, smooth_iterations=100,
                            dt=0.01)
        assert result.success, result.reason
        assert_valid_path(result.path, toy, START, GOAL)
        assert check_trajectory(traj, toy, VEL, ACC) == []
        np.testing.assert_allclose(traj.positions[[0, -1]], [START, GOAL], atol=1e-12)


def test_plan_with_edge_extra(toy):
    calls = []

    def extra(a, b):  # stand-in for "at most 5 mm of end-effector motion per step"
        calls.append(1)
        return int(np.ceil(np.linalg.norm(b - a) / 0.004))

    p = PlanningProblem(toy.lower, toy.upper, toy.is_valid, max_step=0.01, edge_extra=extra)
    result, traj = plan(START, GOAL, p, rng=np.random.default_rng(0), vel_limits=VEL,
                        acc_limits=ACC, range_rad=0.1)
    assert result.success and calls and check_trajectory(traj, p, VEL, ACC) == []
    for a, b in zip(result.path[:-1], result.path[1:]):
        steps = np.linalg.norm(np.diff(interpolate(a, b, p), axis=0), axis=1)
        assert np.all(steps <= 0.004 + 1e-12)


def box_world_6d():
    boxes = [(np.zeros(6), np.full(6, 0.9)),
             (np.array([1.5, -1.5, 1.5, 0.0, 0.0, 0.0]), np.array([0.6, 0.6, 0.6, 3.2, 3.2, 3.2]))]

    def valid(q):
        return bool(np.all(np.abs(q) <= np.pi)) and not any(
            np.all(np.abs(q - c) < h) for c, h in boxes)

    return PlanningProblem(np.full(6, -np.pi), np.full(6, np.pi), valid)


def test_6d_box_world_plans_quickly():
    problem = box_world_6d()
    start, goal = np.full(6, -1.5), np.full(6, 1.5)
    assert not edge_valid(start, goal, problem)
    vel, acc = np.full(6, 2.0), np.full(6, 5.0)
    for seed in range(3):
        t0 = time.perf_counter()
        result, traj = plan(start, goal, problem, rng=np.random.default_rng(seed), vel_limits=vel,
                            acc_limits=acc, timeout_s=5.0)
        assert result.success, result.reason
        assert time.perf_counter() - t0 < 3.0
        assert_valid_path(result.path, problem, start, goal)
        assert check_trajectory(traj, problem, vel, acc) == []


def test_module_needs_no_simulator_or_ompl():
    code = ("import sys, robot.planning; "
            "bad = [m for m in ('ompl', 'pybullet', 'fcl') if m in sys.modules]; "
            "sys.exit(str(bad) if bad else 0)")
    root = Path(__file__).resolve().parents[2]
    subprocess.run([sys.executable, "-c", code], check=True, cwd=root)
