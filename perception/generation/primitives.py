"""Primitive shapes resting on the support plane, fitted to an object's observed points.

Every fit works in the *support frame* (see
:meth:`perception.generation.observation.Observation.support_frame`): the support plane is
``z = 0`` with ``+z`` up, so a resting primitive has its lowest point at ``z = 0`` and only its
footprint position, yaw and size are free:

- ``box``: a face on the table, yaw from the points' footprint (minimum-area rectangle);
- ``cylinder_upright``: axis vertical, standing on a cap;
- ``cylinder_lying``: axis horizontal, resting on its side (the axis at height ``r``);
- ``sphere``: centre at height ``r``;
- ``revolution``: a surface of revolution about a vertical axis (bottles, cans, bowls, mugs), its
  radius profile ``r(z)`` read from the points' distances to the axis.

Every fitter is ``fit(points, free_space=None, ...) -> PrimitiveFit`` with ``points`` (N, 3) in
the support frame and ``free_space`` the view's free-space field of support-frame points (metres,
negative where the camera saw empty space). Each is initialised in closed form and refined by
robust least squares on the distance of the observed points to the primitive's closed surface (a
signed distance function), within bounds set by the points' extent (least squares would otherwise
run off along a direction no point pins). A box's side faces are then pulled back to the points
(for the same reason) and grown out to the silhouette while the free-space field says the moved
top edge is not seen free: the top face's far edges are lost to the mask's outline and to depth
dropout at depth edges. :mod:`perception.generation.completion` scores each fitted mesh against
the free space.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import trimesh
from scipy.optimize import least_squares

_SECTIONS = 48  # angular resolution of round primitives' meshes


@dataclass
class PrimitiveFit:
    """A fitted primitive.

    kind : str, a key of :data:`PRIMITIVES`
    params : dict of float, the shape's parameters (support frame, metres and radians)
    mesh : trimesh.Trimesh, closed, support frame, metres
    cost : float, m, robust RMS distance of the fitted points to the surface
    """

    kind: str
    params: dict
    mesh: trimesh.Trimesh
    cost: float


def _rot2(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


def _box_sdf(p: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Signed distance of (N, 3) points to an axis-aligned box of (3,) half extents at the origin."""
    q = np.abs(p) - half
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


def _capsule2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Signed distance to a solid bounded in two separable coordinates, from each point's excess
    beyond the two bounds (a: radial, b: axial for a cylinder); (N,) each."""
    q = np.stack([a, b], axis=1)
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


def _limits(points: np.ndarray, kinds: str) -> tuple[np.ndarray, np.ndarray]:
    """Bounds for parameters of the given kinds, one letter each: ``x``, ``y`` (a centre: within
    the points' footprint grown by half its span), ``s`` (a size: 2 mm to twice the span), ``a``
    (an angle: free). A primitive far bigger than its points contradicts them anyway; the bounds
    keep least squares from running off where nothing pins it."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    span = float(np.max(hi - lo)) + 0.01
    table = {"x": (lo[0] - span / 2, hi[0] + span / 2), "y": (lo[1] - span / 2, hi[1] + span / 2),
             "s": (0.002, 2 * span), "a": (-np.inf, np.inf)}
    lower, upper = zip(*(table[k] for k in kinds))
    return np.array(lower), np.array(upper)


def _refine(residual, x0: np.ndarray, scale: float, bounds: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, float]:
    """Robust least squares (soft L1 at ``scale`` m) from ``x0`` within ``bounds``; returns
    (x, robust RMS cost)."""
    lb, ub = bounds
    x0 = np.clip(x0, np.where(np.isfinite(lb), lb + 1e-6, lb), np.where(np.isfinite(ub), ub - 1e-6, ub))
    res = least_squares(residual, x0, loss="soft_l1", f_scale=scale, bounds=(lb, ub), max_nfev=40,
                        x_scale="jac", ftol=1e-4, xtol=1e-4)
    r = residual(res.x)
    return res.x, float(np.sqrt(np.mean(np.minimum(r**2, (4 * scale) ** 2))))


def _footprint(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Minimum-area rectangle of the points' xy: centre (2,), size (2,), yaw (rad)."""
    (cx, cy), (w, h), ang = cv2.minAreaRect(points[:, :2].astype(np.float32))
    return np.array([cx, cy]), np.array([w, h]), np.deg2rad(ang)


def fit_box(points: np.ndarray, free_space=None, scale: float = 0.003, grow_step: float = 0.001,
            max_grow: float = 0.02) -> PrimitiveFit:
    """A box with its bottom face on z = 0; params cx, cy, yaw, sx, sy, sz.

    With ``free_space`` each side face is then moved out in ``grow_step`` steps (at most
    ``max_grow``) while the middle of its top edge stays out of seen free space."""
    c, size, yaw = _footprint(points)
    top = float(np.percentile(points[:, 2], 99))

    def residual(x):
        R = _rot2(x[2])
        local_xy = (points[:, :2] - x[:2]) @ R
        local = np.column_stack([local_xy, points[:, 2] - x[5] / 2])
        return _box_sdf(local, np.array([x[3], x[4], x[5]]) / 2)

    x, cost = _refine(residual, np.array([c[0], c[1], yaw, size[0], size[1], top]), scale, _limits(points, "xyasss"))
    x = _clamp_box(x, points, scale)
    cost = float(np.sqrt(np.mean(np.minimum(residual(x) ** 2, (4 * scale) ** 2))))
    if free_space is not None:
        x = _grow_box(x, free_space, grow_step, max_grow)
    T = np.eye(4)
    T[:2, :2] = _rot2(x[2])
    T[:3, 3] = [x[0], x[1], x[5] / 2]
    mesh = trimesh.creation.box(extents=x[3:6], transform=T)
    return PrimitiveFit("box", dict(zip(("cx", "cy", "yaw", "sx", "sy", "sz"), map(float, x))), mesh, cost)


def _clamp_box(x: np.ndarray, points: np.ndarray, slack: float) -> np.ndarray:
    """Pull each side face of box ``x`` back to within ``slack`` of the farthest point along its
    normal: no point pins a hidden face, and least squares lets it drift outward for free."""
    x = x.copy()
    R = _rot2(x[2])
    local = (points[:, :2] - x[:2]) @ R
    lo = np.maximum(-x[3:5] / 2, local.min(axis=0) - slack)
    hi = np.minimum(x[3:5] / 2, local.max(axis=0) + slack)
    x[:2] += R @ ((lo + hi) / 2)
    x[3:5] = hi - lo
    return x


def _grow_box(x: np.ndarray, free_space, step: float, max_grow: float) -> np.ndarray:
    """Move each side face of box ``x`` (cx, cy, yaw, sx, sy, sz) outward while the median
    free-space value along the middle 80 % of its top edge, 2 mm below the top, is not negative."""
    x = x.copy()
    R = _rot2(x[2])
    for axis in (0, 1):
        for sign in (1.0, -1.0):
            normal, along = sign * R[:, axis], R[:, 1 - axis]
            half_along = x[4 - axis] / 2
            t = np.linspace(-0.8, 0.8, 17) * half_along
            grown = 0.0
            while grown + step <= max_grow + 1e-12:
                edge_xy = x[:2] + (x[3 + axis] / 2 + grown + step) * normal + t[:, None] * along
                edge = np.column_stack([edge_xy, np.full(len(t), x[5] - 0.002)])
                if np.median(free_space(edge)) < 0.0:
                    break
                grown += step
            x[:2] += grown / 2 * normal
            x[3 + axis] += grown
    return x


def fit_upright_cylinder(points: np.ndarray, free_space=None, scale: float = 0.003) -> PrimitiveFit:
    """A cylinder standing on a cap at z = 0; params cx, cy, r, h."""
    (cx, cy), r0 = cv2.minEnclosingCircle(points[:, :2].astype(np.float32))
    top = float(np.percentile(points[:, 2], 99))

    def residual(x):
        rho = np.linalg.norm(points[:, :2] - x[:2], axis=1)
        return _capsule2(rho - x[2], np.abs(points[:, 2] - x[3] / 2) - x[3] / 2)

    x, cost = _refine(residual, np.array([cx, cy, r0, top]), scale, _limits(points, "xyss"))
    mesh = _cylinder(x[2], x[3], np.eye(3), np.array([x[0], x[1], x[3] / 2]))
    return PrimitiveFit("cylinder_upright", dict(zip(("cx", "cy", "r", "h"), map(float, x))), mesh, cost)


def fit_lying_cylinder(points: np.ndarray, free_space=None, scale: float = 0.003) -> PrimitiveFit:
    """A cylinder lying on its side, axis horizontal at height r; params cx, cy, yaw, r, length.
    Both footprint directions are tried as the axis; the lower cost wins."""
    c, size, yaw = _footprint(points)
    top = float(np.percentile(points[:, 2], 99))

    def residual(x):
        local = (points[:, :2] - x[:2]) @ _rot2(x[2])
        rho = np.hypot(local[:, 1], points[:, 2] - x[3])
        return _capsule2(rho - x[3], np.abs(local[:, 0]) - x[4] / 2)

    best = None
    for k in range(2):
        x0 = np.array([c[0], c[1], yaw + k * np.pi / 2, max(top / 2, 0.003), max(size[k], 0.005)])
        x, cost = _refine(residual, x0, scale, _limits(points, "xyass"))
        if best is None or cost < best[1]:
            best = (x, cost)
    x, cost = best
    ca, sa = np.cos(x[2]), np.sin(x[2])
    # the cylinder's own z axis along the horizontal axis direction (ca, sa, 0)
    R = np.array([[0.0, -sa, ca], [0.0, ca, sa], [-1.0, 0.0, 0.0]])
    mesh = _cylinder(x[3], x[4], R, np.array([x[0], x[1], x[3]]))
    return PrimitiveFit("cylinder_lying", dict(zip(("cx", "cy", "yaw", "r", "length"), map(float, x))), mesh, cost)


def fit_sphere(points: np.ndarray, free_space=None, scale: float = 0.003) -> PrimitiveFit:
    """A sphere resting on z = 0 (centre at height r); params cx, cy, r."""
    top = float(np.percentile(points[:, 2], 99))
    (cx, cy), _ = cv2.minEnclosingCircle(points[:, :2].astype(np.float32))

    def residual(x):
        return np.linalg.norm(points - np.array([x[0], x[1], x[2]]), axis=1) - x[2]

    x, cost = _refine(residual, np.array([cx, cy, max(top / 2, 0.003)]), scale, _limits(points, "xys"))
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=x[2])
    mesh.apply_translation([x[0], x[1], x[2]])
    return PrimitiveFit("sphere", dict(zip(("cx", "cy", "r"), map(float, x))), mesh, cost)


def fit_revolution(points: np.ndarray, free_space=None, scale: float = 0.003, slice_height: float = 0.004,
                   axis: PrimitiveFit | None = None) -> PrimitiveFit:
    """A solid of revolution about a vertical axis standing on z = 0; params cx, cy, h and the
    radius profile (``profile_z``, ``profile_r`` lists).

    The radius of each ``slice_height`` slice is a high percentile of the points' distances to
    the axis (side points reach the surface, points on a cap lie inside); empty slices are
    interpolated and the lowest one carried down to the table. The axis starts at the upright
    cylinder's (``axis``, or fitted here) and is refined by least squares on the side points'
    distances to that profile.
    """
    cyl = axis if axis is not None else fit_upright_cylinder(points, scale=scale)
    h = cyl.params["h"]
    n = max(int(np.ceil(h / slice_height)), 2)
    edges = np.linspace(0.0, h, n + 1)
    zc = 0.5 * (edges[:-1] + edges[1:])
    k = np.clip(np.searchsorted(edges, points[:, 2]) - 1, 0, n - 1)
    counts = np.bincount(k, minlength=n)
    if not (counts >= 3).any():
        return PrimitiveFit("revolution", dict(cyl.params), cyl.mesh, cyl.cost)

    def profile(c):
        rho = np.linalg.norm(points[:, :2] - c, axis=1)
        r = np.array([np.percentile(rho[k == i], 95) if counts[i] >= 3 else np.nan for i in range(n)])
        known = np.isfinite(r)
        r = np.maximum(_median3(np.interp(zc, zc[known], r[known])), 0.002)  # constant beyond the ends
        return rho, r

    def residual(c):
        rho, r = profile(c)
        r_at = r[k]
        return np.where(rho > 0.7 * r_at, rho - r_at, 0.0)  # side points only

    c, _ = _refine(residual, np.array([cyl.params["cx"], cyl.params["cy"]]), scale, _limits(points, "xy"))
    rho, r = profile(c)
    ring = np.column_stack([np.r_[0.0, r[0], r, r[-1], 0.0], np.r_[0.0, 0.0, zc, h, h]])
    mesh = trimesh.creation.revolve(ring, sections=_SECTIONS)
    mesh.apply_translation([c[0], c[1], 0.0])
    resid = _capsule2(rho - r[k], np.abs(points[:, 2] - h / 2) - h / 2)
    cost = float(np.sqrt(np.mean(np.minimum(resid**2, (4 * scale) ** 2))))
    params = {"cx": float(c[0]), "cy": float(c[1]), "h": float(h),
              "profile_z": [float(v) for v in zc], "profile_r": [float(v) for v in r]}
    return PrimitiveFit("revolution", params, mesh, cost)


def _median3(r: np.ndarray) -> np.ndarray:
    if len(r) < 3:
        return r
    padded = np.r_[r[0], r, r[-1]]
    return np.median(np.stack([padded[:-2], padded[1:-1], padded[2:]]), axis=0)


def _cylinder(r: float, length: float, R: np.ndarray, centre: np.ndarray) -> trimesh.Trimesh:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, centre
    return trimesh.creation.cylinder(radius=float(r), height=float(length), sections=_SECTIONS, transform=T)


PRIMITIVES = {
    "box": fit_box,
    "cylinder_upright": fit_upright_cylinder,
    "cylinder_lying": fit_lying_cylinder,
    "sphere": fit_sphere,
    "revolution": fit_revolution,
}
