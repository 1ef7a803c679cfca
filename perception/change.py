"""Scene change between two depth frames from the same camera: where the workspace moved.

After a pick the runner takes a new frame. If nothing but the picked object changed, the twin
stays as it was (minus that body); if anything else moved (an object nudged or knocked over, a
drop), everything is perceived again. :func:`changed_region` compares the two depth images
pixel by pixel inside the workspace (a world box above the table), ignoring a mask (the picked
object's, grown), and keeps only changes forming blobs, since sensor noise and flying pixels
differ from frame to frame.

:func:`arrived` asks a narrower question of a camera looking into a container (the bin): how much
of a given object's colour came to lie in it, counting only the parts that lie mostly inside
(an object across the wall, or one that knocked a neighbour of its colour about outside, is not
in it), and where it lies: the points of every part reaching inside, and what the frame before
saw under them, from which :func:`resting_centre` estimates its middle. Colour is compared by hue
(:func:`colour_signature`), which shading leaves as it is: the object's shaded side, seen from
another camera, is darker, not another colour.
"""
from __future__ import annotations

from dataclasses import dataclass, field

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


def _depths(depth_before, depth_after) -> tuple[np.ndarray, np.ndarray]:
    a, b = np.asarray(depth_before, np.float32), np.asarray(depth_after, np.float32)
    if a.shape != b.shape:
        raise ValueError(f"depth images differ in shape: {a.shape} vs {b.shape}")
    return a, b


def _opened(mask: np.ndarray, open_px: int) -> np.ndarray:
    """``mask`` with what a square of ``open_px`` does not fit removed (isolated noise)."""
    if open_px <= 0:
        return mask
    return cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN, np.ones((open_px, open_px), np.uint8)) > 0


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
    a, b = _depths(depth_before, depth_after)
    region = _in_workspace(b, K, T_world_camera, workspace, T_box_world)
    if not after_only:
        region |= _in_workspace(a, K, T_world_camera, workspace, T_box_world)
    if ignore is not None:
        grown = cv2.dilate(np.asarray(ignore, np.uint8), np.ones((2 * ignore_grow_px + 1,) * 2, np.uint8)) > 0
        region &= ~grown
    moved = _opened(region & (a > 0) & (b > 0) & (np.abs(a - b) > threshold), open_px)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(moved.astype(np.uint8), connectivity=8)
    largest = int(stats[1:, cv2.CC_STAT_AREA].max()) if n > 1 else 0
    return Change(moved, int(moved.sum()), largest)


#: a pixel this saturated (HSV S, 0..1) has a hue; below it, it is grey (black, grey or white)
HUE_MIN_SATURATION = 0.25
#: hue bins of the signature (10 degrees each)
HUE_BINS = 36


def _hue_class(rgb: np.ndarray) -> np.ndarray:
    """Per pixel of ``rgb`` (N, 3) uint8: its hue bin, or ``HUE_BINS`` where it is grey."""
    if not np.asarray(rgb).size:
        return np.zeros(0, np.int64)
    hsv = cv2.cvtColor(np.asarray(rgb, np.uint8).reshape(-1, 1, 3), cv2.COLOR_RGB2HSV_FULL).reshape(-1, 3)
    hue = (hsv[:, 0].astype(np.int64) * HUE_BINS) // 256
    return np.where(hsv[:, 1] >= 255 * HUE_MIN_SATURATION, hue, HUE_BINS)


def colour_signature(rgb: np.ndarray, share: float = 0.15) -> np.ndarray:
    """The colours of an object's pixels ``rgb`` (N, 3) uint8: (HUE_BINS + 1,) bool, the hue bins
    holding at least ``share`` of them, and the last, grey, where at least ``share`` of them have no
    hue. (Widening the bins by one either side let a banana's yellow take a hammer's wood, 20
    degrees off, for its own.)"""
    cls = _hue_class(np.asarray(rgb, np.uint8).reshape(-1, 3))
    if not len(cls):
        return np.zeros(HUE_BINS + 1, bool)
    return np.bincount(cls, minlength=HUE_BINS + 1) / len(cls) >= share


def colour_match(rgb: np.ndarray, signature: np.ndarray) -> np.ndarray:
    """(N,) bool: which pixels of ``rgb`` (N, 3) uint8 have a colour of ``signature``."""
    return np.asarray(signature, bool)[_hue_class(rgb)]


@dataclass(frozen=True)
class Arrival:
    """What came to lie in a box (:func:`arrived`): ``pixels`` of the colours inside it, in
    connected parts lying mostly inside; ``across`` those inside in parts lying mostly outside
    (across its wall); ``changed`` all pixels that moved in the box and the band around it;
    ``points`` (N, 3) the points, in the box's frame, of every part reaching inside (counted or
    across, its pixels over the wall and the band included): where the object lies; ``under``
    (N, 3) what the frame before saw at those pixels (NaN where it read nothing): what it came
    to lie on, or beside."""

    pixels: int
    across: int
    changed: int
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    under: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


def arrived(depth_before: np.ndarray, depth_after: np.ndarray, rgb_before: np.ndarray, rgb_after: np.ndarray,
            K: np.ndarray, T_world_camera: np.ndarray, inner: np.ndarray, signature: np.ndarray, *,
            T_box_world: np.ndarray | None = None,
            band: float = 0.12, threshold: float = 0.015, open_px: int = 3) -> Arrival:
    """How much of an object of the colours ``signature`` came to lie inside ``inner`` between two frames.

    Parameters
    ----------
    depth_before, depth_after : (H, W) z-depth, m, 0 = no reading; the same camera
    rgb_before, rgb_after : (H, W, 3) uint8 RGB of the two frames
    K, T_world_camera : the camera
    inner : (2, 3) the container's inner volume [[xmin, ymin, zmin], [xmax, ymax, zmax]] (zmin its
        floor, zmax as high as anything in it may stand), in the frame ``T_box_world`` maps the world into
    signature : the object's colours (:func:`colour_signature` of its pixels in another frame)
    band : m, around the box (horizontally, and down to 2 cm under its floor) the changes are also
        followed, so that a part reaching out over the wall counts as outside
    threshold, open_px : as :func:`changed_region`

    A pixel counts where the after frame sees the box or its band, its colour is one of
    ``signature``'s, it changed (its depth by more than ``threshold``, or its colour: it was not
    one of them before — a mug's inside, standing on the floor, is hardly deeper than the floor
    was) and its point lies within the box's footprint above its floor; a connected part of such
    changes counts only when at least half of it lies so.
    """
    inner = np.asarray(inner, float)
    wide = inner + np.array([[-band, -band, -0.02], [band, band, 0.0]])
    a, b = _depths(depth_before, depth_after)
    seen = _in_workspace(b, K, T_world_camera, wide, T_box_world)  # what the after frame sees there
    moved = _opened(seen & (a > 0) & (np.abs(a - b) > threshold), open_px)
    mask = np.zeros(seen.shape, bool)
    mask[seen] = (colour_match(np.asarray(rgb_after)[seen], signature)
                  & (moved[seen] | ~colour_match(np.asarray(rgb_before)[seen], signature)))
    mask = _opened(mask, open_px)
    if not mask.any():
        return Arrival(0, 0, int(moved.sum()))
    pts, pix = back_project(b, K, mask)
    T = T_world_camera if T_box_world is None else T_box_world @ T_world_camera
    p = transform_points(T, pts)
    ok = np.all((p[:, :2] >= inner[0, :2]) & (p[:, :2] <= inner[1, :2]), axis=1) & (p[:, 2] > inner[0, 2])
    inside = np.zeros(mask.shape, bool)
    inside[pix[ok, 0], pix[ok, 1]] = True
    n, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    per_part = np.bincount(labels[mask], minlength=n)
    in_part = np.bincount(labels[inside], minlength=n)
    mostly = np.r_[False, in_part[1:] * 2 >= per_part[1:]]
    part = labels[pix[:, 0], pix[:, 1]]
    counted = ok & mostly[part]
    reaching = np.r_[False, in_part[1:] > 0][part]
    under = np.full((int(reaching.sum()), 3), np.nan)
    was = np.zeros(a.shape, bool)
    was[pix[reaching, 0], pix[reaching, 1]] = True
    was &= a > 0
    if was.any():  # what the frame before saw there, in the order of ``pix``
        pts_a, pix_a = back_project(a, K, was)
        at = np.full(a.shape, -1)
        at[pix[reaching, 0], pix[reaching, 1]] = np.arange(len(under))
        under[at[pix_a[:, 0], pix_a[:, 1]]] = transform_points(T, pts_a)
    return Arrival(int(counted.sum()), int(in_part[1:][~mostly[1:]].sum()), int(moved.sum()), p[reaching], under)


def resting_centre(arrival: Arrival, thickness: float, support_quantile: float = 75.0) -> np.ndarray | None:
    """Where the middle of an object that arrived (:func:`arrived`) lies, in the box's frame, or
    None where nothing of it reaches inside.

    Seen from above, its points are its upper surface: horizontally their mean; vertically halfway
    between their mean height and what it lies on, the frame before's height under those pixels
    (``support_quantile`` of them: an overhanging part's table far below does not pull it down),
    but at least ``thickness`` (m, the object's smallest extent) under its top. On the dev set's
    records its error against the true centroid was within 1 cm horizontally and 2 cm vertically
    for 90 % of the objects that arrived, standing, lying, leaning or on the pile."""
    p = arrival.points
    if not len(p):
        return None
    top = float(np.percentile(p[:, 2], 95))
    under = arrival.under[:, 2][np.isfinite(arrival.under[:, 2])]
    bottom = top - thickness
    if len(under):
        bottom = min(float(np.percentile(under, support_quantile)), bottom)
    return np.array([*p[:, :2].mean(0), (bottom + float(p[:, 2].mean())) / 2])
