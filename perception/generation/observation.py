"""What one RGB-D view says about one object: its observed points, its silhouette, the support
plane it rests on, and the free space the camera saw.

The free-space field
--------------------
:class:`FreeSpace` turns the view into a signed field over 3-D points (metres): negative where the
camera saw empty space, positive where the object may be. A point is projected into the image:

- inside the silhouette (the mask, grown by the tolerance) it is *free* in front of the observed
  surface (its camera depth is smaller than the observed depth at its pixel, or, in the tolerance
  band, at the nearest mask pixel's) and *possibly occupied* behind it; the value is
  ``min(z_point - z_observed, d_silhouette)``;
- outside the silhouette, where the camera saw something farther away (the table, the background)
  or saw nothing, it is free, by its distance to the silhouette; where something nearer hides it
  (an occluder in front), it is unknown (positive);
- outside the image or behind the camera it is unknown (positive).

``d_silhouette`` is the signed image distance to the mask boundary (positive inside, grown by
``silhouette_tolerance_px``) converted to metres at the point's depth. A candidate surface point
with a value below ``-margin`` contradicts what the camera saw.

The view is cleaned first: mask pixels whose reading lies on (or under) the support plane show
the table and leave the silhouette; readings far off the median of their neighbourhood (flying
pixels at depth edges, background let in by a too-wide mask) are replaced by their neighbours'.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from perception.frame import back_project
from perception.transforms import invert, transform_points

UNKNOWN = 1.0  # m, the field's value where the view says nothing (outside the image, behind the camera)


@dataclass
class Observation:
    """One object as seen in one RGB-D view (the input of every generator).

    Attributes
    ----------
    points : (N, 3) float, world frame, metres: the observed points of the object (from its masked,
        filtered depth)
    T_world_camera : (4, 4) float, camera-to-world (OpenCV camera frame)
    K : (3, 3) float, intrinsics (pixel centres at integer + 0.5)
    mask : (H, W) bool, the object's silhouette
    depth : (H, W) float32, metres, 0 = no reading: the (refined) depth image of the whole view, so
        that free space can be tested inside and outside the silhouette
    table_height : float, m: the support plane is z = table_height with normal +z ...
    table_plane : (4,) float or None: ... unless given here as (a, b, c, d) with a x + b y + c z + d = 0
        (either sign: the normal is turned towards the camera)
    normals : (N, 3) float or None, world frame, unit, per observed point
    rgb : (H, W, 3) uint8 or None, the frame's colour image (the generators that condition on the
        object's appearance, such as hunyuan3d, crop it with the mask)
    """

    points: np.ndarray
    T_world_camera: np.ndarray
    K: np.ndarray
    mask: np.ndarray
    depth: np.ndarray
    table_height: float = 0.0
    table_plane: np.ndarray | None = None
    normals: np.ndarray | None = None
    rgb: np.ndarray | None = None

    @classmethod
    def from_frame(cls, frame, mask: np.ndarray, table_height: float, depth: np.ndarray | None = None):
        """The observation of the object under ``mask`` in a :class:`perception.frame.Frame`:
        points back-projected from ``depth`` (default the frame's) inside the mask."""
        depth = frame.depth if depth is None else depth
        pts, _ = back_project(depth, frame.K, mask)
        return cls(points=transform_points(frame.T_world_camera, pts), T_world_camera=frame.T_world_camera,
                   K=frame.K, mask=np.asarray(mask, bool), depth=depth, table_height=float(table_height),
                   rgb=frame.rgb)

    def check(self, min_points: int) -> None:
        """Raise ValueError naming the offending value when the observation cannot be used."""
        pts = np.asarray(self.points, float)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"observation points must be (N, 3), got shape {pts.shape}")
        if len(pts) < min_points:
            raise ValueError(f"{len(pts)} observed points: mesh generation needs at least {min_points}")
        if not np.isfinite(pts).all():
            raise ValueError(f"observation points hold {int((~np.isfinite(pts)).sum())} non-finite values")
        if self.mask.shape != self.depth.shape:
            raise ValueError(f"mask shape {self.mask.shape} differs from depth shape {self.depth.shape}")
        if not np.asarray(self.mask).any():
            raise ValueError(f"the mask {self.mask.shape} is empty: the silhouette must hold the object")
        if np.asarray(self.T_world_camera).shape != (4, 4) or np.asarray(self.K).shape != (3, 3):
            raise ValueError("T_world_camera must be (4, 4) and K (3, 3)")
        if self.table_plane is not None:
            plane = np.asarray(self.table_plane, float)
            if plane.shape != (4,) or not np.linalg.norm(plane[:3]) > 0:
                raise ValueError(f"table_plane must be (4,) with a non-zero normal, got {plane.tolist()}")

    def support_plane(self) -> np.ndarray:
        """(4,) (a, b, c, d), world frame, unit normal on the camera's side: ``table_plane``
        normalised, or z = ``table_height``."""
        if self.table_plane is None:
            return np.array([0.0, 0.0, 1.0, -float(self.table_height)])
        plane = np.asarray(self.table_plane, float)
        plane = plane / np.linalg.norm(plane[:3])
        eye = np.asarray(self.T_world_camera, float)[:3, 3]
        return plane if plane[:3] @ eye + plane[3] >= 0 else -plane

    def support_frame(self) -> np.ndarray:
        """(4, 4) T_world_support: z along the support plane's normal (up), origin on the plane
        below the points' centroid, x along the camera's viewing direction projected on the plane
        (so the camera looks along +x and down)."""
        plane = self.support_plane()
        n, d = plane[:3], plane[3]
        c = np.asarray(self.points, float).mean(axis=0)
        origin = c - (n @ c + d) * n
        view = np.asarray(self.T_world_camera, float)[:3, 2]
        x = view - (view @ n) * n
        if np.linalg.norm(x) < 1e-6:  # looking straight down: any horizontal x
            x = np.cross(n, [0.0, 1.0, 0.0] if abs(n[0]) > 0.9 else [1.0, 0.0, 0.0])
            x = np.cross(x, n)
        x /= np.linalg.norm(x)
        T = np.eye(4)
        T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(n, x), n, origin
        return T


class FreeSpace:
    """The signed free-space field of one view (see the module docstring).

    Parameters
    ----------
    obs : Observation
    silhouette_tolerance_px : float, px, the mask is trusted to within this (a segmentation that
        erodes the object's outline by a pixel or two must not carve it away)
    occlusion_margin : float, m, outside the mask a reading nearer than the point by more than this
        hides it (unknown) rather than showing it free
    outlier : float, m, a reading this far off the median of its 5 x 5 neighbourhood is not the
        object's surface (a flying pixel, or background inside a too-wide mask)
    table_clearance : float, m, mask pixels whose reading lies this close to the support plane
        (or below it) show the table, not the object, and leave the silhouette
    """

    def __init__(self, obs: Observation, silhouette_tolerance_px: float = 1.0, occlusion_margin: float = 0.01,
                 outlier: float = 0.01, table_clearance: float = 0.005):
        self.T_camera_world = invert(np.asarray(obs.T_world_camera, float))
        self.K = np.asarray(obs.K, float)
        self.occlusion_margin = float(occlusion_margin)
        self.outlier = float(outlier)
        mask = np.asarray(obs.mask, bool)
        depth = np.asarray(obs.depth, np.float32)
        self.shape = mask.shape
        self.raw_depth = depth
        on_table = _on_table(depth, mask, self.K, obs.T_world_camera, obs.support_plane(), table_clearance)
        if on_table.sum() < mask.sum():
            mask = mask & ~on_table
        self.mask = mask
        self.surface_depth, self.reliable = _object_depth(depth, mask, float(outlier))
        # signed pixel distance to the mask boundary, positive inside
        m8 = mask.astype(np.uint8)
        inside = cv2.distanceTransform(m8, cv2.DIST_L2, 5)
        outside = cv2.distanceTransform(1 - m8, cv2.DIST_L2, 5)
        self.signed_px = np.where(mask, inside - 0.5, 0.5 - outside) + float(silhouette_tolerance_px)

    def __call__(self, points_world: np.ndarray, T_world_frame: np.ndarray | None = None) -> np.ndarray:
        """(N, 3) points (world frame, or frame ``frame`` given ``T_world_frame``) -> (N,) field
        values, metres (negative = seen free)."""
        T = self.T_camera_world if T_world_frame is None else self.T_camera_world @ T_world_frame
        return self.camera(transform_points(T, points_world))

    def _pixels(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixel column u, row v (int) of (N, 3) camera points, and (N,) bool: in front of the
        camera and inside the image (u, v valid only there)."""
        H, W = self.shape
        front = p[:, 2] > 1e-6
        z = np.where(front, p[:, 2], 1.0)
        u = np.floor(self.K[0, 0] * p[:, 0] / z + self.K[0, 2]).astype(np.int64)
        v = np.floor(self.K[1, 1] * p[:, 1] / z + self.K[1, 2]).astype(np.int64)
        return u, v, front & (u >= 0) & (u < W) & (v >= 0) & (v < H)

    def camera(self, p: np.ndarray) -> np.ndarray:
        """As ``__call__`` for (N, 3) camera-frame points."""
        out = np.full(len(p), UNKNOWN)
        u, v, ok = self._pixels(p)
        u, v, zk = u[ok], v[ok], p[ok, 2]
        sil = self.signed_px[v, u] * zk / self.K[0, 0]
        in_mask = self.mask[v, u]
        d_obj = self.surface_depth[v, u]
        d_raw = self.raw_depth[v, u]
        # inside the mask, and in the band the tolerance grows it by (the object's surface depth
        # carried out from its nearest reading): free in front of the surface. Without the depth
        # there, a band pixel was possibly occupied at every depth: a 1 cm lid over the far rim
        # of an object seen obliquely (the band's rays rise toward the camera above its top)
        near = in_mask | (sil > 0)
        val = np.where(near, np.minimum(zk - d_obj, sil), sil)
        hidden = ~in_mask & (d_raw > 0) & (d_raw < zk - self.occlusion_margin)
        val = np.where(hidden, np.maximum(val, zk - d_raw), val)
        out[ok] = val
        return out

    def on_surface(self, points_world: np.ndarray) -> np.ndarray:
        """(N,) bool: the points (world) project onto a reliable reading of the mask and lie
        within ``outlier`` of the object's surface depth there (observed points that are not
        flying pixels or background)."""
        p = transform_points(self.T_camera_world, points_world)
        u, v, ok = self._pixels(p)
        out = np.zeros(len(p), bool)
        uo, vo = u[ok], v[ok]
        out[ok] = self.reliable[vo, uo] & (np.abs(p[ok, 2] - self.surface_depth[vo, uo]) <= self.outlier)
        return out

    def violation(self, points_world: np.ndarray, margin: float) -> np.ndarray:
        """(N,) bool: the points lie in seen free space by more than ``margin`` (m)."""
        return self(points_world) < -float(margin)


def _on_table(depth: np.ndarray, mask: np.ndarray, K: np.ndarray, T_world_camera: np.ndarray, plane: np.ndarray,
              clearance: float) -> np.ndarray:
    """(H, W) bool: mask pixels whose reading lies within ``clearance`` of the support plane or
    below it."""
    pts, pix = back_project(depth, K, mask)
    out = np.zeros(mask.shape, bool)
    if len(pts):
        height = transform_points(np.asarray(T_world_camera, float), pts) @ plane[:3] + plane[3]
        low = height < clearance
        out[pix[low, 0], pix[low, 1]] = True
    return out


def _object_depth(depth: np.ndarray, mask: np.ndarray, outlier: float) -> tuple[np.ndarray, np.ndarray]:
    """The object's observed surface depth inside the mask: a 5 x 5 median of the readings (holes
    filled from the nearest reading), then readings more than ``outlier`` (m) off that median
    (flying pixels at depth edges, background a too-wide mask lets in) dropped and the median
    taken again. Returns (the depth, (H, W) float32, meaningless outside the mask; the reliable
    readings, (H, W) bool)."""
    valid = mask & (depth > 0)
    out = np.zeros_like(depth, dtype=np.float32)
    reliable = np.zeros_like(mask, dtype=bool)
    if not valid.any():
        return out, reliable
    v, u = np.nonzero(mask)
    v0, v1 = max(v.min() - 3, 0), min(v.max() + 4, depth.shape[0])
    u0, u1 = max(u.min() - 3, 0), min(u.max() + 4, depth.shape[1])
    crop = depth[v0:v1, u0:u1].astype(np.float32)
    ok = valid[v0:v1, u0:u1]
    for _ in range(2):
        idx = ndimage.distance_transform_edt(~ok, return_distances=False, return_indices=True)
        smooth = cv2.medianBlur(crop[idx[0], idx[1]], 5)
        ok = ok & (np.abs(crop - smooth) <= outlier)
        if not ok.any():
            break
    out[v0:v1, u0:u1] = smooth
    reliable[v0:v1, u0:u1] = ok
    return out, reliable
