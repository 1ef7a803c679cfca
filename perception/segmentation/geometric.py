"""Geometric segmentation: the table plane, what stands on it, one clean mask per object.

No model weights and no colour for finding objects (a black object segments like any other):
colour names objects for prompts, separates touching objects only where the geometry shows a
crease between them, and decides boundary pixels whose depth cannot.

Steps, on a 640 x 480 frame in a few tens of milliseconds:

1. **Table plane**: RANSAC (seeded) on a sample of the back-projected world points inside the
   workspace, normals within ``plane_max_tilt_deg`` of world up, refined by least squares.
2. **Above the table**: the depth is median filtered (``median_px``) and every pixel's height
   above the plane computed; pixels higher than ``min_height`` inside the workspace grown by
   ``workspace_margin`` are candidates; an object needs pixels higher than ``seed_height``
   inside the workspace itself (hysteresis: the low threshold keeps the lower sides, the high one
   rejects the noise of the table; the bin and the robot base lie outside the workspace).
3. **Clusters**: connected components in the image after cutting depth discontinuities (a jump
   between neighbours above ``edge_jump`` x depth that is not just a steep surface) — a 3D
   Euclidean clustering on the pixel grid; cut pixels go back to the nearest cluster. A cluster
   that does not reach down to the table (``float_height``: an overhang cut off by a
   self-occlusion step) joins the cluster it borders.
4. **Masks**: touching objects are split (a) where parts of clearly different colour
   (``colour_split``) meet along a concave crease or a small depth step (``crease``,
   ``crease_evidence``) — colour alone never splits, so a printed box stays whole; (b) at thin
   bridges, by a morphological opening of ``open_px``; (c) at a neck narrower than
   ``neck_ratio`` x the widths on both sides (a distance-transform component tree). Each part
   keeps only if it has seed pixels inside the workspace (the bin, split off an object touching
   it, does not). Boundary pixels without a decisive depth (dropped readings, the bottom
   millimetres of a side) join an object if their colour is nearer the object's than the
   table's (``border_px``); holes of missing or above-table depth up to ``hole_fill_px`` are
   filled; specks are removed.
5. **Apart in 3D**: a mask whose points (less the flying pixels) form separate groups in
   ``split_cell`` voxels, two or more reaching down to the table, is split into them — two
   objects of one colour the image joins where one stands in front of the other (a depth jump
   at a grazing silhouette is not cut in step 3).
6. **Attributes** (:func:`perception.segmentation.prompt.measure`) and prompt selection.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy import ndimage

from perception.segmentation import SegmentationResult
from perception.segmentation.prompt import measure, select
from perception.types import Detection
from perception.params import spec as _spec


@dataclass(frozen=True)
class GeometricConfig:
    """Parameters of the geometric segmenter."""

    seed: int = field(default=0, metadata=_spec("", 0, None, "RANSAC random seed"))
    plane_distance: float = field(default=0.006, metadata=_spec("m", 0.0005, 0.1, "RANSAC inlier distance to the table plane"))
    plane_iterations: int = field(default=200, metadata=_spec("", 10, 100000, "RANSAC hypotheses"))
    plane_samples: int = field(default=3000, metadata=_spec("", 100, 1000000, "points sampled for RANSAC"))
    plane_max_tilt_deg: float = field(default=25.0, metadata=_spec("deg", 0.0, 90.0, "largest angle of the table normal to world up"))
    median_px: int = field(default=5, metadata=_spec("px", 1, 5, "median filter of the depth before thresholds (1: none; 3 or 5)"))
    min_height: float = field(default=0.004, metadata=_spec("m", 0.0, 0.1, "low threshold: object pixels stand this high above the plane"))
    seed_height: float = field(default=0.010, metadata=_spec("m", 0.0, 0.2, "high threshold: an object has pixels this high"))
    workspace_margin: float = field(default=0.15, metadata=_spec("m", 0.0, 1.0, "an object (with pixels inside the workspace) may reach this far outside it"))
    edge_jump: float = field(default=0.015, metadata=_spec("m at 1 m", 0.001, 1.0, "depth jump between neighbours that separates clusters (scales with depth)"))
    edge_slope_ratio: float = field(default=2.5, metadata=_spec("", 1.0, 100.0, "a jump must also exceed this times the neighbouring differences"))
    min_area_m2: float = field(default=1.2e-4, metadata=_spec("m^2", 0.0, 1.0, "smallest visible object area (a 3 cm berry shows ~5e-4)"))
    min_seed_pixels: int = field(default=10, metadata=_spec("px", 1, None, "pixels above seed_height an object needs"))
    open_px: int = field(default=2, metadata=_spec("px", 0, 20, "radius of the opening that cuts thin bridges"))
    neck_ratio: float = field(default=0.35, metadata=_spec("", 0.0, 1.0, "split at a neck narrower than this times both sides' widths (0: never)"))
    float_height: float = field(default=0.03, metadata=_spec("m", 0.0, 1.0, "a cluster whose lowest part is higher joins the cluster it borders"))
    crease: float = field(default=0.006, metadata=_spec("", 0.0, 1.0, "concave crease / small step: second difference of inverse depth over 3 px, relative"))
    colour_split: float = field(default=20.0, metadata=_spec("Lab units", 0.0, None, "touching parts split only if their mean colours differ this much (0: never by colour)"))
    colour_edge: float = field(default=12.0, metadata=_spec("Lab units", 0.0, None, "colour difference between neighbours that bounds a part"))
    crease_evidence: float = field(default=0.3, metadata=_spec("", 0.0, 1.0, "share of two parts' boundary that must be a crease or step to split them"))
    border_px: int = field(default=3, metadata=_spec("px", 0, 20, "boundary band decided by colour where depth cannot"))
    hole_fill_px: int = field(default=1500, metadata=_spec("px", 0, None, "largest hole (missing or above-table depth) filled"))
    speck_px: int = field(default=30, metadata=_spec("px", 0, None, "smaller pieces of a mask are removed"))
    split_cell: float = field(default=0.01, metadata=_spec("m", 0.0, 0.1, "a mask whose points form separate 3D groups in voxels this size, two or more reaching the table, is split into them (0: never)"))
    split_outlier: float = field(default=0.01, metadata=_spec("m", 0.001, 0.1, "points this far off the median-filtered depth (flying pixels, which bridge the gap between objects) are left out of the 3D groups"))


def check_workspace(workspace) -> np.ndarray:
    """(2, 3) float ``[[xmin, ymin, zmin], [xmax, ymax, zmax]]`` (world, m), checked."""
    w = np.asarray(workspace, float)
    if w.shape != (2, 3) or not np.all(np.isfinite(w)) or not np.all(w[1] > w[0]):
        raise ValueError(f"workspace must be (2, 3) [[xmin, ymin, zmin], [xmax, ymax, zmax]] with max > min, "
                         f"got {np.asarray(workspace).tolist()}")
    return w


def _config(config) -> GeometricConfig:
    if config is None:
        return GeometricConfig()
    if isinstance(config, GeometricConfig):
        return config
    sub = getattr(config, "geometric", None)
    if isinstance(sub, GeometricConfig):
        return sub
    raise TypeError(f"geometric segmentation needs a GeometricConfig or a section with .geometric, got {config!r}")


def fit_table_plane(points: np.ndarray, config: GeometricConfig) -> tuple[np.ndarray, float]:
    """RANSAC plane through world points, its normal within ``plane_max_tilt_deg`` of +z.

    Parameters
    ----------
    points : (N, 3) float, world frame, m (N >= 3)
    config : GeometricConfig (seed, plane_distance, plane_iterations, plane_samples, plane_max_tilt_deg)

    Returns
    -------
    plane : (4,) float, ``a x + b y + c z + d = 0`` with (a, b, c) unit and c > 0
    inlier_fraction : float, of the sampled points

    Raises
    ------
    ValueError when there are fewer than 3 points or no hypothesis is tilted less than allowed.
    """
    pts = np.asarray(points, float).reshape(-1, 3)
    if len(pts) < 3:
        raise ValueError(f"fit_table_plane: {len(pts)} points, need at least 3")
    rng = np.random.default_rng(config.seed)
    pts = pts[rng.permutation(len(pts))[:config.plane_samples]]
    tri = pts[rng.integers(0, len(pts), size=(config.plane_iterations, 3))]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-12
    n[ok] /= norm[ok, None]
    n *= np.where(n[:, 2] < 0, -1.0, 1.0)[:, None]
    ok &= n[:, 2] >= np.cos(np.radians(config.plane_max_tilt_deg))
    if not ok.any():
        raise ValueError(f"fit_table_plane: no plane within {config.plane_max_tilt_deg} deg of horizontal "
                         f"among {config.plane_iterations} hypotheses")
    n, a = n[ok], tri[ok, 0]
    d = -(n * a).sum(1)
    score_pts = pts[:1000].astype(np.float32)  # hypotheses are scored on a subset (pts is shuffled)
    counts = (np.abs(score_pts @ n.T.astype(np.float32) + d.astype(np.float32)) < config.plane_distance).sum(0)
    normal, offset = n[np.argmax(counts)], d[np.argmax(counts)]
    for _ in range(2):  # least-squares refinement on the inliers
        inl = pts[np.abs(pts @ normal + offset) < config.plane_distance]
        if len(inl) < 3:
            break
        c = inl.mean(0)
        normal = np.linalg.svd(inl - c, full_matrices=False)[2][2]
        normal = normal if normal[2] > 0 else -normal
        offset = -normal @ c
    frac = float(np.mean(np.abs(pts @ normal + offset) < config.plane_distance))
    return np.r_[normal, offset], frac


def _nearest_label(labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For every pixel, the label (> 0) of the nearest labelled pixel and the distance to it (px)."""
    zero = (labels == 0).astype(np.uint8)
    if zero.all():
        return np.zeros_like(labels), np.full(labels.shape, np.inf, np.float32)
    dist, idx = cv2.distanceTransformWithLabels(zero, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    seeds = labels[zero == 0]  # DIST_LABEL_PIXEL numbers the zero-distance pixels in raster order
    lut = np.r_[0, seeds]
    return lut[idx], dist


def _masked_median(z: np.ndarray, k: int) -> np.ndarray:
    """(H, W) float32 median filter of the valid (> 0) depth over k x k windows (k = 3 or 5;
    otherwise a copy); 0 where most of the window has no reading.

    cv2's median counts the zeros; missing pixels are set alternately (a checkerboard) to 0 and
    to a large value instead, so that they cancel in each window's median.
    """
    z = np.asarray(z, np.float32)
    if k not in (3, 5):
        return z.copy()
    big = np.float32(1e4)
    H, W = z.shape
    checker = ((np.arange(H)[:, None] + np.arange(W)[None, :]) % 2).astype(bool)
    filled = np.where(z > 0, z, np.where(checker, big, np.float32(0.0)))
    out = cv2.medianBlur(filled, k)
    out[out >= big] = 0.0
    return out


def _depth_edges(z: np.ndarray, jump: float, slope_ratio: float) -> np.ndarray:
    """(H, W) bool, pixels on either side of a depth discontinuity between 4-neighbours.

    A difference ``dz`` between two valid neighbours is a discontinuity when
    ``|dz| > jump * depth`` and ``|dz| > slope_ratio *`` the smaller of the differences just
    before and after it along the same line (so a steep but continuous surface, whose
    differences are all alike, is not cut). Missing neighbours never make an edge.
    """
    z = np.asarray(z, np.float32)
    edge = np.zeros(z.shape, bool)
    for axis in (0, 1):
        zz = z if axis == 1 else z.T
        e = edge if axis == 1 else edge.T
        a, b = zz[:, :-1], zz[:, 1:]
        dz = np.abs(b - a)
        ok = (a > 0) & (b > 0)
        dz[~ok] = 0.0
        neighbour = np.zeros_like(dz)  # the smaller difference just before and just after
        np.minimum(dz[:, :-2], dz[:, 2:], out=neighbour[:, 1:-1])
        cut = (dz > np.float32(jump) * np.minimum(a, b)) & (dz > np.float32(slope_ratio) * neighbour)
        e[:, :-1] |= cut
        e[:, 1:] |= cut
    return edge


def _merge_floating(labels: np.ndarray, hs: np.ndarray, float_height: float) -> np.ndarray:
    """Merge each cluster that does not reach down to the table (its 5th-percentile height above
    ``float_height``: an overhang cut off by a self-occlusion step, or something resting on
    another object) into the cluster it borders most (within 3 px); the colour split may separate
    them again. labels : (h, w) int, 0 none; hs : (h, w) float heights (m). Returns new labels."""
    labels = labels.copy()
    slices = ndimage.find_objects(labels)
    ring_kernel = np.ones((7, 7), np.uint8)
    for k, sl in enumerate(slices, 1):
        if sl is None:
            continue
        b = tuple(slice(max(s.start - 4, 0), min(s.stop + 4, n)) for s, n in zip(sl, labels.shape))
        lab = labels[b]
        m = lab == k
        if not m.any() or np.percentile(hs[b][m], 5) <= float_height:
            continue
        ring = cv2.dilate(m.view(np.uint8), ring_kernel).view(bool) & (lab > 0) & ~m
        if not ring.any():
            continue
        nb = np.bincount(lab[ring], minlength=k + 1)
        nb[k] = 0
        if nb.max() > 0:
            lab[m] = int(np.argmax(nb))
    return labels


def _creases(z: np.ndarray, threshold: float, step: int = 3) -> np.ndarray:
    """(H, W) bool, concave creases and the far side of depth steps: pixels where the inverse
    depth ``q`` (affine in the image on a plane) has ``(q[-step] + q[+step] - 2 q) / q > threshold``
    along a row or a column (all three valid)."""
    q = np.zeros_like(z, dtype=np.float32)
    np.divide(1.0, z, out=q, where=z > 0)
    out = np.zeros(z.shape, bool)
    for axis in (0, 1):
        qq = q if axis == 1 else q.T
        o = out if axis == 1 else out.T
        a, m, b = qq[:, :-2 * step], qq[:, step:-step], qq[:, 2 * step:]
        ok = (a > 0) & (m > 0) & (b > 0)
        o[:, step:-step] |= ok & (a + b - 2 * m > np.float32(threshold) * m)
    return out


def _colour_split(m: np.ndarray, lab: np.ndarray, crease: np.ndarray, cfg: GeometricConfig,
                  area_px: np.ndarray) -> list[np.ndarray]:
    """Split a cluster (crop mask) into touching objects of different colours.

    Parts are cut by colour edges (Lab difference between neighbours above ``colour_edge``) and
    creases; adjacent parts merge unless their mean colours differ by more than ``colour_split``
    (lightness counts half: shading) *and* at least ``crease_evidence`` of the boundary between
    them is a concave crease or a step (a printed pattern on one surface has none).
    """
    if cfg.colour_split <= 0:
        return [m]
    cut = crease.copy()
    for axis in (0, 1):
        d = np.abs(np.diff(lab, axis=axis))
        d[..., 0] *= 0.5
        e = np.sqrt((d * d).sum(-1)) > cfg.colour_edge
        if axis == 0:
            cut[1:] |= e
            cut[:-1] |= e
        else:
            cut[:, 1:] |= e
            cut[:, :-1] |= e
    n, cc = cv2.connectedComponents((m & ~cut).view(np.uint8), connectivity=4)
    if n <= 2:
        return [m]
    area = np.bincount(cc.ravel(), weights=area_px.ravel(), minlength=n)
    big = area >= 0.25 * cfg.min_area_m2
    big[0] = False
    if big.sum() < 2:
        return [m]
    parts = np.where(big[cc], cc, 0).astype(np.int32)
    # pairs of parts meeting across the cut: the smallest and largest part label within 2 px
    kernel = np.ones((5, 5), np.uint8)
    hi = cv2.dilate(parts.astype(np.float32), kernel)
    lo = cv2.erode(np.where(parts > 0, parts, n).astype(np.float32), kernel)
    v, u = np.nonzero(m & cut & (hi > lo) & (lo < n))
    if len(v) == 0:
        return [m]
    a, b = lo[v, u].astype(np.int64), hi[v, u].astype(np.int64)
    key = a * n + b
    near_crease = cv2.dilate(crease.view(np.uint8), np.ones((3, 3), np.uint8)).view(bool)[v, u]
    keys, inv = np.unique(key, return_inverse=True)
    shared = np.bincount(inv)
    evidence = np.bincount(inv, weights=near_crease) / shared
    w = np.bincount(cc.ravel(), minlength=n).astype(float)
    colour = np.stack([np.bincount(cc.ravel(), weights=lab[..., i].ravel(), minlength=n) for i in range(3)], 1)
    colour = colour / np.maximum(w, 1)[:, None] * np.array([0.5, 1.0, 1.0])
    parent = np.arange(n)

    def root(c):
        while parent[c] != c:
            c = parent[c]
        return c

    for k, cnt, ev in zip(keys, shared, evidence):
        pa, pb = divmod(int(k), n)
        if cnt >= 3 and (np.linalg.norm(colour[pa] - colour[pb]) <= cfg.colour_split or ev < cfg.crease_evidence):
            parent[root(pb)] = root(pa)
    roots = np.array([root(c) if big[c] else 0 for c in range(n)])
    group_area = np.bincount(roots, weights=area, minlength=n)
    real = [g for g in np.unique(roots[big]) if group_area[g] >= cfg.min_area_m2]
    if len(real) < 2:
        return [m]
    index = np.zeros(n, np.int32)
    for k, g in enumerate(real, 1):
        index[roots == g] = k
    index[0] = 0
    seeds = np.where(big[cc], index[cc], 0)
    near, _ = _nearest_label(seeds)
    near = np.where(m, near, 0)
    return [near == k for k in range(1, len(real) + 1)]


def _fill_holes(mask: np.ndarray, blocked: np.ndarray, max_px: int) -> np.ndarray:
    """``mask`` with its holes (background components not touching the crop's border) filled
    where they have at most ``max_px`` pixels of which at most half are ``blocked`` (the table
    seen through a handle, another object)."""
    n, cc, stats, _ = cv2.connectedComponentsWithStats((~mask).astype(np.uint8), connectivity=4)
    if n <= 2:
        return mask
    border = np.unique(np.r_[cc[0], cc[-1], cc[:, 0], cc[:, -1]])
    small = np.nonzero(stats[:, cv2.CC_STAT_AREA] <= max_px)[0]
    small = small[~np.isin(small, border)]
    if len(small) == 0:
        return mask
    nblocked = np.bincount(cc.ravel(), weights=blocked.ravel().astype(float), minlength=n)
    fill = np.zeros(n, bool)
    fill[small] = nblocked[small] <= 0.5 * stats[small, cv2.CC_STAT_AREA]
    return mask | fill[cc]


def _neck_split(mask: np.ndarray, ratio: float, min_width_px: float) -> np.ndarray:
    """Labels (0 outside) splitting ``mask`` at necks narrower than ``ratio`` x both sides.

    A component tree of the distance transform: going down in level, two regions that merge at
    a saddle ``s`` with peaks ``p1``, ``p2`` (half-widths in px) stay apart when
    ``s < ratio * min(p1, p2)`` and ``min(p1, p2) >= min_width_px``; the other pixels go to the
    nearest kept region.
    """
    out = mask.astype(np.int32)
    if ratio <= 0:
        return out
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    hull = sum(cv2.contourArea(cv2.convexHull(c)) for c in contours)
    if hull <= 0 or mask.sum() > 0.92 * hull:  # (nearly) convex: no neck
        return out
    dist = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 5)
    top = float(dist.max())
    if top < min_width_px:
        return out
    # markers: id -> (peak, seed pixel); split_level[id]: the level just above its first narrow neck
    markers: dict[int, tuple[float, tuple[int, int]]] = {}
    split_level: dict[int, float] = {}
    levels = np.unique(np.linspace(0.0, top, 20))[::-1]
    prev = top
    for level in levels:
        n, cc = cv2.connectedComponents((dist > level).astype(np.uint8), connectivity=8)
        groups: dict[int, list[int]] = {}
        for mid, (_, (y, x)) in markers.items():
            groups.setdefault(int(cc[y, x]), []).append(mid)
        for c in range(1, n):
            inside = groups.get(c, [])
            if not inside:
                y, x = np.unravel_index(np.argmax(np.where(cc == c, dist, -1)), dist.shape)
                markers[int(y) * dist.shape[1] + int(x)] = (float(dist[y, x]), (int(y), int(x)))
            elif len(inside) > 1:
                significant = [m for m in inside if markers[m][0] >= min_width_px and level < ratio * markers[m][0]]
                if len(significant) < 2:  # no narrow neck between two real parts: merge into the highest
                    significant = [max(inside, key=lambda m: markers[m][0])]
                else:
                    for m in significant:
                        split_level.setdefault(m, prev)
                for m in inside:
                    if m not in significant:
                        markers.pop(m)
        prev = level
    final = [m for m in markers if m in split_level]
    if len(final) < 2:
        return out
    seeds = np.zeros(mask.shape, np.int32)
    for k, m in enumerate(final, 1):
        _, cc = cv2.connectedComponents((dist > split_level[m]).astype(np.uint8), connectivity=8)
        y, x = markers[m][1]
        seeds[(cc == cc[y, x]) & (seeds == 0)] = k
    lab, _ = _nearest_label(seeds)
    return np.where(mask, lab, 0)


def segment(frame, prompt: str = "", config=None, *, workspace, truth=None,
            exclude_ids=frozenset()) -> SegmentationResult:
    """Segment the objects standing on the table and select those ``prompt`` names.

    Parameters
    ----------
    frame : perception.frame.Frame
    prompt : str, see :mod:`perception.segmentation.prompt`
    config : SegmentationConfig or GeometricConfig (None: defaults)
    workspace : (2, 3) float, world, m, where objects may be (see :mod:`perception.segmentation`)
    truth, exclude_ids : ignored (the oracle's inputs; accepted so every backend is called alike)

    Returns
    -------
    SegmentationResult with Detections of source "geometric"; ``timings_ms`` has plane, cluster,
    masks, attributes and total.
    """
    cfg = _config(config)
    ws = check_workspace(workspace)
    t0 = time.perf_counter()
    timings = {}
    z = np.asarray(frame.depth, np.float32)
    if z.ndim != 2 or frame.rgb.shape[:2] != z.shape:
        raise ValueError(f"frame: depth {z.shape} and rgb {frame.rgb.shape} do not match")
    H, W = z.shape
    K = np.asarray(frame.K, float)
    T = np.asarray(frame.T_world_camera, float)
    t = T[:3, 3]
    # world point of pixel (v, u) at z-depth z: z * ray[i] + t[i], per world axis i
    u = ((np.arange(W) + 0.5 - K[0, 2]) / K[0, 0])[None, :]
    v = ((np.arange(H) + 0.5 - K[1, 2]) / K[1, 1])[:, None]
    u, v = u.astype(np.float32), v.astype(np.float32)
    ray = [np.float32(T[i, 0]) * u + (np.float32(T[i, 1]) * v + np.float32(T[i, 2])) for i in range(3)]
    grown = ws.copy()
    grown[0, :2] -= cfg.workspace_margin
    grown[1, :2] += cfg.workspace_margin

    # 1. table plane from a random sample of the points inside the grown workspace
    rng = np.random.default_rng(cfg.seed)
    idx = rng.integers(0, H * W, 4 * cfg.plane_samples)
    zi = z.ravel()[idx]
    sample = np.stack([zi * ray[i].ravel()[idx] + t[i] for i in range(3)], 1)
    ok = zi > 0
    in_xy = ok & np.all((sample[:, :2] >= grown[0, :2]) & (sample[:, :2] <= grown[1, :2]), axis=1)
    sample = sample[in_xy] if in_xy.sum() >= 100 else sample[ok]
    if len(sample) < 100:
        timings["total"] = round((time.perf_counter() - t0) * 1e3, 2)
        return SegmentationResult([], f"geometric: no table plane, only {int((z > 0).sum())} pixels have depth",
                                  None, timings)
    try:
        plane, _ = fit_table_plane(sample, cfg)
    except ValueError as e:
        timings["total"] = round((time.perf_counter() - t0) * 1e3, 2)
        return SegmentationResult([], f"geometric: no table plane: {e}", None, timings)
    t1 = time.perf_counter()
    timings["plane"] = (t1 - t0) * 1e3

    # 2. heights of the median-filtered depth; candidates and seeds
    valid = z > 0
    zs = _masked_median(z, cfg.median_px)
    g = (plane[0] * ray[0] + plane[1] * ray[1] + plane[2] * ray[2]).astype(np.float32)
    hs = zs * g + np.float32(plane[:3] @ t + plane[3])
    Xs, Ys, Zs = (zs * ray[i] + np.float32(t[i]) for i in range(3))
    above = ((zs > 0) & (hs > cfg.min_height) & (Zs <= ws[1, 2])
             & (Xs >= grown[0, 0]) & (Xs <= grown[1, 0]) & (Ys >= grown[0, 1]) & (Ys <= grown[1, 1]))
    seeds = (above & (hs > cfg.seed_height) & (Xs >= ws[0, 0]) & (Xs <= ws[1, 0])
             & (Ys >= ws[0, 1]) & (Ys <= ws[1, 1]))

    # 3. clusters: cut depth discontinuities, connected components, give cut pixels back
    core = above & ~_depth_edges(zs, cfg.edge_jump, cfg.edge_slope_ratio)
    ncc, cc, stats, _ = cv2.connectedComponentsWithStats(core.view(np.uint8), connectivity=8)
    area_px = zs * zs / np.float32(K[0, 0] * K[1, 1])  # m^2 a pixel covers, facing the camera
    area = np.bincount(cc.ravel(), weights=area_px.ravel(), minlength=ncc)
    nseed = np.bincount(cc.ravel(), weights=seeds.ravel(), minlength=ncc)
    keep = (area >= cfg.min_area_m2) & (nseed >= cfg.min_seed_pixels)
    keep[0] = False
    if not keep.any():
        t2 = time.perf_counter()
        timings.update(cluster=(t2 - t1) * 1e3, total=(t2 - t0) * 1e3)
        _, msg = select([], prompt)
        return SegmentationResult([], f"geometric: nothing stands on the table; {msg}", plane,
                                  {k: round(v, 2) for k, v in timings.items()}, 0)
    # region of interest: the kept clusters and a margin for the boundary band
    st = stats[keep]
    pad = 4 * cfg.border_px + 8
    y0, x0 = max(int(st[:, 1].min()) - pad, 0), max(int(st[:, 0].min()) - pad, 0)
    y1 = min(int((st[:, 1] + st[:, 3]).max()) + pad, H)
    x1 = min(int((st[:, 0] + st[:, 2]).max()) + pad, W)
    roi = np.s_[y0:y1, x0:x1]
    relabel = np.zeros(ncc, np.int32)
    relabel[keep] = np.arange(1, keep.sum() + 1)
    labels = relabel[cc[roi]]
    near, dist = _nearest_label(labels)
    labels = np.where(above[roi] & (labels == 0) & (dist <= 2.5), near, labels)
    labels = _merge_floating(labels, hs[roi], cfg.float_height)
    t2 = time.perf_counter()
    timings["cluster"] = (t2 - t1) * 1e3

    # 4. masks: split bridges and necks, then the boundary band, holes and specks (in the roi)
    valid_r, hs_r, above_r, area_r, seeds_r = valid[roi], hs[roi], above[roi], area_px[roi], seeds[roi]
    table_r = valid_r & (hs_r <= cfg.min_height)
    lab_r = cv2.cvtColor(frame.rgb[roi].astype(np.float32) / 255.0, cv2.COLOR_RGB2Lab)
    crease_r = _creases(zs[roi], cfg.crease)
    open_kernel = (cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * cfg.open_px + 1,) * 2)
                   if cfg.open_px > 0 else None)
    h, w = labels.shape
    parts = np.zeros((h, w), np.int32)
    n_parts = 0
    for k, sl in enumerate(ndimage.find_objects(labels), 1):
        if sl is None:
            continue
        b = _grow(sl, 4, (h, w))
        lab = labels[b]
        other = (lab > 0) & (lab != k)
        m = _fill_holes(lab == k, table_r[b] | other, cfg.hole_fill_px) & ~other
        for p in _split(m, open_kernel, cfg, area_r[b], lab_r[b], crease_r[b]):
            if (p & seeds_r[b]).sum() < cfg.min_seed_pixels:  # e.g. the bin, split off an object touching it
                continue
            n_parts += 1
            parts[b][p & (parts[b] == 0)] = n_parts
    final = _refine_masks(parts, frame.rgb[roi], valid_r, hs_r, above_r, cfg)
    t3 = time.perf_counter()
    timings["masks"] = (t3 - t2) * 1e3

    # 5. objects apart in 3D, attributes and detections
    masks = []
    # depth range over each pixel's 3 x 3 neighbours with a reading (_split_3d leaves out the jumps)
    jumps = (ndimage.maximum_filter(np.where(zs > 0, zs, -np.inf), 3)
             - ndimage.minimum_filter(np.where(zs > 0, zs, np.inf), 3)) if cfg.split_cell > 0 else None
    for k, sl in enumerate(ndimage.find_objects(final), 1):
        if sl is not None:
            masks += [(sl, p) for p in _split_3d(final[sl] == k, sl, (y0, x0), z, zs, jumps, hs, ray, t, area_px, cfg)]
    detections = []
    for sl, m in masks:
        ys, xs = np.nonzero(m & valid_r[sl])
        ys, xs = ys + sl[0].start + y0, xs + sl[1].start + x0
        zk = z[ys, xs]
        pts = np.stack([zk * ray[i][ys, xs] + t[i] for i in range(3)], 1)
        mask = np.zeros((H, W), bool)
        mask[y0 + sl[0].start:y0 + sl[0].stop, x0 + sl[1].start:x0 + sl[1].stop] = m
        attrs = measure(frame.rgb, mask, pts, plane, t)
        if attrs["height_m"] < 0.5 * cfg.seed_height:
            continue
        score = float((m & valid_r[sl] & above_r[sl]).sum() / m.sum())
        detections.append(Detection(label=f"{attrs['colour']} object", score=round(score, 3),
                                    box=np.array(attrs["box_px"]), mask=mask, source="geometric",
                                    attributes=attrs))
    detections.sort(key=lambda det: det.attributes["u_px"])
    found = len(detections)
    chosen, msg = select(detections, prompt)
    t4 = time.perf_counter()
    timings["attributes"] = (t4 - t3) * 1e3
    timings["total"] = (t4 - t0) * 1e3
    return SegmentationResult(chosen, f"geometric: {found} object{'s' * (found != 1)} on the table; {msg}",
                              plane, {k: round(v, 2) for k, v in timings.items()}, found)


def _split_3d(m: np.ndarray, sl, origin, z, zs, jumps, hs, ray, t, area_px, cfg: GeometricConfig) -> list[np.ndarray]:
    """Split one (crop) mask into the groups its points form in 3D: voxels of ``split_cell``,
    26-connected, over the points of the median-filtered depth less the flying pixels (off it by
    more than ``split_outlier``, or next to a depth jump of more), which would bridge two objects.
    It splits only where two or more groups each reach the table (``min_seed_pixels`` of their
    points within ``float_height`` of it) and have an object's area and seed pixels; every pixel of the mask then goes to the nearest of them in the
    image. Two objects the image joins where one stands in front of the other (same colour, no
    crease the camera sees) come apart here; one object's self-occluded parts do not (they float)."""
    if cfg.split_cell <= 0:
        return [m]
    ys, xs = np.nonzero(m)
    gy, gx = ys + sl[0].start + origin[0], xs + sl[1].start + origin[1]
    zr, zm = z[gy, gx], zs[gy, gx]
    ok = (zr > 0) & (zm > 0) & (np.abs(zr - zm) <= cfg.split_outlier) & (jumps[gy, gx] <= cfg.split_outlier)
    if ok.sum() < 2 * cfg.min_seed_pixels:
        return [m]
    pts = np.stack([zm[ok] * ray[i][gy[ok], gx[ok]] + t[i] for i in range(3)], 1)
    ijk = np.floor((pts - pts.min(0)) / cfg.split_cell).astype(np.int64)
    occupied = np.zeros(ijk.max(0) + 1, bool)
    occupied[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
    labels, n = ndimage.label(occupied, structure=np.ones((3, 3, 3)))
    if n < 2:
        return [m]
    lab = labels[ijk[:, 0], ijk[:, 1], ijk[:, 2]]
    h = hs[gy[ok], gx[ok]]
    area = np.bincount(lab, weights=area_px[gy[ok], gx[ok]], minlength=n + 1)
    seeds = np.bincount(lab, weights=h > cfg.seed_height, minlength=n + 1)
    low = np.bincount(lab, weights=h <= cfg.float_height, minlength=n + 1)  # reaching down to the table
    groups = [g for g in np.flatnonzero((area >= cfg.min_area_m2) & (seeds >= cfg.min_seed_pixels)
                                        & (low >= cfg.min_seed_pixels)) if g > 0]
    if len(groups) < 2:
        return [m]
    part = np.zeros(m.shape, np.int32)
    keep = np.isin(lab, groups)
    part[ys[ok][keep], xs[ok][keep]] = lab[keep]
    _, (iy, ix) = ndimage.distance_transform_edt(part == 0, return_indices=True)
    nearest = part[iy, ix]
    return [m & (nearest == g) for g in groups]


def _split(m: np.ndarray, open_kernel, cfg: GeometricConfig, area_px: np.ndarray, lab: np.ndarray,
           crease: np.ndarray) -> list[np.ndarray]:
    """Split one cluster's (crop) mask into objects: by colour where a crease or step separates
    colours, at thin bridges (opening) and at narrow necks."""
    out = []
    for piece in _colour_split(m, lab, crease, cfg, area_px):
        out += _split_shape(piece, open_kernel, cfg, area_px)
    return out


def _split_shape(m: np.ndarray, open_kernel, cfg: GeometricConfig, area_px: np.ndarray) -> list[np.ndarray]:
    """Split a (crop) mask at thin bridges (opening) and narrow necks."""
    pieces = [m]
    if open_kernel is not None:
        opened = cv2.morphologyEx(m.astype(np.uint8), cv2.MORPH_OPEN, open_kernel)
        n, cc = cv2.connectedComponents(opened, connectivity=8)
        if n > 2:
            area = np.bincount(cc.ravel(), weights=area_px.ravel(), minlength=n)
            big = [c for c in range(1, n) if area[c] >= cfg.min_area_m2]
            if len(big) > 1:
                seeds = np.zeros(m.shape, np.int32)
                for i, c in enumerate(big, 1):
                    seeds[cc == c] = i
                lab, _ = _nearest_label(seeds)
                lab = np.where(m, lab, 0)
                pieces = [lab == i for i in range(1, len(big) + 1)]
    out = []
    for p in pieces:
        lab = _neck_split(p, cfg.neck_ratio, min_width_px=max(3.0, cfg.open_px + 1.0))
        ids = [i for i in range(1, int(lab.max()) + 1) if (lab == i).any()]
        if len(ids) > 1:
            out += [lab == i for i in ids]
        else:
            out.append(p)
    return out


def _grow(sl: tuple[slice, slice], pad: int, shape: tuple[int, int]) -> tuple[slice, slice]:
    """A (rows, columns) slice pair grown by ``pad`` pixels, clipped to ``shape``."""
    return tuple(slice(max(s.start - pad, 0), min(s.stop + pad, n)) for s, n in zip(sl, shape))


def _refine_masks(parts: np.ndarray, rgb: np.ndarray, valid: np.ndarray, hs: np.ndarray,
                  above: np.ndarray, cfg: GeometricConfig) -> np.ndarray:
    """The boundary band by colour, then holes and specks, of every object.

    parts : (h, w) int, object labels (0 none); rgb (h, w, 3) uint8, valid (h, w) bool raw depth,
    hs (h, w) float heights above the table (m), above (h, w) bool candidates. Returns labels.
    """
    labels = parts.copy()
    occupied = labels > 0
    if cfg.border_px > 0 and occupied.any():
        r = cfg.border_px
        near, dist = _nearest_label(labels)
        band = ~occupied & (dist <= r) & ~above
        if band.any():
            win = (4 * r + 3,) * 2
            img = rgb.astype(np.float32)
            grown = cv2.dilate(occupied.view(np.uint8), np.ones((2 * r + 1,) * 2, np.uint8)).view(bool)
            bg = (valid & ~grown & (hs <= cfg.min_height)).astype(np.float32)
            fg = occupied.astype(np.float32)
            fg_cnt, bg_cnt = cv2.blur(fg, win), cv2.blur(bg, win)
            fg_sum, bg_sum = cv2.blur(img * fg[..., None], win), cv2.blur(img * bg[..., None], win)
            vb, ub = np.nonzero(band & (fg_cnt > 0))
            c = img[vb, ub]
            dfg = np.linalg.norm(c - fg_sum[vb, ub] / np.maximum(fg_cnt[vb, ub], 1e-6)[:, None], axis=1)
            dbg = np.linalg.norm(c - bg_sum[vb, ub] / np.maximum(bg_cnt[vb, ub], 1e-6)[:, None], axis=1)
            no_bg = bg_cnt[vb, ub] <= 0
            take = (no_bg & ~valid[vb, ub]) | (~no_bg & (dfg < 0.7 * dbg))
            labels[vb[take], ub[take]] = near[vb[take], ub[take]]
    table = valid & (hs <= cfg.min_height)
    for k, sl in enumerate(ndimage.find_objects(labels), 1):
        if sl is None:
            continue
        b = _grow(sl, 1, labels.shape)
        lab = labels[b]
        crop = lab == k
        others = (lab > 0) & ~crop
        crop = _fill_holes(crop, table[b] | others, cfg.hole_fill_px) & ~others
        # specks: pieces smaller than speck_px (the largest piece always stays)
        n, cc, stats, _ = cv2.connectedComponentsWithStats(crop.view(np.uint8), connectivity=8)
        if n > 2:
            small = stats[:, cv2.CC_STAT_AREA] < cfg.speck_px
            small[0] = False
            small[1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))] = False
            crop &= ~small[cc]
        lab[crop] = k
        lab[(lab == k) & ~crop] = 0
    return labels
