"""Registration: place a generated mesh on the observed points of its object, at metric scale.

Every backend in :data:`REGISTRATION` (its config dataclass in :data:`REGISTRATION_CONFIGS`)::

    register(generated, points, config, *, seed=0, normals=None, T_world_camera=None) -> RegisteredMesh

- ``"fpfh_ransac_icp"`` (default, the paper's): a mesh in the generator's *canonical* frame
  (centred, unit size, any orientation, like Hunyuan3D's) gets an initial scale, alignment
  hypotheses from FPFH features + mutual matching + RANSAC with scale (and from matching views,
  below), and a symmetric ICP with scale; a mesh already in the *observed* frame (world, metres,
  what the embedded generators return) gets a rigid ICP refinement only.
- ``"icp"`` (baseline): the same ICP from the centroids aligned, the same initial scale and the
  identity rotation; the same refinement for an observed-frame mesh.

Usage::

    reg = REGISTRATION["fpfh_ransac_icp"](generated, points, FpfhRansacIcpConfig(),
                                          T_world_camera=frame.T_world_camera)
    if reg.success:
        twin_mesh = reg.mesh            # world frame = T_world_mesh @ (scale * generated.mesh)

Frames. Internally a similarity ``m = a R p + t`` takes world points ``p`` (the observed, partial
cloud is the source) into the "metric mesh frame", the generator's mesh times the initial scale
``s0`` (the full surface is the target, so every observed point has a counterpart whatever the
view hides). The result inverts it: ``scale = s0 / a``, ``T_world_mesh = [R^T | -R^T t / a]``.

Initial scale. A partial view's bounding-box diagonal underestimates the whole mesh's (the paper's
ratio of diagonals is kept as ``scale_method="bbox_diagonal"``: 12 % low, median, on the YCB dev
set). Instead the mesh is looked at from ``scale_views`` directions; the visible samples of each
(facing it by more than ``visible_min_cos``, as a depth camera sees them, and not occluded, by ray
casting) give a shape signature (square roots of the principal variances, normalised) and a size
(RMS radius). The ``scale_best_views`` views whose signature is closest to the observed cloud's
(averaged on ``scale_voxel``, so area-uniform) are the plausible ones, and the median of their size
ratios is ``s0`` (2.3 % off, median); ICP then fits the scale itself.

Hypotheses. FPFH on these smooth, simple shapes matches poorly (measured: 2-10 % of mutual matches
are right, against the true pose), so RANSAC alone often finds no right pose. Each of the
``view_hypotheses`` best-matching views gives two more hypotheses: the direction to the camera
turned onto the view's direction, the roll about it aligning the principal axes across the line of
sight (both ways), centroids and sizes matched. All hypotheses, made distinct, are ranked by a
cheap fitness; the best ``probed_hypotheses`` get ``probe_iterations`` of ICP at once on a sparse
level (grid lookups), and the ``icp_starts`` best by agreement (the harmonic mean of the fraction of
points near the mesh and of the camera-visible mesh near points) finish the coarse stage; the best
of those is polished on the fine level. RANSAC draws a fixed, seeded sequence (NumPy), so a seed
gives one result whatever Open3D's thread count.

ICP. One Gauss-Newton step per iteration, for many hypotheses at once, minimising two terms:
observed points to their nearest mesh samples and camera-visible mesh samples (facing the camera
by more than ``visible_min_cos``, not self-occluded) to their nearest observed points. A pair is
point-to-plane — the surfaces slide along each other, which converges fast — unless the two lie
further apart across the normal than ``rim_tolerance``: then one overhangs the other's edge and
the pair pulls point-to-point back to within that tolerance. These rim pulls fix the scale, which
point-to-plane terms and a points-to-mesh term alone leave free (a partial view fits inside a
larger mesh; scaling a box about a seen corner keeps each face on its plane); the tolerance leaves
alone the rim a depth camera loses at depth edges.

Fit quality is measured on the final placement: the distance of (up to ``quality_points`` of) the
observed points to the placed mesh's triangles; ``fitness`` is the fraction within
``inlier_distance`` and ``rmse`` the RMS of those inliers. A fit below ``min_fitness`` or above
``max_rmse`` (or an observed-frame mesh moved more than ``max_refine_motion``) is returned with
``success=False`` and the reason, never silently used.

Limits. Only the object's own points are given, so where another object hides part of it the
mesh-to-points term cannot tell that edge from the object's silhouette and pulls a canonical mesh
towards the visible part (in 4-object clutter, 2 of 31 objects came out 6-7 mm off in Chamfer,
shrunk or grown, with a good fitness). Observed-frame meshes are refined rigidly and do not shrink.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import open3d as o3d
import trimesh
from scipy import ndimage
from scipy.spatial import cKDTree

from perception.params import spec as _spec
from perception.types import GeneratedMesh, RegisteredMesh


# --------------------------------------------------------------------------- config
@dataclass(frozen=True)
class IcpConfig:
    """ICP-only registration (the baseline; also the refinement of "observed" meshes)."""

    scale_method: Literal["visible_views", "bbox_diagonal"] = field(default="visible_views", metadata=_spec(
        doc="initial scale of a canonical mesh: size of its visible side seen from the best-matching views, "
            "or the paper's ratio of bounding-box diagonals"))
    scale_views: int = field(default=64, metadata=_spec("", 4, 2000, "viewing directions tried for the visible-side scale"))
    scale_best_views: int = field(default=5, metadata=_spec("", 1, 2000, "closest-shape views whose median size ratio is the initial scale"))
    scale_voxel: float = field(default=0.006, metadata=_spec("m", 0.0005, 0.05, "observed points are averaged on this voxel (area-uniform) for the visible-side scale and view matching"))
    scale_range: float = field(default=1.5, metadata=_spec("", 1.0, 10.0, "the fitted scale stays within [1/r, r] times the initial scale"))
    view_samples: int = field(default=800, metadata=_spec("", 100, 100_000, "mesh samples whose visibility is computed per view"))
    mesh_samples: int = field(default=12000, metadata=_spec("", 500, 1_000_000, "area-uniform surface samples of the mesh"))
    coarse_points: int = field(default=500, metadata=_spec("", 50, 100_000,
        "the coarse level (features, RANSAC, first ICP stage) uses the voxel that leaves about this many points on the mesh"))
    min_coarse_voxel: float = field(default=0.003, metadata=_spec("m", 0.0005, 0.1, "smallest coarse voxel"))
    fine_points: int = field(default=1500, metadata=_spec("", 50, 1_000_000, "the fine level (last ICP stage, fit quality) uses the voxel that leaves about this many points on the mesh"))
    min_fine_voxel: float = field(default=0.002, metadata=_spec("m", 0.0005, 0.05, "smallest fine voxel"))
    icp_distance: float = field(default=0.02, metadata=_spec("m", 0.0005, 0.5, "largest correspondence distance, first ICP iteration"))
    icp_fine_distance: float = field(default=0.005, metadata=_spec("m", 0.0005, 0.5, "correspondence distance of the fine stage"))
    icp_coarse_iterations: int = field(default=10, metadata=_spec("", 0, 1000, "coarse-level iterations, distance shrinking to icp_fine_distance"))
    icp_iterations: int = field(default=6, metadata=_spec("", 0, 1000, "fine-level iterations"))
    icp_tolerance: float = field(default=2e-5, metadata=_spec("m", 0.0, 0.01, "a stage stops when no point moves more than this"))
    backward_weight: float = field(default=0.3, metadata=_spec("", 0.0, 1.0, "ICP weight of the mesh-to-points term (visible mesh samples to their nearest observed points) against the points-to-mesh term"))
    visible_min_cos: float = field(default=0.3, metadata=_spec("", 0.0, 1.0, "mesh samples seen more obliquely than this cosine (normal to line of sight) are left out of the mesh-to-points term: depth cameras lose them"))
    rim_tolerance: float = field(default=0.003, metadata=_spec("m", 0.0, 0.05, "a visible mesh sample this far (or half the level's spacing) across the normal from its nearest observed point starts to be pulled: the rim a depth camera loses"))
    occlusion_every: int = field(default=3, metadata=_spec("", 1, 1000, "ICP casts rays for the mesh's self-occlusion every this many iterations"))
    refine_distance: float = field(default=0.03, metadata=_spec("m", 0.001, 0.5, "first correspondence distance refining an observed-frame mesh"))
    max_refine_motion: float = field(default=0.03, metadata=_spec("m", 0.0, 1.0, "an observed-frame mesh whose surface the refinement moves further (RMS distance of the moved surface to the unmoved one) is reported failed"))
    inlier_distance: float = field(default=0.005, metadata=_spec("m", 0.0005, 0.1, "an observed point within this of the mesh surface is an inlier"))
    min_fitness: float = field(default=0.8, metadata=_spec("", 0.0, 1.0, "fail below this fraction of inliers"))
    max_rmse: float = field(default=0.003, metadata=_spec("m", 0.0, 0.1, "fail above this RMS inlier distance"))
    quality_points: int = field(default=2000, metadata=_spec("", 10, 1_000_000, "fitness and rmse are measured on at most this many of the observed points (evenly strided)"))
    min_points: int = field(default=30, metadata=_spec("", 3, 100_000, "fewer observed points is an error"))


@dataclass(frozen=True)
class FpfhRansacIcpConfig(IcpConfig):
    """FPFH features, mutual matching, RANSAC with scale, then ICP (the paper's registration)."""

    normal_radius: float = field(default=2.5, metadata=_spec("voxels", 1.0, 20.0, "neighbourhood radius of normal estimation"))
    normal_max_nn: int = field(default=30, metadata=_spec("", 3, 1000, "at most this many neighbours for a normal"))
    fpfh_radius: float = field(default=5.0, metadata=_spec("voxels", 1.0, 50.0, "neighbourhood radius of the FPFH descriptor"))
    fpfh_max_nn: int = field(default=30, metadata=_spec("", 5, 1000, "at most this many neighbours for a descriptor"))
    match_k: int = field(default=3, metadata=_spec("", 1, 50, "a pair matches when each is among the other's match_k nearest features (1: strict mutual nearest neighbours)"))
    ransac_max_iterations: int = field(default=10000, metadata=_spec("", 1, 10_000_000, "3-correspondence samples drawn at most (fixed order: deterministic)"))
    ransac_confidence: float = field(default=0.999, metadata=_spec("", 0.0, 1.0, "stop once an all-inlier sample was drawn with this probability"))
    ransac_distance: float = field(default=1.5, metadata=_spec("voxels", 0.1, 20.0, "a correspondence within this after the transform is an inlier"))
    ransac_edge_similarity: float = field(default=0.9, metadata=_spec("", 0.0, 1.0, "a sample's three edge-length ratios agree to this factor (scale-invariant)"))
    ransac_candidates: int = field(default=20, metadata=_spec("", 1, 10_000, "RANSAC's best hypotheses by correspondence inliers, each refit on its inliers, that join the search"))
    view_hypotheses: int = field(default=16, metadata=_spec("", 0, 1000, "views of the mesh with the most similar visible side each give 2 alignment hypotheses beside RANSAC's (0: RANSAC only, as in the paper)"))
    probed_hypotheses: int = field(default=24, metadata=_spec("", 1, 10_000, "hypotheses best by points-to-mesh fitness that get probe_iterations of ICP"))
    probe_points: int = field(default=250, metadata=_spec("", 20, 100_000, "probing works on the voxel that leaves about this many points on the mesh"))
    probe_iterations: int = field(default=6, metadata=_spec("", 0, 100, "ICP iterations of each probed hypothesis before they are ranked by agreement"))
    icp_starts: int = field(default=2, metadata=_spec("", 1, 100, "best probed hypotheses that finish the coarse ICP stage; the best result wins"))


# --------------------------------------------------------------------------- registry
def register_fpfh_ransac_icp(generated: GeneratedMesh, points: np.ndarray, config: FpfhRansacIcpConfig | None = None,
                             *, seed: int = 0, normals: np.ndarray | None = None,
                             T_world_camera: np.ndarray | None = None) -> RegisteredMesh:
    """Register ``generated`` onto ``points``: FPFH + RANSAC + ICP (canonical) or ICP (observed).

    Parameters
    ----------
    generated : GeneratedMesh, "canonical" (any scale and orientation) or "observed" (world, metres)
    points : (N, 3) float, world frame, metres, the observed points of this object only
    config : FpfhRansacIcpConfig (defaults when None)
    seed : int, seeds mesh sampling and RANSAC
    normals : (N, 3) float, optional outward normals of ``points`` (estimated when None)
    T_world_camera : (4, 4) float, optional camera-to-world of the view that saw ``points``

    Returns
    -------
    RegisteredMesh, world frame; ``success`` False with a ``reason`` when the fit misses the thresholds
    """
    return _register(generated, points, config or FpfhRansacIcpConfig(), seed, normals, T_world_camera, True)


def register_icp(generated: GeneratedMesh, points: np.ndarray, config: IcpConfig | None = None, *, seed: int = 0,
                 normals: np.ndarray | None = None, T_world_camera: np.ndarray | None = None) -> RegisteredMesh:
    """Register by ICP only (baseline): centroids aligned, the initial scale, identity rotation.
    Parameters and result as :func:`register_fpfh_ransac_icp`."""
    return _register(generated, points, config or IcpConfig(), seed, normals, T_world_camera, False)


REGISTRATION = {"fpfh_ransac_icp": register_fpfh_ransac_icp, "icp": register_icp}
REGISTRATION_CONFIGS = {"fpfh_ransac_icp": FpfhRansacIcpConfig, "icp": IcpConfig}


# --------------------------------------------------------------------------- the mesh side
class _MeshModel:
    """A mesh prepared for registration: area-uniform surface samples with outward normals and a
    ray-casting scene for visibility and distances, all in the mesh's own frame."""

    def __init__(self, mesh: trimesh.Trimesh, n_samples: int, rng: np.random.Generator):
        self.mesh = mesh
        v = np.asarray(mesh.vertices, float)
        f = np.asarray(mesh.faces)
        tri = v[f]
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        dbl_area = np.linalg.norm(cross, axis=1)
        self.area = float(dbl_area.sum() / 2)
        # area-uniform samples (what trimesh.sample does, without its cache hashing)
        face = np.searchsorted(np.cumsum(dbl_area), rng.random(n_samples) * dbl_area.sum())
        face = np.minimum(face, len(f) - 1)
        r1, r2 = rng.random((2, n_samples))
        flip = r1 + r2 > 1
        r1, r2 = np.where(flip, 1 - r1, r1), np.where(flip, 1 - r2, r2)
        t = tri[face]
        self.pts = t[:, 0] + r1[:, None] * (t[:, 1] - t[:, 0]) + r2[:, None] * (t[:, 2] - t[:, 0])
        self.nrm = cross[face] / np.maximum(dbl_area[face], 1e-30)[:, None]
        if np.einsum("ij,ij->", self.nrm, self.pts - self.pts.mean(0)) < 0:  # inside-out winding
            self.nrm = -self.nrm
        self.extents = v.max(0) - v.min(0)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32)))
        self.eps = 1e-4 * float(np.linalg.norm(self.extents))

    def visible_from_many(self, pts: np.ndarray, nrm: np.ndarray, eyes: np.ndarray, min_cos: float = 0.0,
                          occluded: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Whether mesh-frame samples ``pts`` face each of H eyes (H, 3) (the cosine between normal
        and line of sight above ``min_cos``) and are not occluded: (H, M) bool, in one ray cast,
        and the (H, M) occlusion found. A given ``occluded`` is reused instead of casting rays."""
        v = eyes[:, None] - pts[None]
        dist = np.linalg.norm(v, axis=2)
        facing = np.einsum("mi,hmi->hm", nrm, v) > min_cos * dist
        if occluded is None:
            h, m = np.nonzero(facing)
            vv = v[h, m]
            start = pts[m] + self.eps * vv / np.maximum(dist[h, m], 1e-12)[:, None]
            rays = np.concatenate([start, vv], axis=1).astype(np.float32)  # t = 1 at the eye
            occluded = np.zeros(facing.shape, bool)
            occluded[h, m] = self.scene.test_occlusions(o3d.core.Tensor(rays), tfar=1.0).numpy()
        return facing & ~occluded, occluded

    def views(self, n_views: int, n_samples: int, min_cos: float) -> "_Views":
        """The visible side of the mesh from ``n_views`` orthographic directions: samples facing a
        view by a cosine above ``min_cos`` and not occluded."""
        dirs = _sphere_directions(n_views)
        p, n = self.pts[:n_samples], self.nrm[:n_samples]
        facing = dirs @ n.T > min_cos
        vi, si = np.nonzero(facing)
        rays = np.concatenate([p[si] + self.eps * dirs[vi], dirs[vi]], axis=1).astype(np.float32)
        hit = self.scene.test_occlusions(o3d.core.Tensor(rays)).numpy()
        vis = np.zeros_like(facing)
        vis[vi[~hit], si[~hit]] = True
        return _Views(dirs, p, vis)

    def distance(self, pts: np.ndarray) -> np.ndarray:
        """(M,) distance of mesh-frame points to the triangles (mesh units)."""
        return self.scene.compute_distance(o3d.core.Tensor(np.asarray(pts, np.float32))).numpy().astype(float)


class _Views:
    """Visible sides of a mesh: directions (K, 3) towards the viewer, samples (M, 3), visibility
    (K, M), and the :class:`_Shape` of each view's visible samples."""

    def __init__(self, dirs: np.ndarray, pts: np.ndarray, vis: np.ndarray):
        self.dirs, self.pts, self.vis = dirs, pts, vis
        self.shape = _shape(pts, vis)
        self.valid = vis.sum(1) >= 10

    def closest(self, sig: np.ndarray, n: int) -> np.ndarray:
        """Indices of the ``n`` valid views whose signature is closest to ``sig`` (3,)."""
        d = np.linalg.norm(self.shape.sig - sig, axis=1)
        d[~self.valid] = np.inf
        best = np.argsort(d, kind="stable")[:n]
        return best[np.isfinite(d[best])]


class _Level:
    """One resolution: observed points ``obs`` (world) matched to mesh samples ``fwd_pts``, and
    mesh samples ``mpts`` (checked for visibility) matched to observed points ``back`` — all mesh
    samples in the metric mesh frame, with normals. ``spacing`` (m) is that of ``obs`` and
    ``mpts``; the targets of each term may be denser (``fwd_spacing``, ``back_spacing``), which
    keeps sampling from blurring the rims. Nearest-neighbour lookups are :class:`_GridNearest`
    within ``grid_margin`` (m) when given, else KD-trees."""

    def __init__(self, obs: np.ndarray, mpts: np.ndarray, mnrm: np.ndarray, spacing: float,
                 grid_margin: float | None = None, fwd: tuple | None = None, back: tuple | None = None):
        self.obs, self.mpts, self.mnrm, self.spacing = obs, mpts, mnrm, spacing
        self.fwd_pts, self.fwd_nrm, self.fwd_spacing = fwd if fwd is not None else (mpts, mnrm, spacing)
        self.back, self.back_spacing = back if back is not None else (obs, spacing)
        if grid_margin is None:
            self.fwd_index, self.back_index = _TreeNearest(self.fwd_pts), _TreeNearest(self.back)
        else:
            self.fwd_index = _GridNearest(self.fwd_pts, self.fwd_spacing, grid_margin)
            self.back_index = _GridNearest(self.back, self.back_spacing, grid_margin)


class _TreeNearest:
    """Exact nearest neighbours (a KD-tree)."""

    def __init__(self, pts: np.ndarray):
        self.tree = cKDTree(pts)

    def query(self, q: np.ndarray, bound: float) -> tuple[np.ndarray, np.ndarray]:
        """(N,) distance (inf beyond ``bound``) and index of the nearest point to each of ``q``."""
        d, j = self.tree.query(q, distance_upper_bound=bound)
        return d, np.minimum(j, self.tree.n - 1)


class _GridNearest:
    """Approximate nearest neighbours by lookup: a grid of ``cell`` (m) around the points, out to
    ``margin``, each cell holding the point in the nearest occupied cell (a Euclidean distance
    transform). Off by at most about a cell, and O(1) a query: cheap for many hypotheses."""

    def __init__(self, pts: np.ndarray, cell: float, margin: float):
        self.pts, self.cell = pts, cell
        self.lo = pts.min(0) - margin
        shape = np.ceil((pts.max(0) + margin - self.lo) / cell).astype(int) + 1
        key = np.floor((pts - self.lo) / cell).astype(int)
        owner = np.full(shape, -1)
        owner[tuple(key.T)] = np.arange(len(pts))
        idx = ndimage.distance_transform_edt(owner < 0, return_distances=False, return_indices=True)
        self.nearest = owner[tuple(idx)]
        self.shape = shape

    def query(self, q: np.ndarray, bound: float) -> tuple[np.ndarray, np.ndarray]:
        """(N,) distance (inf beyond ``bound`` or off the grid) and index of a near point to each of ``q``."""
        key = np.floor((q - self.lo) / self.cell).astype(int)
        inside = ((key >= 0) & (key < self.shape)).all(1)
        j = np.zeros(len(q), int)
        j[inside] = self.nearest[tuple(key[inside].T)]
        d = np.linalg.norm(q - self.pts[j], axis=1)
        d[~inside | (d > bound)] = np.inf
        return d, j


def _voxel_mean(pts: np.ndarray, voxel: float) -> np.ndarray:
    """Observed points averaged per voxel (denoised, area-uniform)."""
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    return np.asarray(pcd.voxel_down_sample(voxel).points)


def _voxel_pick(pts: np.ndarray, voxel: float) -> np.ndarray:
    """Indices of the first point in each occupied voxel (mesh samples stay on the surface)."""
    key = np.floor((pts - pts.min(0)) / voxel).astype(np.int64)
    key = (key[:, 0] * (key[:, 1].max() + 1) + key[:, 1]) * (key[:, 2].max() + 1) + key[:, 2]
    return np.sort(np.unique(key, return_index=True)[1])


def _level(points: np.ndarray, model: _MeshModel, s0: float, voxel: float, grid_margin: float | None = None,
           **back) -> _Level:
    """Observed points and s0-scaled mesh samples at ``voxel`` (m) (``back``: see :class:`_Level`)."""
    k = _voxel_pick(s0 * model.pts, voxel)
    return _Level(_voxel_mean(points, voxel), s0 * model.pts[k], model.nrm[k], voxel, grid_margin, **back)


#: samples of the surface whose distances measure a refinement's motion (every k-th of the mesh's
#: samples, measured to all of them): the RMS of 3000 distances is as good as that of 12000, and a
#: far motion's nearest-neighbour queries are slow (4 x 12000 of them took 0.1 s)
MOTION_QUERIES = 3000


def surface_motion(pts: np.ndarray, T: np.ndarray, queries: int = MOTION_QUERIES) -> float:
    """How far the rigid motion ``T`` moves a surface, given by dense samples ``pts`` (N, 3): the RMS
    distance of the moved samples to the nearest unmoved one, both ways (every ``N // queries``-th
    sample measured, against all of them). A motion along the surface's own symmetry (a sphere
    turned about its centre, a cylinder about its axis, a box slid along a face) moves it little;
    the displacement of the samples themselves would not tell a turned ball from one moved by its
    diameter."""
    pts = np.asarray(pts, float)
    R, t = T[:3, :3], T[:3, 3]
    tree = cKDTree(pts)
    q = pts[::max(1, len(pts) // max(int(queries), 1))]
    d_fwd = tree.query(q @ R.T + t)[0]  # moved samples to the unmoved surface
    d_back = tree.query((q - t) @ R)[0]  # unmoved samples to the moved surface (|p - T x| = |T^-1 p - x|)
    return float(np.sqrt((np.mean(d_fwd ** 2) + np.mean(d_back ** 2)) / 2))


# --------------------------------------------------------------------------- pipeline
def _register(generated, points, cfg, seed, normals, T_world_camera, global_: bool) -> RegisteredMesh:
    points, normals = _check_inputs(generated, points, normals, T_world_camera, cfg)
    rng = np.random.default_rng(seed)
    model = _MeshModel(generated.mesh, cfg.mesh_samples, rng)
    eye = _viewpoint(points, normals, T_world_camera)
    dense = _voxel_mean(points, cfg.min_fine_voxel)

    if generated.frame == "observed":  # metric already: a rigid correction at the fine level
        fine = _fine_level(points, dense, model, 1.0, cfg)
        sched = _schedule(cfg.refine_distance, cfg.icp_fine_distance, cfg.icp_coarse_iterations + cfg.icp_iterations)
        S = _icp(fine, model, 1.0, eye, np.eye(4)[None], sched, cfg, scaling=False)[0]
        result = _result(model, 1.0, S, points, cfg)
        motion = surface_motion(model.pts, result.T_world_mesh)
        if motion > cfg.max_refine_motion:
            result.success = False
            result.reason = "; ".join(filter(None, [result.reason, f"refinement moved the mesh {motion * 1000:.0f} mm "
                                                    f"(RMS) > {cfg.max_refine_motion * 1000:.0f} mm"]))
        return result

    views = model.views(cfg.scale_views, cfg.view_samples, cfg.visible_min_cos)
    obs_shape = _shape(_voxel_mean(points, cfg.scale_voxel))
    s0 = _initial_scale(model, views, obs_shape, points, cfg)
    voxel = max(cfg.min_coarse_voxel, np.sqrt(s0 ** 2 * model.area / cfg.coarse_points))
    coarse = _level(points, model, s0, voxel)
    fine = _fine_level(points, dense, model, s0, cfg)
    schedule = _schedule(cfg.icp_distance, cfg.icp_fine_distance, cfg.icp_coarse_iterations)
    if global_:
        hyps = _fpfh_ransac(coarse, eye, normals, points, voxel, cfg, rng)
        hyps += _view_hypotheses(views, obs_shape, eye, s0, cfg)
        if not hyps:
            return _failed(model, s0, points, cfg, "no alignment hypothesis: too few FPFH matches and no matching view")
        centre = coarse.obs.mean(0)
        hyps = np.stack(_distinct(hyps, centre, voxel, len(hyps)))
        # successive halving: the best by a cheap fitness get a few ICP iterations on a sparse
        # level, the best of those by agreement finish the coarse stage, the best of them the fine
        pv = max(voxel, np.sqrt(s0 ** 2 * model.area / cfg.probe_points))
        probe = _level(points, model, s0, pv, grid_margin=cfg.icp_distance + 2 * pv)
        fit = _forward_fitness(probe, hyps, cfg.ransac_distance * pv)
        hyps = hyps[np.argsort(-fit, kind="stable")[:cfg.probed_hypotheses]]
        k = min(cfg.probe_iterations, len(schedule))
        probed = _icp(probe, model, s0, eye, hyps, schedule[:k], cfg, scaling=True)
        score = _agreement(probe, model, s0, eye, probed, cfg.icp_fine_distance, cfg.visible_min_cos)
        starts = np.stack(_distinct(list(probed[np.argsort(-score, kind="stable")]), centre, voxel, cfg.icp_starts))
        schedule = schedule[k:]
    else:  # the baseline: centroids aligned, identity rotation
        starts = np.eye(4)[None].copy()
        starts[0, :3, 3] = fine.mpts.mean(0) - fine.obs.mean(0)
    done = _icp(coarse, model, s0, eye, starts, schedule, cfg, scaling=True)
    best = done[int(np.argmax(_agreement(coarse, model, s0, eye, done, cfg.icp_fine_distance, cfg.visible_min_cos)))]
    S = _icp(fine, model, s0, eye, best[None], [cfg.icp_fine_distance] * cfg.icp_iterations, cfg, scaling=True)[0]
    return _result(model, s0, S, points, cfg)


def _fine_level(points, dense, model, s0, cfg) -> _Level:
    """The last ICP stage: observed points and mesh samples at the fine voxel, each matched to
    the other side's densest points (all mesh samples; observed points at ``min_fine_voxel``)."""
    voxel = max(cfg.min_fine_voxel, np.sqrt(s0 ** 2 * model.area / cfg.fine_points))
    return _level(points, model, s0, voxel, fwd=(s0 * model.pts, model.nrm, s0 * np.sqrt(model.area / len(model.pts))),
                  back=(dense, cfg.min_fine_voxel))


def _distinct(hyps: list[np.ndarray], centre: np.ndarray, dist: float, n: int, angle: float = 0.2) -> list[np.ndarray]:
    """The first ``n`` similarities of ``hyps`` each differing from every earlier one kept by more
    than ``angle`` (rad) of rotation or ``dist`` (m) in where they take ``centre`` (world)."""
    if not hyps:
        return []
    A = np.stack(hyps)
    R = A[:, :3, :3] / np.cbrt(np.linalg.det(A[:, :3, :3]))[:, None, None]
    c = A[:, :3, :3] @ centre + A[:, :3, 3]
    kept: list[int] = []
    for i in range(len(A)):
        if kept:
            cos = (np.einsum("kij,ij->k", R[kept], R[i]) - 1) / 2
            if ((np.linalg.norm(c[kept] - c[i], axis=1) <= dist) & (cos >= np.cos(angle))).any():
                continue
        kept.append(i)
        if len(kept) == n:
            break
    return [hyps[i] for i in kept]


def _forward_fitness(level: "_Level", hyps: np.ndarray, dist: float, n: int = 200) -> np.ndarray:
    """(H,) fraction of (up to ``n`` of) the observed points within ``dist`` (m) of a mesh sample
    under each similarity (H, 4, 4): a cheap first ranking of many hypotheses."""
    sub = level.obs[::max(1, len(level.obs) // n)]
    moved = np.einsum("hij,mj->hmi", hyps[:, :3, :3], sub) + hyps[:, None, :3, 3]
    d, _ = level.fwd_index.query(moved.reshape(-1, 3), dist)
    return np.isfinite(d).reshape(len(hyps), -1).mean(1)


def _check_inputs(generated, points, normals, T_world_camera, cfg):
    if not isinstance(generated, GeneratedMesh):
        raise TypeError(f"generated must be a GeneratedMesh, got {type(generated).__name__}")
    if generated.frame not in ("canonical", "observed"):
        raise ValueError(f"generated.frame must be 'canonical' or 'observed', got {generated.frame!r}")
    if len(generated.mesh.faces) == 0:
        raise ValueError(f"generated mesh ({generated.method or 'unnamed'}) has no faces")
    points = np.asarray(points, float)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got shape {points.shape}")
    if not np.isfinite(points).all():
        raise ValueError("points contain NaN or infinite values")
    if len(points) < cfg.min_points:
        raise ValueError(f"{len(points)} observed points, registration needs at least min_points={cfg.min_points}")
    if normals is not None:
        normals = np.asarray(normals, float)
        if normals.shape != points.shape:
            raise ValueError(f"normals must have the shape of points {points.shape}, got {normals.shape}")
    if T_world_camera is not None and np.asarray(T_world_camera).shape != (4, 4):
        raise ValueError(f"T_world_camera must be (4, 4), got shape {np.asarray(T_world_camera).shape}")
    return points, normals


def _viewpoint(points, normals, T_world_camera) -> np.ndarray:
    """(3,) world position the points were seen from: the camera's, else 1 m out along the mean
    normal (given, or estimated and pointed away from the centroid)."""
    if T_world_camera is not None:
        return np.asarray(T_world_camera, float)[:3, 3].copy()
    c = points.mean(0)
    if normals is None:
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(20))
        normals = np.asarray(pcd.normals)
        normals = normals * np.sign(np.einsum("ij,ij->i", normals, points - c) + 1e-12)[:, None]
    n = normals.mean(0)
    return c + n / max(np.linalg.norm(n), 1e-12)


def _schedule(d0: float, d1: float, n: int) -> list[float]:
    """``n`` correspondence distances shrinking geometrically from ``d0`` to ``d1``."""
    if n <= 0:
        return []
    return list(np.geomspace(d0, d1, n)) if d0 > d1 else [d1] * n


# --------------------------------------------------------------------------- initial scale
def _initial_scale(model: _MeshModel, views: _Views, obs_shape: _Shape, points: np.ndarray, cfg) -> float:
    """Uniform scale taking the canonical mesh to metres (see the module docstring)."""
    bbox = float(np.linalg.norm(points.max(0) - points.min(0)) / np.linalg.norm(model.extents))
    if cfg.scale_method == "bbox_diagonal":
        return bbox
    best = views.closest(obs_shape.sig[0], cfg.scale_best_views)
    return float(np.median(obs_shape.size[0] / views.shape.size[best])) if len(best) else bbox


def _sphere_directions(n: int) -> np.ndarray:
    """(n, 3) unit vectors spread evenly on the sphere (Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (1 + 5 ** 0.5) * i
    r = np.sqrt(1 - z ** 2)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


@dataclass
class _Shape:
    """Moments of K point sets: centroid (K, 3), covariance (K, 3, 3), scale-free signature
    (K, 3) (square roots of the principal variances, unit norm) and size (K,) (RMS radius)."""

    mean: np.ndarray
    cov: np.ndarray
    sig: np.ndarray
    size: np.ndarray


def _shape(p: np.ndarray, mask: np.ndarray | None = None) -> _Shape:
    """:class:`_Shape` of ``p`` (M, 3) as one set, or of the K subsets of a (K, M) ``mask``."""
    w = np.ones((1, len(p))) if mask is None else mask.astype(float)
    cnt = np.maximum(w.sum(1), 1.0)
    mu = w @ p / cnt[:, None]
    second = np.einsum("km,mi,mj->kij", w, p, p) / cnt[:, None, None]
    cov = second - mu[:, :, None] * mu[:, None, :]
    ev = np.sqrt(np.clip(np.linalg.eigvalsh(cov), 0, None))[:, ::-1]
    size = np.linalg.norm(ev, axis=1)
    return _Shape(mu, cov, ev / np.maximum(size, 1e-12)[:, None], size)


# --------------------------------------------------------------------------- global alignment
def _fpfh_ransac(coarse: _Level, eye, normals, points, voxel, cfg, rng) -> list[np.ndarray]:
    """Similarities (world -> metric mesh frame) from FPFH matches and RANSAC; [] when the matches
    are too few."""
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(coarse.obs))
    if normals is not None:
        _, idx = cKDTree(points).query(coarse.obs)
        src.normals = o3d.utility.Vector3dVector(normals[idx])
    else:
        src.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=cfg.normal_radius * voxel, max_nn=cfg.normal_max_nn))
        n = np.asarray(src.normals)
        src.normals = o3d.utility.Vector3dVector(n * np.sign(np.einsum("ij,ij->i", n, eye - coarse.obs) + 1e-12)[:, None])
    tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(coarse.mpts))
    tgt.normals = o3d.utility.Vector3dVector(coarse.mnrm)
    param = o3d.geometry.KDTreeSearchParamHybrid(radius=cfg.fpfh_radius * voxel, max_nn=cfg.fpfh_max_nn)
    fs = np.asarray(o3d.pipelines.registration.compute_fpfh_feature(src, param).data).T
    ft = np.asarray(o3d.pipelines.registration.compute_fpfh_feature(tgt, param).data).T
    i, j = _mutual_matches(fs, ft, cfg.match_k)
    if len(i) < 3:
        return []
    return _ransac(coarse.obs[i], coarse.mpts[j], cfg.ransac_distance * voxel, cfg, voxel, rng)


def _view_hypotheses(views: _Views, obs_shape: "_Shape", eye: np.ndarray, s0: float, cfg) -> list[np.ndarray]:
    """Similarities (world -> metric mesh frame) that show the mesh to the camera as one of the
    ``view_hypotheses`` views whose visible side is shaped most like the observed points: the
    direction to the camera turned onto the view direction, the roll about it aligning the major
    principal axes across the line of sight (both ways), centroids and sizes matched."""
    mu_o = obs_shape.mean[0]
    u = eye - mu_o
    u /= np.linalg.norm(u)
    out = []
    for k in views.closest(obs_shape.sig[0], cfg.view_hypotheses):
        d = views.dirs[k]
        R0 = _rotation_between(u, d)
        e1 = np.cross(d, [1.0, 0, 0] if abs(d[0]) < 0.9 else [0, 1.0, 0])
        e1 /= np.linalg.norm(e1)
        E = np.stack([e1, np.cross(d, e1)], axis=1)  # (3, 2) basis across the line of sight
        phi_o = _major_angle(E.T @ R0 @ obs_shape.cov[0] @ R0.T @ E)
        phi_v = _major_angle(E.T @ views.shape.cov[k] @ E)
        a = s0 * views.shape.size[k] / obs_shape.size[0]  # this view's size match, s0-scaled mesh frame
        for theta in (phi_v - phi_o, phi_v - phi_o + np.pi):
            R = _axis_angle(d, theta) @ R0
            out.append(_similarity(a, R, s0 * views.shape.mean[k] - a * R @ mu_o))
    return out


def _rotation_between(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(3, 3) smallest rotation taking unit vector ``u`` onto unit vector ``v``."""
    axis = np.cross(u, v)
    s, c = np.linalg.norm(axis), float(np.dot(u, v))
    if s < 1e-9:
        if c > 0:
            return np.eye(3)
        perp = np.cross(u, [1.0, 0, 0] if abs(u[0]) < 0.9 else [0, 1.0, 0])
        return _axis_angle(perp / np.linalg.norm(perp), np.pi)
    return _axis_angle(axis / s, np.arctan2(s, c))


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` (rad) about unit ``axis`` (Rodrigues)."""
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _major_angle(C: np.ndarray) -> float:
    """Angle (rad) of the major axis of a (2, 2) covariance."""
    return 0.5 * np.arctan2(2 * C[0, 1], C[0, 0] - C[1, 1])


def _mutual_matches(fs: np.ndarray, ft: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (i, j) of source / target features each among the other's ``k`` nearest (Euclidean)."""
    fs, ft = fs.astype(np.float32), ft.astype(np.float32)
    d2 = (fs ** 2).sum(1)[:, None] + (ft ** 2).sum(1)[None] - 2 * fs @ ft.T
    kth_row = np.partition(d2, min(k, d2.shape[1]) - 1, axis=1)[:, min(k, d2.shape[1]) - 1]
    kth_col = np.partition(d2.T, min(k, d2.shape[0]) - 1, axis=1)[:, min(k, d2.shape[0]) - 1]
    return np.nonzero((d2 <= kth_row[:, None]) & (d2 <= kth_col[None]))


def _umeyama(src: np.ndarray, tgt: np.ndarray):
    """Batched least-squares similarity ``tgt ~ a R src + t`` (Umeyama 1991).

    src, tgt : (B, M, 3) -> a (B,), R (B, 3, 3), t (B, 3)
    """
    ms, mt = src.mean(1), tgt.mean(1)
    xs, xt = src - ms[:, None], tgt - mt[:, None]
    C = np.einsum("bmi,bmj->bij", xt, xs) / src.shape[1]
    U, D, Vt = np.linalg.svd(C)
    E = np.ones((len(src), 3))
    E[:, 2] = np.sign(np.linalg.det(U @ Vt))
    R = U @ (E[:, :, None] * Vt)
    a = (D * E).sum(1) / np.maximum((xs ** 2).sum((1, 2)) / src.shape[1], 1e-18)
    t = mt - a[:, None] * np.einsum("bij,bj->bi", R, ms)
    return a, R, t


def _similarity(a: float, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    S = np.eye(4)
    S[:3, :3] = a * R
    S[:3, 3] = t
    return S


def _ransac(ps: np.ndarray, pt: np.ndarray, tau: float, cfg, voxel: float, rng: np.random.Generator) -> list[np.ndarray]:
    """RANSAC over similarity transforms ``pt ~ a R ps + t`` from 3-correspondence samples.

    A sample is kept when its three edge-length ratios agree to ``ransac_edge_similarity`` (a
    scale-invariant triangle check), its edges exceed two voxels and its scale lies within
    ``scale_range``; it is scored by the correspondences within ``tau`` (m). Returns the best
    ``ransac_candidates`` hypotheses, each refit on its inliers, as (4, 4) similarities.
    """
    m, batch = len(ps), 4096
    scores, hyps = [], []
    drawn, best_ratio = 0, 0.0
    while drawn < cfg.ransac_max_iterations:
        b = min(batch, cfg.ransac_max_iterations - drawn)
        drawn += b
        idx = rng.integers(0, m, size=(b, 3))
        s3, t3 = ps[idx], pt[idx]
        ls = np.linalg.norm(s3 - np.roll(s3, 1, axis=1), axis=2)
        lt = np.linalg.norm(t3 - np.roll(t3, 1, axis=1), axis=2)
        r = lt / np.maximum(ls, 1e-12)
        ok = (ls.min(1) > 2 * voxel) & (lt.min(1) > 2 * voxel) & (r.min(1) >= cfg.ransac_edge_similarity * r.max(1))
        ok &= (r.mean(1) < cfg.scale_range) & (r.mean(1) > 1 / cfg.scale_range)
        if not ok.any():
            continue
        a, R, t = _umeyama(s3[ok], t3[ok])
        moved = a[:, None, None] * np.einsum("bij,mj->bmi", R, ps) + t[:, None]
        n_in = (((moved - pt[None]) ** 2).sum(2) < tau ** 2).sum(1)
        scores.append(n_in)
        hyps.append((a, R, t))
        best_ratio = max(best_ratio, n_in.max() / m)
        if drawn >= _ransac_needed(best_ratio, cfg.ransac_confidence):
            break
    if not scores:
        return []
    scores = np.concatenate(scores)
    a, R, t = (np.concatenate([h[q] for h in hyps]) for q in range(3))
    out = []
    for k in np.argsort(-scores, kind="stable")[:cfg.ransac_candidates]:
        ak, Rk, tk = a[k], R[k], t[k]
        for _ in range(2):  # refit on the inliers
            inl = ((ak * ps @ Rk.T + tk - pt) ** 2).sum(1) < tau ** 2
            if inl.sum() < 3:
                break
            ak, Rk, tk = (v[0] for v in _umeyama(ps[inl][None], pt[inl][None]))
        out.append(_similarity(ak, Rk, tk))
    return out


def _ransac_needed(inlier_ratio: float, confidence: float) -> float:
    """Samples needed for ``confidence`` of one all-inlier 3-sample at ``inlier_ratio``."""
    p = inlier_ratio ** 3
    if p <= 0:
        return np.inf
    if p >= 1:
        return 1
    return np.log(1 - confidence) / np.log(1 - p)


# --------------------------------------------------------------------------- ICP
def _decompose(S: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    a = float(np.cbrt(np.linalg.det(S[:3, :3])))
    return a, S[:3, :3] / a, S[:3, 3]


class _Pairs:
    """Correspondences both ways under H similarities ``S`` (H, 4, 4) (world -> metric mesh frame),
    as flat lists grouped by hypothesis.

    Points to mesh: observed point ``fo`` of hypothesis ``fh`` moved by S, ``fx`` (F, 3), paired
    with its nearest ``fwd_pts`` sample ``fm`` within ``dist``. Mesh to points: mesh sample ``bm`` of
    hypothesis ``bh`` facing the eye (cosine above ``min_cos``) and not occluded, paired with its
    nearest ``back`` point moved by S, ``bx`` (B, 3), within ``dist`` plus the level's spacing
    (which lets a sample overhanging the observed region feel a pull). ``dist`` is raised to the
    spacing where that is larger. Metres, mesh frame.
    """

    def __init__(self, level: "_Level", model: _MeshModel, s0: float, eye: np.ndarray, S: np.ndarray, dist: float,
                 min_cos: float, occluded: np.ndarray | None = None):
        dist = max(dist, level.spacing)  # a sparser level cannot pair closer than its spacing
        self.n_hyp = nh = len(S)
        self.n_obs = no = len(level.obs)
        A, t = S[:, :3, :3], S[:, :3, 3]
        a = np.cbrt(np.linalg.det(A))
        x = (level.obs @ A.transpose(0, 2, 1) + t[:, None]).reshape(-1, 3)
        d, j = level.fwd_index.query(x, dist)
        ok = np.isfinite(d)
        self.fh, self.fo = np.divmod(np.flatnonzero(ok), no)
        self.fx, self.fm = x[ok], j[ok]
        vis, self.occluded = model.visible_from_many(level.mpts / s0, level.mnrm, (A @ eye + t) / s0, min_cos, occluded)
        self.n_vis = vis.sum(1)
        h, m = np.nonzero(vis)
        world = np.einsum("nji,nj->ni", A[h], level.mpts[m] - t[h]) / (a[h] ** 2)[:, None]  # inverse similarity
        reach = (dist + level.spacing) / a[h]
        d, j = level.back_index.query(world, float(reach.max()) if len(reach) else 0.0)
        ok = np.isfinite(d) & (d <= reach)
        self.bh, self.bm = h[ok], m[ok]
        self.bx = np.einsum("nij,nj->ni", A[self.bh], level.back[j[ok]]) + t[self.bh]

    def _count(self, h: np.ndarray) -> np.ndarray:
        return np.bincount(h, minlength=self.n_hyp)

    @property
    def fitness(self) -> np.ndarray:
        """(H,) fraction of observed points paired."""
        return self._count(self.fh) / self.n_obs

    @property
    def agreement(self) -> np.ndarray:
        """(H,) harmonic mean of fitness and coverage (fraction of visible samples paired)."""
        f = self.fitness
        c = self._count(self.bh) / np.maximum(self.n_vis, 1)
        return 2 * f * c / np.maximum(f + c, 1e-12)


def _agreement(level, model, s0, eye, S: np.ndarray, dist, min_cos) -> np.ndarray:
    """(H,) how well each of ``S`` (H, 4, 4) explains the points and the visible mesh (:class:`_Pairs`)."""
    return _Pairs(level, model, s0, eye, S, dist, min_cos).agreement


def _icp(level: "_Level", model, s0, eye, S: np.ndarray, distances: list[float], cfg, scaling: bool) -> np.ndarray:
    """Symmetric ICP of H similarities at once, (H, 4, 4) -> (H, 4, 4): one Gauss-Newton step per
    entry of ``distances`` (the correspondence limit, m).

    Each pair (observed point to its nearest mesh sample, and visible mesh sample to its nearest
    observed point) is point-to-plane — surfaces slide freely along each other — unless the two lie
    further apart across the normal than ``rim_tolerance`` (or half the target spacing): then one
    overhangs the other's edge and the pair is point-to-point, pulling it back to within that.
    These rim pulls fix the scale, which point-to-plane terms leave free (scaling a box about a
    seen corner keeps every face on its plane). A hypothesis whose scale leaves ``scale_range``
    stops where it is.
    """
    S = np.array(S, float)
    live = np.ones(len(S), bool)
    h_f = max(cfg.rim_tolerance, 0.5 * level.fwd_spacing)
    h_b = max(cfg.rim_tolerance, 0.5 * level.back_spacing)
    occluded = None
    for it, dist in enumerate(distances):
        if not live.any():
            break
        idx = np.flatnonzero(live)
        if it % cfg.occlusion_every == 0:
            occluded = None  # cast rays again; in between, self-occlusion is taken as unchanged
        P = _Pairs(level, model, s0, eye, S[idx], dist, cfg.visible_min_cos,
                   None if occluded is None else occluded[idx])
        if occluded is None:
            occluded = np.zeros((len(S), len(level.mpts)), bool)
            occluded[idx] = P.occluded
        nf, nb = P._count(P.fh), P._count(P.bh)
        wb = np.where(nb > 0, cfg.backward_weight, 0.0)
        w_f = ((1 - wb) / np.maximum(nf, 1))[P.fh]
        w_b = (wb / np.maximum(nb, 1))[P.bh]
        mf, nrm_f = level.fwd_pts[P.fm], level.fwd_nrm[P.fm]
        mb, nrm_b = level.mpts[P.bm], level.mnrm[P.bm]
        rim_f, tgt_f = _rim(P.fx, mf, nrm_f, h_f)
        rim_b, tgt_b = _rim(P.bx, mb, nrm_b, h_b)
        U = _gauss_newton(len(idx),
                          np.concatenate([P.fh[~rim_f], P.bh[~rim_b]]),
                          np.concatenate([P.fx[~rim_f], P.bx[~rim_b]]),
                          np.concatenate([mf[~rim_f], mb[~rim_b]]),
                          np.concatenate([nrm_f[~rim_f], nrm_b[~rim_b]]),
                          np.concatenate([w_f[~rim_f], w_b[~rim_b]]),
                          np.concatenate([P.fh[rim_f], P.bh[rim_b]]),
                          np.concatenate([P.fx[rim_f], P.bx[rim_b]]),
                          np.concatenate([tgt_f, tgt_b]),
                          np.concatenate([w_f[rim_f], w_b[rim_b]]), scaling)
        S_new = U @ S[idx]
        ok = nf + nb >= 7
        if scaling:
            a = np.cbrt(np.linalg.det(S_new[:, :3, :3]))
            ok &= (a >= 1 / cfg.scale_range) & (a <= cfg.scale_range)
        D = S_new - S[idx]
        moved = np.abs(level.obs[::10] @ D[:, :3, :3].transpose(0, 2, 1) + D[:, None, :3, 3]).max(axis=(1, 2))
        S[idx[ok]] = S_new[ok]
        live[idx[~ok | (moved < cfg.icp_tolerance)]] = False
    return S


def _rim(x: np.ndarray, m: np.ndarray, n: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (source x, target m with normal n) whose offset across the normal exceeds ``h`` (m):
    the source lies beyond the target surface's edge. Returns that mask and, for those, the point
    ``h`` short of m towards x across the normal, which the source is pulled to."""
    d = x - m
    tang = d - np.einsum("ij,ij->i", d, n)[:, None] * n
    tl = np.linalg.norm(tang, axis=1)
    rim = tl > h
    return rim, m[rim] + h * tang[rim] / tl[rim, None]


def _normal_equations(h: np.ndarray, J: np.ndarray, r: np.ndarray, w: np.ndarray, nh: int):
    """Per hypothesis sums of ``w J^T J`` (nh, k, k) and ``w J^T r`` (nh, k) over the rows of group ``h``."""
    order = np.argsort(h, kind="stable")
    h, J, r, w = h[order], J[order], r[order], w[order]
    bounds = np.searchsorted(h, np.arange(nh + 1))
    H = np.zeros((nh, J.shape[1], J.shape[1]))
    g = np.zeros((nh, J.shape[1]))
    for i in range(nh):
        sl = slice(bounds[i], bounds[i + 1])
        Jw = J[sl] * w[sl, None]
        H[i] = Jw.T @ J[sl]
        g[i] = Jw.T @ r[sl]
    return H, g


def _gauss_newton(nh, h, x, m, n, w, hp, xp, tp, wp, scaling: bool) -> np.ndarray:
    """(H, 4, 4) similarity updates (rigid when not ``scaling``), each minimising, linearised about
    the weighted centroid c of its points, sum w (n . (x' - m))^2 + sum wp |xp' - tp|^2 with
    x' = (1 + ds) R(omega) (x - c) + c + dt. Rows (N, 3) belong to hypothesis h (N,) / hp."""
    wsum = np.bincount(h, w, nh) + np.bincount(hp, wp, nh)
    c = np.stack([np.bincount(h, w * x[:, i], nh) + np.bincount(hp, wp * xp[:, i], nh) for i in range(3)], axis=1)
    c = c / np.maximum(wsum, 1e-18)[:, None]  # not in place: with no pairs at all, bincount's sums are ints
    u = x - c[h]
    J = np.concatenate([np.cross(u, n), n, np.einsum("ij,ij->i", u, n)[:, None]], axis=1)  # (N, 7)
    Hm, g = _normal_equations(h, J, np.einsum("ij,ij->i", x - m, n), w, nh)
    up = xp - c[hp]
    z, o = np.zeros(len(up)), np.ones(len(up))
    Jp = np.stack([
        np.stack([z, up[:, 2], -up[:, 1], o, z, z, up[:, 0]], axis=-1),
        np.stack([-up[:, 2], z, up[:, 0], z, o, z, up[:, 1]], axis=-1),
        np.stack([up[:, 1], -up[:, 0], z, z, z, o, up[:, 2]], axis=-1)], axis=1)  # (N, 3, 7)
    Hp, gp = _normal_equations(np.repeat(hp, 3), Jp.reshape(-1, 7), (xp - tp).reshape(-1), np.repeat(wp, 3), nh)
    Hm, g = Hm + Hp, g + gp
    k = 7 if scaling else 6
    Hm, g = Hm[:, :k, :k], g[:, :k]
    Hm += (1e-9 * np.trace(Hm, axis1=1, axis2=2) + 1e-18)[:, None, None] * np.eye(k)
    p = -np.linalg.solve(Hm, g[..., None])[..., 0]
    U = np.tile(np.eye(4), (nh, 1, 1))
    for i in range(nh):
        omega, dt = p[i, :3], p[i, 3:6]
        ds = float(np.clip(p[i, 6], -0.1, 0.1)) if scaling else 0.0
        angle = float(np.linalg.norm(omega))
        R = _axis_angle(omega / angle, min(angle, 0.3)) if angle > 1e-12 else np.eye(3)
        U[i, :3, :3] = (1 + ds) * R
        U[i, :3, 3] = c[i] + dt - (1 + ds) * R @ c[i]
    return U


# --------------------------------------------------------------------------- result
def _result(model: _MeshModel, s0: float, S: np.ndarray, obs: np.ndarray, cfg) -> RegisteredMesh:
    """Invert ``S`` (world -> metric mesh frame, mesh frame = canonical * s0) into the placement and
    measure the fit on the observed points ``obs`` (N, 3) (world)."""
    a, R, t = _decompose(S)
    scale = s0 / a
    T_world_mesh = np.eye(4)
    T_world_mesh[:3, :3] = R.T
    T_world_mesh[:3, 3] = -R.T @ t / a
    obs = obs[::max(1, int(np.ceil(len(obs) / cfg.quality_points)))]
    d = model.distance((a * obs @ R.T + t) / s0) * scale
    inl = d < cfg.inlier_distance
    fitness = float(inl.mean())
    rmse = float(np.sqrt(np.mean(d[inl] ** 2))) if inl.any() else float("inf")
    reasons = []
    if fitness < cfg.min_fitness:
        reasons.append(f"fitness {fitness:.2f} < {cfg.min_fitness}")
    if rmse > cfg.max_rmse:
        reasons.append(f"rmse {rmse * 1000:.1f} mm > {cfg.max_rmse * 1000:.1f} mm")
    mesh = trimesh.Trimesh(vertices=scale * np.asarray(model.mesh.vertices, float) @ R + T_world_mesh[:3, 3],
                           faces=np.array(model.mesh.faces), visual=_visual_copy(model.mesh.visual), process=False)
    return RegisteredMesh(mesh=mesh, scale=float(scale), T_world_mesh=T_world_mesh, fitness=fitness, rmse=rmse,
                          success=not reasons, reason="; ".join(reasons))


def _visual_copy(visual):
    """The generator mesh's visuals for the placed mesh: texture coordinates copied, the material
    (its texture image, which registration does not change) shared rather than copied — copying a
    texture image costs more than the whole registration."""
    if isinstance(visual, trimesh.visual.TextureVisuals):
        uv = None if visual.uv is None else np.array(visual.uv)
        return trimesh.visual.TextureVisuals(uv=uv, material=visual.material)
    return visual.copy()


def _failed(model, s0, obs, cfg, reason) -> RegisteredMesh:
    """A placement at the observed centroid, marked failed with ``reason``."""
    S = np.eye(4)
    S[:3, 3] = s0 * model.pts.mean(0) - obs.mean(0)
    r = _result(model, s0, S, obs, cfg)
    r.success, r.reason = False, reason
    return r
