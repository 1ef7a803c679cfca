"""Tests of robot.bodies: repaired, decomposed, weighed mesh bodies that rest where they are put."""
from __future__ import annotations

import dataclasses
import math
import time
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from app.config import Config
from perception.transforms import pose_to_matrix, transform_points
from robot.bodies import (DECOMPOSERS, BodyConfig, BodyError, TwinBody, make_body, principal_axes,
                          read_obj_parts, run_isolated)
from robot.objects import builtin_object_set, load_object_set
from robot.twin import Twin

FAST = BodyConfig(decomposition="hull")
RESTING_YCB = ["YcbMustardBottle", "YcbCrackerBox", "YcbMasterChefCan"]  # stable as the set poses them


def on_table(mesh: trimesh.Trimesh, table_height: float, xy=(0.45, -0.05), yaw: float = 0.0) -> trimesh.Trimesh:
    """A copy of ``mesh`` turned by ``yaw`` and moved so its lowest point touches the table at ``xy``."""
    m = mesh.copy()
    m.apply_transform(pose_to_matrix([0, 0, 0], Rotation.from_euler("z", yaw).as_quat()))
    lo, hi = m.bounds
    m.apply_translation([xy[0] - (lo[0] + hi[0]) / 2, xy[1] - (lo[1] + hi[1]) / 2, table_height - lo[2]])
    return m


def drift_after(twin: Twin, name: str, steps: int) -> float:
    """Largest displacement (m) of any collision vertex of a body over ``steps`` physics steps."""
    pts = np.vstack([p.vertices for p in twin.collision_parts(name)])
    T0 = twin.body_pose(name)
    twin.step(steps)
    T1 = twin.body_pose(name)
    return float(np.linalg.norm(transform_points(T1, pts) - transform_points(T0, pts), axis=1).max())


@pytest.fixture(scope="module")
def twin():
    with Twin(Config()) as t:
        yield t


@pytest.fixture(scope="module")
def builtin(tmp_path_factory):
    return {m.name: m for m in builtin_object_set(tmp_path_factory.mktemp("builtin"), ["cereal_bowl", "coffee_mug"])}


def test_ycb_bodies_rest_on_the_table(twin, ycb_dir, tmp_path):
    models = {m.name: m for m in load_object_set(ycb_dir)}
    for name in RESTING_YCB:
        body = make_body(on_table(models[name].true_mesh(), twin.scene.table_height), tmp_path / name, name,
                         BodyConfig(decompose_timeout_s=30.0))
        assert body.decomposition == "coacd" and body.repair == "watertight", (name, body.notes)
        twin.add_body(name, body)
        assert drift_after(twin, name, 240) < 0.002, name  # 1 s at 240 Hz
        twin.remove_body(name)


def test_concave_builtin_body_rests_and_stays_hollow(twin, builtin, tmp_path):
    bowl = builtin["cereal_bowl"]
    mesh = on_table(bowl.true_mesh(), twin.scene.table_height)
    body = make_body(mesh, tmp_path, "bowl", BodyConfig(decompose_timeout_s=30.0))
    assert body.decomposition == "coacd" and body.n_convex > 4
    twin.add_body("bowl", body)
    try:
        assert drift_after(twin, "bowl", 240) < 0.002
        # a ray straight down the middle reaches the bowl's floor, far below its rim
        top = mesh.bounds[1, 2]
        centre = mesh.bounds.mean(axis=0)
        hit = twin.client.rayTest([centre[0], centre[1], top + 0.05], [centre[0], centre[1], top - 0.2])[0]
        assert hit[0] == twin.body_id("bowl")
        assert hit[3][2] < twin.scene.table_height + 0.015 < top - 0.03
    finally:
        twin.remove_body("bowl")


def test_mass_is_volume_times_density_and_inertia_is_that_of_the_mesh(tmp_path):
    size = np.array([0.06, 0.10, 0.16])
    T = pose_to_matrix([0.4, 0.1, 0.8], Rotation.from_euler("xyz", [0.3, -0.5, 1.1]).as_quat())
    mesh = trimesh.creation.box(size, transform=T)
    cfg = dataclasses.replace(FAST, density=600.0)
    body = make_body(mesh, tmp_path, "box", cfg)
    assert body.volume == pytest.approx(np.prod(size), rel=1e-9)
    assert body.mass == pytest.approx(np.prod(size) * 600.0, rel=1e-9)
    assert np.allclose(body.com_world, T[:3, 3]) and np.allclose(body.T_world_body[:3, 3], T[:3, 3])
    I = body.inertia
    assert np.allclose(I, I.T) and np.all(np.linalg.eigvalsh(I) > 0)
    # the box's principal moments, about its own axes, expressed in the world, equal the body's
    m = body.mass
    sq = size ** 2
    expected_box = m / 12 * np.diag([sq[1] + sq[2], sq[0] + sq[2], sq[0] + sq[1]])
    R = body.T_world_body[:3, :3]
    assert np.allclose(R @ I @ R.T, T[:3, :3] @ expected_box @ T[:3, :3].T, rtol=1e-6, atol=1e-12)
    # the URDF carries the same mass and a diagonal tensor, and the meshes are in the body frame
    inertial = ET.parse(body.urdf).getroot().find("link/inertial")
    assert float(inertial.find("mass").get("value")) == pytest.approx(m)
    assert float(inertial.find("inertia").get("ixy")) == 0.0
    parts = read_obj_parts(body.collision_obj)
    assert len(parts) == 1 and np.allclose(transform_points(body.T_world_body, parts[0].vertices).mean(0),
                                           mesh.vertices.mean(0), atol=1e-6)


def test_pybullet_loads_the_inertia_and_friction_from_the_file(twin, tmp_path):
    mesh = trimesh.creation.box([0.05, 0.08, 0.12])
    mesh.apply_transform(pose_to_matrix([0.4, 0.1, 0.9], Rotation.from_euler("z", 0.4).as_quat()))
    cfg = dataclasses.replace(FAST, lateral_friction=0.65, spinning_friction=0.003, rolling_friction=0.002)
    body = make_body(mesh, tmp_path, "pb", cfg)
    twin.add_body("pb", body)
    try:
        info = twin.client.getDynamicsInfo(twin.body_id("pb"), -1)
        assert info[0] == pytest.approx(body.mass)
        assert np.allclose(info[2], np.diag(body.inertia), rtol=1e-5)
        assert np.allclose(info[3], 0, atol=1e-9) and np.allclose(info[4], [0, 0, 0, 1], atol=1e-9)
        assert info[1] == pytest.approx(0.65) and info[6] == pytest.approx(0.002) and info[7] == pytest.approx(0.003)
    finally:
        twin.remove_body("pb")


def test_mass_is_clamped_and_says_so(tmp_path):
    body = make_body(trimesh.creation.box([0.01, 0.01, 0.01]), tmp_path, "tiny", FAST)
    assert body.mass == FAST.min_mass
    assert any("clamped" in n for n in body.notes)
    I_unit = trimesh.creation.box([0.01, 0.01, 0.01]).moment_inertia  # density 1: mass 1e-6 kg
    assert np.allclose(np.diag(body.inertia), np.diag(I_unit) * FAST.min_mass / 1e-6)


def test_symmetric_inertia_keeps_the_world_axes():
    moments, axes = principal_axes(np.diag([2.0, 2.0, 1.0]) + 1e-15 * np.ones((3, 3)))
    assert np.allclose(axes, np.eye(3)) and np.allclose(moments, [2, 2, 1])
    R = Rotation.from_euler("xyz", [0.2, 0.1, -0.3]).as_matrix()
    moments, axes = principal_axes(R @ np.diag([1.0, 2.0, 3.0]) @ R.T)
    assert np.allclose(axes, R, atol=1e-9) and np.allclose(moments, [1, 2, 3])


def test_regenerated_mesh_gets_new_files_and_a_really_new_shape(twin, tmp_path):
    small = trimesh.creation.box([0.06, 0.06, 0.06])
    tall = trimesh.creation.box([0.06, 0.06, 0.14])
    for m in (small, tall):
        m.apply_translation([0.45, 0.05, twin.scene.table_height - m.bounds[0, 2]])
    first = make_body(small, tmp_path, "obj", FAST)
    second = make_body(tall, tmp_path, "obj", FAST)  # same folder, same name
    assert first.collision_obj != second.collision_obj and first.visual_obj != second.visual_obj
    assert first.urdf != second.urdf and first.urdf.name.startswith("obj_")
    twin.add_body("obj", first)
    try:
        top = twin.client.getAABB(twin.body_id("obj"))[1][2]
        assert top == pytest.approx(twin.scene.table_height + 0.06, abs=0.003)
        twin.update_body("obj", second)
        top = twin.client.getAABB(twin.body_id("obj"))[1][2]
        assert top == pytest.approx(twin.scene.table_height + 0.14, abs=0.003)
        hit = twin.client.rayTest([0.45, 0.05, 1.2], [0.45, 0.05, 0.5])[0]
        assert hit[0] == twin.body_id("obj") and hit[3][2] == pytest.approx(twin.scene.table_height + 0.14, abs=1e-3)
    finally:
        twin.remove_body("obj")


def test_identical_meshes_share_file_names(tmp_path):
    a = make_body(trimesh.creation.icosphere(2, 0.03), tmp_path / "a", "a", FAST)
    b = make_body(trimesh.creation.icosphere(2, 0.03), tmp_path / "b", "b", FAST)
    assert a.collision_obj.name == b.collision_obj.name and a.visual_obj.name == b.visual_obj.name


def l_shape() -> trimesh.Trimesh:
    """An L-shaped prism (12 cm arms, 4 cm wide and high): concave; (0.07, 0.07) is outside it, inside its hull."""
    v = np.array([(0, 0), (0.12, 0), (0.12, 0.04), (0.04, 0.04), (0.04, 0.12), (0, 0.12)])
    f = np.array([(3, 4, 5), (3, 5, 0), (3, 0, 1), (3, 1, 2)])
    return trimesh.creation.extrude_triangulation(v, f, 0.04)


@pytest.mark.parametrize("backend", sorted(DECOMPOSERS))
def test_every_backend_decomposes_a_concave_shape(backend, tmp_path):
    cfg = dataclasses.replace(BodyConfig(), decomposition=backend, decompose_timeout_s=30.0, vhacd_resolution=20000)
    body = make_body(l_shape(), tmp_path, f"l_{backend}", cfg)
    assert body.decomposition == backend, body.notes
    parts = read_obj_parts(body.collision_obj)
    assert len(parts) == body.n_convex
    assert (len(parts) == 1) == (backend == "hull")
    assert all(p.is_watertight and p.is_convex for p in parts)
    # the empty corner of the L is outside every part, except the hull's
    corner = transform_points(np.linalg.inv(body.T_world_body), [[0.07, 0.07, 0.02]])[0]
    inside = [bool(np.all(np.sum(p.face_normals * (corner - p.triangles[:, 0]), axis=1) < 0)) for p in parts]
    assert any(inside) == (backend == "hull")


def test_a_decomposition_over_budget_falls_back(tmp_path):
    body = make_body(l_shape(), tmp_path, "l", dataclasses.replace(BodyConfig(), decompose_timeout_s=0.001))
    assert body.decomposition == "hull"
    assert any("coacd failed (timed out" in n for n in body.notes)
    assert any("vhacd failed (timed out" in n for n in body.notes)


@pytest.mark.parametrize("fresh", [False, True])
def test_isolated_runs_return_time_out_and_report_errors(fresh):
    assert run_isolated(math.hypot, (3.0, 4.0), 30.0, fresh=fresh) == 5.0
    with pytest.raises(TimeoutError, match="timed out after 0.3 s"):
        run_isolated(time.sleep, (20.0,), 0.3, fresh=fresh)
    with pytest.raises(RuntimeError, match="ValueError: math domain error"):
        run_isolated(math.sqrt, (-1.0,), 30.0, fresh=fresh)


def test_an_open_mesh_becomes_its_convex_hull(tmp_path):
    tube = trimesh.creation.cylinder(0.03, 0.1, sections=24)
    keep = np.abs(tube.face_normals[:, 2]) < 0.5  # drop both caps: open at each end
    tube = trimesh.Trimesh(tube.vertices, tube.faces[keep])
    body = make_body(tube, tmp_path, "tube", BodyConfig())
    assert body.repair.startswith("convex hull")
    assert body.decomposition == "hull" and body.n_convex == 1
    assert body.volume == pytest.approx(tube.convex_hull.volume, rel=1e-6)


@pytest.mark.parametrize("mesh, words", [
    (trimesh.Trimesh(), "no faces"),
    (trimesh.Trimesh(np.array([[0, 0, 0], [1, 0, 0], [0, np.nan, 0], [0, 0, 1.0]]),
                     np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]), process=False), "non-finite"),
    (trimesh.Trimesh(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]]), np.array([[0, 1, 2]]), process=False), "a line"),
    (trimesh.Trimesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.0]]), np.array([[0, 1, 2], [1, 3, 2]]),
                     process=False), "flat"),
])
def test_a_broken_mesh_gets_a_clear_error_naming_the_body(mesh, words, tmp_path):
    with pytest.raises(BodyError, match=f"'cup_3'.*{words}"):
        make_body(mesh, tmp_path, "cup_3", FAST)
    assert not list(tmp_path.iterdir())  # nothing written


def test_a_bad_name_is_refused(tmp_path):
    with pytest.raises(BodyError, match="name"):
        make_body(trimesh.creation.box([0.05] * 3), tmp_path, "../x", FAST)


def test_body_record_round_trips(tmp_path):
    body = make_body(trimesh.creation.box([0.05] * 3), tmp_path / "body", "b", FAST)
    data = body.to_dict(relative_to=tmp_path)
    assert data["urdf"] == f"body/{body.urdf.name}" and body.urdf.parent == tmp_path / "body"
    again = TwinBody.from_dict(data, root=tmp_path)
    assert again.urdf == body.urdf and np.allclose(again.T_world_body, body.T_world_body)
    assert np.allclose(again.inertia, body.inertia) and again.notes == body.notes
