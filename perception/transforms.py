"""Rigid transforms and the one place where quaternion orders are converted.

Conventions
-----------
- A pose is a position ``[x, y, z]`` (metres) and an orientation quaternion in **x, y, z, w**
  order (PyBullet's and SciPy's), in the world frame unless named otherwise.
- ``T_a_b`` is a (4, 4) float homogeneous transform taking points in frame ``b`` to frame ``a``.
- python-fcl's ``Transform`` takes quaternions as **w, x, y, z**: convert with :func:`xyzw_to_wxyz`
  and nowhere else.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from scipy.spatial.transform import Rotation


def xyzw_to_wxyz(q: Sequence[float]) -> np.ndarray:
    """Quaternion (x, y, z, w) -> (w, x, y, z), for python-fcl."""
    x, y, z, w = q
    return np.array([w, x, y, z], dtype=float)


def wxyz_to_xyzw(q: Sequence[float]) -> np.ndarray:
    """Quaternion (w, x, y, z) -> (x, y, z, w)."""
    w, x, y, z = q
    return np.array([x, y, z, w], dtype=float)


def pose_to_matrix(position: Sequence[float], orientation_xyzw: Sequence[float]) -> np.ndarray:
    """(3,) position and (4,) x, y, z, w quaternion (normalised here) -> (4, 4) transform.

    Written out rather than through SciPy's ``Rotation``: the simulator's link poses come through
    here tens of thousands of times a run, and ``Rotation.from_quat`` costs ~50 us a call."""
    x, y, z, w = (float(v) for v in orientation_xyzw)
    n = x * x + y * y + z * z + w * w
    if not n > 0 or not math.isfinite(n):
        raise ValueError(f"orientation {list(orientation_xyzw)} is no rotation quaternion")
    s = 2.0 / n
    xx, yy, zz, xy, xz, yz, wx, wy, wz = s * x * x, s * y * y, s * z * z, s * x * y, s * x * z, s * y * z, s * w * x, s * w * y, s * w * z
    T = np.array([[1.0 - yy - zz, xy - wz, xz + wy, 0.0],
                  [xy + wz, 1.0 - xx - zz, yz - wx, 0.0],
                  [xz - wy, yz + wx, 1.0 - xx - yy, 0.0],
                  [0.0, 0.0, 0.0, 1.0]])
    T[:3, 3] = np.asarray(position, float)
    return T


def rotation_vectors(R: np.ndarray) -> np.ndarray:
    """(m, 3) axis-angle vectors (rad) of (m, 3, 3) rotation matrices: the log map. What SciPy's
    ``Rotation.from_matrix(R).as_rotvec()`` gives (to ~1e-15), at a fraction of its per-call cost
    (the IK takes one per iteration): from the skew part and the trace (angle = atan2(2 sin,
    2 cos)); rotations within 0.3 rad of a half turn, where the skew part loses the axis, through
    SciPy."""
    R = np.asarray(R, float)
    s = np.empty((len(R), 3))
    s[:, 0] = R[:, 2, 1] - R[:, 1, 2]
    s[:, 1] = R[:, 0, 2] - R[:, 2, 0]
    s[:, 2] = R[:, 1, 0] - R[:, 0, 1]  # 2 sin(angle) axis
    c = R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2] - 1.0  # 2 cos(angle)
    sn = np.sqrt(np.einsum("ij,ij->i", s, s))
    angle = np.arctan2(sn, c)
    small = sn < 1e-6
    scale = np.where(small, 0.5 + angle * angle / 12.0, angle / np.where(small, 1.0, sn))
    out = scale[:, None] * s
    half_turn = c < 2.0 * math.cos(math.pi - 0.3)
    if half_turn.any():
        out[half_turn] = Rotation.from_matrix(R[half_turn]).as_rotvec()
    return out


def matrix_to_pose(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(4, 4) transform -> ((3,) position, (4,) x, y, z, w quaternion)."""
    T = np.asarray(T, float)
    return T[:3, 3].copy(), Rotation.from_matrix(T[:3, :3]).as_quat()


def pose_dict(T: np.ndarray) -> dict:
    """(4, 4) transform -> the record's pose ``{"position", "orientation_xyzw"}`` (plain floats)."""
    p, q = matrix_to_pose(T)
    return {"position": [float(v) for v in p], "orientation_xyzw": [float(v) for v in q]}


def dict_to_matrix(pose: dict) -> np.ndarray:
    """The record's pose ``{"position", "orientation_xyzw"}`` -> (4, 4) transform."""
    return pose_to_matrix(pose["position"], pose["orientation_xyzw"])


def rpy_to_matrix(rpy: Sequence[float]) -> np.ndarray:
    """URDF roll, pitch, yaw (fixed axes x, y, z; radians) -> (3, 3) rotation."""
    return Rotation.from_euler("xyz", np.asarray(rpy, float)).as_matrix()


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a (4, 4) rigid transform."""
    T = np.asarray(T, float)
    out = np.eye(4)
    R = T[:3, :3]
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to (N, 3) points.

    Column by column rather than one matrix product: for 10^5 points this is an order of magnitude
    faster than BLAS on a loaded machine (measured)."""
    p = np.asarray(points, float).reshape(-1, 3)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    return np.stack([T[i, 0] * x + T[i, 1] * y + T[i, 2] * z + T[i, 3] for i in range(3)], axis=1)


def look_at(eye: Sequence[float], target: Sequence[float], up: Sequence[float] = (0, 0, 1)) -> np.ndarray:
    """T_world_camera (4, 4) of an OpenCV camera (x right, y down, z forward) at ``eye`` looking at
    ``target``; ``up`` is the world direction that appears upward in the image."""
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    if np.linalg.norm(x) < 1e-9:
        raise ValueError(f"look_at: up {list(up)} is parallel to the viewing direction")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T
