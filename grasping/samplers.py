"""Grasp samplers: antipodal contact pairs on the mesh (the default) and the paper's centroid
perturbation.

Every sampler has the same contract::

    sample(mesh, config, gripper, *, rng, table_height, n=None, is_collision_free=None) -> list[Grasp]

``mesh`` is the object's ``trimesh.Trimesh`` in the world frame (metres, outward normals: the
twin's generated, registered mesh); ``config`` the sampler's frozen config dataclass; ``gripper``
a :class:`~grasping.grasp.GripperParams` (or any object with the same attributes);
``table_height`` the table top's world z (m); ``n`` how many grasps at most (default
``config.n_candidates``). The list is sorted by score, best first; it is empty, not an error, when
the object cannot be grasped (e.g. wider than the gripper everywhere). When ``is_collision_free``
is given, candidates are checked with it in score order and only those it accepts are returned
(at most ``n``): the first is the best-scoring collision-free grasp -- for ``centroid`` the
paper's "first collision-free grasp". Sampling draws only from ``rng``: the same seed gives the
same grasps.

Geometry is checked against the mesh with ray casts (open3d's Embree ``RaycastingScene``; trimesh's
own ray engine needs rtree, which is not installed): the approach of the open gripper (fingertips
and palm swept from the pre-grasp pose) and the closing of the pads must not meet material
before their contacts, and the open fingers' lowest corner must stay
``min_height_above_table`` above the table. The TCP frame convention is in :mod:`grasping.grasp`.

Usage::

    from grasping.samplers import SAMPLERS, AntipodalConfig
    grasps = SAMPLERS["antipodal"](mesh, AntipodalConfig(), GRIPPERS["xarm6"],
                                   rng=np.random.default_rng(0), table_height=0.75)
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Callable

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from grasping.grasp import DEFAULT_APPROACH_OFFSET, Grasp, GripperParams
from perception.params import spec as _spec

__all__ = ["AntipodalConfig", "CentroidConfig", "sample_antipodal", "sample_centroid",
           "SAMPLERS", "SAMPLER_CONFIGS"]

_MIN_HEIGHT = 0.005     # m, default fingertip clearance above the table
_WIDTH_MARGIN = 0.005   # m, default margin below the gripper's full opening
_RAY_EPS = 1e-4         # m, rays start this far inside their surface point
_PAD_EDGE = 0.002       # m, a contact stays this far behind the (closed) fingertips
_SWEEP_FACTOR = 4       # antipodal sweeps candidates until this many per grasp asked for are free
_DOWN = np.array([0.0, 0.0, -1.0])


def _check_bounds(cfg) -> None:
    for f in fields(cfg):
        v, lo, hi = getattr(cfg, f.name), f.metadata.get("lo"), f.metadata.get("hi")
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            continue
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise ValueError(f"{type(cfg).__name__}.{f.name} = {v} is outside [{lo}, {hi}]")


# --------------------------------------------------------------------------- config
@dataclass(frozen=True)
class AntipodalConfig:
    """Antipodal sampling: surface points, inward rays to the opposite surface, approach
    directions around each pair's axis, scored by alignment, centring, clearance and top-down."""

    n_candidates: int = field(default=64, metadata=_spec("", 1, 10000, "grasps returned at most"))
    n_surface_samples: int = field(default=8192, metadata=_spec("", 8, 100000, "surface points drawn (area-weighted); each casts one inward ray"))
    friction_coefficient: float = field(default=0.5, metadata=_spec("", 0.01, 2.0, "mu: both contact normals within atan(mu) of the closing axis"))
    ray_spread: float = field(default=0.5, metadata=_spec("", 0.0, 1.0, "inward rays are drawn within this fraction of the friction cone around -normal"))
    approach_angles: int = field(default=8, metadata=_spec("", 1, 72, "approach directions per pair, evenly spaced around the pair axis from the most top-down one"))
    max_tilt: float = field(default=1.6, metadata=_spec("rad", 0.0, math.pi, "largest angle between the approach and straight down"))
    standoff: float = field(default=DEFAULT_APPROACH_OFFSET, metadata=_spec("m", 0.0, 0.5, "pre-grasp standoff along -approach; the approach over it must be free"))
    width_margin: float = field(default=_WIDTH_MARGIN, metadata=_spec("m", 0.0, 0.05, "widths up to max_width minus this"))
    min_height_above_table: float = field(default=_MIN_HEIGHT, metadata=_spec("m", 0.0, 0.1, "the open fingers' lowest point stays this far above the table"))
    max_pad_shift: float = field(default=0.015, metadata=_spec("m", 0.0, 0.1, "the TCP may back off this much along -approach (contacts toward the fingertips, at most finger_depth / 2 plus the fingertips' advance closed to the width, less 2 mm) to keep the open and the closed fingers off the table"))
    pad_tolerance: float = field(default=0.004, metadata=_spec("m", 0.0, 0.05, "a closing pad may meet the object this much before its contact"))
    clearance_scale: float = field(default=0.02, metadata=_spec("m", 0.001, 0.5, "palm-to-object gap that earns the full clearance term"))
    w_align: float = field(default=1.0, metadata=_spec("", 0.0, 100.0, "weight: contact normals' alignment with the closing axis"))
    w_centre: float = field(default=1.0, metadata=_spec("", 0.0, 100.0, "weight: closing line's closeness to the mesh centroid"))
    w_clearance: float = field(default=0.5, metadata=_spec("", 0.0, 100.0, "weight: free space in front of the palm"))
    w_top: float = field(default=1.0, metadata=_spec("", 0.0, 100.0, "weight: top-down approach (cosine to straight down)"))
    nms_distance: float = field(default=0.005, metadata=_spec("m", 0.0, 0.1, "a candidate this close to a better one ..."))
    nms_angle: float = field(default=0.2, metadata=_spec("rad", 0.0, math.pi, "... and this close in approach and closing axis is dropped"))
    max_collision_checks: int = field(default=768, metadata=_spec("", 1, 1000000, "with is_collision_free (a scene check), at most this many candidates are checked: fewer grasps rather than seconds of checks where the object is boxed in"))

    def __post_init__(self) -> None:
        _check_bounds(self)
        if self.w_align + self.w_centre + self.w_clearance + self.w_top <= 0:
            raise ValueError("AntipodalConfig: the score weights sum to zero")


@dataclass(frozen=True)
class CentroidConfig:
    """The paper's sampler: top-down grasps at the mesh centroid, perturbed in translation and
    rotation; width from the mesh's extent along the closing axis."""

    n_candidates: int = field(default=64, metadata=_spec("", 1, 10000, "grasps returned at most"))
    oversample: int = field(default=8, metadata=_spec("", 1, 100, "perturbations drawn per grasp returned (infeasible ones are dropped)"))
    translation_sigma: float = field(default=0.01, metadata=_spec("m", 0.0, 0.2, "std of the TCP's offset from the centroid (each axis)"))
    rotation_sigma: float = field(default=0.1, metadata=_spec("rad", 0.0, 1.0, "std of the tilt away from top-down (about a random horizontal axis); yaw is uniform"))
    standoff: float = field(default=DEFAULT_APPROACH_OFFSET, metadata=_spec("m", 0.0, 0.5, "pre-grasp standoff along -approach"))
    width_margin: float = field(default=_WIDTH_MARGIN, metadata=_spec("m", 0.0, 0.05, "widths up to max_width minus this"))
    min_height_above_table: float = field(default=_MIN_HEIGHT, metadata=_spec("m", 0.0, 0.1, "the TCP is raised until the open fingers' lowest point is this far above the table"))
    clear_top: bool = field(default=True, metadata=_spec(doc="raise the TCP until the palm is above the mesh's top (False: strictly at the centroid height, as the paper)"))
    top_margin: float = field(default=0.005, metadata=_spec("m", 0.0, 0.1, "palm clearance above the mesh's top when clear_top"))

    def __post_init__(self) -> None:
        _check_bounds(self)


# --------------------------------------------------------------------------- geometry
class _Raycaster:
    """First hits of rays on a triangle mesh (open3d Embree scene; float64 in and out)."""

    def __init__(self, mesh: trimesh.Trimesh):
        import open3d as o3d  # heavy: imported when a sampler runs
        self._tensor = o3d.core.Tensor
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(self._tensor(np.asarray(mesh.vertices, np.float32)),
                                  self._tensor(np.asarray(mesh.faces, np.uint32)))

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) origins, (N, 3) unit directions -> (N,) hit distance (m, inf on a miss), (N,)
        face index (-1 on a miss)."""
        if len(origins) == 0:
            return np.zeros(0), np.zeros(0, np.int64)
        rays = np.empty((len(origins), 6), np.float32)
        rays[:, :3], rays[:, 3:] = origins, directions
        out = self._scene.cast_rays(self._tensor(rays))
        t = out["t_hit"].numpy().astype(float)
        face = out["primitive_ids"].numpy().astype(np.int64)
        face[~np.isfinite(t)] = -1
        return t, face


@dataclass
class _Object:
    """What every sampler derives from the mesh once."""

    mesh: trimesh.Trimesh
    normals: np.ndarray      # (F, 3) outward unit face normals
    centroid: np.ndarray     # (3,) area-weighted surface centroid
    radius: float            # m, half the bounding-box diagonal
    caster: _Raycaster


def _prepare(mesh, table_height: float, rng) -> _Object:
    if mesh is None:
        raise ValueError("grasp sampling: mesh is None (no mesh for this object)")
    if not isinstance(mesh, trimesh.Trimesh):
        raise ValueError(f"grasp sampling: mesh must be a trimesh.Trimesh, got {type(mesh).__name__}")
    if len(mesh.faces) == 0 or len(mesh.vertices) == 0:
        raise ValueError("grasp sampling: mesh is empty (0 faces)")
    if not np.all(np.isfinite(mesh.vertices)) or not mesh.area > 0:
        raise ValueError(f"grasp sampling: mesh has non-finite vertices or zero area ({mesh.area})")
    if not np.isfinite(table_height):
        raise ValueError(f"grasp sampling: table_height {table_height} is not finite")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"grasp sampling: rng must be a numpy Generator, got {type(rng).__name__}")
    sign = -1.0 if mesh.volume < 0 else 1.0  # an inside-out mesh gets its normals flipped
    return _Object(mesh, sign * mesh.face_normals, np.asarray(mesh.centroid, float),
                   0.5 * float(np.linalg.norm(mesh.extents)), _Raycaster(mesh))


def _count(n: int | None, default: int) -> int:
    n = default if n is None else int(n)
    if n < 1:
        raise ValueError(f"grasp sampling: n must be at least 1, got {n}")
    return n


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _perpendicular(v: np.ndarray) -> np.ndarray:
    """(N, 3) unit vectors -> (N, 3) unit vectors orthogonal to them."""
    ref = np.where((np.abs(v[:, 0]) < 0.9)[:, None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    return _unit(np.cross(v, ref))


def _frames(y: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(M, 3) closing axes and orthogonal approaches -> (M, 3, 3) rotations [x y z] with y's sign
    canonical (non-positive world y; see grasping.grasp), and (M,) bool: where y was flipped."""
    key = np.where(np.abs(y[:, 1]) > 1e-9, y[:, 1], np.where(np.abs(y[:, 0]) > 1e-9, -y[:, 0], y[:, 2]))
    flip = key > 0
    y = np.where(flip[:, None], -y, y)
    return np.stack([np.cross(y, z), y, z], axis=-1), flip


def _lowest_finger_z(R: np.ndarray, c: np.ndarray, g, width: np.ndarray | None = None) -> np.ndarray:
    """(M,) world z of the lowest corner of the fingers: open (x +-finger_width/2, y +-max_width/2,
    z from -palm_clearance to +finger_depth/2 in the TCP frame) and, with ``width`` (M,) m, also
    closed to it (y +-width/2, the fingertips ``g.advance(width)`` further forward: the xArm's
    parallelogram swings them ~13 mm down as it closes on a 3 cm handle)."""
    def lowest(half_y, z_hi):
        return (c[:, 2] - np.abs(R[:, 2, 0]) * g.finger_width / 2 - np.abs(R[:, 2, 1]) * half_y
                + np.minimum(-R[:, 2, 2] * g.palm_clearance, R[:, 2, 2] * z_hi))
    low = lowest(g.max_width / 2, g.finger_depth / 2)
    if width is None:
        return low
    return np.minimum(low, lowest(np.asarray(width) / 2, g.finger_depth / 2 + _advance(g, width)))


def _advance(g, width) -> np.ndarray:
    """The fingertips' forward travel (m) closed to ``width``; 0 for a gripper without the table."""
    return g.advance(width) if hasattr(g, "advance") else np.zeros_like(np.asarray(width, float))


def _blocked(obj: _Object, origins, directions, free_length) -> tuple[np.ndarray, np.ndarray]:
    """Rays (M, P, 3) that meet material before ``free_length`` (M, P) m, or start inside it
    (their first hit is an exit). Returns (M,) bool any-blocked and (M, P) hit distances."""
    M, P, _ = origins.shape
    t, face = obj.caster.cast(origins.reshape(-1, 3), directions.reshape(-1, 3))
    hit = face >= 0
    exits = np.zeros_like(hit)
    exits[hit] = np.einsum("ij,ij->i", obj.normals[face[hit]], directions.reshape(-1, 3)[hit]) > 0
    t, exits = t.reshape(M, P), exits.reshape(M, P)
    return np.any(exits | (t < free_length), axis=1), t


def _sweep(obj: _Object, R, c, width, g, standoff: float, pad_tolerance: float):
    """Ray checks of the open gripper along its approach and of the pads while closing.

    Returns (M,) bool: free, and (M,) palm gap: the free distance (m) in front of the palm at the
    grasp pose (inf when nothing is ahead)."""
    half, xs = g.max_width / 2, (-g.finger_width / 2, 0.0, g.finger_width / 2)
    tips = [(x, s * half, g.finger_depth / 2) for s in (-1, 1) for x in xs]
    palm = [(x, y, -g.palm_clearance) for x in xs for y in np.linspace(-half, half, 5)]
    P = np.array(tips + palm) - [0.0, 0.0, standoff]             # at the pre-grasp pose
    o = c[:, None, :] + np.einsum("mij,pj->mpi", R, P)
    d = np.broadcast_to(R[:, None, :, 2], o.shape)
    approach_blocked, t = _blocked(obj, o, d, np.full(o.shape[:2], standoff))
    palm_gap = t[:, len(tips):].min(axis=1) - standoff

    side = np.array([s for s in (-1, 1) for _ in xs for _ in range(3)], float)
    pads = np.array([(x, s * half, z) for s in (-1, 1) for x in xs
                     for z in (-g.finger_depth / 2, 0.0, g.finger_depth / 2)])
    o = c[:, None, :] + np.einsum("mij,pj->mpi", R, pads)
    d = -side[None, :, None] * R[:, None, :, 1]
    expected = np.repeat(((g.max_width - width) / 2 - pad_tolerance)[:, None], len(pads), axis=1)
    closing_blocked, _ = _blocked(obj, o, d, expected)
    return ~(approach_blocked | closing_blocked), palm_gap


def _sample_surface(obj: _Object, count: int, rng: np.random.Generator):
    """Area-weighted surface points (count, 3) and their outward face normals (count, 3)."""
    area = obj.mesh.area_faces
    faces = rng.choice(len(area), size=count, p=area / area.sum())
    r = rng.random((count, 2))
    flip = r.sum(axis=1) > 1
    r[flip] = 1 - r[flip]
    tri = obj.mesh.triangles[faces]
    points = tri[:, 0] + r[:, :1] * (tri[:, 1] - tri[:, 0]) + r[:, 1:] * (tri[:, 2] - tri[:, 0])
    return points, obj.normals[faces]


def _in_cone(axis: np.ndarray, max_angle: float, rng: np.random.Generator) -> np.ndarray:
    """(N, 3) unit directions drawn within ``max_angle`` (rad) of the unit ``axis`` rows."""
    u = _perpendicular(axis)
    v = np.cross(axis, u)
    angle = max_angle * np.sqrt(rng.random(len(axis)))
    phi = rng.uniform(0, 2 * np.pi, len(axis))
    side = np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v
    return _unit(np.cos(angle)[:, None] * axis + np.sin(angle)[:, None] * side)


def _antipodal_pairs(obj: _Object, cfg: AntipodalConfig, g, rng: np.random.Generator):
    """Contact pairs: surface points p, their inward rays' exits q, unit axes a = (q - p) / width,
    widths (m) and the cosines of p's and q's normals to -a and a; only pairs within the friction
    cone and the gripper's width range."""
    cone = math.atan(cfg.friction_coefficient)
    p, n_p = _sample_surface(obj, cfg.n_surface_samples, rng)
    d = _in_cone(-n_p, cfg.ray_spread * cone, rng)
    t, face = obj.caster.cast(p + _RAY_EPS * d, d)
    hit = face >= 0
    width = t + _RAY_EPS
    cos_p = -np.einsum("ij,ij->i", n_p, d)
    cos_q = np.full(len(p), -1.0)
    cos_q[hit] = np.einsum("ij,ij->i", obj.normals[face[hit]], d[hit])
    ok = hit & (cos_q >= math.cos(cone)) & (width >= g.min_width) & (width <= g.max_width - cfg.width_margin)
    p, a, width = p[ok], d[ok], width[ok]
    return p, p + width[:, None] * a, a, width, cos_p[ok], cos_q[ok]


def _approach_frames(a: np.ndarray, count: int, max_tilt: float):
    """``count`` approach directions perpendicular to each axis ``a`` (N, 3), evenly spaced from
    the most top-down one, minus those tilted more than ``max_tilt`` from straight down.
    Returns the pair index (M,), approaches (M, 3), rotations (M, 3, 3) and y flips (M,)."""
    u = _DOWN - (a @ _DOWN)[:, None] * a
    vertical = np.linalg.norm(u, axis=1) < 1e-3
    u[vertical] = _perpendicular(a[vertical])
    u = _unit(u)
    v = np.cross(a, u)
    phi = 2 * np.pi * np.arange(count) / count
    z = (np.cos(phi)[None, :, None] * u[:, None] + np.sin(phi)[None, :, None] * v[:, None]).reshape(-1, 3)
    pair = np.repeat(np.arange(len(a)), count)
    keep = -z[:, 2] >= math.cos(max_tilt) - 1e-12
    pair, z = pair[keep], z[keep]
    R, flip = _frames(a[pair], z)
    return pair, z, R, flip


def _select(order, make: Callable[[int], Grasp], n: int, accept=None, close=None) -> list[Grasp]:
    """Walk candidates in ``order``; skip those ``close(i, kept)`` to a kept one and those
    ``accept(i, grasp)`` rejects; stop after ``n``."""
    kept, out = [], []
    for i in order:
        if close is not None and kept and close(i, kept):
            continue
        grasp = make(i)
        if accept is not None and not accept(i, grasp):
            continue
        kept.append(i)
        out.append(grasp)
        if len(out) == n:
            break
    return out


def _pose(R: np.ndarray, c: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, c
    return T


# --------------------------------------------------------------------------- samplers
def sample_antipodal(mesh: trimesh.Trimesh, config: AntipodalConfig = AntipodalConfig(),
                     gripper: GripperParams = GripperParams(), *, rng: np.random.Generator,
                     table_height: float, n: int | None = None,
                     is_collision_free: Callable[[Grasp], bool] | None = None) -> list[Grasp]:
    """Antipodal grasps on ``mesh`` (world frame), best first (contract in the module docstring).

    Each surface point casts a ray inward (within ``ray_spread`` of its friction cone around
    -normal) to the opposite surface; the pair is kept when the exit normal is within the friction
    cone of the axis and the width within ``[min_width, max_width - width_margin]``. Each pair
    gets ``approach_angles`` approach directions perpendicular to its axis, starting from the most
    top-down one; those tilted more than ``max_tilt`` from straight down, those whose open fingers
    reach below ``table_height + min_height_above_table`` and those whose approach or closing is
    blocked by the mesh are dropped. The TCP is the contacts' midpoint, backed off along -z by up
    to ``max_pad_shift`` (contacts toward the fingertips; ``info["pad_shift"]``) where that lifts
    the fingers clear of the table, open and closed to the width (``gripper.tip_advance``: the
    xArm's fingertips swing ~13 mm forward closing on a 3 cm handle lying on the table). Score, in [0, 1]: the weighted mean of alignment (mean
    contact-normal cosine, rescaled so the cone's edge is 0), centring (1 - distance from the
    centroid to the closing line / half the bounding diagonal), clearance (palm gap /
    ``clearance_scale``, capped at 1) and top-down (cosine of the approach to straight down,
    floored at 0). Candidates are ray-checked in order of their score bound (full
    clearance) until ``4 n`` are free, then picked by exact score; near-duplicates
    (``nms_distance``, ``nms_angle``) of a better grasp are dropped. With ``is_collision_free``
    at most ``max_collision_checks`` candidates are checked (fewer grasps are returned rather than
    sweeping every pair of an object boxed in by its neighbours).
    """
    cfg, n, g = config, _count(n, config.n_candidates), gripper
    obj = _prepare(mesh, table_height, rng)
    cos_cone = math.cos(math.atan(cfg.friction_coefficient))
    p, q, a, width, cos_p, cos_q = _antipodal_pairs(obj, cfg, g, rng)
    pair, z, R, flip = _approach_frames(a, cfg.approach_angles, cfg.max_tilt)
    c = 0.5 * (p + q)[pair]
    # back the TCP off along -z (contacts toward the fingertips) where the fingers, open or closed
    # to the width, reach the table; the contacts must stay on the closed pads
    deficit = table_height + cfg.min_height_above_table - _lowest_finger_z(R, c, g, width[pair])
    shift = np.where(deficit > 0, deficit / np.maximum(-z[:, 2], 1e-9), 0.0)
    keep = shift <= np.minimum(cfg.max_pad_shift, g.finger_depth / 2 + _advance(g, width[pair]) - _PAD_EDGE)
    pair, z, R, flip, shift = pair[keep], z[keep], R[keep], flip[keep], shift[keep]
    c = c[keep] - shift[:, None] * z

    # score terms, each in [0, 1]; clearance needs the sweep, so sweep in order of the score bound
    align = np.clip((0.5 * (cos_p + cos_q)[pair] - cos_cone) / max(1 - cos_cone, 1e-9), 0, 1)
    r = obj.centroid - c
    off = np.linalg.norm(r - np.einsum("ij,ij->i", r, a[pair])[:, None] * a[pair], axis=1)
    centre = 1 - np.minimum(1, off / obj.radius)
    top = np.maximum(0, -z[:, 2])
    w = np.array([cfg.w_align, cfg.w_centre, cfg.w_clearance, cfg.w_top]) / (
        cfg.w_align + cfg.w_centre + cfg.w_clearance + cfg.w_top)
    bound_order = np.argsort(-(w[0] * align + w[1] * centre + w[2] + w[3] * top), kind="stable")
    clearance = np.full(len(pair), np.nan)
    palm_gap = np.full(len(pair), np.nan)
    score = np.full(len(pair), -np.inf)
    cos_nms = math.cos(cfg.nms_angle)
    verdicts: dict[int, bool] = {}

    def close(i: int, kept: list[int]) -> bool:
        near = np.linalg.norm(c[kept] - c[i], axis=1) < cfg.nms_distance
        same_z = z[kept] @ z[i] >= cos_nms
        same_y = np.abs(R[kept, :, 1] @ R[i, :, 1]) >= cos_nms
        return bool(np.any(near & same_z & same_y))

    def accept(i: int, grasp: Grasp) -> bool:
        if i not in verdicts:
            if len(verdicts) >= cfg.max_collision_checks:
                return False
            verdicts[i] = bool(is_collision_free(grasp))
        return verdicts[i]

    def make(i: int) -> Grasp:
        k = pair[i]
        contacts = np.stack([q[k], p[k]] if flip[i] else [p[k], q[k]])
        gap = float(palm_gap[i])
        return Grasp(_pose(R[i], c[i]), float(width[k]), float(score[i]), contacts,
                     approach_offset=cfg.standoff, sampler="antipodal",
                     info={"pad_shift": float(shift[i]), "align": float(align[i]), "centre": float(centre[i]),
                           "clearance": float(clearance[i]), "top": float(top[i]),
                           "palm_gap": gap if np.isfinite(gap) else None,
                           "cone_angles": [float(np.arccos(np.clip(cos_p[k], -1, 1))),
                                           float(np.arccos(np.clip(cos_q[k], -1, 1)))]})

    swept, chunk, out = 0, _SWEEP_FACTOR * n, []
    while swept < len(pair):
        ids = bound_order[swept:swept + chunk]
        swept, chunk = swept + len(ids), 2 * chunk
        free, gap = _sweep(obj, R[ids], c[ids], width[pair[ids]], g, cfg.standoff, cfg.pad_tolerance)
        ids = ids[free]
        palm_gap[ids] = gap[free]
        clearance[ids] = np.minimum(1, gap[free] / cfg.clearance_scale)
        score[ids] = w[0] * align[ids] + w[1] * centre[ids] + w[2] * clearance[ids] + w[3] * top[ids]
        if np.isfinite(score).sum() < _SWEEP_FACTOR * n and swept < len(pair):
            continue
        order = [i for i in np.argsort(-score, kind="stable") if np.isfinite(score[i])]
        out = _select(order, make, n, accept if is_collision_free is not None else None,
                      close if cfg.nms_distance > 0 else None)
        if len(out) == n or len(verdicts) >= cfg.max_collision_checks:
            break
    return out


def sample_centroid(mesh: trimesh.Trimesh, config: CentroidConfig = CentroidConfig(),
                    gripper: GripperParams = GripperParams(), *, rng: np.random.Generator,
                    table_height: float, n: int | None = None,
                    is_collision_free: Callable[[Grasp], bool] | None = None) -> list[Grasp]:
    """The paper's grasps: perturbations of a top-down grasp at the mesh centroid, best first
    (contract in the module docstring).

    ``n * oversample`` TCP positions are drawn around the centroid (normal, ``translation_sigma``
    per axis) with a uniform yaw in [-pi/2, pi/2) and a tilt (normal, ``rotation_sigma``) about a
    random horizontal axis. The TCP is raised, if needed, until the open fingers clear the table
    (and, with ``clear_top``, the palm clears the mesh's top). The contacts are the first mesh hits
    of rays cast inward along the closing axis from both sides; a candidate is dropped when a ray
    misses, the open fingers do not enclose both contacts, or the width is outside
    ``[min_width, max_width - width_margin]``. Score: ``1 / (1 + d / translation_sigma)``, d the
    TCP's distance (m) from the centroid (with ``translation_sigma = 0``, d / 1 mm).
    """
    cfg, n = config, _count(n, config.n_candidates)
    obj = _prepare(mesh, table_height, rng)
    g = gripper
    m = n * cfg.oversample

    c = obj.centroid + rng.normal(0.0, cfg.translation_sigma, (m, 3))
    yaw = rng.uniform(-np.pi / 2, np.pi / 2, m)
    heading = rng.uniform(0.0, 2 * np.pi, m)
    tilt = rng.normal(0.0, cfg.rotation_sigma, m)
    R0 = Rotation.from_euler("z", yaw[:, None]).as_matrix() @ np.diag([1.0, -1.0, -1.0])
    axis = np.stack([np.cos(heading), np.sin(heading), np.zeros(m)], axis=1)
    R = Rotation.from_rotvec(tilt[:, None] * axis).as_matrix() @ R0
    R, _ = _frames(R[:, :, 1], R[:, :, 2])

    raise_by = np.maximum(0.0, table_height + cfg.min_height_above_table - _lowest_finger_z(R, c, g))
    if cfg.clear_top:
        half = g.max_width / 2
        palm = np.array([[sx * g.finger_width / 2, sy * half, -g.palm_clearance] for sx in (-1, 1) for sy in (-1, 1)])
        lowest_palm = c[:, 2] + (R[:, 2, :] @ palm.T).min(axis=1)
        raise_by = np.maximum(raise_by, obj.mesh.bounds[1, 2] + cfg.top_margin - lowest_palm)
    c[:, 2] += raise_by

    y = R[:, :, 1]
    L = 2 * obj.radius + np.linalg.norm(c - obj.centroid, axis=1)[:, None]
    t, face = obj.caster.cast(np.vstack([c - L * y, c + L * y]), np.vstack([y, -y]))
    s_minus, s_plus = t[:m] - L[:, 0], L[:, 0] - t[m:]             # contacts' coordinates along y
    hits = (face[:m] >= 0) & (face[m:] >= 0)
    width = s_plus - s_minus
    ok = (hits & (s_minus >= -g.max_width / 2) & (s_plus <= g.max_width / 2)
          & (width >= g.min_width) & (width <= g.max_width - cfg.width_margin))
    dist = np.linalg.norm(c - obj.centroid, axis=1)
    score = 1.0 / (1.0 + dist / max(cfg.translation_sigma, 1e-3))
    order = [i for i in np.argsort(-score, kind="stable") if ok[i]]

    def make(i: int) -> Grasp:
        contacts = np.stack([c[i] + s_minus[i] * y[i], c[i] + s_plus[i] * y[i]])
        return Grasp(_pose(R[i], c[i]), float(width[i]), float(score[i]), contacts,
                     approach_offset=cfg.standoff, sampler="centroid",
                     info={"offset": float(dist[i]), "tilt": float(abs(tilt[i])),
                           "raised": float(raise_by[i])})

    accept = None if is_collision_free is None else (lambda i, grasp: is_collision_free(grasp))
    return _select(order, make, n, accept)


#: Grasp samplers by config name.
SAMPLERS: dict[str, Callable[..., list[Grasp]]] = {"antipodal": sample_antipodal, "centroid": sample_centroid}
#: Each sampler's config dataclass, by the same names.
SAMPLER_CONFIGS: dict[str, type] = {"antipodal": AntipodalConfig, "centroid": CentroidConfig}
