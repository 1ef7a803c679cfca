"""app/pick.py: the choice of grasps where none passes the physics trial."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from app.pick import physics_fallback
from grasping.grasp import Grasp
from grasping.validation import GraspResult
from robot.arm import top_down


def _result(score: float, checks: dict, reason: str = "", info: dict | None = None) -> GraspResult:
    g = Grasp(top_down([0.4, 0.0, 0.8]), 0.05, score, np.zeros((2, 3)))
    r = GraspResult(g, checks={"collision": None, "reachable": None, "physics": None, **checks}, reason=reason)
    if info is not None:
        r.info["physics"] = info
    return r


def test_fallback_keeps_grasps_that_gripped_best_first():
    ok = {"collision": True, "reachable": True, "physics": False}
    lift_big = _result(0.9, ok, "slipped 60 mm during lift", {"lift_slip": 0.06})
    lift_small = _result(0.5, ok, "slipped 25 mm during lift", {"lift_slip": 0.025})
    shake = _result(0.3, ok, "slipped 30 mm during shake", {"lift_slip": 0.01, "shake_slip": 0.03})
    shake_dropped = _result(0.97, ok, "dropped during shake", {"lift_slip": 0.005, "shake_slip": 0.2})
    dropped = _result(0.95, ok, "dropped during lift", {"lift_slip": 0.2})
    no_grip = _result(0.99, ok, "nothing gripped after closing", {"touching": [False, False]})
    collides = _result(0.99, {"collision": False}, "gripper hits table at grasp")
    untried = _result(0.99, {"collision": True, "reachable": True}, "physics trial not run: limit")
    out = physics_fallback([lift_big, dropped, shake_dropped, collides, shake, no_grip, lift_small, untried])
    assert out == [shake, shake_dropped, lift_small, lift_big]


def test_fallback_is_empty_when_nothing_gripped():
    ok = {"collision": True, "reachable": True, "physics": False}
    assert physics_fallback([_result(0.9, ok, "nothing gripped after closing", {})]) == []
    assert physics_fallback([]) == []



class _TrialValidator:
    """What held_in_turn asks of a GraspValidator: its config and one trial at a time (these hold
    where ``holds`` says, by score)."""

    def __init__(self, holds: dict, physics_trials: int = 24):
        from grasping.validation import ValidationConfig
        self.config = ValidationConfig(physics_trials=physics_trials)
        self.holds, self.tried = holds, []

    def physics_trial(self, r, twin, target):
        self.tried.append(r.grasp.score)
        r.checks["physics"] = self.holds[r.grasp.score]
        if not r.checks["physics"]:
            r.reason = "slipped"
        return r.checks["physics"]


def _reachable(*scores):
    from grasping.validation import GraspResults
    return GraspResults(_result(s, {"collision": True, "reachable": True}) for s in scores)


def test_physics_trials_run_in_score_order_only_as_far_as_grasps_are_asked_for():
    from app.pick import held_in_turn
    results = _reachable(0.5, 0.9, 0.7, 0.3)
    results.append(_result(0.99, {"collision": False}, "gripper hits table"))
    v = _TrialValidator({0.9: False, 0.7: True, 0.5: True, 0.3: True})
    timings = {"validation": 0.0}
    held = held_in_turn(v, None, "obj", results, (), None, timings, [])
    first = next(held)
    assert first.grasp.score == 0.7 and v.tried == [0.9, 0.7]  # the best failed, the second held: no more trials
    held.close()
    assert v.tried == [0.9, 0.7] and results.physics_trials == 2
    untried = [r for r in results if r.checks["reachable"] and r.checks["physics"] is None]
    assert sorted(r.grasp.score for r in untried) == [0.3, 0.5]
    assert all(r.reason.startswith("physics trial not run") and not r.valid for r in untried)
    assert [r.grasp.score for r in results.valid] == [0.7] and timings["validation"] > 0


def test_without_a_grasp_that_holds_every_trial_runs_up_to_the_limit():
    from app.pick import held_in_turn
    results = _reachable(0.9, 0.8, 0.7)
    v = _TrialValidator(dict.fromkeys((0.9, 0.8, 0.7), False), physics_trials=2)
    assert list(held_in_turn(v, None, "obj", results, (), None, {"validation": 0.0}, [])) == []
    assert v.tried == [0.9, 0.8] and "physics_trials limit (2)" in results[2].reason
    no_trials = _TrialValidator({}, physics_trials=0)  # no trials configured: every reachable one is valid
    assert [r.grasp.score for r in held_in_turn(no_trials, None, "obj", _reachable(0.4, 0.6), (), None,
                                                {"validation": 0.0}, [])] == [0.6, 0.4]


def test_grasps_like_one_that_failed_are_tried_last(monkeypatch):
    import app.pick as pick
    results = _reachable(0.9, 0.8)
    monkeypatch.setattr(pick, "grasp_in_object", lambda T, mesh: T)
    monkeypatch.setattr(pick, "like_failed", lambda g, failed: g is results[0].grasp.T_world_tcp)
    v, notes = _TrialValidator({0.9: True, 0.8: True}), []
    held = pick.held_in_turn(v, None, "obj", results, [object()], None, {"validation": 0.0}, notes)
    assert next(held).grasp.score == 0.8 and v.tried == [0.8]
    assert notes == ["1 of 2 reachable grasps like one that failed on it before: tried last"]


def test_a_push_starts_behind_the_object_and_moves_it_toward_the_middle():
    import trimesh
    from app.pick import push_start
    box = trimesh.creation.box([0.06, 0.10, 0.05])
    box.apply_translation([0.50, -0.22, 0.75 + 0.025])
    hand = np.array([[sx * 0.01, sy * 0.012, z] for sx in (-1, 1) for sy in (-1, 1) for z in (-0.1, 0.05)])
    middle = np.array([0.43, -0.03])
    p = push_start(box, middle, hand, 0.75, distance=0.08, min_offset=0.1, clearance=0.015, tip_clearance=0.006)
    u = (middle - [0.50, -0.22]) / np.linalg.norm(middle - [0.50, -0.22])
    assert np.allclose(p.T_start[:3, 2], [0, 0, -1]) and np.allclose(p.T_start[:2, 1], u)  # down, closing along u
    assert p.T_start[2, 3] == pytest.approx(0.75 + 0.006 + 0.05)  # the fingertips 6 mm over the table
    back = ((box.vertices[:, :2] - [0.50, -0.22]) @ u).min()  # the box's back, along the push
    lead = (p.T_start[:2, 3] - [0.50, -0.22]) @ u + 0.012  # the leading finger's outer face
    assert lead == pytest.approx(back - 0.015, abs=1e-9)
    assert np.allclose(p.shift[:2], 0.08 * u) and np.allclose(p.move[:2], (0.08 + 0.015) * u)
    assert p.move[2] == 0 and p.shift[2] == 0
    near = box.copy().apply_translation([-0.05, 0.17, 0.0])  # 5 cm from the middle
    assert push_start(near, middle, hand, 0.75, distance=0.08, min_offset=0.1) is None
    close = box.copy().apply_translation([-0.05, 0.07, 0.0])  # 12 cm away: pushed to 5 cm short of it
    pc = push_start(close, middle, hand, 0.75, distance=0.08, min_offset=0.1)
    gap = np.linalg.norm(middle - [0.45, -0.15])
    assert np.linalg.norm(pc.shift) == pytest.approx(gap - 0.05)


def test_a_drag_presses_on_the_objects_top_and_moves_with_it_toward_the_middle():
    import trimesh
    from app.pick import drag_start
    box = trimesh.creation.box([0.06, 0.10, 0.05])
    box.apply_translation([0.50, -0.22, 0.75 + 0.025])
    hand = np.array([[sx * 0.01, sy * 0.012, z] for sx in (-1, 1) for sy in (-1, 1) for z in (-0.1, 0.05)])
    middle = np.array([0.43, -0.03])
    p = drag_start(box, middle, hand, distance=0.08, min_offset=0.1, press=0.01)
    u = (middle - [0.50, -0.22]) / np.linalg.norm(middle - [0.50, -0.22])
    assert p.drag and np.allclose(p.T_start[:3, 2], [0, 0, -1]) and np.allclose(p.T_start[:2, 1], u)
    assert p.T_start[2, 3] == pytest.approx(0.80 - 0.01 + 0.05)  # the fingertips 1 cm into the top
    top = box.vertices[box.vertices[:, 2] > 0.799]  # over the top point nearest the centre: a corner here
    assert np.min(np.linalg.norm(top[:, :2] - p.T_start[:2, 3], axis=1)) == pytest.approx(0, abs=1e-9)
    assert np.allclose(p.shift, p.move) and np.allclose(p.move[:2], 0.08 * u) and p.move[2] == 0
    near = box.copy().apply_translation([-0.05, 0.17, 0.0])  # 5 cm from the middle
    assert drag_start(near, middle, hand, distance=0.08, min_offset=0.1, press=0.01) is None


def test_a_long_object_whose_grasps_lie_out_of_reach_at_its_far_end_is_turned_about_its_near_end():
    """A lying bottle 20 cm long along x, its neck (where the grasps are) away from the robot: the
    hand pushes the neck sideways on an arc about the other end, toward the robot's side; the
    object is expected to follow by TURN_FOLLOW. A short object, grasps in the middle, or a neck
    toward the robot: no turn."""
    import trimesh
    from app.pick import TURN_ANGLE, TURN_END_IN, TURN_FOLLOW, turn_start
    bottle = trimesh.creation.box([0.20, 0.08, 0.06])
    bottle.apply_translation([0.45, 0.10, 0.75 + 0.03])
    hand = np.array([[sx * 0.01, sy * 0.012, z] for sx in (-1, 1) for sy in (-1, 1) for z in (-0.1, 0.05)])
    neck = np.array([[0.54, 0.10], [0.53, 0.11]])
    p = turn_start(bottle, neck, (0.0, 0.0), hand, 0.75)
    assert p is not None and p.turn is not None and len(p.moves) >= 2
    assert np.allclose(p.T_start[:3, 2], [0, 0, -1]) and p.T_start[2, 3] == pytest.approx(0.75 + 0.006 + 0.05)
    # the robot lies at -y of the bottle's axis: the neck goes clockwise, starting from its +y side
    assert p.T_start[1, 3] > 0.10 + 0.04 and p.T_start[0, 3] == pytest.approx(0.55 - TURN_END_IN, abs=1e-6)
    pivot = np.array([0.35 + TURN_END_IN, 0.10])
    way = p.T_start[:2, 3] + np.cumsum([m[:2] for m in p.moves], axis=0)
    r0 = np.linalg.norm(p.T_start[:2, 3] - pivot)
    assert np.allclose(np.linalg.norm(way - pivot, axis=1), r0)  # on the arc about the far end
    end_dir = (way[-1] - pivot) / r0
    start_dir = (p.T_start[:2, 3] - pivot) / r0
    assert np.degrees(np.arccos(np.clip(start_dir @ end_dir, -1, 1))) == pytest.approx(np.degrees(TURN_ANGLE))
    turned = Rotation.from_matrix(p.turn[:3, :3]).as_rotvec()[2]
    assert turned == pytest.approx(-TURN_ANGLE * TURN_FOLLOW)
    assert np.allclose(p.turn[:2, :2] @ pivot + p.turn[:2, 3], pivot)  # about the far end
    neck_after = p.turn[:2, :2] @ [0.55, 0.10] + p.turn[:2, 3]
    assert np.linalg.norm(neck_after) < np.linalg.norm([0.55, 0.10])  # nearer the robot
    assert turn_start(bottle, [[0.45, 0.10]], (0.0, 0.0), hand, 0.75) is None  # grasps in the middle
    assert turn_start(bottle, [[0.36, 0.10]], (0.0, 0.0), hand, 0.75) is None  # that end faces the robot
    cube = trimesh.creation.box([0.08, 0.08, 0.06]).apply_translation([0.45, 0.10, 0.78])
    assert turn_start(cube, [[0.48, 0.10]], (0.0, 0.0), hand, 0.75) is None  # not long


def test_pushes_are_tried_toward_the_middle_the_robot_and_past_a_neighbour_then_shorter():
    import trimesh
    from app.pick import _push_goals
    box = trimesh.creation.box([0.06, 0.10, 0.05])
    box.apply_translation([0.50, -0.22, 0.775])
    middle, robot = np.array([0.43, -0.03]), np.array([0.0, 0.0])
    goals = _push_goals(box, middle, robot, 0.08, turn=0.7)
    c = np.array([0.50, -0.22])
    gap = np.linalg.norm(middle - c)
    dirs = [(g - c) / np.linalg.norm(g - c) for g, _ in goals]
    assert [d for _, d in goals] == [0.08] * 4 + [0.04] * 4
    assert all(np.linalg.norm(g - c) == pytest.approx(gap) for g, _ in goals)  # all as far as the middle
    assert np.allclose(goals[0][0], middle) and np.allclose(dirs[1], (robot - c) / np.linalg.norm(robot - c))
    u = (middle - c) / gap
    assert [float(np.arccos(np.clip(d @ u, -1, 1))) for d in dirs[2:4]] == pytest.approx([0.7, 0.7])
    cross = [u[0] * d[1] - u[1] * d[0] for d in dirs[2:4]]  # turned anticlockwise, then clockwise
    assert cross[0] > 0 > cross[1]


def test_an_object_near_the_middle_is_still_pushed_toward_the_robot():
    """8 cm from the middle (under run.push_min_offset) no push goes toward it, but the push toward
    the robot lies a whole push away: a lying mustard's neck beyond reach comes nearer."""
    import trimesh
    from app.pick import _push_goals, push_start
    box = trimesh.creation.box([0.06, 0.10, 0.05])
    box.apply_translation([0.51, -0.03, 0.775])
    middle, robot = np.array([0.43, -0.03]), np.array([0.0, 0.0])
    goals = _push_goals(box, middle, robot, 0.08, min_offset=0.1)
    c = np.array([0.51, -0.03])
    assert np.linalg.norm(goals[1][0] - c) == pytest.approx(0.18) and np.linalg.norm(goals[0][0] - c) == pytest.approx(0.08)
    hand = np.array([[0.0, -0.01, 0.0], [0.0, 0.01, 0.0], [0.01, 0.0, 0.02]])
    starts = [push_start(box, g, hand, 0.75, distance=d, min_offset=0.1) for g, d in goals]
    assert starts[0] is None and starts[1] is not None
    assert np.linalg.norm(starts[1].shift[:2]) == pytest.approx(0.08)


def _push_fakes(box, neighbour_beyond: float):
    """A twin and validator just rich enough for push_aside: a neighbour lies where a push longer
    than ``neighbour_beyond`` (m) would put the box."""
    from types import SimpleNamespace
    import trimesh
    from app.config import load_config
    T = np.eye(4)
    T[:3, 3] = box.bounds.mean(axis=0)
    shifts = []

    def meets(name, T_body, **kw):
        d = float(np.linalg.norm(T_body[:2, 3] - T[:2, 3]))
        shifts.append(d)
        return ["obj_001"] if d > neighbour_beyond else []
    hand = trimesh.creation.box([0.02, 0.024, 0.15])
    twin = SimpleNamespace(names=["obj_000", "obj_001"], body_pose=lambda n: T.copy(), meets=meets,
                           config=load_config(None, []), scene=SimpleNamespace(table_height=0.75),
                           arm=SimpleNamespace(T_world_base=np.eye(4)))
    validator = SimpleNamespace(gripper=SimpleNamespace(closed_drive=0.8, mesh=lambda drive: hand),
                                scenes=lambda twin, target: (None, None, None))
    world = SimpleNamespace(arm=SimpleNamespace(q=lambda: np.zeros(6), spec=None))
    return twin, validator, world, shifts


@pytest.mark.parametrize("wait", [True, False])
def test_a_short_push_past_a_neighbour_waits_for_it_when_asked(monkeypatch, wait):
    """A whole push would put the object on a neighbour, a short one is free: with ``wait`` nothing
    moves and the note says the push waits (the neighbour may be picked first: a far mustard had
    spent its pushes half a push at a time); without, the short push goes."""
    import trimesh
    import app.pick
    from app.pick import PUSH_WAITS, push_aside
    box = trimesh.creation.box([0.06, 0.10, 0.05])
    box.apply_translation([0.56, 0.15, 0.775])
    twin, validator, world, shifts = _push_fakes(box, neighbour_beyond=0.05)
    path = np.zeros((2, 6))
    monkeypatch.setattr(app.pick, "_push_paths", lambda *a, **kw: ((np.zeros(6), path, path, path), None))
    monkeypatch.setattr(app.pick, "path_trajectory", lambda *a, **kw: "traj")
    ran, planned = [], []
    rc = twin.config.run
    note = push_aside(world, twin, "obj_000", box, np.array([0.43, -0.03]), planner=None, validator=validator,
                      run_config=rc, plan=lambda q0, q1, **kw: "traj",
                      run=lambda step: ran.append(step.name) or SimpleOutcome(), go_home=lambda **kw: None,
                      timings={"planning": 0.0}, planned=planned, wait=wait)
    assert max(shifts) == pytest.approx(rc.push_distance)  # the whole pushes were looked at first
    if wait:
        assert note.startswith(PUSH_WAITS) and "obj_001" in note and ran == [], (note, ran)
    else:
        assert note.startswith("pushed 4 cm"), note
        assert ran[:4] == ["close", "to_prepush", "push_down", "push_aside"], ran


class SimpleOutcome:
    success = True
    reason = ""


def test_a_grasp_is_like_a_failed_one_near_it_with_the_same_axes_either_way_along_the_closing():
    import trimesh
    from app.pick import grasp_in_object, like_failed
    box = trimesh.creation.box([0.06, 0.10, 0.05])
    box.apply_translation([0.50, -0.22, 0.775])
    failed = [grasp_in_object(top_down([0.50, -0.22, 0.79], 0.3), box)]
    moved = box.copy().apply_translation([0.03, 0.0, 0.0])  # perceived again 3 cm on: the offset counts
    assert like_failed(grasp_in_object(top_down([0.53, -0.21, 0.79], 0.3), moved), failed)
    assert like_failed(grasp_in_object(top_down([0.53, -0.21, 0.79], 0.3 + np.pi), moved), failed)  # fingers swapped
    assert not like_failed(grasp_in_object(top_down([0.53, -0.18, 0.79], 0.3), moved), failed)  # 4 cm along
    assert not like_failed(grasp_in_object(top_down([0.53, -0.22, 0.79], 0.3 + np.pi / 2), moved), failed)
    tilted = top_down([0.53, -0.22, 0.79], 0.3)
    from scipy.spatial.transform import Rotation
    tilted[:3, :3] = Rotation.from_euler("x", 40, degrees=True).as_matrix() @ tilted[:3, :3]
    assert not like_failed(grasp_in_object(tilted, moved), failed)  # another approach
    assert not like_failed(grasp_in_object(top_down([0.53, -0.22, 0.79], 0.3), moved), [])


def test_why_no_grasp_fits_names_how_the_object_lies_and_the_hands_opening():
    from app.pick import fits_no_hand
    from grasping.gripper import GripperModel
    from robot.arm import load_robot_spec
    box = trimesh.creation.box([0.213, 0.164, 0.071])  # the dev set's cracker box lying flat
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", 0.6).as_matrix()  # turned on the table: the footprint's own rectangle
    T[:3, 3] = [0.4, 0.0, 0.75 + 0.0355]
    box.apply_transform(T)
    note = fits_no_hand(box, GripperModel(load_robot_spec("xarm6")))
    assert note == "none fits the hand: it stands 7.1 cm high and 16.4 x 21.3 cm across; the hand opens 8.9 cm"


def test_where_the_bins_map_has_room_nowhere_the_reason_says_so(monkeypatch):
    """No place pose at all (the carried footprint fits nowhere the map leaves free: a hammer
    after three objects) is no failed IK: the reason names the room and the turns tried."""
    from types import SimpleNamespace
    import app.pick
    from app.config import load_config
    from app.pick import place_configuration
    monkeypatch.setattr(app.pick, "heightmap_candidates", lambda *a, **kw: [])
    monkeypatch.setattr(app.pick, "_carried_points", lambda twin, target: np.random.default_rng(0).random((50, 3)))
    twin = SimpleNamespace(body_pose=lambda n: np.eye(4), collision_mesh=lambda n: None,
                           scene=SimpleNamespace(T_world_bin=np.eye(4)))
    planner = SimpleNamespace(scene=lambda twin, exclude, margin: None)
    validator = SimpleNamespace(config=None)
    rc = load_config(None, []).run
    q, reason, pose = place_configuration(planner, validator, twin, T_world_tcp_grasp=np.eye(4), target="obj_000",
                                          q_seed=np.zeros(6), drive=0.0, run_config=rc)
    assert q is None and pose is None
    assert reason.startswith("no room in the bin") and f"{2 * rc.place_yaws + 4} turns" in reason, reason


def test_where_nothing_fits_the_wall_gap_the_footprint_goes_nearer_the_walls(monkeypatch):
    """A 37 x 12 cm slab (a 33 cm hammer as its completion saw it: 38 cm) fits nowhere in the empty
    40 x 28 cm bin 2 cm inside the walls (36 cm, on the map's 1.5 cm cells less): it is placed
    nearer them, along the bin; a 33 cm one still keeps the 2 cm."""
    from types import SimpleNamespace
    import trimesh
    import app.pick
    from app.config import Config
    from app.pick import TIGHT_WALL_GAP, heightmap_candidates
    from robot.scene import build_static_scene
    monkeypatch.setattr(app.pick, "_open_hand_points", lambda gripper: np.zeros((0, 3)))
    config = Config()
    scene = build_static_scene(config.world)
    yaws = np.linspace(-np.pi, np.pi, 16, endpoint=False)
    half = scene.bin_inner_extents[:2] / 2
    for length, gap in ((0.37, TIGHT_WALL_GAP), (0.33, config.run.place_wall_gap)):
        slab = trimesh.creation.box([length, 0.12, 0.03])
        T_body = np.eye(4)
        T_body[:3, 3] = [0.45, 0.0, scene.table_height + 0.015]
        T = np.eye(4)
        T[:3, :3] = np.diag([1.0, -1.0, -1.0])
        T[:3, 3] = [0.45, 0.0, scene.table_height + 0.02]
        twin = SimpleNamespace(scene=scene, names=["obj_000"], collision_mesh=lambda n: slab,
                               body_pose=lambda n: T_body, bin_view=None, arm=SimpleNamespace(T_world_base=np.eye(4)))
        poses = heightmap_candidates(twin, SimpleNamespace(gripper=None), T, "obj_000", yaws, config.run)
        assert poses, length
        v = (poses[0].T_world_tcp @ np.linalg.inv(T) @ T_body @ np.c_[slab.vertices, np.ones(8)].T).T[:, :3]
        local = (np.linalg.inv(scene.T_world_bin) @ np.c_[v, np.ones(8)].T).T[:, :2]
        room = half - np.abs(local).max(0)
        assert room.min() >= gap - 0.001 and np.ptp(local[:, 0]) == pytest.approx(length, abs=0.002), (length, room)
        if length > 0.36:
            assert room[0] < config.run.place_wall_gap - 0.002  # nearer the end walls than the gap


def test_a_push_may_end_where_a_camera_looks_the_workspace_or_beside_the_bin():
    """The workspace (grown by PUSH_EDGE) is seen by the main camera; the table beside the bin by
    the camera over it, while it looks there: a push may end in either, nowhere else."""
    from app.beside_bin import beside_bin_bounds
    from app.config import load_config
    from app.pick import PUSH_EDGE, push_ends_seen
    from robot.scene import build_static_scene
    config = load_config(None, [])
    scene = build_static_scene(config.world)
    w = config.world
    (lo, hi) = beside_bin_bounds(config, scene)[:, :2]
    bin_xy = scene.T_world_bin[:2, 3]
    beside = (hi[0] - 0.12, bin_xy[1])  # beside the bin's +x wall (a mustard fell there), outside the workspace
    assert not (w.workspace_y[0] - PUSH_EDGE <= beside[1] <= w.workspace_y[1] + PUSH_EDGE
                and w.workspace_x[0] - PUSH_EDGE <= beside[0] <= w.workspace_x[1] + PUSH_EDGE)
    assert push_ends_seen(config, scene, (np.mean(w.workspace_x), np.mean(w.workspace_y)))
    assert push_ends_seen(config, scene, (w.workspace_x[1] + PUSH_EDGE - 0.005, np.mean(w.workspace_y)))
    assert push_ends_seen(config, scene, beside)
    assert not push_ends_seen(config, scene, (hi[0] + 0.05, hi[1] + 0.05))  # beyond both
    assert not push_ends_seen(config, scene, (w.workspace_x[1] + 0.1, w.workspace_y[0] - 0.1))
    off = load_config(None, ["camera.bin_camera.beside=0"])
    assert not push_ends_seen(off, scene, beside)


def test_where_the_full_rise_is_out_of_reach_the_hand_rises_as_far_as_it_reaches(monkeypatch):
    import app.pick as pick

    reach = 0.12  # the IK reaches 12 cm up from here, no higher
    asked = []

    def straight_up(validator, q, height, step=0.02):
        asked.append(height)
        return np.array([q, q + height]) if height <= reach + 1e-9 else None

    monkeypatch.setattr(pick, "_straight_up", straight_up)
    q = np.zeros(6)
    path, risen = pick._rise(None, q, 0.2)
    assert risen == pytest.approx(0.1) and asked == pytest.approx([0.2, 0.15, 0.1])
    assert path[-1] == pytest.approx(q + 0.1)
    path, risen = pick._rise(None, q, 0.1)  # within reach: all of it
    assert risen == pytest.approx(0.1)
    assert pick._rise(None, q, 0.6) == (None, 0.0)  # not even a quarter (0.15 m)


def test_the_wrist_turn_keeps_the_other_joints_and_stays_within_the_limits_and_free_states():
    """:func:`app.pick._turn_wrist`, which shakes off an object wedged across the open fingers:
    only the last joint moves, by the turn asked; none where that leaves its limit or a state meets
    the scene."""
    import app.pick as pick

    class Planner:
        model = type("M", (), {"lower": np.full(6, -3.0), "upper": np.full(6, 3.0)})()
        blocked_above = np.inf  # wrist angles over this meet the scene

        def valid_with(self, twin, Q, *, exclude=(), drive=None, attach=None, margin=None):
            self.asked = Q
            return Q[:, -1] <= self.blocked_above

    planner, q = Planner(), np.array([0.1, -0.2, 0.3, 0.0, 1.2, -0.5])
    path = pick._turn_wrist(planner, None, q, np.pi / 2)
    assert path[0] == pytest.approx(q) and path[-1] == pytest.approx(q + [0, 0, 0, 0, 0, np.pi / 2])
    assert np.all(path[:, :5] == q[:5]) and np.all(np.diff(path[:, -1]) <= 0.2 + 1e-9)
    assert len(planner.asked) == len(path) - 1  # every state after the start is checked
    assert pick._turn_wrist(planner, None, q, -np.pi) is None  # -0.5 - pi is past the -3 rad limit
    planner.blocked_above = 0.5
    assert pick._turn_wrist(planner, None, q, np.pi / 2) is None  # past 0.5 rad it meets something
    assert pick._turn_wrist(planner, None, q, -np.pi / 2)[-1, -1] == pytest.approx(-0.5 - np.pi / 2)
