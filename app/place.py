"""Where a carried object goes into the bin: a height map of the bin as the twin has it, and hand
poses over it ranked deepest first, then closest to a corner (deepest-bottom-left packing).

The bin is gridded in its own frame (``cell`` metres; x along its inner length, z up from its inner
floor) over the inner area and ``reach`` beyond it on every side. Two maps of how high something
stands in each cell:

- for the **object**: the floor and what the twin has there (the surfaces of its bodies' convex
  parts, sampled), inside the inner area less ``gap`` to the walls; nowhere else (the carried
  footprint must lie inside, away from the walls, to be lowered in past the rim);
- for the **hand**: the same, with the walls standing at the rim and the table around the bin.

For a hand pose (the grasp's orientation turned by a yaw about the vertical) the carried object's
and the hand's lowest points per cell relative to the TCP (sampled surfaces) give, at every TCP cell,
how high the TCP is when the first of them touches down, lowered straight: there the object would
rest if let go (as far as a straight drop can tell; it may still tip). Poses are ranked by the
height of the carried object's centre at rest, plus ``corner_weight`` times how far its footprint
stays from the nearest wall along each axis (a corner costs nothing), or along the bin's short axis
from the long wall away from the robot: deep first, packed into the back corners and along the
back wall, so that the middle and the front stay free for what comes later (a hammer lying along
the bin) and the hand does not pass over what it placed. Each kept pose puts the TCP where
the object's lowest point is ``clearance`` above the rim or above where it would rest, whichever is
higher; the pick lowers it from there.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from perception.transforms import transform_points

#: surface samples per square metre of a body's collision mesh (about one per 0.25 cm^2)
SAMPLE_DENSITY = 40000.0
#: m of rest height that one square metre of footprint box (along the bin's axes) costs: a box turned
#: square to the walls (0.012 m^2 for the dev set's cracker box standing) before one turned 45 deg (0.028)
AREA_WEIGHT = 1.0
#: the hand's surface is sampled up to this far behind the TCP (m; what can come down on something)
HAND_REACH = 0.12


@dataclass(frozen=True)
class BinMap:
    """Support heights (bin frame z, m) per cell: ``obj`` for the carried object (inf where it may
    not go), ``hand`` for the hand; cell (i, j) is centred at ``origin + (i, j) * cell`` (bin frame
    x, y)."""

    cell: float
    origin: np.ndarray
    obj: np.ndarray
    hand: np.ndarray
    inner: np.ndarray  # (2,) inner half extents less the gap (bin frame x, y)


def surface_points(mesh: trimesh.Trimesh, density: float = SAMPLE_DENSITY, minimum: int = 200) -> np.ndarray:
    """Points on ``mesh``'s surface (its vertices and a seeded, area-weighted sample)."""
    n = int(max(minimum, min(20000, mesh.area * density)))
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=0)
    return np.vstack([np.asarray(mesh.vertices), pts])


def bin_map(scene, meshes_world, *, cell: float = 0.01, gap: float = 0.02, reach: float = 0.12) -> BinMap:
    """The bin's height maps (module notes) from the world-frame meshes of what stands there."""
    T_bin = scene.T_world_bin
    half = scene.bin_inner_extents[:2] / 2
    table = scene.table_height - T_bin[2, 3]  # the table top in the bin frame (below its floor)
    n = np.ceil((half + reach) / cell).astype(int)
    origin = -n * cell
    xs = origin[0] + cell * np.arange(2 * n[0] + 1)
    ys = origin[1] + cell * np.arange(2 * n[1] + 1)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    hand = np.full(X.shape, -np.inf)
    centres = transform_points(T_bin, np.c_[X.ravel(), Y.ravel(), np.zeros(X.size)])
    for box in scene.boxes:  # the table, the bin's floor and walls: their tops
        local = transform_points(np.linalg.inv(box.T_world_box), centres)
        over = np.all(np.abs(local[:, :2]) <= box.half_extents[:2] + cell / 2, axis=1).reshape(X.shape)
        top = (box.T_world_box @ np.r_[0.0, 0.0, box.half_extents[2], 1.0])[2] - T_bin[2, 3]
        hand[over] = np.maximum(hand[over], top)
    hand[~np.isfinite(hand)] = table - 1.0  # off the table: the floor, far below
    for mesh in meshes_world:
        p = transform_points(np.linalg.inv(T_bin), surface_points(mesh))
        ij = np.round((p[:, :2] - origin) / cell).astype(int)
        ok = np.all((ij >= 0) & (ij < hand.shape), axis=1)
        np.maximum.at(hand, (ij[ok, 0], ij[ok, 1]), p[ok, 2])
    free = half - gap
    keep = (np.abs(X) <= free[0]) & (np.abs(Y) <= free[1])
    obj = np.where(keep, hand, np.inf)
    return BinMap(cell, origin, obj, hand, free)


def _profile(points: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Per cell offset (k, 2) from the TCP, the lowest point's z (k,) relative to the TCP."""
    ij = np.round(points[:, :2] / cell).astype(np.int64)
    k = 1 << 20  # one integer key per cell (np.unique over rows sorts far slower)
    keys, inv = np.unique((ij[:, 0] + k // 2) * k + ij[:, 1] + k // 2, return_inverse=True)
    low = np.full(len(keys), np.inf)
    np.minimum.at(low, inv.ravel(), points[:, 2])
    return np.c_[keys // k - k // 2, keys % k - k // 2], low


def _rest(grid: np.ndarray, cells: np.ndarray, low: np.ndarray, pad_value: float) -> np.ndarray:
    """For every TCP cell of ``grid``, the TCP's height when the profile (cells, low) touches down."""
    pad = int(np.abs(cells).max()) if len(cells) else 0
    G = np.pad(grid, pad, constant_values=pad_value)
    nx, ny = grid.shape
    out = np.full(grid.shape, -np.inf)
    for (di, dj), b in zip(cells, low):
        np.maximum(out, G[pad + di:pad + di + nx, pad + dj:pad + dj + ny] - b, out=out)
    return out


def place_poses(scene, bmap: BinMap, T_world_tcp: np.ndarray, carried_world: np.ndarray, hand_tcp: np.ndarray, *,
                yaws: np.ndarray, clearance: float, corner_weight: float = 0.1, per_yaw: int = 12,
                spacing: float = 0.03, robot_xy=None) -> tuple[list[np.ndarray], list[float], dict]:
    """Hand poses over the bin, cheapest first (module notes), and what they cost.

    ``T_world_tcp``: the hand at the grasp; ``carried_world`` (n, 3): points on the carried object
    (world, at the grasp); ``hand_tcp`` (m, 3): points on the hand (TCP frame). Each yaw keeps its
    ``per_yaw`` cheapest TCP cells at least ``spacing`` apart. With ``robot_xy`` (the robot base's
    world x, y) the corners counted are those of the long wall away from the robot: the bin fills
    from its back, and the hand reaches later spots without passing over what it placed. Returns (poses, costs, info) with
    ``info``: the best predicted rest (``centre_z``, ``top_z``, bin frame) and the number of yaws
    whose footprint fits at all."""
    T_bin = scene.T_world_bin
    R_bin = T_bin[:3, :3]
    rim = float(scene.bin_inner_extents[2])
    obj_tcp = (carried_world - T_world_tcp[:3, 3]) @ T_world_tcp[:3, :3]  # TCP frame
    centre_tcp = obj_tcp.mean(0)
    hand_tcp = hand_tcp[hand_tcp[:, 2] > -HAND_REACH] if len(hand_tcp) else hand_tcp  # z: the approach
    back = None  # (axis, sign): the wall the corners are counted on along the bin's short axis
    if robot_xy is not None:
        short = int(np.argmin(scene.bin_inner_extents[:2]))
        robot_bin = transform_points(np.linalg.inv(T_bin), np.array([[*robot_xy, T_bin[2, 3]]]))[0]
        back = (short, -1.0 if robot_bin[short] > 0 else 1.0)
    cand, cost = [], []
    info = {"fits": 0, "centre_z": None, "top_z": None}
    for yaw in yaws:
        R = Rotation.from_euler("z", yaw).as_matrix() @ T_world_tcp[:3, :3]  # the hand over the bin
        Rb = R_bin.T @ R  # TCP axes in the bin frame
        po = obj_tcp @ Rb.T
        ph = hand_tcp @ Rb.T
        oc, ol = _profile(po, bmap.cell)
        rest = _rest(bmap.obj, oc, ol, np.inf)
        if len(ph):
            hc, hl = _profile(ph, bmap.cell)
            rest = np.maximum(rest, _rest(bmap.hand, hc, hl, scene.table_height - T_bin[2, 3]))
        if not np.isfinite(rest).any():
            continue
        info["fits"] += 1
        lo, hi = po[:, :2].min(0), po[:, :2].max(0)
        nx, ny = rest.shape
        I, J = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
        X = bmap.origin[0] + bmap.cell * I
        Y = bmap.origin[1] + bmap.cell * J
        walls = []
        for k, P in enumerate((X, Y)):  # the footprint's distance from the wall at -inner and at +inner
            near, far = P + lo[k] + bmap.inner[k], bmap.inner[k] - P - hi[k]
            walls.append(np.minimum(near, far) if back is None or back[0] != k else (far if back[1] > 0 else near))
        wall_x, wall_y = walls
        centre_z = rest + float((centre_tcp @ Rb.T)[2])
        area = float(np.prod(hi - lo))  # the footprint's box along the bin's axes: square to the walls
        c = centre_z + corner_weight * (np.maximum(wall_x, 0) + np.maximum(wall_y, 0)) + AREA_WEIGHT * area
        c[~np.isfinite(rest)] = np.inf
        flat = np.argsort(c, axis=None)
        kept: list[tuple[int, int]] = []
        for f in flat:
            if not np.isfinite(c.flat[f]) or len(kept) >= per_yaw:
                break
            i, j = divmod(int(f), ny)
            if any((i - a) ** 2 + (j - b) ** 2 < (spacing / bmap.cell) ** 2 for a, b in kept):
                continue
            kept.append((i, j))
            z_tcp = max(rest[i, j] + ol.min(), rim) + clearance - ol.min()  # the lowest point above both
            p_bin = np.array([X[i, j], Y[i, j], z_tcp])
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = transform_points(T_bin, p_bin[None])[0]
            cand.append(T)
            cost.append(float(c[i, j]) + abs(float(yaw)) * 1e-4)
            if info["centre_z"] is None or centre_z[i, j] < info["centre_z"]:
                info["centre_z"] = float(centre_z[i, j])
                info["top_z"] = float(rest[i, j] + po[:, 2].max())
    order = np.argsort(cost, kind="stable")
    return [cand[k] for k in order], [cost[k] for k in order], info
