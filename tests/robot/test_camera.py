import dataclasses

import numpy as np
import pytest

from perception.frame import back_project, project
from perception.transforms import look_at, transform_points, invert
from robot.camera import Camera, decode_segmentation, linearize_depth


def clean(cfg, **kw):
    return dataclasses.replace(cfg, noise=dataclasses.replace(cfg.noise, enabled=False), **kw)


def add_box(client, half, pos, quat=(0, 0, 0, 1)):
    col = client.createCollisionShape(client.GEOM_BOX, halfExtents=list(half))
    vis = client.createVisualShape(client.GEOM_BOX, halfExtents=list(half), rgbaColor=[0.8, 0.2, 0.2, 1])
    return client.createMultiBody(0, col, vis, list(pos), list(quat))


def box_distance(points, half):
    """Unsigned distance of points (box frame) to the surface of an axis-aligned box."""
    q = np.abs(points) - half
    outside = np.linalg.norm(np.maximum(q, 0), axis=1)
    inside = np.minimum(np.max(q, axis=1), 0)
    return np.abs(outside + inside)


@pytest.mark.parametrize("near,far,eye", [(0.1, 3.0, (0.6, -0.5, 0.9)), (0.3, 10.0, (-0.4, 0.3, 1.1)),
                                          (0.05, 1.5, (0.0, -0.7, 0.4))])
def test_round_trip_recovers_box_faces(client, config, near, far, eye):
    half = np.array([0.05, 0.08, 0.04])
    centre = np.array([0.0, 0.0, 0.04])
    body = add_box(client, half, centre, (0, 0, 0.2588, 0.9659))  # 30 degrees about z
    cam = Camera(clean(config.camera, near=near, far=far, cx=300.5, cy=250.0),
                 T_world_camera=look_at(eye, centre))
    r = cam.render(client)
    mask = r.body == body
    assert mask.sum() > 2000
    pts, _ = back_project(r.depth, cam.K, mask)
    world = transform_points(cam.T_world_camera, pts)
    T_box = np.eye(4)
    from scipy.spatial.transform import Rotation
    T_box[:3, :3] = Rotation.from_quat([0, 0, 0.2588, 0.9659]).as_matrix()
    T_box[:3, 3] = centre
    local = transform_points(invert(T_box), world)
    d = box_distance(local, half)
    assert d.max() < 0.001, f"worst point {d.max() * 1000:.2f} mm off the box"
    # each visible face is recovered: points near each face plane lie on it within 1 mm
    for axis in range(3):
        on_face = np.abs(np.abs(local[:, axis]) - half[axis]) < 0.002
        if on_face.sum() > 100:
            assert np.median(np.abs(np.abs(local[on_face, axis]) - half[axis])) < 0.001


def test_projection_is_inverse_of_back_projection(config, rng):
    cam = Camera(clean(config.camera))
    depth = rng.uniform(0.3, 2.0, (cam.height, cam.width)).astype(np.float32)
    pts, pix = back_project(depth, cam.K)
    uv = project(pts, cam.K)
    assert np.allclose(uv, pix[:, ::-1] + 0.5, atol=1e-6)


def test_linearize_depth_inverts_the_buffer():
    for near, far in [(0.1, 3.0), (0.01, 100.0), (0.5, 2.0)]:
        z = np.linspace(near * 1.01, far * 0.99, 50)
        d = (far - far * near / z) / (far - near)  # OpenGL depth buffer of z
        assert np.allclose(linearize_depth(d, near, far), z, rtol=1e-5)
        assert linearize_depth(np.array([1.0]), near, far)[0] == 0.0  # nothing hit


def test_segmentation_ids_decode():
    body, link = 5, 3
    seg = np.array([[body + ((link + 1) << 24), -1], [7, 2 + (0 << 24)]])
    b, l = decode_segmentation(seg)
    assert b.tolist() == [[5, -1], [7, 2]]
    assert l.tolist() == [[3, -1], [-1, -1]]


def test_rendered_segmentation_names_links(client, config):
    import pybullet_data
    client.setAdditionalSearchPath(pybullet_data.getDataPath())
    robot = client.loadURDF("franka_panda/panda.urdf", useFixedBase=True)
    cam = Camera(clean(config.camera), T_world_camera=look_at((1.2, 0.0, 0.6), (0, 0, 0.4)))
    r = cam.render(client)
    assert set(np.unique(r.body)) >= {robot, -1}
    assert len(set(np.unique(r.link[r.body == robot]))) > 3  # several links of one body
