"""Scene change between two depth frames from the same camera: where the workspace moved.

After a pick the runner takes a new frame. If nothing but the picked object changed, the twin
stays as it was (minus that body); if anything else moved (an object nudged or knocked over, a
drop), everything is perceived again. :func:`changed_region` compares the two depth images
pixel by pixel inside the workspace (a world box above the table), ignoring a mask (the picked
object's, grown), and keeps only changes forming blobs, since sensor noise and flying pixels
differ from frame to frame.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from perception.frame import back_project
from perception.transforms import transform_points


@dataclass(frozen=True)
class Change:
    """changed : (H, W) bool, pixels that moved; n_pixels : their count; largest_blob : pixels of
    the largest connected change."""

    changed: np.ndarray
    n_pixels: int
    largest_blob: int


def _in_workspace(depth: np.ndarray, K: np.ndarray, T_world_camera: np.ndarray, workspace: np.ndarray,
                  T_box_world: np.ndarray | None) -> np.ndarray:
    valid = depth > 0
    pts, pix = back_project(depth, K, valid)
    inside = np.zeros(depth.shape, bool)
    if len(pts):
        T = T_world_camera if T_box_world is None else T_box_world @ T_world_camera
        w = transform_points(T, pts)
        ok = np.all((w >= workspace[0]) & (w <= workspace[1]), axis=1)
        inside[pix[ok, 0], pix[ok, 1]] = True
    return inside


def changed_region(depth_before: np.ndarray, depth_after: np.ndarray, K: np.ndarray, T_world_camera: np.ndarray,
                   workspace: np.ndarray, *, threshold: float = 0.015, ignore: np.ndarray | None = None,
                   ignore_grow_px: int = 10, open_px: int = 3, T_box_world: np.ndarray | None = None,
                   after_only: bool = False) -> Change:
    """Pixels whose depth moved by more than ``threshold`` (m) where either frame sees the workspace.

    Parameters
    ----------
    depth_before, depth_after : (H, W) float z-depth, m, 0 = no reading; the same camera
    K : (3, 3); T_world_camera : (4, 4) camera-to-world
    workspace : (2, 3) box [[xmin, ymin, zmin], [xmax, ymax, zmax]] (zmin just above the table), in the
        world frame, or in the frame ``T_box_world`` (4, 4) maps the world into (e.g. the bin's)
    ignore : (H, W) bool, pixels not counted (e.g. the picked object's mask), grown by ``ignore_grow_px``
    open_px : morphological opening removing isolated changes (noise) before counting
    after_only : count only pixels where the after frame sees the workspace (what came to lie in
        it; a fall in front of the bin hides its inside without anything arriving there)

    Returns
    -------
    Change
    """
    a, b = np.asarray(depth_before, np.float32), np.asarray(depth_after, np.float32)
    if a.shape != b.shape:
        raise ValueError(f"depth images differ in shape: {a.shape} vs {b.shape}")
    region = _in_workspace(b, K, T_world_camera, workspace, T_box_world)
    if not after_only:
        region |= _in_workspace(a, K, T_world_camera, workspace, T_box_world)
    both = (a > 0) & (b > 0)
    moved = region & both & (np.abs(a - b) > threshold)
    if ignore is not None:
        grown = cv2.dilate(np.asarray(ignore, np.uint8), np.ones((2 * ignore_grow_px + 1,) * 2, np.uint8)) > 0
        moved &= ~grown
    if open_px > 0:
        kernel = np.ones((open_px, open_px), np.uint8)
        moved = cv2.morphologyEx(moved.astype(np.uint8), cv2.MORPH_OPEN, kernel) > 0
    n, labels, stats, _ = cv2.connectedComponentsWithStats(moved.astype(np.uint8), connectivity=8)
    largest = int(stats[1:, cv2.CC_STAT_AREA].max()) if n > 1 else 0
    return Change(moved, int(moved.sum()), largest)
