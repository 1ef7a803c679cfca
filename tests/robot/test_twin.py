"""Tests of robot.twin: its own client with robot, table and bin; bodies added, moved, removed,
updated; state saved and restored around trials; the FCL mirror."""
from __future__ import annotations

import fcl
import numpy as np
import pybullet
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from app.config import Config
from perception.transforms import pose_to_matrix
from robot.bodies import BodyConfig, make_body
from robot.twin import Twin
from robot.world import World

FAST = BodyConfig(decomposition="hull")


@pytest.fixture(scope="module")
def twin():
    with Twin(Config()) as t:
        yield t


@pytest.fixture(scope="module")
def bodies(tmp_path_factory, twin):
    """A box (off-axis inertia) and an L (two convex parts), resting on the table, in world frame."""
    folder = tmp_path_factory.mktemp("bodies")
    h = twin.scene.table_height
    box = trimesh.creation.box([0.05, 0.08, 0.12])
    box.apply_transform(pose_to_matrix([0.40, -0.10, h + 0.06], Rotation.from_euler("z", 0.5).as_quat()))
    v = np.array([(0, 0), (0.12, 0), (0.12, 0.04), (0.04, 0.04), (0.04, 0.12), (0, 0.12)])
    ell = trimesh.creation.extrude_triangulation(v, np.array([(3, 4, 5), (3, 5, 0), (3, 0, 1), (3, 1, 2)]), 0.04)
    ell.apply_translation([0.45, 0.02, h])
    return {"box": make_body(box, folder, "box", FAST),
            "ell": make_body(ell, folder, "ell", BodyConfig(decompose_timeout_s=30.0))}


@pytest.fixture
def clean(twin):
    """The twin with no bodies after the test."""
    yield twin
    for name in twin.names:
        twin.remove_body(name)


def test_twin_has_the_worlds_robot_table_and_bin():
    cfg = Config().replace({"robot.base_yaw": 0.3, "robot.base_position": [0.02, -0.01]})
    with Twin(cfg) as twin, World(cfg) as world:
        assert twin.client._client != world.client._client
        assert np.allclose(twin.arm.T_world_base, world.arm.T_world_base)
        assert (twin.arm.spec.name, twin.arm.spec.urdf) == (world.arm.spec.name, world.arm.spec.urdf)
        assert set(twin.static_ids) == set(world.static_ids)
        q = world.arm.spec.home + 0.1
        assert np.allclose(twin.arm.fk(q), world.arm.fk(q), atol=1e-9)


def test_body_pose_is_the_link_frame_and_set_body_pose_moves_it(clean, bodies):
    twin = clean
    twin.add_body("box", bodies["box"])
    assert np.allclose(twin.body_pose("box"), bodies["box"].T_world_body, atol=1e-6)
    T = pose_to_matrix([0.5, 0.1, 0.9], Rotation.from_euler("xyz", [0.4, -0.2, 1.0]).as_quat())
    twin.set_body_pose("box", T)
    assert np.allclose(twin.body_pose("box"), T, atol=1e-6)
    # PyBullet's own frame agrees: the body frame is its centre of mass on its principal axes
    pos, quat = twin.client.getBasePositionAndOrientation(twin.body_id("box"))
    assert np.allclose(pose_to_matrix(pos, quat), T, atol=1e-6)


def test_a_body_sits_on_the_table_without_a_gap(clean, bodies):
    twin = clean
    twin.add_body("box", bodies["box"])
    gap = min(p[8] for p in twin.client.getClosestPoints(twin.body_id("box"), twin.static_ids["table"], 0.01))
    assert abs(gap) < 3e-4  # Bullet's collision margin is the twin's 0.1 mm, not its default 1 mm


def _lowest_z(twin, name):
    return float(min((p.copy().apply_transform(twin.body_pose(name)).vertices[:, 2].min()
                      for p in twin.collision_parts(name))))


def test_drop_lowers_a_body_onto_the_bin_floor_or_onto_a_body_below_it(clean, bodies):
    """A body let go 20 cm above the bin's floor comes to rest on it (within the tolerance, not in
    it); one let go above another body in the bin rests on that one; ``onto`` names the bodies
    that hold it up, and one touching already does not move."""
    twin = clean
    sc = twin.scene
    floor = (sc.T_world_bin @ np.array([0, 0, 0, 1.0]))[2]
    twin.add_body("box", bodies["box"])
    twin.add_body("ell", bodies["ell"])
    T = np.eye(4)
    T[:3, 3] = sc.T_world_bin[:3, 3] + [0, 0, 0.3]
    twin.set_body_pose("box", T)
    fell = twin.drop("box")
    assert 0 <= _lowest_z(twin, "box") - floor <= 0.0021 and fell > 0.1
    assert twin.drop("box") == 0.0
    T2 = T.copy()
    T2[:3, 3] += [0.0, 0.0, 0.25]
    twin.set_body_pose("ell", T2)
    twin.drop("ell", onto=["box"])
    top = max((p.copy().apply_transform(twin.body_pose("box")).vertices[:, 2].max() for p in twin.collision_parts("box")))
    assert 0 <= _lowest_z(twin, "ell") - top <= 0.0021
    twin.set_body_pose("ell", T2)
    twin.drop("ell")  # the box not named: the ell falls through it to the floor
    assert 0 <= _lowest_z(twin, "ell") - floor <= 0.0021


def test_meets_names_what_a_body_moved_there_would_touch_less_the_table(clean, bodies):
    """The box at the L's place meets the L; moved into the bin's wall, the wall; where it stands
    (on the table) nothing, the table being ignored unless asked for; the box itself is not moved."""
    twin = clean
    twin.add_body("box", bodies["box"])
    twin.add_body("ell", bodies["ell"])
    T = twin.body_pose("box")
    assert twin.meets("box", T) == []
    assert twin.meets("box", T, ignore=()) == ["table"]
    onto_ell = T.copy()
    onto_ell[:2, 3] = twin.body_pose("ell")[:2, 3] + [0.02, 0.02]
    assert twin.meets("box", onto_ell) == ["ell"]
    wall = twin.scene.T_world_bin[:3, 3] - [0.0, twin.scene.bin_inner_extents[1] / 2 + 0.005, 0.0]
    at_wall = T.copy()
    at_wall[:2, 3] = wall[:2]
    assert any(n.startswith("bin_wall") for n in twin.meets("box", at_wall))
    assert np.allclose(twin.body_pose("box"), T)


def test_saved_restores_poses_arm_and_bodies_after_a_push(clean, bodies):
    twin = clean
    twin.add_body("box", bodies["box"])
    twin.add_body("ell", bodies["ell"])
    twin.step(20)
    before = {n: twin.body_pose(n) for n in twin.names}
    q_before = twin.arm.q()
    ids_before = {n: twin.body_id(n) for n in twin.names}
    with twin.saved():
        twin.client.applyExternalForce(twin.body_id("box"), -1, [40.0, 0, 0], [0, 0, 0], pybullet.WORLD_FRAME)
        twin.client.resetBaseVelocity(twin.body_id("ell"), [0.3, 0.2, 0.5], [1, 2, 3])
        twin.add_body("extra", bodies["box"], pose_to_matrix([0.3, -0.2, 1.0], [0, 0, 0, 1]))
        twin.arm.command(q_before + 0.3)
        twin.step(60)
        assert np.linalg.norm(twin.body_pose("box")[:3, 3] - before["box"][:3, 3]) > 0.01
        assert np.linalg.norm(twin.arm.q() - q_before) > 0.05
    assert twin.names == ["box", "ell"] and {n: twin.body_id(n) for n in twin.names} == ids_before
    for n, T in before.items():
        assert np.allclose(twin.body_pose(n), T, atol=1e-9), n
    assert np.allclose(twin.arm.q(), q_before, atol=1e-9)
    twin.step(60)  # the arm holds where it was, not at the target commanded inside the block
    assert np.allclose(twin.arm.q(), q_before, atol=2e-3)


def test_bodies_of_the_saved_state_cannot_be_removed_inside_it(clean, bodies):
    twin = clean
    twin.add_body("box", bodies["box"])
    with twin.saved():
        with pytest.raises(RuntimeError, match="'box'.*saved"):
            twin.remove_body("box")
        twin.add_body("tmp", bodies["ell"])
        twin.remove_body("tmp")  # added inside: fine
    assert twin.names == ["box"]


def test_remove_and_update(clean, bodies, tmp_path):
    twin = clean
    n0 = twin.client.getNumBodies()
    twin.add_body("obj", bodies["box"])
    assert twin.client.getNumBodies() == n0 + 1
    with pytest.raises(ValueError, match="already has a body 'obj'"):
        twin.add_body("obj", bodies["box"])
    bigger = trimesh.creation.box([0.05, 0.05, 0.20])
    bigger.apply_translation([0.40, -0.10, twin.scene.table_height + 0.10])
    regenerated = make_body(bigger, tmp_path, "obj", FAST)
    twin.update_body("obj", regenerated)
    assert twin.client.getNumBodies() == n0 + 1
    hit = twin.client.rayTest([0.40, -0.10, 1.2], [0.40, -0.10, 0.5])[0]
    assert hit[0] == twin.body_id("obj") and hit[3][2] == pytest.approx(twin.scene.table_height + 0.20, abs=1e-3)
    twin.remove_body("obj")
    assert twin.client.getNumBodies() == n0 and "obj" not in twin
    with pytest.raises(KeyError, match="no body 'obj'"):
        twin.remove_body("obj")
    with pytest.raises(KeyError, match="no body 'ghost'"):
        twin.body_pose("ghost")


def test_observers_and_fcl_objects_mirror_the_bodies(clean, bodies):
    twin = clean
    events = []
    stop = twin.on_change(lambda event, name: events.append((event, name)))
    twin.add_body("box", bodies["box"])
    twin.add_body("ell", bodies["ell"])
    T = pose_to_matrix([0.47, 0.05, twin.scene.table_height + 0.15], Rotation.from_euler("y", 0.7).as_quat())
    twin.set_body_pose("box", T)
    with twin.saved():
        pass
    twin.remove_body("box")
    assert events == [("added", "box"), ("added", "ell"), ("moved", "box"), ("moved", "box"), ("moved", "ell"),
                      ("removed", "box")]
    stop()

    twin.add_body("box", bodies["box"], T)
    assert events[-1] == ("removed", "box")  # no longer told
    objs = twin.fcl_objects()
    assert len(objs["ell"]) == bodies["ell"].n_convex >= 2 and len(objs["box"]) == 1
    best = np.inf
    for a in objs["box"]:
        for b in objs["ell"]:
            res = fcl.DistanceResult()
            best = min(best, fcl.distance(a, b, fcl.DistanceRequest(), res))
    pb = min(p[8] for p in twin.client.getClosestPoints(twin.body_id("box"), twin.body_id("ell"), 1.0))
    assert best == pytest.approx(pb, abs=5e-4) and best > 0.01
    mesh = twin.collision_mesh("ell")
    assert len(mesh.faces) == sum(len(p.faces) for p in twin.collision_parts("ell"))


def test_decompose_finer_replaces_a_hull_that_fills_a_waist_and_leaves_a_convex_body(twin, tmp_path, dumbbell):
    """A dumbbell made as one hull is made again in parts, in place, its old files gone; a box
    (convex: nothing finer) and the dumbbell once more (no more parts to find) are left as they are."""
    h = twin.scene.table_height
    mesh = dumbbell(0.40, 0.15, h)
    hull = BodyConfig(decomposition="hull")
    old = make_body(mesh, tmp_path, "bell", hull)
    twin.add_body("bell", old)
    box = trimesh.creation.box((0.05, 0.05, 0.05)).apply_translation([0.55, -0.15, h + 0.025])
    twin.add_body("cube", make_body(box, tmp_path / "cube", "cube", hull))
    try:
        before = twin.body_pose("bell")
        new = twin.decompose_finer("bell", mesh, tmp_path, hull)
        assert new is not None and new.n_convex >= 3 and twin.body("bell") is new
        assert len(twin.collision_parts("bell")) == new.n_convex
        assert np.allclose(twin.body_pose("bell"), before, atol=1e-6)
        assert not old.collision_obj.exists() and not old.urdf.exists() and new.urdf.exists()
        cube = twin.body("cube")
        assert twin.decompose_finer("cube", box, tmp_path / "cube", hull) is None and twin.body("cube") is cube
        assert sorted(p.name for p in (tmp_path / "cube").iterdir()) == sorted(
            p.name for p in (cube.urdf, cube.visual_obj, cube.collision_obj))  # the trial's files removed
        assert twin.decompose_finer("bell", mesh, tmp_path, BodyConfig()) is None  # already that fine: no more parts
    finally:
        twin.remove_body("bell")
        twin.remove_body("cube")
