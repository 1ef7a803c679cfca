"""Tests of robot.shapes: generated meshes, convex collision parts and the URDFs in PyBullet."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet
import pybullet_data
import pytest
from pybullet_utils.bullet_client import BulletClient
from scipy.spatial.transform import Rotation

from robot.shapes import (BUILTIN_SHAPES, ShapeSpec, collision_parts, nominal_bounds,
                          visual_mesh, write_builtin_set, write_object)

NAMES = sorted(BUILTIN_SHAPES)
HOLLOW = [n for n in NAMES if BUILTIN_SHAPES[n].kind in ("bowl", "mug")]


def _inside_convex(points: np.ndarray, part) -> np.ndarray:
    """(n,) bool: which points lie strictly inside a convex, outward-wound mesh."""
    d = np.asarray(points)[:, None, :] - part.triangles[None, :, 0]
    return np.all(np.einsum("nfi,fi->nf", d, part.face_normals) < -1e-9, axis=1)


def _mid_wall_radius(spec: ShapeSpec, z: float) -> float:
    """Radius (m) half-way through a bowl's conical wall (foot radius r/2) or a mug's wall at z."""
    r, h, w = spec.size
    if spec.kind == "mug":
        return r - w / 2
    slope = 0.5 * r / h
    return 0.5 * r + slope * z - 0.5 * w * np.hypot(1.0, slope)


def _floor(spec: ShapeSpec) -> float:
    """Height of the inside of a bowl's or mug's floor (m)."""
    return spec.size[2] * (1.0 if spec.kind == "bowl" else 1.5)


@pytest.fixture(scope="module")
def urdfs(tmp_path_factory) -> dict[str, Path]:
    paths = write_builtin_set(tmp_path_factory.mktemp("shapes"))
    return {p.parent.name: p for p in paths}


@pytest.fixture
def client():
    bc = BulletClient(pybullet.DIRECT)
    yield bc
    bc.disconnect()


def test_registry_covers_kinds_at_opaque_alpha():
    assert len(BUILTIN_SHAPES) >= 8
    assert {s.kind for s in BUILTIN_SHAPES.values()} == {"box", "can", "bottle", "bowl", "mug"}
    for name, spec in BUILTIN_SHAPES.items():
        assert spec.name == name
        assert spec.rgba[3] == 1.0
        assert 0.01 < spec.mass < 1.0


@pytest.mark.parametrize("name", NAMES)
def test_visual_mesh_closed_and_sized(name):
    spec = BUILTIN_SHAPES[name]
    mesh = visual_mesh(spec)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0
    assert abs(mesh.bounds[0, 2]) < 1e-9
    np.testing.assert_allclose(mesh.bounds, nominal_bounds(spec), atol=3e-3)
    if spec.kind == "box":
        np.testing.assert_allclose(mesh.extents, spec.size, atol=1e-9)
    else:
        r, h = spec.size[:2]
        np.testing.assert_allclose(mesh.extents[1:], [2 * r, h], atol=1e-3)


@pytest.mark.parametrize("name", NAMES)
def test_collision_parts_convex_and_cover_visual(name):
    spec = BUILTIN_SHAPES[name]
    parts = collision_parts(spec)
    assert 1 <= len(parts) <= 24
    for part in parts:
        assert part.is_convex and part.is_watertight and part.volume > 0
    lo = np.min([p.bounds[0] for p in parts], axis=0)
    hi = np.max([p.bounds[1] for p in parts], axis=0)
    np.testing.assert_allclose(np.array([lo, hi]), visual_mesh(spec).bounds, atol=5e-3)


@pytest.mark.parametrize("name", HOLLOW)
def test_hollow_collision_leaves_cavity_free(name):
    spec = BUILTIN_SHAPES[name]
    r, h, w = spec.size
    parts = collision_parts(spec)
    centre = np.array([[0.0, 0.0, 0.7 * h]])
    assert not any(_inside_convex(centre, p)[0] for p in parts)
    # a finger-sized column next to the inner wall at mid-height is free too
    rng = np.random.default_rng(0)
    th, z = rng.uniform(0, 2 * np.pi, 400), rng.uniform(_floor(spec) + 0.003, h, 400)
    rho = 0.5 * r * rng.uniform(0, 1, 400)
    pts = np.c_[rho * np.cos(th), rho * np.sin(th), z]
    assert not any(_inside_convex(pts, p).any() for p in parts)
    # while the wall itself is solid: the mid-wall circle at mid-height is covered
    mid = _mid_wall_radius(spec, 0.8 * h)
    rim = np.c_[mid * np.cos(th), mid * np.sin(th), np.full(400, 0.8 * h)]
    covered = np.any([_inside_convex(rim, p) for p in parts], axis=0)
    assert covered.mean() > 0.95


@pytest.mark.parametrize("name", NAMES)
def test_urdf_loads_with_mass_and_inertia(name, urdfs, client):
    spec = BUILTIN_SHAPES[name]
    body = client.loadURDF(str(urdfs[name]), flags=pybullet.URDF_USE_INERTIA_FROM_FILE)
    info = client.getDynamicsInfo(body, -1)
    mass, friction, diag, com, orn = info[0], info[1], info[2], info[3], info[4]
    assert mass == pytest.approx(spec.mass, rel=1e-6)
    assert friction == pytest.approx(0.8)
    np.testing.assert_allclose(client.getVisualShapeData(body)[0][7], spec.rgba, atol=1e-6)
    mesh = visual_mesh(spec)
    np.testing.assert_allclose(com, mesh.center_mass, atol=1e-5)
    rot = Rotation.from_quat(orn).as_matrix()
    expected = mesh.moment_inertia * (spec.mass / mesh.mass)
    np.testing.assert_allclose(rot @ np.diag(diag) @ rot.T, expected,
                               atol=1e-3 * np.trace(expected))


@pytest.mark.parametrize("name", HOLLOW)
def test_bullet_compound_keeps_cavity_open(name, urdfs, client):
    spec = BUILTIN_SHAPES[name]
    body = client.loadURDF(str(urdfs[name]), flags=pybullet.URDF_USE_INERTIA_FROM_FILE)
    hit = client.rayTest([0.0, 0.0, 0.5], [0.0, 0.0, -0.1])[0]
    assert hit[0] == body
    assert hit[3][2] == pytest.approx(_floor(spec), abs=3e-3)  # floor (+ margins), not rim


@pytest.mark.parametrize("name", NAMES)
def test_dropped_object_rests_upright(name, urdfs, client):
    client.setAdditionalSearchPath(pybullet_data.getDataPath())
    client.setGravity(0, 0, -9.81)
    client.setTimeStep(1.0 / 240.0)
    client.loadURDF("plane.urdf")
    body = client.loadURDF(str(urdfs[name]), [0, 0, 0.02],
                           flags=pybullet.URDF_USE_INERTIA_FROM_FILE)
    for _ in range(240):
        client.stepSimulation()
    com_pos, com_orn = client.getBasePositionAndOrientation(body)
    local_pos, local_orn = client.getDynamicsInfo(body, -1)[3:5]
    link_pos, link_orn = client.multiplyTransforms(
        com_pos, com_orn, *client.invertTransform(local_pos, local_orn))
    z_axis = Rotation.from_quat(link_orn).as_matrix()[:, 2]
    assert z_axis[2] > np.cos(np.radians(2.0))
    assert abs(link_pos[2]) < 3e-3
    lin, ang = client.getBaseVelocity(body)
    assert np.linalg.norm(lin) < 1e-2 and np.linalg.norm(ang) < 0.1


def test_unknown_name_raises_and_writes_nothing(tmp_path):
    with pytest.raises(ValueError, match="no_such_thing") as err:
        write_builtin_set(tmp_path, ["soup_can", "no_such_thing"])
    assert "soup_can" in str(err.value)  # the known names are listed
    assert not any(tmp_path.iterdir())


def test_write_subset_and_overwrite(tmp_path):
    paths = write_builtin_set(tmp_path, ["coffee_mug", "soup_can"])
    assert [p.parent.name for p in paths] == ["coffee_mug", "soup_can"]
    again = write_object(BUILTIN_SHAPES["coffee_mug"], tmp_path / "coffee_mug")
    assert again == paths[0]
    objs = (tmp_path / "coffee_mug" / "collision.obj").read_text()
    assert objs.count("\no part") + objs.startswith("o part") == len(
        collision_parts(BUILTIN_SHAPES["coffee_mug"]))
    assert sorted(p.name for p in (tmp_path / "coffee_mug").iterdir()) == [
        "collision.obj", "model.urdf", "visual.obj"]


@pytest.mark.parametrize("kwargs", [dict(kind="sphere"), dict(size=(0.03,)),
                                    dict(size=(0.03, -0.1)), dict(mass=0.0),
                                    dict(rgba=(1.0, 0.0, 0.0, 1.5))])
def test_spec_validation(kwargs):
    base = dict(name="x", kind="can", size=(0.03, 0.1), rgba=(1.0, 0.0, 0.0, 1.0), mass=0.3)
    with pytest.raises(ValueError):
        ShapeSpec(**{**base, **kwargs})
