"""Built-in household objects generated in code, written as YCB-style URDF folders.

The app can run without any object files: each :class:`ShapeSpec` in :data:`BUILTIN_SHAPES` is
turned into a closed visual mesh, a set of convex collision parts and a ``model.urdf`` with one
link named ``baseLink`` (``<visual>`` mesh, ``<collision>`` mesh, ``<inertial>``, ``<contact>``),
in the same folder layout as the YCB / pybullet-object-models objects.

Frame convention
----------------
Every mesh is in the object's base-link frame, in metres: the origin is the centre of the
object's bottom face, ``z = 0`` is the bottom (the face it stands on) and ``+z`` points up.
Boxes have their edges along ``x``, ``y``, ``z``; cans, bottles and bowls are surfaces of
revolution about ``z``; a mug's handle sticks out along ``+x`` (in the ``xz`` plane).
The URDF's ``<inertial>`` origin is the centre of mass of the visual mesh (uniform density; for
a bowl or mug the shell), so PyBullet's base (centre-of-mass) frame differs from the link frame.

Nothing here touches a simulator; writing files is the only side effect.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

__all__ = ["ShapeSpec", "BUILTIN_SHAPES", "visual_mesh", "collision_parts", "nominal_bounds",
           "write_object", "write_builtin_set"]

_SIZE_LEN = {"box": 3, "can": 2, "bottle": 3, "bowl": 3, "mug": 3}
_SECTIONS = 64        # angular resolution of visual surfaces of revolution
_WALL_SECTORS = 16    # angular sectors of the bowl / mug collision wall
_HANDLE_SEGMENTS = 6  # convex segments of the mug-handle collision chain
_BOWL_FOOT = 0.5      # bowl foot radius / rim radius
_CONTACT = {"lateral_friction": 0.8, "rolling_friction": 0.001, "spinning_friction": 0.001,
            "contact_cfm": 0.0, "contact_erp": 1.0}
_URDF = """<?xml version="1.0"?>
<robot name="{name}">
  <link name="baseLink">
    <contact>
{contact}    </contact>
    <inertial>
      <origin rpy="{rpy}" xyz="{com}"/>
      <mass value="{mass}"/>
      <inertia ixx="{i[0]:.6e}" ixy="0" ixz="0" iyy="{i[1]:.6e}" iyz="0" izz="{i[2]:.6e}"/>
    </inertial>
    <visual>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <geometry><mesh filename="visual.obj" scale="1 1 1"/></geometry>
      <material name="{name}_color"><color rgba="{rgba}"/></material>
    </visual>
    <collision>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <geometry><mesh filename="collision.obj" scale="1 1 1"/></geometry>
    </collision>
  </link>
</robot>
"""


@dataclass(frozen=True)
class ShapeSpec:
    """A built-in object.

    Attributes
    ----------
    name : str
        Registry name, also the URDF robot name and the folder name, e.g. ``"soup_can"``.
    kind : str
        ``"box" | "can" | "bottle" | "bowl" | "mug"``.
    size : tuple of float
        Kind-specific dimensions in metres:

        - box: ``(x, y, z)`` edge lengths;
        - can: ``(radius, height)``;
        - bottle: ``(radius, height, neck_radius)``; body up to 0.6 h, dome shoulder, neck from
          0.85 h to the top;
        - bowl: ``(rim_radius, height, wall)``; conical wall, foot radius half the rim radius,
          floor ``wall`` thick;
        - mug: ``(radius, height, wall)``; straight wall, floor 1.5 ``wall`` thick, a round
          handle along ``+x``: a 144 degree torus segment, arc radius 0.3 h, tube radius
          0.065 h (see :func:`nominal_bounds` for its reach).
    rgba : tuple of 4 float
        Colour in [0, 1], written to the URDF ``<material><color>``.
    mass : float
        Mass in kg.
    """

    name: str
    kind: str
    size: tuple[float, ...]
    rgba: tuple[float, float, float, float]
    mass: float

    def __post_init__(self) -> None:
        if self.kind not in _SIZE_LEN:
            raise ValueError(f"{self.name}: unknown kind {self.kind!r}, not in {sorted(_SIZE_LEN)}")
        n = _SIZE_LEN[self.kind]
        if len(self.size) != n or min(self.size) <= 0:
            raise ValueError(f"{self.name}: a {self.kind} needs {n} positive sizes")
        if self.kind in ("bowl", "mug") and 2 * self.size[2] >= min(self.size[:2]):
            raise ValueError(f"{self.name}: wall {self.size[2]} m too thick")
        if len(self.rgba) != 4 or not all(0.0 <= c <= 1.0 for c in self.rgba):
            raise ValueError(f"{self.name}: rgba must be 4 values in [0, 1]")
        if self.mass <= 0:
            raise ValueError(f"{self.name}: mass must be positive")


BUILTIN_SHAPES: dict[str, ShapeSpec] = {s.name: s for s in (
    ShapeSpec("cracker_box", "box", (0.16, 0.06, 0.21), (0.80, 0.12, 0.10, 1.0), 0.411),
    ShapeSpec("sugar_box", "box", (0.09, 0.04, 0.175), (0.96, 0.92, 0.70, 1.0), 0.514),
    ShapeSpec("gelatin_box", "box", (0.089, 0.073, 0.028), (0.85, 0.15, 0.22, 1.0), 0.097),
    ShapeSpec("foam_brick", "box", (0.05, 0.075, 0.05), (0.85, 0.22, 0.15, 1.0), 0.028),
    ShapeSpec("soup_can", "can", (0.033, 0.10), (0.78, 0.12, 0.10, 1.0), 0.349),
    ShapeSpec("tuna_can", "can", (0.043, 0.033), (0.60, 0.66, 0.75, 1.0), 0.171),
    ShapeSpec("water_bottle", "bottle", (0.033, 0.21, 0.014), (0.55, 0.75, 0.95, 1.0), 0.52),
    ShapeSpec("ketchup_bottle", "bottle", (0.031, 0.20, 0.012), (0.70, 0.06, 0.05, 1.0), 0.45),
    ShapeSpec("mustard_bottle", "bottle", (0.032, 0.19, 0.011), (0.95, 0.80, 0.10, 1.0), 0.603),
    ShapeSpec("cereal_bowl", "bowl", (0.08, 0.055, 0.005), (0.93, 0.92, 0.88, 1.0), 0.15),
    ShapeSpec("coffee_mug", "mug", (0.04, 0.095, 0.004), (0.18, 0.34, 0.58, 1.0), 0.30),
)}


# --------------------------------------------------------------------------- geometry helpers
def _profile(spec: ShapeSpec) -> list[tuple[float, float]]:
    """Closed (radius, z) outline of a can, bottle, bowl or mug body, from the axis at z = 0
    out, up and back to the axis (the solid of revolution about +z of this outline)."""
    s = spec.size
    if spec.kind == "can":
        r, h = s
        e = min(0.002, 0.2 * r, 0.1 * h)  # rolled rim
        return [(0, 0), (r - e, 0), (r, e), (r, h - e), (r - e, h), (0, h)]
    if spec.kind == "bottle":
        r, h, rn = s
        t = np.linspace(0.0, 0.5 * np.pi, 9)[1:]
        shoulder = [(rn + (r - rn) * math.cos(a), h * (0.6 + 0.25 * math.sin(a))) for a in t]
        return [(0, 0), (0.92 * r, 0), (r, 0.03 * h), (r, 0.6 * h), *shoulder, (rn, h), (0, h)]
    if spec.kind == "bowl":
        return [(0, 0), *_bowl_wall(spec), (0, s[2])]
    r, h, w = s  # mug
    return [(0, 0), (r, 0), (r, h), (r - w, h), (r - w, 1.5 * w), (0, 1.5 * w)]


def _bowl_wall(spec: ShapeSpec) -> list[tuple[float, float]]:
    """Bowl wall cross-section (radius, z): outer foot, outer rim, inner rim, inner floor corner."""
    r, h, w = spec.size
    rb = _BOWL_FOOT * r
    slope = (r - rb) / h                       # dr/dz of the conical wall
    dr = w * math.hypot(1.0, slope)            # horizontal offset of a wall w thick (normal)
    return [(rb, 0.0), (r, h), (r - dr, h), (rb + slope * w - dr, w)]


def _handle(spec: ShapeSpec) -> tuple[float, float, float, float, float]:
    """Mug handle torus segment: centre x, centre z, arc radius, tube radius, half angle (rad)."""
    r, h, w = spec.size
    half = math.radians(72.0)                  # end caps span 2 tube cos(half) radially
    arc, tube = 0.3 * h, 0.065 * h
    x_end = r - 0.5 * w                        # tube ends centred in the wall (3.8 mm of 4)
    return x_end - arc * math.cos(half), 0.55 * h, arc, tube, half


def _tube_rings(spec: ShapeSpec, phis: np.ndarray, n: int) -> np.ndarray:
    """(len(phis), n, 3) points on the handle tube, ring k at arc angle phis[k]."""
    xc, zc, arc, tube, _ = _handle(spec)
    psi = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    u = np.stack([np.cos(phis), np.zeros_like(phis), np.sin(phis)], axis=1)[:, None, :]
    centre = np.array([xc, 0.0, zc]) + arc * u
    ey = np.array([0.0, 1.0, 0.0])
    return centre + tube * (np.cos(psi)[None, :, None] * u + np.sin(psi)[None, :, None] * ey)


def _handle_mesh(spec: ShapeSpec) -> trimesh.Trimesh:
    """Closed tube along the handle arc, capped at both ends."""
    half = _handle(spec)[4]
    rings = _tube_rings(spec, np.linspace(-half, half, 25), 16)
    k, n = rings.shape[:2]
    idx = np.arange(k * n).reshape(k, n)
    a, b = idx[:-1], np.roll(idx[:-1], -1, axis=1)
    c, d = np.roll(idx[1:], -1, axis=1), idx[1:]
    faces = [np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)]
    caps = np.array([rings[0].mean(0), rings[-1].mean(0)])
    j = np.arange(n)
    faces.append(np.stack([np.full(n, k * n), idx[0, (j + 1) % n], idx[0, j]], -1))
    faces.append(np.stack([np.full(n, k * n + 1), idx[-1, j], idx[-1, (j + 1) % n]], -1))
    mesh = trimesh.Trimesh(np.vstack([rings.reshape(-1, 3), caps]), np.vstack(faces))
    mesh.fix_normals()
    return mesh


def _wall_sectors(outer: np.ndarray, inner: np.ndarray) -> list[trimesh.Trimesh]:
    """Convex hulls of angular sectors of a wall of revolution.

    ``outer`` / ``inner`` are (k, 2) (radius, z) points of the wall's outer and inner faces.
    Outer points are placed on the surface at both sector edges and mid-sector (the hull lies
    just inside it); inner points at the edges only, pushed out radially so that the chord's
    error is split evenly between reaching into the cavity and cutting into the wall.
    """
    step = 2 * np.pi / _WALL_SECTORS
    push = 2.0 / (1.0 + math.cos(step / 2))
    parts = []
    for k in range(_WALL_SECTORS):
        th = k * step + np.array([0.0, 0.5, 1.0]) * step
        pts = [np.c_[p[0] * np.cos(th), p[0] * np.sin(th), np.full(3, p[1])] for p in outer]
        pts += [np.c_[push * p[0] * np.cos(th[::2]), push * p[0] * np.sin(th[::2]), [p[1]] * 2]
                for p in inner]
        parts.append(trimesh.convex.convex_hull(np.vstack(pts)))
    return parts


def _disc(r_bottom: float, r_top: float, z_top: float) -> trimesh.Trimesh:
    """Convex frustum from radius r_bottom at z = 0 to r_top at z_top (2 x sector resolution)."""
    th = np.linspace(0.0, 2 * np.pi, 2 * _WALL_SECTORS, endpoint=False)
    ring = np.c_[np.cos(th), np.sin(th)]
    pts = np.vstack([np.c_[r_bottom * ring, np.zeros(len(th))],
                     np.c_[r_top * ring, np.full(len(th), z_top)]])
    return trimesh.convex.convex_hull(pts)


# --------------------------------------------------------------------------- public geometry
def visual_mesh(spec: ShapeSpec) -> trimesh.Trimesh:
    """Closed, watertight, consistently wound visual mesh in the base-link frame (metres).

    The origin is the centre of the bottom face, ``z = 0`` the bottom, ``+z`` up. A mug's handle
    is a separate closed tube whose capped ends lie inside the wall (no boolean engine is
    needed); the mass properties count that small overlap twice (under 1 % of the volume).
    """
    if spec.kind == "box":
        mesh = trimesh.creation.box(extents=spec.size)
        mesh.apply_translation([0.0, 0.0, spec.size[2] / 2])
        return mesh
    mesh = trimesh.creation.revolve(np.asarray(_profile(spec), float), sections=_SECTIONS)
    if mesh.volume < 0:
        mesh.invert()
    if spec.kind == "mug":
        mesh = trimesh.util.concatenate([mesh, _handle_mesh(spec)])
    return mesh


def collision_parts(spec: ShapeSpec) -> list[trimesh.Trimesh]:
    """Convex pieces, in the base-link frame, whose union approximates :func:`visual_mesh`.

    Box, can and bottle: the convex hull. Bowl and mug are built analytically so that their
    cavity stays free (a finger can enter the opening and grasp the rim or wall):
    ``_WALL_SECTORS`` wall sectors, a floor disc and, for a mug, a chain of handle segments
    (17 pieces for a bowl, 23 for a mug).
    """
    if spec.kind in ("box", "can", "bottle"):
        return [visual_mesh(spec).convex_hull]
    r, h, w = spec.size
    if spec.kind == "bowl":
        foot, rim_out, rim_in, corner = _bowl_wall(spec)
        parts = _wall_sectors(np.array([foot, rim_out]), np.array([rim_in, corner]))
        return parts + [_disc(foot[0], corner[0], w)]
    parts = _wall_sectors(np.array([(r, 0.0), (r, h)]), np.array([(r - w, h), (r - w, 0.0)]))
    parts.append(_disc(r - w / 2, r - w / 2, 1.5 * w))
    half = _handle(spec)[4]
    rings = _tube_rings(spec, np.linspace(-half, half, _HANDLE_SEGMENTS + 1), 12)
    parts += [trimesh.convex.convex_hull(np.vstack(rings[i:i + 2])) for i in range(len(rings) - 1)]
    return parts


def nominal_bounds(spec: ShapeSpec) -> np.ndarray:
    """(2, 3) axis-aligned bounds (min, max) in metres that the spec describes, base-link frame."""
    s = spec.size
    if spec.kind == "box":
        return np.array([[-s[0] / 2, -s[1] / 2, 0.0], [s[0] / 2, s[1] / 2, s[2]]])
    r, h = s[0], s[1]
    bounds = np.array([[-r, -r, 0.0], [r, r, h]])
    if spec.kind == "mug":
        xc, _, arc, tube, _ = _handle(spec)
        bounds[1, 0] = xc + arc + tube
    return bounds


# --------------------------------------------------------------------------- files
def _obj_text(parts: Sequence[trimesh.Trimesh], prefix: str) -> str:
    """Wavefront OBJ with each mesh as its own ``o <prefix>N`` object (1-based global indices)."""
    lines, base = ["# generated by robot.shapes (metres, base-link frame)"], 1
    for i, m in enumerate(parts):
        lines.append(f"o {prefix}{i}")
        lines += [f"v {x:.7f} {y:.7f} {z:.7f}" for x, y, z in m.vertices]
        lines += [f"f {a + base} {b + base} {c + base}" for a, b, c in m.faces]
        base += len(m.vertices)
    return "\n".join(lines) + "\n"


def _principal_inertia(mesh: trimesh.Trimesh, mass: float) -> tuple[np.ndarray, np.ndarray]:
    """(3,) principal moments (kg m^2) about the centre of mass, scaled to ``mass``, and the
    (3,) URDF rpy (rad, fixed axes x, y, z) of the principal axes in the link frame."""
    inertia = mesh.moment_inertia * (mass / mesh.mass)   # about the centre of mass, link axes
    off = abs(inertia[0, 1]) + abs(inertia[0, 2]) + abs(inertia[1, 2])
    if off <= 1e-9 * np.trace(inertia):
        return np.diag(inertia).copy(), np.zeros(3)
    diag, axes = np.linalg.eigh(inertia)
    perm = np.argmax(np.abs(axes), axis=1)           # keep principal axes near the link axes
    if len(set(perm)) == 3:
        diag, axes = diag[perm], axes[:, perm]
    axes = axes * np.where(np.diag(axes) < 0, -1.0, 1.0)
    if np.linalg.det(axes) < 0:
        axes[:, 2] *= -1
    return diag, Rotation.from_matrix(axes).as_euler("xyz")


def _floats(values) -> str:
    return " ".join(f"{v:.7f}" for v in np.round(values, 7) + 0.0)  # + 0.0: no "-0.0000000"


def write_object(spec: ShapeSpec, folder: Path) -> Path:
    """Write ``model.urdf``, ``visual.obj`` and ``collision.obj`` for ``spec`` into ``folder``
    (created if missing; existing files are overwritten) and return the ``model.urdf`` path.

    ``collision.obj`` holds every convex part as its own ``o partN`` object, which PyBullet
    loads as a compound of convex hulls. The ``<inertial>`` has ``mass = spec.mass`` at the
    visual mesh's centre of mass (uniform density) with the mesh's inertia scaled to that mass,
    expressed in its principal axes (``rpy`` of the inertial origin, zero when symmetric).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    visual = visual_mesh(spec)
    (folder / "visual.obj").write_text(_obj_text([visual], "visual"))
    (folder / "collision.obj").write_text(_obj_text(collision_parts(spec), "part"))
    moments, rpy = _principal_inertia(visual, spec.mass)
    urdf = _URDF.format(
        name=spec.name, rpy=_floats(rpy), com=_floats(visual.center_mass),
        mass=repr(float(spec.mass)), i=moments, rgba=" ".join(f"{c:.4g}" for c in spec.rgba),
        contact="".join(f'      <{k} value="{v}"/>\n' for k, v in _CONTACT.items()))
    path = folder / "model.urdf"
    path.write_text(urdf)
    return path


def write_builtin_set(folder: Path, names: Sequence[str] | None = None) -> list[Path]:
    """Write built-in objects into ``folder / <name> /``.

    Parameters
    ----------
    folder : Path
        Parent folder, created if missing.
    names : sequence of str, optional
        Which :data:`BUILTIN_SHAPES` to write, in order; all of them when None.

    Returns
    -------
    list of Path
        The ``model.urdf`` paths, in the order of ``names``.

    Raises
    ------
    ValueError
        If a name is not in :data:`BUILTIN_SHAPES` (nothing is written then).
    """
    if names is None:
        names = list(BUILTIN_SHAPES)
    names = [names] if isinstance(names, str) else list(names)
    unknown = [n for n in names if n not in BUILTIN_SHAPES]
    if unknown:
        raise ValueError(f"unknown built-in shape(s) {unknown}; known: {sorted(BUILTIN_SHAPES)}")
    return [write_object(BUILTIN_SHAPES[n], Path(folder) / n) for n in names]
