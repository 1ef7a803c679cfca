"""The simulated RGB-D camera: pinhole intrinsics, extrinsics, rendering and depth linearisation.

PyBullet renders through OpenGL-style matrices; this module builds them from the OpenCV intrinsics
``K`` and the camera-to-world transform ``T_world_camera`` so that a pixel ``(u, v)`` of the
rendered image is exactly the ray ``K^-1 [u + 0.5, v + 0.5, 1]`` of the recorded camera.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet

from perception.frame import Frame, intrinsic_matrix
from perception.transforms import invert, look_at
from robot.depth_noise import DepthNoise

# OpenCV camera (x right, y down, z forward) -> OpenGL camera (x right, y up, z backward)
_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def linearize_depth(buffer: np.ndarray, near: float, far: float) -> np.ndarray:
    """PyBullet's non-linear depth buffer d in [0, 1] -> metric z-depth (m).

    ``z = far * near / (far - (far - near) * d)``; pixels at the far plane (d = 1, nothing hit)
    become 0, "no reading".
    """
    d = np.asarray(buffer, dtype=np.float64)
    z = far * near / (far - (far - near) * d)
    z[d >= 1.0 - 1e-7] = 0.0
    return z.astype(np.float32)


def decode_segmentation(seg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """PyBullet's segmentation buffer (rendered with ``ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX``)
    -> (body unique id, link index), each (H, W) int; background is body -1, link -1.

    PyBullet packs ``body + ((link + 1) << 24)``.
    """
    seg = np.asarray(seg, dtype=np.int64)
    body = np.where(seg >= 0, seg & ((1 << 24) - 1), -1)
    link = np.where(seg >= 0, (seg >> 24) - 1, -1)
    return body, link


# PyBullet's TinyRenderer samples pixel (u, v) at the continuous image point (u, v + 1) rather than
# its centre (u + 0.5, v + 0.5) (measured: a rendered box is recovered to 1 micrometre with this
# shift and ~1 mm off without). The projection is shifted by half a pixel to compensate.
TINY_RENDERER_SHIFT = (-0.5, 0.5)


def gl_projection(K: np.ndarray, width: int, height: int, near: float, far: float,
                  shift: tuple[float, float] = TINY_RENDERER_SHIFT) -> np.ndarray:
    """(4, 4) OpenGL projection matrix equivalent to the pinhole ``K`` for a width x height image,
    with the principal point moved by ``shift`` (px) for the renderer's sampling positions."""
    fx, fy = K[0, 0], K[1, 1]
    cx, cy = K[0, 2] + shift[0], K[1, 2] + shift[1]
    P = np.zeros((4, 4))
    P[0, 0] = 2 * fx / width
    P[0, 2] = 1 - 2 * cx / width
    P[1, 1] = 2 * fy / height
    P[1, 2] = 2 * cy / height - 1
    P[2, 2] = -(far + near) / (far - near)
    P[2, 3] = -2 * far * near / (far - near)
    P[3, 2] = -1.0
    return P


def gl_view(T_world_camera: np.ndarray) -> np.ndarray:
    """(4, 4) OpenGL view matrix (world -> GL camera) of an OpenCV camera pose."""
    return invert(np.asarray(T_world_camera, float) @ _CV_TO_GL)


@dataclass
class Render:
    """Noise-free buffers of one render: rgb (H, W, 3) uint8, depth (H, W) float32 metres (0 = none),
    body and link (H, W) int from the segmentation buffer (truth only, never for perception)."""

    rgb: np.ndarray
    depth: np.ndarray
    body: np.ndarray
    link: np.ndarray


class Camera:
    """A pinhole RGB-D camera in a PyBullet world.

    Parameters
    ----------
    config : app.config.CameraConfig-like, with width, height, fx, fy, cx, cy (px), near, far (m),
        eye, target, up (world, m) and noise (see :class:`robot.depth_noise.DepthNoise`).
    T_world_camera : (4, 4) float, optional; overrides eye / target / up.
    """

    def __init__(self, config, T_world_camera: np.ndarray | None = None):
        self.width, self.height = int(config.width), int(config.height)
        self.near, self.far = float(config.near), float(config.far)
        if not self.far > self.near:
            raise ValueError(f"camera.far ({self.far}) must exceed camera.near ({self.near})")
        self.K = intrinsic_matrix(config.fx, config.fy, config.cx, config.cy)
        self.T_world_camera = (np.asarray(T_world_camera, float) if T_world_camera is not None
                               else look_at(config.eye, config.target, config.up))
        self.noise = DepthNoise(config.noise, self.K)

    def info(self) -> dict:
        """The record's camera entry: {width, height, K, near, far}."""
        return {"width": self.width, "height": self.height, "K": self.K.tolist(), "near": self.near, "far": self.far}

    def render(self, client) -> Render:
        """Render RGB, linear depth and segmentation from ``client`` (a BulletClient)."""
        view = gl_view(self.T_world_camera)
        proj = gl_projection(self.K, self.width, self.height, self.near, self.far)
        _, _, rgba, depth, seg = client.getCameraImage(
            self.width, self.height,
            viewMatrix=view.T.reshape(-1).tolist(), projectionMatrix=proj.T.reshape(-1).tolist(),
            renderer=pybullet.ER_TINY_RENDERER, lightDirection=[0.4, -0.6, 1.0], shadow=0,
            flags=pybullet.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX)
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(self.height, self.width, 4)
        depth = linearize_depth(np.asarray(depth).reshape(self.height, self.width), self.near, self.far)
        body, link = decode_segmentation(np.asarray(seg).reshape(self.height, self.width))
        return Render(rgb=rgba[..., :3].copy(), depth=depth, body=body, link=link)

    def capture(self, client, rng: np.random.Generator, frame_id: str = "000") -> tuple[Frame, Render]:
        """Render and apply the depth noise model: the Frame perception sees, and the clean render."""
        r = self.render(client)
        depth = self.noise.apply(r.depth, rng)
        return Frame(rgb=r.rgb, depth=depth, K=self.K.copy(), T_world_camera=self.T_world_camera.copy(),
                     frame_id=frame_id), r
