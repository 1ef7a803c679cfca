"""Registration: a generated mesh placed on observed points at metric scale (perception/registration.py).

The canonical input mimics a generator's output: the true surface centred at its bounding-box
centre, scaled to a unit diagonal and turned by a seeded random rotation.
"""
from __future__ import annotations

import functools
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from perception.metrics import surface_metrics
from perception.registration import (REGISTRATION, REGISTRATION_CONFIGS, FpfhRansacIcpConfig,
                                     register_fpfh_ransac_icp, surface_motion)
from perception.transforms import dict_to_matrix, look_at
from perception.types import GeneratedMesh, RegisteredMesh

EYE = np.array([0.05, -0.45, 1.40])  # the default camera position, world


def canonical(mesh: trimesh.Trimesh, seed: int) -> tuple[trimesh.Trimesh, float]:
    """``mesh`` centred at its bounding-box centre, unit diagonal, randomly turned; and the
    diagonal it had (the true scale of the canonical mesh)."""
    out = mesh.copy()
    diag = float(np.linalg.norm(out.extents))
    out.apply_translation(-(out.bounds[0] + out.bounds[1]) / 2)
    out.apply_scale(1 / diag)
    R = np.eye(4)
    R[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    out.apply_transform(R)
    return out, diag


def asymmetric_shape() -> trimesh.Trimesh:
    """Three boxes with no rotational symmetry (metres)."""
    parts = []
    for size, at in (((0.20, 0.05, 0.04), (0, 0, 0)), ((0.05, 0.12, 0.04), (0.075, 0.085, 0)),
                     ((0.05, 0.05, 0.08), (-0.075, 0, 0.06))):
        box = trimesh.creation.box(size)
        box.apply_translation(at)
        parts.append(box)
    return trimesh.util.concatenate(parts)


def visible_points(mesh: trimesh.Trimesh, eye: np.ndarray, n: int, rng: np.random.Generator,
                   noise: float = 0.0) -> np.ndarray:
    """Surface samples of ``mesh`` that face ``eye`` and are not hidden from it, plus noise (m)."""
    pts, face = trimesh.sample.sample_surface(mesh, n, seed=rng)
    normals = mesh.face_normals[face]
    v = eye - pts
    facing = np.einsum("ij,ij->i", normals, v) > 0.05 * np.linalg.norm(v, axis=1)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    start = pts + 1e-5 * v / np.linalg.norm(v, axis=1, keepdims=True)
    rays = np.concatenate([start, v], axis=1).astype(np.float32)
    hidden = scene.test_occlusions(o3d.core.Tensor(rays), tfar=1.0).numpy()
    out = pts[facing & ~hidden]
    return out + rng.normal(0, noise, out.shape)


@functools.lru_cache(maxsize=1)
def synthetic_case():
    """The asymmetric shape at a known scale and pose, seen from the default camera."""
    rng = np.random.default_rng(3)
    can, _ = canonical(asymmetric_shape(), seed=5)
    scale = 0.25
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=11).as_matrix()
    T[:3, 3] = [0.42, -0.02, 0.85]
    world = can.copy()
    world.apply_scale(scale)
    world.apply_transform(T)
    return can, world, scale, visible_points(world, EYE, 30000, rng, noise=0.0005)


def vertex_error(registered: RegisteredMesh, world: trimesh.Trimesh) -> float:
    """Mean distance (m) between corresponding vertices of the registered and the true mesh."""
    return float(np.linalg.norm(registered.mesh.vertices - world.vertices, axis=1).mean())


@functools.lru_cache(maxsize=None)
def rendered(ycb_dir: Path, name: str, seed: int):
    """One YCB object placed at random in a world, captured with depth noise: its observed points
    (truth mask eroded by 1 px), the camera pose, its true surface there and in its own frame."""
    from app.config import Config
    from robot.objects import load_object_set
    from robot.world import World

    model = {m.name: m for m in load_object_set(ycb_dir)}[name]
    rng = np.random.default_rng(seed)
    with World(Config()) as world:
        placed = world.place_objects([model], 1, rng)[0]
        frame, render = world.capture(rng, "000")
        mask = (render.body == world.objects[placed].body).astype(np.uint8)
        T = dict_to_matrix(world.objects[placed].poses["000"])
    points, _ = frame.points_world(cv2.erode(mask, np.ones((3, 3), np.uint8)).astype(bool))
    true_world = model.true_mesh()
    true_world.apply_transform(T)
    return points, frame.T_world_camera, true_world, model.true_mesh()


def test_synthetic_exact_case_is_recovered():
    can, world, scale, points = synthetic_case()
    r = register_fpfh_ransac_icp(GeneratedMesh(can, "canonical"), points, T_world_camera=look_at(EYE, world.centroid))
    assert r.success, r.reason
    assert abs(r.scale / scale - 1) < 0.02
    assert vertex_error(r, world) < 0.002
    R = r.T_world_mesh[:3, :3]
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-9) and np.linalg.det(R) > 0
    assert np.allclose(r.mesh.vertices, r.scale * can.vertices @ R.T + r.T_world_mesh[:3, 3])
    assert r.fitness > 0.95 and r.rmse < 0.001


def test_without_the_camera_pose_the_view_direction_is_estimated():
    can, world, scale, points = synthetic_case()
    r = register_fpfh_ransac_icp(GeneratedMesh(can, "canonical"), points)
    assert r.success, r.reason
    assert abs(r.scale / scale - 1) < 0.02 and vertex_error(r, world) < 0.002


def test_same_seed_gives_identical_transforms():
    can, world, _, points = synthetic_case()
    runs = [register_fpfh_ransac_icp(GeneratedMesh(can, "canonical"), points, seed=7) for _ in range(2)]
    assert np.array_equal(runs[0].T_world_mesh, runs[1].T_world_mesh)
    assert runs[0].scale == runs[1].scale and runs[0].fitness == runs[1].fitness


@pytest.mark.parametrize("name", sorted(REGISTRATION))
def test_every_backend_refines_an_observed_frame_mesh(name):
    """An observed-frame mesh 1 cm and 5 degrees off is moved back, rigidly (scale stays 1)."""
    _, world, _, points = synthetic_case()
    P = np.eye(4)
    P[:3, :3] = Rotation.from_rotvec(np.radians(5) * np.array([0.6, 0.0, 0.8])).as_matrix()
    c = world.centroid
    P[:3, 3] = c - P[:3, :3] @ c + [0.01, 0.0, 0.0]
    off = world.copy()
    off.apply_transform(P)
    assert vertex_error(RegisteredMesh(off, 1, np.eye(4), 0, 0), world) > 0.01
    r = REGISTRATION[name](GeneratedMesh(off, "observed"), points, REGISTRATION_CONFIGS[name](),
                           T_world_camera=look_at(EYE, c))
    assert r.success, r.reason
    assert r.scale == 1.0
    assert vertex_error(r, world) < 0.001


def _motion(mesh: trimesh.Trimesh, rotvec=(0, 0, 0), shift=(0, 0, 0)) -> float:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    c = mesh.centroid
    T[:3, 3] = c - T[:3, :3] @ c + np.asarray(shift, float)
    return surface_motion(mesh.sample(12000, seed=0), T)


def test_surface_motion_is_how_far_the_surface_moved_not_its_samples():
    """A ball turned about its centre or a can about its axis has not moved (the refinement of an
    observed-frame mesh may do that freely: 20 of 173 objects of a clutter bench were failed for
    it); moved, or a bar turned, they have."""
    ball = trimesh.creation.icosphere(4, 0.033)
    can = trimesh.creation.cylinder(0.04, 0.1, sections=64)
    bar = trimesh.creation.box((0.2, 0.04, 0.04))
    assert _motion(ball, rotvec=(0.4, 0.5, 0.6)) < 0.002
    assert _motion(can, rotvec=(0, 0, 1.0)) < 0.002
    assert _motion(ball, shift=(0.05, 0, 0)) > 0.02
    assert _motion(bar, rotvec=(0, 0, 0.5)) > 0.01
    assert _motion(bar, shift=(0, 0.01, 0)) == pytest.approx(0.01 * np.sqrt(0.5), rel=0.5)


@pytest.mark.parametrize("name,seed", [("YcbCrackerBox", 4), ("YcbMustardBottle", 2)])
def test_rendered_ycb_objects_register_within_5mm(ycb_dir, name, seed):
    points, T_world_camera, true_world, true_mesh = rendered(ycb_dir, name, seed)
    can, diag = canonical(true_mesh, seed)
    r = register_fpfh_ransac_icp(GeneratedMesh(can, "canonical"), points, T_world_camera=T_world_camera)
    assert r.success, r.reason
    assert surface_metrics(r.mesh, true_world)["chamfer_mm"] <= 5.0
    assert abs(r.scale / diag - 1) < 0.05


def test_rendered_observed_frame_mesh_is_refined_back(ycb_dir):
    points, T_world_camera, true_world, _ = rendered(ycb_dir, "YcbMustardBottle", 2)
    P = np.eye(4)
    P[:3, :3] = Rotation.from_rotvec(np.radians(5) * np.array([0.0, 0.6, 0.8])).as_matrix()
    c = true_world.centroid
    P[:3, 3] = c - P[:3, :3] @ c + [0.0, 0.01, 0.0]
    off = true_world.copy()
    off.apply_transform(P)
    before = surface_metrics(off, true_world)["chamfer_mm"]
    r = register_fpfh_ransac_icp(GeneratedMesh(off, "observed"), points, T_world_camera=T_world_camera)
    assert r.success, r.reason
    assert before > 3.0 and surface_metrics(r.mesh, true_world)["chamfer_mm"] < 1.0


@pytest.mark.parametrize("wrong", ["sphere", "YcbHammer"])
def test_a_wrong_mesh_is_reported_failed(ycb_dir, wrong):
    """A sphere, or another object's mesh, on the cracker box's points misses the thresholds; the
    right mesh passes them (test_rendered_ycb_objects_register_within_5mm)."""
    points, T_world_camera, _, _ = rendered(ycb_dir, "YcbCrackerBox", 4)
    if wrong == "sphere":
        mesh = trimesh.creation.icosphere(3, 0.5)
    else:
        from robot.objects import load_object_set
        mesh, _ = canonical({m.name: m for m in load_object_set(ycb_dir)}[wrong].true_mesh(), 1)
    r = register_fpfh_ransac_icp(GeneratedMesh(mesh, "canonical"), points, T_world_camera=T_world_camera)
    cfg = FpfhRansacIcpConfig()
    assert not r.success
    assert r.fitness < cfg.min_fitness and f"fitness {r.fitness:.2f} < {cfg.min_fitness}" in r.reason


def test_the_bounding_box_scale_of_the_paper_is_available():
    can, world, scale, points = synthetic_case()
    r = register_fpfh_ransac_icp(GeneratedMesh(can, "canonical"), points, FpfhRansacIcpConfig(scale_method="bbox_diagonal"),
                                 T_world_camera=look_at(EYE, world.centroid))
    assert r.success, r.reason
    assert abs(r.scale / scale - 1) < 0.02


def test_bad_input_is_named():
    can, _, _, points = synthetic_case()
    g = GeneratedMesh(can, "canonical")
    with pytest.raises(ValueError, match=r"points must be \(N, 3\), got shape \(10, 2\)"):
        register_fpfh_ransac_icp(g, np.zeros((10, 2)))
    with pytest.raises(ValueError, match="5 observed points"):
        register_fpfh_ransac_icp(g, points[:5])
    with pytest.raises(ValueError, match="NaN"):
        register_fpfh_ransac_icp(g, np.full((100, 3), np.nan))
    with pytest.raises(ValueError, match="'metric'"):
        register_fpfh_ransac_icp(GeneratedMesh(can, "metric"), points)
    with pytest.raises(ValueError, match="normals must have the shape"):
        register_fpfh_ransac_icp(g, points, normals=np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"T_world_camera must be \(4, 4\)"):
        register_fpfh_ransac_icp(g, points, T_world_camera=np.eye(3))


@pytest.mark.parametrize("name", sorted(REGISTRATION))
def test_an_observed_mesh_too_far_for_any_pair_is_reported_failed(name):
    """50 cm from its points, no correspondence is within reach: a failure with its reason, not
    an exception (the Gauss-Newton step had divided integer sums in place)."""
    _, world, _, points = synthetic_case()
    far = world.copy().apply_translation([0.5, 0.0, 0.0])
    r = REGISTRATION[name](GeneratedMesh(far, "observed"), points, REGISTRATION_CONFIGS[name](),
                           T_world_camera=look_at(EYE, world.centroid))
    assert not r.success and r.reason
