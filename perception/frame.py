"""The RGB-D frame that flows from the camera into perception, and back-projection.

Conventions: OpenCV camera frame (x right, y down, z forward); pixel ``(u, v)`` has its centre at
``(u + 0.5, v + 0.5)`` in the continuous image coordinates that ``K`` maps to; depth is z-depth in
metres with 0 meaning "no reading".
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from perception.transforms import transform_points


def intrinsic_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """(3, 3) pinhole intrinsic matrix."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


@dataclass
class Frame:
    """One captured RGB-D frame.

    Attributes
    ----------
    rgb : (H, W, 3) uint8, RGB
    depth : (H, W) float32, z-depth in metres, 0 = no reading
    K : (3, 3) float, intrinsics
    T_world_camera : (4, 4) float, camera-to-world (OpenCV camera frame)
    frame_id : str, e.g. "000"
    """

    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_world_camera: np.ndarray
    frame_id: str = "000"

    @property
    def shape(self) -> tuple[int, int]:
        return self.depth.shape

    def points_camera(self, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Back-project valid depth (optionally inside ``mask``) to camera-frame points.

        Returns
        -------
        points : (N, 3) float, camera frame, metres
        pixels : (N, 2) int, (v, u) row and column of each point
        """
        return back_project(self.depth, self.K, mask)

    def points_world(self, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`points_camera`, in the world frame."""
        pts, pix = self.points_camera(mask)
        return transform_points(self.T_world_camera, pts), pix


def back_project(depth: np.ndarray, K: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Pixels with depth > 0 (and inside ``mask`` if given) -> (N, 3) camera points, (N, 2) (v, u)."""
    valid = depth > 0
    if mask is not None:
        valid &= mask.astype(bool)
    v, u = np.nonzero(valid)
    z = depth[v, u].astype(float)
    x = (u + 0.5 - K[0, 2]) * z / K[0, 0]
    y = (v + 0.5 - K[1, 2]) * z / K[1, 1]
    return np.stack([x, y, z], axis=1), np.stack([v, u], axis=1)


def project(points_camera: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 3) camera points -> (N, 2) continuous pixel coordinates (u, v) (pixel centres at +0.5)."""
    p = np.asarray(points_camera, float)
    return np.stack([K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2], K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2]], axis=1)
