"""robot/ik.py: batched IK and tracking TCP lines."""
from __future__ import annotations

import numpy as np

from robot.arm import load_robot_spec, top_down
from robot.collision import CollisionScene, RobotCollisionModel
from robot.ik import BatchIK

TOL = (1e-3, np.deg2rad(0.5))


def _ik() -> tuple[BatchIK, object]:
    spec = load_robot_spec("xarm6")
    T_base = np.eye(4)
    T_base[2, 3] = 0.75
    return BatchIK(RobotCollisionModel(spec, T_base, CollisionScene(0.0)).kinematics, spec), spec


def _line(T0: np.ndarray, dz: float, n: int) -> np.ndarray:
    line = np.repeat(T0[None], n + 1, axis=0)
    line[:, 2, 3] += dz * np.arange(n + 1) / n
    return line


def test_track_follows_vertical_lines_together_and_stops_where_out_of_reach():
    ik, spec = _ik()
    T_a, T_b = top_down([0.40, 0.0, 0.85]), top_down([0.35, -0.10, 0.80])
    (qa, qb), _, _ = ik.solve(np.array([T_a, T_b]), np.repeat(spec.home[None], 2, 0), 200)
    far = _line(T_b, 1.5, 30)  # up 1.5 m: out of the arm's reach before the end
    paths, fails = ik.track([_line(T_a, 0.10, 10), far], np.array([qa, qb]), 20, *TOL, np.deg2rad(30))
    assert fails[0] is None and paths[0].shape == (11, len(spec.arm_joints))
    tcp = ik.tcp(paths[0])
    assert np.allclose(tcp[:, :2, 3], T_a[:2, 3], atol=1e-3) and np.allclose(tcp[:, 2, 3], _line(T_a, 0.10, 10)[:, 2, 3], atol=1e-3)
    assert np.abs(np.diff(paths[0], axis=0)).max() < np.deg2rad(30)
    assert paths[1] is None and fails[1].kind == "ik" and 1 <= fails[1].step < 30 and fails[1].position_error > TOL[0]


def test_track_reports_a_jump():
    ik, spec = _ik()
    T = top_down([0.40, 0.0, 0.85])
    (q,), _, _ = ik.solve(T[None], spec.home[None], 200)
    paths, fails = ik.track([_line(T, 0.10, 1)], q[None], 20, *TOL, max_jump=1e-4)  # 10 cm in one step
    assert paths == [None] and fails[0].kind == "jump" and fails[0].step == 1 and fails[0].jump > 1e-4


def test_a_target_out_of_reach_stops_early_at_its_closest_and_one_in_reach_is_still_solved():
    ik, spec = _ik()
    near, far = top_down([0.40, 0.0, 0.85]), top_down([1.60, 0.0, 0.85])  # 1.6 m out: beyond the reach
    seeds = np.repeat(spec.home[None], 2, 0)
    iterations = []
    real_fk = ik.kin.fk

    def counting_fk(Q, *a, **k):
        iterations.append(len(Q))
        return real_fk(Q, *a, **k)

    ik.kin.fk = counting_fk
    try:
        Q, pe, re = ik.solve(np.array([near, far]), seeds, 500)
    finally:
        ik.kin.fk = real_fk
    assert pe[0] <= 5e-4 and re[0] <= np.deg2rad(0.25)
    assert len(iterations) < 100  # not 500: the far row settled and stopped
    # where it stopped is as close as the full 500 iterations get (within the stall tolerance)
    Q_full, pe_full, re_full = ik.solve(far[None], spec.home[None], 500, stall_window=0)
    assert pe[1] + 0.3 * re[1] <= pe_full[0] + 0.3 * re_full[0] + 2e-3
    assert pe[1] > 0.5  # still out of reach
