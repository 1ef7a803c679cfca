"""Tests of grasping.gripper: the hand's geometry measured from the URDFs, its FCL collision
queries at an opening, and the GripperParams it hands to the samplers."""
from __future__ import annotations

import fcl
import numpy as np
import pytest
import trimesh

from app.config import Config
from grasping.grasp import GRIPPERS, GripperParams
from grasping.gripper import GripperModel
from robot.arm import top_down
from robot.collision import CollisionScene
from robot.scene import build_static_scene

TABLE = Config().world.table_height


@pytest.fixture(scope="module")
def xarm():
    return GripperModel.for_robot("xarm6")


@pytest.fixture(scope="module")
def panda():
    return GripperModel.for_robot("panda")


@pytest.fixture(scope="module")
def thin_box_scene():
    """The table and bin, and a thin box (2 x 10 x 6 cm) standing on the table at (0.4, 0)."""
    scene = CollisionScene.from_static_scene(build_static_scene(Config().world))
    box = trimesh.creation.box([0.02, 0.10, 0.06])
    T = np.eye(4)
    T[:3, 3] = [0.4, 0.0, TABLE + 0.03]
    scene.add_mesh("thin_box", box, T)
    return scene


def test_xarm_geometry_from_the_urdf(xarm):
    assert xarm.finger_links == ("right_finger", "left_finger")
    assert 0.08 <= xarm.max_opening <= 0.09
    assert xarm.min_opening < 0.005
    # the pads are flat for ~4 cm along the approach and ~3 cm across
    assert 0.03 < xarm.pad_depth < 0.045
    assert 0.02 < xarm.pad_width < 0.035
    # the TCP (robots.yaml: 0.155 m) lies on the pads, a few mm behind the open fingertips
    assert xarm.pad_z[0] < 0.0 < xarm.pad_z[1] <= xarm.tip_z
    assert 0.0 < xarm.tip_z < 0.015
    # closing moves the xArm's fingertips forward (parallelogram)
    assert xarm.tip_z_closed > xarm.tip_z + 0.005
    assert xarm.palm_z < xarm.pad_z[0] + 0.02


def test_panda_geometry_from_the_urdf(panda):
    assert panda.max_opening == pytest.approx(0.08, abs=0.001)
    assert panda.min_opening == pytest.approx(0.0, abs=0.001)
    assert 0.0 < panda.tip_z < 0.015
    assert panda.tip_z_closed == pytest.approx(panda.tip_z, abs=1e-6)  # prismatic fingers
    assert -0.05 < panda.palm_z < -0.03  # the hand's face


def test_params_are_measured_and_close_to_the_estimates(xarm, panda):
    for model, name in ((xarm, "xarm6"), (panda, "panda")):
        p = model.params()
        assert isinstance(p, GripperParams)
        assert p.max_width == pytest.approx(model.max_opening)
        assert p.finger_depth == pytest.approx(min(2 * model.tip_z, model.pad_depth))
        assert p.palm_clearance >= p.finger_depth / 2
        est = GRIPPERS[name]
        assert abs(p.max_width - est.max_width) < 0.006


def test_opening_and_drive_are_inverse(xarm, panda):
    for model in (xarm, panda):
        for width in (0.01, 0.04, 0.07):
            d = model.drive_for_opening(width)
            assert model.opening(d) == pytest.approx(width, abs=5e-4)
        assert model.drive_for_opening(1.0) == pytest.approx(model.open_drive)
        assert model.drive_for_opening(-1.0) == pytest.approx(model.closed_drive)


def test_open_gripper_around_a_thin_box_touches_nothing(xarm, thin_box_scene):
    T = top_down([0.4, 0.0, TABLE + 0.04], yaw=np.pi / 2)  # closing axis along the box's 2 cm side
    assert np.allclose(np.abs(T[:3, 1]), [1, 0, 0], atol=1e-9)
    assert xarm.contacts(T, thin_box_scene) == []
    assert not xarm.in_collision(T, thin_box_scene)
    # turned 90 degrees the fingers land on the box's 10 cm faces
    T_across = top_down([0.4, 0.0, TABLE + 0.04], yaw=0.0)
    assert {b for _, b in xarm.contacts(T_across, thin_box_scene)} == {"thin_box"}


def test_gripper_lowered_into_the_table_hits_the_table(xarm, thin_box_scene):
    T = top_down([0.4, 0.0, TABLE + 0.002], yaw=np.pi / 2)  # the box's top now meets the palm too
    assert {b for _, b in xarm.contacts(T, thin_box_scene)} == {"table", "thin_box"}
    T = top_down([0.4, 0.15, TABLE + 0.002], yaw=np.pi / 2)  # beside the box
    hits = xarm.contacts(T, thin_box_scene)
    assert ("left_finger", "table") in hits and ("right_finger", "table") in hits
    assert xarm.in_collision(T, thin_box_scene)
    assert not xarm.in_collision(T, thin_box_scene, ignore=("table",))


def test_closing_on_the_box_touches_it_and_solid_bodies_count(xarm, thin_box_scene):
    T = top_down([0.4, 0.0, TABLE + 0.04], yaw=np.pi / 2)
    assert not xarm.in_collision(T, thin_box_scene, opening=0.024)
    assert {b for _, b in xarm.contacts(T, thin_box_scene, opening=0.015)} == {"thin_box"}
    # a convex solid swallowing a finger whole is found (a BVH surface would not be)
    verts = trimesh.creation.box([0.2, 0.2, 0.2]).vertices
    hull = trimesh.convex.convex_hull(verts)
    faces = np.hstack([np.full((len(hull.faces), 1), 3), hull.faces]).astype(np.int64).ravel()
    solid = fcl.CollisionObject(fcl.Convex(np.asarray(hull.vertices, float), len(hull.faces), faces))
    solid.setTranslation(np.array([0.4, 0.0, TABLE + 0.5]))
    inside = top_down([0.4, 0.0, TABLE + 0.5])
    assert xarm.in_collision(inside, None, bodies={"block": [solid]})
    assert not xarm.in_collision(inside, None, bodies={"block": [solid]}, ignore=("block",))


def test_meshes_follow_the_opening(xarm):
    open_mesh, closed_mesh = xarm.mesh(), xarm.mesh(drive=xarm.closed_drive)
    assert open_mesh.extents[1] > closed_mesh.extents[1] - 1e-9
    T = top_down([0.3, 0.1, 1.0])
    placed = xarm.mesh(T_world_tcp=T)
    assert np.allclose(placed.vertices, trimesh.transform_points(open_mesh.vertices, T), atol=1e-9)


def test_bad_arguments_name_the_value(xarm):
    with pytest.raises(ValueError, match="drive or its opening"):
        xarm.in_collision(np.eye(4), None, drive=0.1, opening=0.02)
    with pytest.raises(ValueError, match="finite"):
        xarm.drive_for_opening(float("nan"))
    with pytest.raises(ValueError, match="T_world_tcp"):
        xarm.in_collision(np.eye(3), None)
    with pytest.raises(ValueError, match="finger_links"):
        GripperModel(xarm.spec, finger_links=("left_finger", "nope"))


def test_tip_advance_is_measured_from_the_linkage(xarm, panda):
    adv = np.array(xarm.tip_advance())
    assert np.all(np.diff(adv[:, 0]) > 0)
    assert adv[-1, 0] == pytest.approx(xarm.max_opening) and adv[-1, 1] == pytest.approx(0.0, abs=1e-9)
    p = xarm.params()
    assert p.tip_advance == xarm.tip_advance()
    # the xArm's parallelogram swings the fingertips forward as it closes: at closed by tip_z_closed - tip_z,
    # ~12 mm at a 30 mm opening, and the finger meshes' furthest point agrees at any opening
    assert p.advance(xarm.min_opening) == pytest.approx(xarm.tip_z_closed - xarm.tip_z, abs=1e-6)
    assert 0.010 < p.advance(0.03) < 0.015
    for w in (0.02, 0.045, 0.07):
        d = xarm.drive_for_opening(w)
        tip = min(xarm._link_vertices(f, d)[:, 2].max() for f in xarm.finger_links)
        assert tip == pytest.approx(xarm.tip_z + p.advance(w), abs=1.5e-3)
    # the Panda's fingers are prismatic: they do not move forward
    assert np.allclose(np.array(panda.tip_advance())[:, 1], 0.0, atol=1e-6)
