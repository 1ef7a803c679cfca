"""Single-view shape completion (the default generator; CPU, no weights).

From one view of one object and the table it rests on, a closed, watertight mesh of the whole
object, its unseen back and underside included, in the world frame at metric scale ("observed").

Candidates
----------
- **Primitives** (:mod:`perception.generation.primitives`): a box, an upright or lying cylinder, a
  sphere, a surface of revolution, each resting on the table and fitted to the observed points.
- **Symmetric carving**: the volume the view leaves possible, the part of space behind the
  observed surface, inside the silhouette and above the table (the free-space field of
  :class:`perception.generation.observation.FreeSpace`, positive there), intersected with its
  mirror images under the object's symmetries found from the view. A mirror plane is kept when the
  mirror images of the observed points do not land in seen free space (at most
  ``max_violation`` of them deeper than ``free_space_margin``, or out of the view): a horizontal
  plane at half the object's height (objects lying on their side: the underside is the top
  mirrored), the best vertical plane facing the camera (upright objects: the back is the front
  mirrored), searched over yaw and offset, and the vertical plane perpendicular to it; the kept
  planes must also pass together (the largest subset that does is used, with all products of its
  mirrors). The carved field is meshed by marching cubes at ``voxel_size``, the part holding most
  observed points kept. It explains objects that no primitive does (banana, drill, hammer).

Choice
------
Every candidate mesh is measured against the view: ``fit``, the fraction of observed points within
``fit_distance`` of its surface, and ``violation``, the fraction of its surface samples that lie in
seen free space deeper than ``free_space_margin`` (a surface the camera looked through).
``score = fit - violation_weight * violation``. A primitive that explains the view (``fit`` at
least ``primitive_min_fit`` and ``violation`` at most ``primitive_max_violation``) wins over the
carving, the best-scoring one among those: it is the simpler explanation and completes the hidden
side exactly, where the carving can only bound it; the carving is then not computed at all.
Otherwise the best score wins, normally the carving's. :attr:`GeneratedMesh.info` records the
winner, every candidate's measures and parameters, the symmetry planes tried and the timings;
:attr:`GeneratedMesh.alternatives` the other candidates' meshes, best score first (a registration
that fails on the winner falls back on them).

Known limits: a hollow object (bowl, mug) is carved with its seen-empty inside, and thin walls
below two voxels can break up; an object seen along its only symmetry plane (a drill from behind)
keeps the whole hidden region behind its visible side, up to ``footprint_pad``.
"""
from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field

import numpy as np
import open3d as o3d
import trimesh
from scipy import ndimage

from perception.generation.observation import UNKNOWN, FreeSpace, Observation
from perception.generation.primitives import PRIMITIVES, PrimitiveFit
from perception.transforms import invert, transform_points
from perception.types import GeneratedMesh
from perception.params import spec as _spec

CARVE = "carve"  # the candidate name of symmetric carving


@dataclass(frozen=True)
class CompletionConfig:
    """Single-view shape completion (see the module docstring)."""

    candidates: tuple[str, ...] = field(
        default=("box", "cylinder_upright", "cylinder_lying", "sphere", "revolution", CARVE),
        metadata=_spec(doc="candidate shapes: primitives (box, cylinder_upright, cylinder_lying, sphere, revolution) and carve"))
    voxel_size: float = field(default=0.004, metadata=_spec("m", 0.001, 0.02, "grid step of symmetric carving"))
    free_space_margin: float = field(default=0.005, metadata=_spec(
        "m", 0.0, 0.05, "a surface or mirrored point deeper than this in seen free space contradicts the view"))
    silhouette_tolerance_px: float = field(default=1.0, metadata=_spec(
        "px", 0.0, 10.0, "the mask is trusted to within this (segmentation erodes outlines)"))
    max_violation: float = field(default=0.03, metadata=_spec(
        "", 0.0, 1.0, "largest fraction of mirrored points in free space for the horizontal symmetry plane to be used"))
    max_violation_vertical: float = field(default=0.01, metadata=_spec(
        "", 0.0, 1.0, "the same for vertical planes (searched over yaw and offset, so more easily fooled)"))
    fit_distance: float = field(default=0.004, metadata=_spec("m", 0.0005, 0.05, "an observed point this close to a candidate's surface is explained"))
    violation_weight: float = field(default=2.0, metadata=_spec("", 0.0, 100.0, "score = fit - weight * violation"))
    primitive_min_fit: float = field(default=0.85, metadata=_spec(
        "", 0.0, 1.0, "a primitive explaining at least this fraction of the observed points ..."))
    primitive_max_violation: float = field(default=0.08, metadata=_spec(
        "", 0.0, 1.0, "... with at most this fraction of its surface in seen free space beats the carving"))
    symmetry_yaw_range: float = field(default=60.0, metadata=_spec(
        "deg", 0.0, 90.0, "vertical mirror planes are searched with normals within this of the viewing direction"))
    symmetry_yaw_step: float = field(default=15.0, metadata=_spec("deg", 1.0, 90.0, "yaw step of that search"))
    footprint_pad: float = field(default=0.006, metadata=_spec(
        "m", 0.0, 0.1, "the carved volume extends at most this beyond the observed and mirrored points"))
    hidden_reach: float = field(default=0.03, metadata=_spec(
        "m", 0.0, 1.0, "the carved volume reaches at most this far (horizontally) from the observed and mirrored points: what hides the rest of the object from the view (a neighbour, the bin's wall) leaves it unknown, not unbounded"))
    hidden_slope: float = field(default=0.4, metadata=_spec(
        "", 0.0, 10.0, "below an observed or mirrored point, the carved volume reaches at most hidden_pad plus this much horizontally per metre of drop (a downward cone; a lying cylinder's hidden widest line needs 0.37-0.48 at the camera's 39-65 deg elevations, a box's hidden face is vertical): the view's rays graze past the far silhouette at 0.5-1.2 m per m and left the hidden far side up to a centimetre too wide; 0: off"))
    hidden_pad: float = field(default=0.004, metadata=_spec(
        "m", 0.0, 0.1, "that cone's radius at the point itself (grid cells within it of the point's cell)"))
    smoothing_iterations: int = field(default=3, metadata=_spec("", 0, 100, "Taubin smoothing passes on the carved mesh"))
    max_score_points: int = field(default=1000, metadata=_spec("", 50, 100000, "observed points used for scoring and the symmetry search (a seeded subset)"))
    max_fit_points: int = field(default=400, metadata=_spec("", 20, 100000, "observed points a primitive is fitted to (a seeded subset)"))
    score_samples: int = field(default=2000, metadata=_spec("", 100, 100000, "surface samples per candidate for the free-space test"))
    outlier_depth: float = field(default=0.01, metadata=_spec(
        "m", 0.001, 0.2, "a depth reading this far off its neighbourhood's median is a flying pixel or background"))
    table_clearance: float = field(default=0.005, metadata=_spec(
        "m", 0.0, 0.05, "observed points this close to the support plane are taken for the table (a mask that bleeds onto it)"))
    cluster_cell: float = field(default=0.01, metadata=_spec(
        "m", 0.001, 0.1, "observed points are grouped in voxels this size; only the largest connected group is used"))
    min_points: int = field(default=30, metadata=_spec("", 4, 100000, "fewer observed points is an error"))
    seed: int = field(default=0, metadata=_spec("", 0, None, "seeds point subsets and surface sampling"))

    def __post_init__(self) -> None:
        unknown = [c for c in self.candidates if c != CARVE and c not in PRIMITIVES]
        if unknown or not self.candidates:
            raise ValueError(f"completion candidates {list(self.candidates)}: unknown {unknown}; "
                             f"choose from {sorted(PRIMITIVES) + [CARVE]}")


@dataclass
class _View:
    """The observation in the support frame: points (N, 3), a fitting subset, and the free-space
    field of support-frame points."""

    T_world_support: np.ndarray
    points: np.ndarray
    subset: np.ndarray
    fit_subset: np.ndarray
    free_space: FreeSpace
    T_camera_support: np.ndarray

    def field(self, p: np.ndarray, M: np.ndarray | None = None) -> np.ndarray:
        """Free-space field of support-frame points ``p`` (optionally mirrored by ``M`` first)."""
        T = self.T_camera_support if M is None else self.T_camera_support @ M
        return self.free_space.camera(transform_points(T, p))


def generate_completion(obs: Observation, config: CompletionConfig | None = None) -> GeneratedMesh:
    """Complete the observed object into a closed mesh (world frame, metres).

    Parameters
    ----------
    obs : Observation of one object
    config : CompletionConfig (defaults if None)

    Returns
    -------
    GeneratedMesh, frame "observed", method ``"completion/<winner>"``; info holds ``winner``,
    ``candidates`` ({name: {fit, violation, score, params}}), ``symmetry`` and ``timings_ms``.

    Raises
    ------
    ValueError for fewer than ``config.min_points`` observed points or malformed input.
    """
    cfg = config or CompletionConfig()
    obs.check(cfg.min_points)
    t0 = time.perf_counter()
    view = _make_view(obs, cfg)
    timings = {"prepare": 1000 * (time.perf_counter() - t0)}
    rng = np.random.default_rng(cfg.seed)
    meshes: dict[str, trimesh.Trimesh] = {}
    report: dict[str, dict] = {}
    symmetry: dict = {}
    fits: dict[str, PrimitiveFit] = {}
    # primitives first: once one explains the view the carving cannot win, and is not computed
    for name in sorted(cfg.candidates, key=lambda c: c == CARVE):
        t = time.perf_counter()
        if name == CARVE:
            if any(_explains(m, cfg) for m in report.values()):
                report[name] = {"skipped": "a primitive explains the view"}
                continue
            mesh, symmetry = carve(view, cfg)
            params = {}
        else:
            extra = {"axis": fits["cylinder_upright"]} if name == "revolution" and "cylinder_upright" in fits else {}
            fits[name] = PRIMITIVES[name](view.fit_subset, free_space=view.field, **extra)
            mesh, params = fits[name].mesh, fits[name].params
        if mesh is None:
            report[name] = {"failed": "no closed surface"}
            continue
        measures = _measure(mesh, view, cfg, rng)
        measures["params"] = params
        meshes[name], report[name] = mesh, measures
        timings[name] = 1000 * (time.perf_counter() - t)
    if not meshes:
        raise RuntimeError(f"completion: no candidate of {list(cfg.candidates)} produced a closed mesh")
    winner = _choose(report, cfg)
    mesh = meshes[winner].copy()
    mesh.apply_transform(view.T_world_support)
    runners_up = sorted((k for k in meshes if k != winner), key=lambda k: -report[k]["score"])
    timings["total"] = 1000 * (time.perf_counter() - t0)
    info = {"winner": winner, "candidates": report, "symmetry": symmetry, "timings_ms": timings,
            "n_points": int(len(view.points)), "volume_m3": float(mesh.volume)}
    alternatives = [GeneratedMesh(meshes[k].copy().apply_transform(view.T_world_support), "observed",
                                  f"completion/{k}") for k in runners_up]
    return GeneratedMesh(mesh=mesh, frame="observed", method=f"completion/{winner}", info=info,
                         alternatives=alternatives)


def _make_view(obs: Observation, cfg: CompletionConfig) -> _View:
    """The observation in the support frame, its points cleaned: those below the table (noise),
    off the median surface (flying pixels) and on the table (a mask that bleeds onto it) go,
    each step only while enough points remain."""
    T = obs.support_frame()
    fs = FreeSpace(obs, silhouette_tolerance_px=cfg.silhouette_tolerance_px, outlier=cfg.outlier_depth,
                   table_clearance=cfg.table_clearance)
    world = np.asarray(obs.points, float)
    pts = transform_points(invert(T), world)
    keep = pts[:, 2] > -cfg.free_space_margin
    if keep.sum() < cfg.min_points:
        raise ValueError(f"{int(keep.sum())} observed points above the support plane: mesh generation needs at least "
                         f"{cfg.min_points}")
    for extra in (fs.on_surface(world), pts[:, 2] > cfg.table_clearance):
        if (keep & extra).sum() >= cfg.min_points:
            keep &= extra
    pts = pts[keep]
    cluster = _largest_cluster(pts, cfg.cluster_cell)
    if cluster.sum() >= cfg.min_points:
        pts = pts[cluster]
    order = np.random.default_rng(cfg.seed).permutation(len(pts))
    return _View(T, pts, pts[order[:cfg.max_score_points]], pts[order[:cfg.max_fit_points]], fs, fs.T_camera_world @ T)


def _largest_cluster(points: np.ndarray, cell: float) -> np.ndarray:
    """(N,) bool: the points in the largest 26-connected group of occupied ``cell``-sized voxels
    (stray points away from the object go)."""
    ijk = np.floor((points - points.min(axis=0)) / cell).astype(int)
    occupied = np.zeros(ijk.max(axis=0) + 1, bool)
    occupied[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
    labels, count = ndimage.label(occupied, structure=np.ones((3, 3, 3)))
    if count <= 1:
        return np.ones(len(points), bool)
    lab = labels[ijk[:, 0], ijk[:, 1], ijk[:, 2]]
    return lab == np.argmax(np.bincount(lab))


def surface_distance(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """(N,) exact distance (m) of (N, 3) points to the triangles of ``mesh`` (same frame)."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    return scene.compute_distance(o3d.core.Tensor(np.asarray(points, np.float32))).numpy().astype(float)


def _measure(mesh: trimesh.Trimesh, view: _View, cfg: CompletionConfig, rng: np.random.Generator) -> dict:
    """fit (fraction of observed points explained), violation (fraction of the surface in seen free
    space) and the score of one candidate mesh (support frame)."""
    samples, _ = trimesh.sample.sample_surface(mesh, cfg.score_samples, seed=int(rng.integers(2**31 - 1)))
    fit = float(np.mean(surface_distance(mesh, view.subset) <= cfg.fit_distance))
    phi = view.field(samples)
    violation = float(np.mean((phi < -cfg.free_space_margin) | (phi >= UNKNOWN)))  # out of view: unsupported
    return {"fit": fit, "violation": violation, "score": fit - cfg.violation_weight * violation,
            "faces": int(len(mesh.faces))}


def _explains(measures: dict, cfg: CompletionConfig) -> bool:
    """Whether a primitive's measures say it explains the view."""
    return ("score" in measures and measures["fit"] >= cfg.primitive_min_fit
            and measures["violation"] <= cfg.primitive_max_violation)


def _choose(report: dict, cfg: CompletionConfig) -> str:
    """The best-scoring primitive that explains the view (fit and violation within bounds), else
    the best-scoring candidate (the carving unless it failed to explain the view itself)."""
    scores = {k: v["score"] for k, v in report.items() if "score" in v}
    explained = {k: s for k, s in scores.items() if k != CARVE and _explains(report[k], cfg)}
    pool = explained or scores
    return max(pool, key=pool.get)


# --------------------------------------------------------------------------- symmetric carving
def reflection(normal: np.ndarray, offset: float) -> np.ndarray:
    """(4, 4) mirror about the plane ``normal . p = offset`` (``normal`` unit)."""
    n = np.asarray(normal, float)
    M = np.eye(4)
    M[:3, :3] -= 2.0 * np.outer(n, n)
    M[:3, 3] = 2.0 * offset * n
    return M


def _violation(view: _View, M: np.ndarray, points: np.ndarray, margin: float) -> float:
    """Fraction of the mirrored points that land in seen free space, or out of the view (where
    nothing supports them)."""
    phi = view.field(points, M)
    return float(np.mean((phi < -margin) | (phi >= UNKNOWN)))


def find_symmetries(view: _View, cfg: CompletionConfig) -> tuple[list[np.ndarray], dict]:
    """Mirror planes (support frame) consistent with the view and the group they generate.

    Tried: the horizontal plane at half the object's height; the best vertical plane with its
    normal within ``symmetry_yaw_range`` of the viewing direction; then the vertical plane
    perpendicular to that one. Each is kept when at most ``max_violation`` of the mirrored
    observed points land in seen free space. Returns the group's elements other than the identity
    (products of the kept mirrors, all planes being mutually perpendicular) and a report."""
    pts = view.fit_subset
    margin = cfg.free_space_margin
    height = float(np.percentile(view.points[:, 2], 99.5))
    kept, info = [], {}
    Mh = reflection([0.0, 0.0, 1.0], height / 2)
    vh = _violation(view, Mh, pts, margin)
    info["horizontal"] = {"height": height, "violation": vh, "used": vh <= cfg.max_violation}
    if vh <= cfg.max_violation:
        kept.append(Mh)
    best = None
    yaws = np.deg2rad(np.arange(-cfg.symmetry_yaw_range, cfg.symmetry_yaw_range + 1e-9, cfg.symmetry_yaw_step))
    for yaw in yaws:
        d, v = _best_offset(view, pts, _horizontal(yaw), margin)
        if best is None or v < best[2]:
            best = (yaw, d, v)
    step = np.deg2rad(cfg.symmetry_yaw_step)
    for yaw in best[0] + step * np.array([-0.5, -0.25, 0.25, 0.5]):  # between the coarse yaws
        d, v = _best_offset(view, pts, _horizontal(yaw), margin)
        if v < best[2]:
            best = (yaw, d, v)
    yaw, d, v = best
    info["vertical"] = {"yaw_deg": float(np.rad2deg(yaw)), "offset": d, "violation": v,
                        "used": v <= cfg.max_violation_vertical}
    if v <= cfg.max_violation_vertical:
        kept.append(reflection(_horizontal(yaw), d))
        yaw2 = yaw + np.pi / 2
        d2, v2 = _best_offset(view, pts, _horizontal(yaw2), margin)
        info["vertical_2"] = {"yaw_deg": float(np.rad2deg(yaw2)), "offset": d2, "violation": v2,
                              "used": v2 <= cfg.max_violation_vertical}
        if v2 <= cfg.max_violation_vertical:
            kept.append(reflection(_horizontal(yaw2), d2))
    # the planes pass one by one; together they may still carve the observed surface away
    for size in range(len(kept), 0, -1):
        for subset in itertools.combinations(range(len(kept)), size):
            group = _group([kept[i] for i in subset])
            phi = np.min([view.field(pts, G) for G in group], axis=0)
            carved = float(np.mean((phi < -margin) | (phi >= UNKNOWN)))
            if carved <= cfg.max_violation:
                info["group"] = {"planes": len(subset), "elements": len(group) + 1, "carved": carved}
                return group, info
    info["group"] = {"planes": 0, "elements": 1, "carved": 0.0}
    return [], info


def _group(mirrors: list[np.ndarray]) -> list[np.ndarray]:
    """The elements other than the identity of the group generated by mutually perpendicular
    mirrors (all products of distinct mirrors)."""
    group = [np.eye(4)]
    for M in mirrors:
        group += [M @ G for G in group]
    return group[1:]


def _horizontal(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw), np.sin(yaw), 0.0])


def _best_offset(view: _View, pts: np.ndarray, n: np.ndarray, margin: float, coarse: int = 12,
                 fine: int = 7, flat: float = 0.005) -> tuple[float, float]:
    """The offset of the vertical plane with normal ``n`` whose mirror puts the fewest observed
    points in free space; returns (offset, violation). A coarse search over the points' extent,
    then a fine one around its best. Where the violation stays within ``flat`` of its minimum over
    a range of offsets (a round object, or one whose far side is hidden) the middle of that range."""
    s = pts @ n
    lo, hi = float(s.min()), float(s.max())
    ds = np.linspace(lo, hi, coarse)
    v = np.array([_violation(view, reflection(n, d), pts, margin) for d in ds])
    k = int(np.argmin(v))
    step = (hi - lo) / (coarse - 1)
    extra = np.linspace(ds[k] - step, ds[k] + step, fine)
    ds = np.r_[ds, extra]
    v = np.r_[v, [_violation(view, reflection(n, d), pts, margin) for d in extra]]
    order = np.argsort(ds)
    ds, v = ds[order], v[order]
    j = int(np.argmin(v))
    low = v <= v[j] + flat
    a = b = j
    while a > 0 and low[a - 1]:
        a -= 1
    while b < len(ds) - 1 and low[b + 1]:
        b += 1
    return float((ds[a] + ds[b]) / 2), float(v[j])


def _footprint(points: np.ndarray, lo: np.ndarray, n: np.ndarray, vox: float, reach: float) -> np.ndarray:
    """(n[0], n[1]) bool: grid columns within ``reach`` (m, horizontally) of a column holding one
    of ``points`` (support frame)."""
    ij = np.clip(np.floor((points[:, :2] - lo[:2]) / vox + 0.5).astype(int), 0, n[:2] - 1)
    cols = np.zeros((n[0], n[1]), bool)
    cols[ij[:, 0], ij[:, 1]] = True
    return ndimage.distance_transform_edt(~cols) <= reach / vox


def _below_cones(points: np.ndarray, lo: np.ndarray, n: np.ndarray, vox: float, slope: float,
                 pad: float) -> np.ndarray:
    """(n[0], n[1], n[2]) bool: grid cells within ``pad + slope * drop`` (m, horizontally) of one of
    ``points`` (support frame) at least as high, ``drop`` being how far the cell lies below it;
    cells above the highest point are all allowed (nothing seen bounds them from above).

    The distance in layer k is min over the layers j >= k of (distance to layer j's points - slope
    * (z_j - z_k)): from the top down, the layer's own distance transform against the layer above's
    less ``slope * vox``."""
    ijk = np.clip(np.floor((points - lo) / vox + 0.5).astype(int), 0, n - 1)
    out = np.ones(tuple(int(v) for v in n), bool)
    D = np.full((n[0], n[1]), np.inf)
    for k in range(int(ijk[:, 2].max()), -1, -1):
        D -= slope * vox
        at = ijk[ijk[:, 2] == k]
        if len(at):
            cols = np.zeros((n[0], n[1]), bool)
            cols[at[:, 0], at[:, 1]] = True
            D = np.minimum(D, vox * ndimage.distance_transform_edt(~cols))
        out[:, :, k] = D <= pad
    return out


def carve(view: _View, cfg: CompletionConfig) -> tuple[trimesh.Trimesh | None, dict]:
    """Symmetric carving (see the module docstring): (closed mesh in the support frame or None,
    the symmetry planes found)."""
    try:
        from skimage.measure import marching_cubes
    except ImportError:
        raise ImportError("symmetric carving needs scikit-image: pip install scikit-image") from None

    mirrors, info = find_symmetries(view, cfg)
    vox = cfg.voxel_size
    extent = np.vstack([view.points] + [transform_points(M, view.subset) for M in mirrors])
    pad = cfg.footprint_pad + vox
    lo = extent.min(axis=0) - pad
    hi = extent.max(axis=0) + pad
    lo[2] = -2 * vox
    n = np.ceil((hi - lo) / vox).astype(int) + 1
    axes = [lo[i] + vox * np.arange(n[i]) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    F = np.minimum(view.field(grid), grid[:, 2])
    live = np.flatnonzero(F > -vox)  # elsewhere the mirrors can only lower an already negative value
    for M in mirrors:
        F[live] = np.minimum(F[live], view.field(grid[live], M))
    F = np.maximum(F, -vox).reshape(n).astype(np.float32)
    F[[0, -1]] = F[:, [0, -1]] = F[:, :, [0, -1]] = -vox
    F[~_footprint(extent, lo, n, vox, cfg.hidden_reach)] = -vox
    if cfg.hidden_slope > 0:
        F[~_below_cones(extent, lo, n, vox, cfg.hidden_slope, cfg.hidden_pad)] = -vox
    inside = F > 0
    labels, count = ndimage.label(inside, structure=np.ones((3, 3, 3)))
    if count == 0:
        return None, info
    if count > 1:  # keep the part holding the most observed points
        ijk = np.clip(np.round((view.subset - lo) / vox).astype(int), 0, n - 1)
        hits = np.bincount(labels[ijk[:, 0], ijk[:, 1], ijk[:, 2]], minlength=count + 1)[1:]
        keep = 1 + int(np.argmax(hits))
        F[(labels != keep) & inside] = -vox
    verts, faces, _, _ = marching_cubes(F, 0.0, spacing=(vox, vox, vox))
    mesh = trimesh.Trimesh(verts + lo, faces, process=True)
    if cfg.smoothing_iterations > 0:
        trimesh.smoothing.filter_taubin(mesh, iterations=cfg.smoothing_iterations)
    if mesh.volume < 0:
        mesh.invert()
    if not mesh.is_watertight:
        return None, info
    info["grid"] = [int(v) for v in n]
    return mesh, info
