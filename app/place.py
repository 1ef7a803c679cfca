"""Where a carried object goes into the bin: a height map of the bin as the twin has it, and hand
poses over it ranked deepest first, then closest to a corner (deepest-bottom-left packing).

The bin is gridded in its own frame (``cell`` metres; x along its inner length, z up from its inner
floor) over the inner area and ``reach`` beyond it on every side. Two maps of how high something
stands in each cell (the highest sampled surface point there, so a cell is at least as high as
what stands in it):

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
the bin) and the hand does not pass over what it placed. Where the object's centre would rest
above the rim (on a full bin's pile) the walls no longer hold it and the term turns round: how
close the footprint comes to any wall costs, so it goes down in the middle of the pile. How far
its top would stand above the rim costs too (``top_weight``: a cracker box left standing in a
corner is the tower a hammer later lies on, out of the bin), and a centre more than
``centre_limit`` above the rim, or a centre outside the box of the footprint's cells that would
bear it (it tips off them), is taken only where nothing else fits. Each kept pose puts the TCP where
the object's lowest point is ``clearance`` above the rim or above where it would rest, whichever is
higher; the pick lowers it from there.

A tall object (standing more than ``topple_above`` over the rim) is also offered **pushed over**:
put down standing, let go, and pushed at its top by the trailing finger as the open hand moves
along its closing axis, it tips over its bottom edge. Its points turned +90 deg over that edge are
scored as above where they would lie (within ``TOPPLED_GAP`` of the walls, not ``gap``: it tips
over inside the bin, it is not lowered past the rim lying), and the hand's way must clear the
map; a lying chips can or cracker box leaves the bin's volume to the next objects that a standing
one fills above the rim. It must be borne where it is let go standing as well as where it lies,
and, where it would roll lying (its standing footprint round, :data:`ROLLING_ROUNDNESS`), lie
with its centre below the rim (else it costs as tipping: taken only where nothing else fits; a
can lying on the pile rolls; a cracker box or a drill pushed over on the pile lies lower and
steadier than left standing there).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from perception.transforms import transform_points

#: surface samples per square metre of a body's collision mesh (about one per 0.25 cm^2)
SAMPLE_DENSITY = 40000.0
#: m of rest height that one square metre of footprint box (along the bin's axes) costs: a box turned
#: square to the walls (0.012 m^2 for the dev set's cracker box standing) before one turned 45 deg (0.028)
AREA_WEIGHT = 1.0
#: m the map reaches beyond the bin's inner area on every side: where the hand may come down over
#: the walls and what stands beside the bin
MAP_REACH = 0.12
#: m, the TCP is tried this far outside the bin's inner area at most (what hangs from it must be inside)
TCP_REACH = 0.05
#: m of cost on a pose whose object's centre would rest more than ``centre_limit`` over the rim:
#: taken only where nothing else fits
OVER_LIMIT_COST = 1.0
#: m of cost on a pose where the object would rest on supports to one side of its centre (it tips
#: off them when let go: a chips can stood on the edge of a can fell over the wall): taken only
#: where nothing else fits
TIPPING_COST = 1.0
#: a standing object whose footprint is at least this round (:func:`footprint_roundness`) rolls
#: once pushed over: the registered meshes of the records' chips cans gave 1.0 (one in ten under
#: 0.99), their mustard bottles 0.63-0.94, drills 0.58-0.86, cracker boxes 0.47-0.78
ROLLING_ROUNDNESS = 0.95
#: m, cells of the footprint within this of where it rests bear it (the map's noise, a tilt)
SUPPORT_TOL = 0.01
#: m, the centre must lie this far inside the box of the cells that bear it
SUPPORT_MARGIN = 0.01
#: m, a pushed-over object's footprint lying is kept this far inside the bin's inner walls (not
#: ``gap``: it is not lowered past the rim lying, it tips over inside; the map's noise)
TOPPLED_GAP = 0.005
#: observed points a height-map cell needs for the camera's view to set its height
OBSERVED_MIN_POINTS = 3
#: cheapest cells per yaw among which the kept ones are chosen at least ``spacing`` apart
NMS_POOL = 300
#: the hand's surface is sampled up to this far behind the TCP (m; what can come down on something)
HAND_REACH = 0.12
#: m over the bin's floor, a height-map cell at most this high is room on the floor (``room_weight``:
#: the map's noise; a banana lying stands 3.6 cm)
ROOM_HEIGHT = 0.02
#: the largest maximal free rectangles of the bin's floor that ``room_weight`` counts (a cluttered
#: floor has a few dozen)
MAX_RECTANGLES = 256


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


def bin_view(scene, points_world: np.ndarray, *, margin: float = 0.01, above: float = 0.4) -> np.ndarray:
    """The points of a frame (world, (N, 3)) that lie over the bin's inner area, ``margin`` inside
    its walls, from its floor up to ``above`` over its rim, in the bin frame: what the camera sees
    of the bin's contents (:func:`bin_map`'s ``observed``)."""
    p = transform_points(np.linalg.inv(scene.T_world_bin), np.asarray(points_world, float).reshape(-1, 3))
    half = scene.bin_inner_extents[:2] / 2 - margin
    keep = (np.all(np.abs(p[:, :2]) <= half, axis=1) & (p[:, 2] >= -0.005)
            & (p[:, 2] <= scene.bin_inner_extents[2] + above))
    return p[keep]


def bin_map(scene, meshes_world, *, cell: float = 0.01, gap: float = 0.02, reach: float = MAP_REACH,
            observed: np.ndarray | None = None, min_points: int = OBSERVED_MIN_POINTS) -> BinMap:
    """The bin's height maps (module notes) from the world-frame meshes of what stands there.

    ``observed`` (bin frame, :func:`bin_view`): where the camera saw at least ``min_points`` points
    in a cell, its height is theirs (the 90th percentile: depth noise), not the meshes': the twin's
    bodies in the bin stand where they were let go and dropped straight down onto convex parts,
    higher than what settled there (a hammer predicted 20 cm up rests at 10)."""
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
    if observed is not None and len(observed):
        ij = np.round((observed[:, :2] - origin) / cell).astype(np.int64)
        ok = np.all((ij >= 0) & (ij < hand.shape), axis=1)
        key, z = ij[ok, 0] * hand.shape[1] + ij[ok, 1], observed[ok, 2]
        order = np.lexsort((z, key))
        key, z = key[order], z[order]
        cells, start, count = np.unique(key, return_index=True, return_counts=True)
        seen = count >= min_points
        top = z[start + np.floor(0.9 * (count - 1)).astype(np.int64)]
        hand.flat[cells[seen]] = top[seen]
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


def _lowest(points: np.ndarray, down: np.ndarray, cell: float) -> np.ndarray:
    """The points lowest along ``down`` (unit) in each ``cell``-wide column about it."""
    if not len(points):
        return points
    e1 = np.cross(down, [1.0, 0.0, 0.0] if abs(down[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(down, e1)
    ij = np.floor(np.c_[points @ e1, points @ e2] / cell).astype(np.int64)
    k = 1 << 20
    keys = (ij[:, 0] + k // 2) * k + ij[:, 1] + k // 2
    depth = points @ down
    order = np.lexsort((-depth, keys))  # by column, the lowest (deepest along down) first
    first = np.r_[True, keys[order][1:] != keys[order][:-1]]
    return points[order[first]]


def _lifted(grid: np.ndarray, cells: np.ndarray, low: np.ndarray, pad_value: float,
            window: tuple[slice, slice] | None = None) -> tuple[tuple[slice, slice], np.ndarray]:
    """The TCP cells looked at (``window``, else all of ``grid``) and (k, h, w): per profile cell
    (di, dj) of (cells, low), from each of them, the height of ``grid`` under it (padded with
    ``pad_value``) less its lowest point: the TCP's height where that cell touches down. Shared by
    :func:`_rest` and :func:`_supported` (one gather, not a Python loop over the cells)."""
    wi, wj = window or (slice(0, grid.shape[0]), slice(0, grid.shape[1]))
    h, w = wi.stop - wi.start, wj.stop - wj.start
    if not len(cells):
        return (wi, wj), np.zeros((0, h, w))
    pad = int(np.abs(cells).max())
    G = np.pad(grid, pad, constant_values=pad_value)
    rows = (pad + wi.start + cells[:, 0])[:, None] + np.arange(h)
    cols = (pad + wj.start + cells[:, 1])[:, None] + np.arange(w)
    H = G[rows[:, :, None], cols[:, None, :]]
    H -= np.asarray(low, float)[:, None, None]
    return (wi, wj), H


def _rest(shape: tuple[int, int], window: tuple[slice, slice], H: np.ndarray) -> np.ndarray:
    """For every TCP cell of a grid of ``shape`` (in ``window``; -inf outside it), the TCP's height
    when the profile touches down (``H`` from :func:`_lifted`)."""
    out = np.full(shape, -np.inf)
    if len(H):
        out[window] = H.max(0)
    return out


def _supported(shape: tuple[int, int], window: tuple[slice, slice], H: np.ndarray, cells: np.ndarray,
               rest: np.ndarray, centre: np.ndarray, tol: float = SUPPORT_TOL, margin: float = 0.0) -> np.ndarray:
    """For every TCP cell, whether the profile (``cells``; ``H`` from :func:`_lifted`) resting at
    ``rest`` (:func:`_rest`) has its ``centre`` (2,) (cells, from the TCP: where its weight acts)
    ``margin`` (cells) inside the box of the cells that bear it (those within ``tol`` of touching):
    False where it would tip off one side."""
    out = np.ones(shape, bool)
    bears = H >= (rest[window] - tol)
    inside = np.ones(bears.shape[1:], bool)
    for k in range(2):
        d = cells[:, k].astype(float)[:, None, None]
        lo = np.where(bears, d, np.inf).min(0, initial=np.inf)
        hi = np.where(bears, d, -np.inf).max(0, initial=-np.inf)
        inside &= (lo + margin <= centre[k]) & (centre[k] <= hi - margin)
    out[window] = inside
    return out


@dataclass(frozen=True)
class PlacePose:
    """A hand pose over the bin (its lowest point ``clearance`` above the rim or what it would rest
    on), what it costs, and for a tall object to be pushed over after its release: ``push`` (3,)
    the hand's straight move (world, m), ``pivot`` (3,) a point on the bottom edge it tips about,
    from the TCP (world axes; the hand holds it there down to the release) and ``axis`` (3,) the
    world axis it turns +90 deg about. ``centre_z`` / ``top_z``: the object's centre and top at
    rest as the map predicts (bin frame, m; NaN where not predicted)."""

    T_world_tcp: np.ndarray
    cost: float
    push: np.ndarray | None = None
    pivot: np.ndarray | None = None
    axis: np.ndarray | None = None
    centre_z: float = float("nan")
    top_z: float = float("nan")

    def toppled(self, T_world_obj: np.ndarray, T_world_tcp: np.ndarray) -> np.ndarray:
        """The object's pose ``T_world_obj``, released with the hand at ``T_world_tcp``, turned
        over its edge (unchanged without a push)."""
        if self.push is None:
            return T_world_obj
        pivot = np.asarray(T_world_tcp, float)[:3, 3] + self.pivot
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec(np.pi / 2 * self.axis).as_matrix()
        T[:3, 3] = pivot - T[:3, :3] @ pivot
        return T @ T_world_obj


def footprint_rect(points: np.ndarray) -> tuple[float, float, float]:
    """The smallest rectangle around the points' footprint (their x, y; ``cv2.minAreaRect``):
    (short side, long side, m; the turn of its sides about the vertical, deg)."""
    (_, _), (a, b), angle = cv2.minAreaRect(np.ascontiguousarray(np.asarray(points)[:, :2], np.float32))
    return min(float(a), float(b)), max(float(a), float(b)), float(angle)


def aligned_yaws(carried_world: np.ndarray, T_world_bin: np.ndarray) -> np.ndarray:
    """(4,) turns of the hand about the vertical (rad, in [-pi, pi)) that set the smallest rectangle
    around the carried points' footprint (``carried_world`` (n, 3), at the grasp) square to the
    bin's walls, a quarter turn apart: a hammer 33 cm long fits the 36 cm the wall gaps leave it only
    along the bin within a few degrees, which turns 22.5 deg apart miss by up to 11 (it found no
    room in the empty bin)."""
    angle = footprint_rect(carried_world)[2]
    bin_yaw = float(np.arctan2(T_world_bin[1, 0], T_world_bin[0, 0]))
    yaws = bin_yaw - np.deg2rad(angle) + np.pi / 2 * np.arange(4)
    return (yaws + np.pi) % (2 * np.pi) - np.pi


def footprint_roundness(points: np.ndarray) -> float:
    """How round the points' footprint (their x, y) is: 4 pi area / perimeter^2 of its convex hull,
    1 for a circle (pi / 4 for a square; 0 for fewer than three points or a line). A standing
    object with a round footprint lies as a cylinder once pushed over, and rolls."""
    xy = np.ascontiguousarray(np.asarray(points, float)[:, :2], np.float32)
    if len(xy) < 3:
        return 0.0
    hull = cv2.convexHull(xy)
    perimeter = cv2.arcLength(hull, True)
    return float(4 * np.pi * cv2.contourArea(hull) / perimeter ** 2) if perimeter > 0 else 0.0


def smallest_silhouette(mesh: trimesh.Trimesh, cell: float = 0.003) -> float:
    """The least area (m^2) of ``mesh``'s silhouettes seen along the three axes of its oriented
    bounding box: what it shows of itself from above at least, lying on any of its sides. Its
    smallest face for a box; less for a shape that fills its box partly (over 1147 recorded
    arrivals, the registered drills gave a median 0.70 of their boxes' smallest face, cans 0.80,
    cracker boxes 0.96). Surface points
    (:func:`surface_points`, 4 per ``cell``^2 at least) marked on a ``cell`` grid and closed; the
    cells on its edge count half (the points of the sides seen edge-on mark a row of cells across
    the outline: +20 % on a 6 x 16 cm face at 3 mm)."""
    try:
        T = mesh.bounding_box_oriented.primitive.transform
    except Exception:  # a degenerate hull: the world axes
        T = np.eye(4)
    P = (surface_points(mesh, density=4.0 / cell ** 2) - T[:3, 3]) @ T[:3, :3]  # box frame
    kernel = np.ones((3, 3), np.uint8)
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    areas = []
    for k in range(3):
        Pk = np.delete(P, k, axis=1)  # seen along axis k
        ij = np.floor((Pk - Pk.min(0)) / cell).astype(np.intp)
        grid = np.zeros(tuple(ij.max(0) + 5), np.uint8)  # 2 empty cells around: the closing's erosion
        grid[ij[:, 0] + 2, ij[:, 1] + 2] = 1                 # counts what lies past the border as set
        filled = cv2.morphologyEx(grid, cv2.MORPH_CLOSE, kernel)
        inner = cv2.erode(filled, cross)
        areas.append((float(filled.sum()) - 0.5 * float(filled.sum() - inner.sum())) * cell * cell)
    return min(areas)


def free_rectangles(free: np.ndarray) -> np.ndarray:
    """(k, 4) the maximal axis-aligned rectangles of True cells of ``free`` (n, m) bool, as inclusive
    cell ranges [row0, row1, col0, col1], largest first: per bottom row and leftmost column, the
    widest rectangle the runs of free cells above allow at each width (vectorised over rows), kept
    where it cannot grow down, left or right (its height is the most the runs allow)."""
    free = np.asarray(free, bool)
    n, m = free.shape
    if not free.any():
        return np.zeros((0, 4), np.int64)
    runs = np.zeros((n + 1, m + 1), np.int64)  # a row and a column of 0 past the ends: nothing grows there
    for r in range(n):
        runs[r, :m] = np.where(free[r], runs[r - 1, :m] + 1, 0)  # (row -1 is the zero row past the end)
    out = []
    rows = np.arange(n)[:, None]
    for left in range(m):
        low = np.minimum.accumulate(runs[:, left:m], axis=1)  # (n + 1, m - left): height at each width
        w = np.arange(1, m - left + 1)[None, :]
        h = low[:n]  # the rectangle with bottom row r and columns left .. left + w - 1 is h[r, w - 1] high
        ok = h > 0
        ok &= low[1:n + 1] < h + 1                                     # not downward (the next row's runs)
        ok &= (runs[:n, left - 1:left] < h) if left else True          # nor to the left
        ok &= runs[rows, left + w] < h                                 # nor to the right
        r, k = np.nonzero(ok)
        out.append(np.c_[r - h[r, k] + 1, r, np.full(len(r), left), left + k])
    rects = np.vstack(out)
    area = (rects[:, 1] - rects[:, 0] + 1) * (rects[:, 3] - rects[:, 2] + 1)
    return rects[np.argsort(-area, kind="stable")]


def room_left(rects: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(k,) cells in the largest free rectangle left where the box of cells ``boxes`` (k, 4)
    [row0, row1, col0, col1] is taken: of each of ``rects`` (:func:`free_rectangles`) it meets,
    the largest of the four parts beside the box; those it misses stay whole. Exact for all of
    the maximal rectangles: the largest free rectangle clear of the box lies in one of them, on
    one side of the box (fewer, as ``MAX_RECTANGLES`` keeps, give a lower bound)."""
    if not len(rects):
        return np.zeros(len(boxes))
    R = rects[None, :, :].astype(float)
    B = np.asarray(boxes, float)[:, None, :]
    rows, cols = R[..., 1] - R[..., 0] + 1, R[..., 3] - R[..., 2] + 1
    meets = ((B[..., 0] <= R[..., 1]) & (B[..., 1] >= R[..., 0]) & (B[..., 2] <= R[..., 3]) & (B[..., 3] >= R[..., 2]))
    parts = np.maximum.reduce([np.clip(B[..., 0] - R[..., 0], 0, None) * cols,   # above the box
                               np.clip(R[..., 1] - B[..., 1], 0, None) * cols,   # below it
                               np.clip(B[..., 2] - R[..., 2], 0, None) * rows,   # left of it
                               np.clip(R[..., 3] - B[..., 3], 0, None) * rows])  # right of it
    return np.where(meets, parts, rows * cols).max(1)


def _toppled(po: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Points ``po`` (TCP-relative, bin axes) of an object standing on its lowest points turned
    +90 deg over its bottom edge furthest along the horizontal unit ``u``: (points, pivot's
    offset along u, pivot's z)."""
    s = po[:, :2] @ u[:2]
    bottom = po[:, 2] <= po[:, 2].min() + 0.01
    s_p, z_p = float(s[bottom].max()), float(po[:, 2].min())
    out = po.copy()
    out[:, :2] += np.outer((s_p + (po[:, 2] - z_p)) - s, u[:2])
    out[:, 2] = z_p + (s_p - s)
    return out, s_p, z_p


def place_poses(scene, bmap: BinMap, T_world_tcp: np.ndarray, carried_world: np.ndarray, hand_tcp: np.ndarray, *,
                yaws: np.ndarray, clearance: float, corner_weight: float = 0.1, per_yaw: int = 12,
                spacing: float = 0.03, robot_xy=None, topple_above: float | None = None,
                push_extra: float = 0.03, top_weight: float = 0.0, centre_limit: float = np.inf,
                room_weight: float = 0.0) -> tuple[list[PlacePose], dict]:
    """Hand poses over the bin, cheapest first (module notes).

    ``T_world_tcp``: the hand at the grasp; ``carried_world`` (n, 3): points on the carried object
    (world, at the grasp); ``hand_tcp`` (m, 3): points on the hand (TCP frame). Each yaw keeps its
    ``per_yaw`` cheapest TCP cells at least ``spacing`` apart. With ``robot_xy`` (the robot base's
    world x, y) the corners counted are those of the long wall away from the robot: the bin fills
    from its back, and the hand reaches later spots without passing over what it placed.

    With ``topple_above`` (m), an object that would stand more than that above the rim on the
    bin's floor is also offered pushed over: put down standing, released, and pushed along the
    closing axis (the other way is another yaw) by its thickness that way plus ``push_extra``, it
    tips over its bottom edge and comes to rest lying where the map has room (its centre, corner
    and box then count lying; the hand's push path must clear the map). Returns (poses, info) with
    ``info``: the best predicted rest (``centre_z``, ``top_z``, bin frame), the number of yaws
    whose footprint fits at all and of pushed-over poses kept.

    With ``room_weight`` (m of cost per m^2), each kept pose also costs the room it takes from the
    largest free rectangle of the bin's floor (cells of the map at most :data:`ROOM_HEIGHT` high,
    :func:`free_rectangles`, less the box of the object's footprint where it rests,
    :func:`room_left`), at every cell before the cheapest are kept: a pose in a
    pocket beside what lies there costs nothing, one that cuts the free floor in two costs the
    most; what comes later, unknown (a hammer 33 cm long needs a lane along the bin), keeps its
    room."""
    T_bin = scene.T_world_bin
    R_bin = T_bin[:3, :3]
    rim = float(scene.bin_inner_extents[2])
    table = scene.table_height - T_bin[2, 3]
    obj_tcp = (carried_world - T_world_tcp[:3, 3]) @ T_world_tcp[:3, :3]  # TCP frame
    rolls = topple_above is not None and footprint_roundness(carried_world) >= ROLLING_ROUNDNESS
    hand_tcp = hand_tcp[hand_tcp[:, 2] > -HAND_REACH] if len(hand_tcp) else hand_tcp  # z: the approach
    # turning about the vertical keeps what is lowest: the points lowest per column, once
    down = T_world_tcp[:3, :3].T @ np.array([0.0, 0.0, -1.0])
    obj_low, hand_low = _lowest(obj_tcp, down, bmap.cell / 2), _lowest(hand_tcp, down, bmap.cell / 2)
    back = None  # (axis, sign): the wall the corners are counted on along the bin's short axis
    if robot_xy is not None:
        short = int(np.argmin(scene.bin_inner_extents[:2]))
        robot_bin = transform_points(np.linalg.inv(T_bin), np.array([[*robot_xy, T_bin[2, 3]]]))[0]
        back = (short, -1.0 if robot_bin[short] > 0 else 1.0)
    nx, ny = bmap.obj.shape
    # the TCP over the inner area or near it (the footprint must lie inside, and it hangs from the TCP)
    lo_ij = np.maximum(np.floor((-bmap.inner - TCP_REACH - bmap.origin) / bmap.cell).astype(int), 0)
    hi_ij = np.minimum(np.ceil((bmap.inner + TCP_REACH - bmap.origin) / bmap.cell).astype(int) + 1, [nx, ny])
    window = (slice(lo_ij[0], hi_ij[0]), slice(lo_ij[1], hi_ij[1]))
    I, J = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    X = bmap.origin[0] + bmap.cell * I
    Y = bmap.origin[1] + bmap.cell * J
    # where a pushed-over object may lie: the inner area less TOPPLED_GAP (the hand's map is the
    # object's inside it)
    inner_half = scene.bin_inner_extents[:2] / 2 - TOPPLED_GAP
    lying = np.where((np.abs(X) <= inner_half[0]) & (np.abs(Y) <= inner_half[1]), bmap.hand, np.inf)
    rects, room0, r0 = None, 0.0, None
    if room_weight > 0:  # the bin's inner area of the map: where room on its floor is counted
        ri, rj = (np.flatnonzero(np.isfinite(lying).any(axis=a)) for a in (1, 0))
        r0 = np.array([ri.min(), rj.min()])
        rects = free_rectangles(lying[ri.min():ri.max() + 1, rj.min():rj.max() + 1] <= ROOM_HEIGHT)[:MAX_RECTANGLES]
        room0 = float(np.prod(rects[0, 1::2] - rects[0, ::2] + 1)) if len(rects) else 0.0  # the largest

    def room_cost(c: np.ndarray, foot: np.ndarray) -> np.ndarray:
        """``c`` plus, at each cell, ``room_weight`` times the room a footprint (profile cells
        ``foot`` from the TCP; its box) resting there takes from the largest free rectangle."""
        if rects is None or not len(rects):
            return c
        k = np.flatnonzero(np.isfinite(c))
        i, j = np.divmod(k, c.shape[1])
        lo, hi = foot.min(0) - r0, foot.max(0) - r0
        left = room_left(rects, np.c_[i + lo[0], i + hi[0], j + lo[1], j + hi[1]])
        out = c.copy()
        out.flat[k] += room_weight * (room0 - left) * bmap.cell ** 2
        return out

    def score(rest: np.ndarray, pts: np.ndarray, steady: np.ndarray, above_rim: float = 0.0
              ) -> tuple[np.ndarray, np.ndarray]:
        """(cost, centre z) per TCP cell of an object ``pts`` (TCP-relative) resting at ``rest``,
        ``steady`` where it would not tip off its supports; ``above_rim`` m more where its centre
        would rest above the rim."""
        lo, hi = pts[:, :2].min(0), pts[:, :2].max(0)
        walls, middle = [], 0.0
        for k, P in enumerate((X, Y)):  # the footprint's distance from the wall at -inner and at +inner
            near, far = P + lo[k] + bmap.inner[k], bmap.inner[k] - P - hi[k]
            walls.append(np.minimum(near, far) if back is None or back[0] != k else (far if back[1] > 0 else near))
            middle = middle + bmap.inner[k] - np.clip(np.minimum(near, far), 0, bmap.inner[k])
        centre_z = rest + float(pts[:, 2].mean())
        area = float(np.prod(hi - lo))  # the footprint's box along the bin's axes: square to the walls
        # the walls hold what rests below their top; an object left on the pile above it slides or
        # tips over the wall it lies against: there the middle, away from every wall, costs least
        wall_cost = np.where(centre_z > rim, middle, np.maximum(walls[0], 0) + np.maximum(walls[1], 0))
        # what stands above the rim is the pile the next objects come down on (a standing box left
        # as a tower under a hammer); a centre above ``centre_limit`` over the rim is no longer in the bin
        above = np.maximum(np.where(np.isfinite(rest), rest, 0.0) + float(pts[:, 2].max()) - rim, 0.0)
        c = (centre_z + corner_weight * wall_cost + AREA_WEIGHT * area + top_weight * above
             + np.where(centre_z > rim + centre_limit, OVER_LIMIT_COST, 0.0) + np.where(steady, 0.0, TIPPING_COST)
             + np.where(centre_z > rim, above_rim, 0.0))
        c[~np.isfinite(rest)] = np.inf
        return c, centre_z

    out: list[PlacePose] = []
    info = {"fits": 0, "centre_z": None, "top_z": None, "pushed": 0}
    for yaw in yaws:
        R = Rotation.from_euler("z", yaw).as_matrix() @ T_world_tcp[:3, :3]  # the hand over the bin
        Rb = R_bin.T @ R  # TCP axes in the bin frame
        po = obj_tcp @ Rb.T
        oc, ol = _profile(obj_low @ Rb.T, bmap.cell)
        win, H_own = _lifted(bmap.obj, oc, ol, np.inf, window)
        rest = own = _rest(bmap.obj.shape, win, H_own)
        hand_rest = None
        if len(hand_low):
            hc, hl = _profile(hand_low @ Rb.T, bmap.cell)
            hand_rest = _rest(bmap.hand.shape, *_lifted(bmap.hand, hc, hl, table, window))
            rest = np.maximum(rest, hand_rest)
        if not np.isfinite(rest).any():
            continue
        info["fits"] += 1
        centre = po[:, :2].mean(0) / bmap.cell  # where its weight acts, in cells from the TCP
        # borne where it comes to rest itself: where the fingers touch down first, it drops from there
        steady = _supported(bmap.obj.shape, win, H_own, oc, own, centre, margin=SUPPORT_MARGIN / bmap.cell)
        variants = [(None, po, oc) + score(rest, po, steady)]
        closing = np.array([Rb[0, 1], Rb[1, 1], 0.0])
        tall = np.ptp(po[:, 2]) > rim + topple_above if topple_above is not None else False
        if tall and np.linalg.norm(closing) > 0.7:
            closing /= np.linalg.norm(closing)
            u = closing  # the other way along it is the hand turned a half turn: another yaw
            pt, s_p, z_p = _toppled(po, u)
            tc, tl = _profile(pt, bmap.cell)
            win_t, H_t = _lifted(lying, tc, tl, np.inf, window)
            rest_t = np.where(np.isfinite(rest), _rest(lying.shape, win_t, H_t), np.inf)
            d = float(np.ptp(po[:, :2] @ u[:2])) + push_extra
            if hand_rest is not None:  # the hand, at the height it releases at, clears the map on its way
                for f in (0.5, 1.0):
                    di, dj = np.round(f * d * u[:2] / bmap.cell).astype(int)
                    shifted = np.full(rest.shape, np.inf)
                    src = hand_rest[max(di, 0):nx + min(di, 0), max(dj, 0):ny + min(dj, 0)]
                    shifted[max(-di, 0):nx - max(di, 0), max(-dj, 0):ny - max(dj, 0)] = src
                    rest_t = np.where(shifted <= rest + 0.005, rest_t, np.inf)
            steady_t = _supported(lying.shape, win_t, H_t, tc, rest_t, pt[:, :2].mean(0) / bmap.cell,
                                  margin=SUPPORT_MARGIN / bmap.cell)
            # it is let go standing before the push: it must stand steady there too (a chips can let go
            # on the pile's edge tipped its own way as the hand opened, and the push sent it over the wall)
            # and where it rolls lying (a round footprint standing) it must lie below the rim: pushed over
            # on the pile, a chips can lying above it rolled off over the wall (the walls hold only what
            # rests below their top); a box or a drill lies lower and steadier pushed over than standing
            variants.append(((u, d, s_p, z_p), pt, tc)
                            + score(rest_t, pt, steady_t & steady, above_rim=TIPPING_COST if rolls else 0.0))
        for topple, pts, foot, c, centre_z in variants:
            c = room_cost(c, foot)
            finite = np.flatnonzero(np.isfinite(c))
            if len(finite) > NMS_POOL:  # the cheapest few hundred are enough to keep ``per_yaw`` of
                finite = finite[np.argpartition(c.flat[finite], NMS_POOL)[:NMS_POOL]]
            flat = finite[np.argsort(c.flat[finite], kind="stable")]
            kept: list[tuple[int, int]] = []
            near2 = (spacing / bmap.cell) ** 2
            for f in flat:  # finite costs only
                if len(kept) >= per_yaw:
                    break
                i, j = divmod(int(f), ny)
                if not any((i - a) ** 2 + (j - b) ** 2 < near2 for a, b in kept):
                    kept.append((i, j))
            if not kept:
                continue
            ki, kj = np.array(kept).T
            low = ol.min()
            z_tcp = np.maximum(rest[ki, kj] + low, rim) + clearance - low  # the lowest point above both
            tcp = transform_points(T_bin, np.c_[X[ki, kj], Y[ki, kj], z_tcp])
            z_mean, z_max = pts[:, 2].mean(), pts[:, 2].max()
            if topple is not None:
                u, d, s_p, z_p = topple
                u_w = R_bin @ u
                pushed = dict(push=d * u_w, pivot=R_bin @ np.array([s_p * u[0], s_p * u[1], z_p]),
                              axis=np.cross([0.0, 0.0, 1.0], u_w))
            for (i, j), t in zip(kept, tcp):
                T = np.eye(4)
                T[:3, :3] = R
                T[:3, 3] = t
                cost = float(c[i, j]) + abs(float(yaw)) * 1e-4
                rest_z = dict(centre_z=float(centre_z[i, j]), top_z=float(centre_z[i, j] - z_mean + z_max))
                if topple is None:
                    out.append(PlacePose(T, cost, **rest_z))
                else:
                    out.append(PlacePose(T, cost, **{k: v.copy() for k, v in pushed.items()}, **rest_z))
                    info["pushed"] += 1
                if info["centre_z"] is None or rest_z["centre_z"] < info["centre_z"]:
                    info.update(rest_z)
    out.sort(key=lambda p: p.cost)
    return out, info
