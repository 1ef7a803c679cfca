"""The robot's gripper as FCL geometry at any opening, and its dimensions measured from the URDF.

:class:`GripperModel` takes the links of the robot's gripper -- the subtree of ``ee_link`` in the
URDF, e.g. the xArm gripper's base, knuckles and fingers or the Panda hand and fingers -- and
builds one FCL object per ``<collision>`` element, once. Their poses relative to the TCP
(``tcp_offset`` in the ee link frame, :mod:`grasping.grasp`'s frame convention) at a gripper drive
value come from :class:`robot.kinematics.RobotKinematics` (cached per drive), so a query places
the hand anywhere in the world without a simulator and without the arm::

    gripper = GripperModel.for_robot("xarm6")
    gripper.in_collision(grasp.T_world_tcp, scene, opening=gripper.max_opening)
    gripper.contacts(grasp.pregrasp(), scene)      # [("left_finger", "table"), ...]

Measured geometry (TCP frame, metres, from the collision meshes' vertices)
-------------------------------------------------------------------------
- **fingers**: the two links whose geometry reaches furthest along the approach (+z), one each
  side of the closing axis (y); ``finger_links = (-y finger, +y finger)``.
- **opening** at a drive value: the gap between the fingers' innermost points along y (the pads'
  inner surfaces; both robots' fingers stay parallel). ``max_opening`` at ``gripper.open``,
  ``min_opening`` at ``gripper.closed``; :meth:`drive_for_opening` inverts it (tabulated).
- **pads**: the finger surface within ``PAD_TOLERANCE`` of the innermost y, at the open drive:
  its extent along z is ``pad_depth`` (``pad_z``: back and front), along x ``pad_width``.
- **tip_z**: the fingertips' z (the fingers' furthest +z point), open; ``tip_z_closed`` closed
  (the xArm's parallelogram moves the pads ~12 mm forward as it closes).
- **palm_z**: the furthest +z point of any other gripper geometry in the slot between the open
  fingers (``|y| < max_opening / 2``, ``|x| < pad_width / 2``): what an object pushed in between
  the fingers meets first (the xArm's inner knuckles, the Panda hand's face).

:meth:`GripperModel.params` turns these into a :class:`~grasping.grasp.GripperParams` for the
samplers: ``max_width = max_opening``, ``finger_depth = 2 tip_z`` (the samplers centre the pads
on the TCP: fingertips at ``+finger_depth / 2``, exactly the measured tips; the real pads reach
further back, which only adds contact area), ``finger_width = pad_width``,
``palm_clearance = -palm_z``, ``tip_advance``: the fingertips' forward travel at each opening
(the xArm's parallelogram: ~13 mm closed to 30 mm; what a sampler needs to keep closed fingers off
the table).

Collision queries treat the hand's link meshes as surfaces (FCL BVHs); boxes of a
:class:`robot.collision.CollisionScene` are solid, its mesh bodies are surfaces, and convex bodies
passed as ``bodies`` (e.g. :meth:`robot.twin.Twin.fcl_objects`) are solid, so a finger buried in
one of them is found. Models are not thread-safe (queries set the FCL objects' transforms).
"""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Iterable, Mapping, Sequence

import fcl
import numpy as np
import trimesh

from grasping.grasp import GripperParams
from robot.arm import RobotSpec, load_robot_spec
from robot.collision import CollisionScene, bvh_model
from robot.kinematics import CollisionElement, RobotKinematics

__all__ = ["GripperModel", "PAD_TOLERANCE"]

#: m, finger surface this close to the innermost point (along the closing axis) counts as pad.
PAD_TOLERANCE = 0.001
#: m, links whose geometry reaches this close to the furthest point along the approach are fingers.
_FINGER_REACH_TOL = 0.005
_OPENING_SAMPLES = 33  # drive values tabulated for drive_for_opening
_POSE_CACHE_SIZE = 32
_PALM_SAMPLES = 20000  # surface samples per collision element when measuring the palm


@dataclass(eq=False)
class _Part:
    """One collision element of a gripper link: FCL object, element frame in the link frame, and
    vertices (element frame) for measuring."""

    link: str
    obj: fcl.CollisionObject
    geom: fcl.CollisionGeometry
    T_link_geom: np.ndarray
    vertices: np.ndarray


def _element(el: CollisionElement) -> tuple[fcl.CollisionGeometry, np.ndarray, trimesh.Trimesh]:
    """FCL geometry, vertices and a trimesh (element frame) of a URDF collision element."""
    if el.kind == "mesh":
        mesh = trimesh.load(str(el.mesh), force="mesh")
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise ValueError(f"{el.mesh}: no triangles to build a gripper collision mesh from")
        mesh = trimesh.Trimesh(np.asarray(mesh.vertices, float) * el.scale, mesh.faces, process=False)
        return bvh_model(mesh.vertices, mesh.faces), np.asarray(mesh.vertices), mesh
    if el.kind == "box":
        mesh = trimesh.creation.box(el.size)
        return fcl.Box(*el.size), np.asarray(mesh.vertices), mesh
    if el.kind == "cylinder":
        mesh = trimesh.creation.cylinder(el.radius, el.length, sections=24)
        return fcl.Cylinder(el.radius, el.length), np.asarray(mesh.vertices), mesh
    if el.kind == "sphere":
        mesh = trimesh.creation.icosphere(2, el.radius)
        return fcl.Sphere(el.radius), np.asarray(mesh.vertices), mesh
    raise ValueError(f"unsupported collision element kind {el.kind!r}")


def _points(T: np.ndarray, v: np.ndarray) -> np.ndarray:
    return v @ T[:3, :3].T + T[:3, 3]


class GripperModel:
    """FCL model of a robot's gripper in its TCP frame, with dimensions measured from the URDF.

    Parameters
    ----------
    spec : robot.arm.RobotSpec (urdf, ee_link, tcp_offset, gripper joints and open / closed drives)
    finger_links : optional (-y finger, +y finger) link names; found automatically when None

    Attributes
    ----------
    links : link names of the gripper (the ee link's subtree) that have collision geometry
    finger_links : (str, str), the -y and +y finger
    max_opening, min_opening : float, m, pad gap at the open and closed drive (min clipped at 0)
    pad_depth, pad_width : float, m, pad extent along z (approach) and x, open
    pad_z : (float, float), m, back and front z of the pads, open
    tip_z, tip_z_closed : float, m, the fingertips' z, open and closed
    palm_z : float, m, z of the first geometry between the fingers behind the pads
    """

    def __init__(self, spec: RobotSpec, finger_links: Sequence[str] | None = None):
        self.spec = spec
        self.kinematics = kin = RobotKinematics.from_spec(spec, np.eye(4))
        self.T_ee_tcp = np.eye(4)
        self.T_ee_tcp[:3, 3] = spec.tcp_offset
        self._ee = kin.link_index[spec.ee_link]
        self._parts: list[_Part] = []
        self._meshes: list[trimesh.Trimesh] = []
        for link in kin.subtree(spec.ee_link):
            for el in kin.model.collisions.get(link, ()):
                geom, vertices, mesh = _element(el)
                self._parts.append(_Part(link, fcl.CollisionObject(geom), geom, el.T_link_geom, vertices))
                self._meshes.append(mesh)
        if not self._parts:
            raise ValueError(f"{spec.urdf}: no link under ee_link {spec.ee_link!r} has collision geometry")
        self.links = tuple(dict.fromkeys(p.link for p in self._parts))
        self._part_link_index = np.array([kin.link_index[p.link] for p in self._parts])
        self._part_of_geom = {id(p.geom): p for p in self._parts}
        self._poses: OrderedDict[float, np.ndarray] = OrderedDict()
        self._req = fcl.CollisionRequest(num_max_contacts=1)
        self._measure(finger_links)

    @classmethod
    def for_robot(cls, name: str) -> "GripperModel":
        """The gripper of a robot of urdf/robots.yaml, built once per name (cached; read-only
        use: queries only set transforms)."""
        return _cached_model(name)

    # ------------------------------------------------------------------ kinematics
    @property
    def open_drive(self) -> float:
        return float(self.spec.gripper.open)

    @property
    def closed_drive(self) -> float:
        return float(self.spec.gripper.closed)

    def part_poses(self, drive: float | None = None) -> np.ndarray:
        """(P, 4, 4) pose of each collision element in the TCP frame at ``drive`` (default open);
        cached per drive value."""
        d = self.open_drive if drive is None else float(drive)
        if not np.isfinite(d):
            raise ValueError(f"gripper drive must be finite, got {drive!r}")
        hit = self._poses.get(d)
        if hit is not None:
            self._poses.move_to_end(d)
            return hit
        W = self.kinematics.fk(np.zeros(self.kinematics.dof), d)
        T_tcp_world = np.linalg.inv(W[self._ee] @ self.T_ee_tcp)
        T = T_tcp_world @ W[self._part_link_index] @ np.array([p.T_link_geom for p in self._parts])
        self._poses[d] = T
        while len(self._poses) > _POSE_CACHE_SIZE:
            self._poses.popitem(last=False)
        return T

    def _link_vertices(self, link: str, drive: float) -> np.ndarray:
        T = self.part_poses(drive)
        return np.vstack([_points(T[i], p.vertices) for i, p in enumerate(self._parts) if p.link == link])

    def opening(self, drive: float) -> float:
        """Gap (m) between the fingers' inner surfaces along the closing axis at ``drive``
        (negative where the finger meshes overlap)."""
        lo, hi = self.finger_links
        return float(self._link_vertices(hi, drive)[:, 1].min() - self._link_vertices(lo, drive)[:, 1].max())

    def drive_for_opening(self, opening: float) -> float:
        """The drive value (rad or m, robots.yaml) at which the pads are ``opening`` (m) apart;
        clipped to [closed, open] outside ``[min_opening, max_opening]``."""
        if not np.isfinite(opening):
            raise ValueError(f"opening must be finite (m), got {opening!r}")
        if self._table is None:
            drives = np.linspace(self.open_drive, self.closed_drive, _OPENING_SAMPLES)
            widths = np.array([self.opening(d) for d in drives])
            if np.any(np.diff(widths) > 1e-9):
                raise ValueError(f"{self.spec.urdf}: the opening does not shrink monotonically from the open "
                                 f"to the closed drive ({np.round(widths, 4).tolist()})")
            self._table = (widths[::-1], drives[::-1])
        widths, drives = self._table
        return float(np.interp(opening, widths, drives))

    def _drive(self, drive: float | None, opening: float | None) -> float:
        if drive is not None and opening is not None:
            raise ValueError("give the gripper's drive or its opening, not both")
        if opening is not None:
            return self.drive_for_opening(opening)
        return self.open_drive if drive is None else float(drive)

    # ------------------------------------------------------------------ measuring
    def _measure(self, finger_links: Sequence[str] | None) -> None:
        self._table = None
        d_open, d_closed = self.open_drive, self.closed_drive
        verts = {link: self._link_vertices(link, d_open) for link in self.links}
        if finger_links is None:
            reach = {link: v[:, 2].max() for link, v in verts.items()}
            front = max(reach.values())
            fingers = [link for link in self.links if reach[link] >= front - _FINGER_REACH_TOL]
            if len(fingers) != 2:
                raise ValueError(f"{self.spec.urdf}: expected two finger links reaching furthest along the "
                                 f"approach, found {fingers}; pass finger_links")
            fingers.sort(key=lambda link: verts[link][:, 1].mean())
        else:
            fingers = list(finger_links)
            unknown = [f for f in fingers if f not in verts]
            if len(fingers) != 2 or unknown:
                raise ValueError(f"finger_links must name two gripper links of {list(self.links)}, "
                                 f"got {finger_links!r}")
        lo, hi = fingers
        if not verts[lo][:, 1].mean() < 0 < verts[hi][:, 1].mean():
            raise ValueError(f"{self.spec.urdf}: fingers {fingers} are not one each side of the TCP's y axis")
        self.finger_links = (lo, hi)
        self.max_opening = self.opening(d_open)
        self.min_opening = max(0.0, self.opening(d_closed))
        if not self.max_opening > self.min_opening:
            raise ValueError(f"{self.spec.urdf}: the gripper does not open (opening {self.max_opening:.4f} m "
                             f"at drive {d_open}, {self.min_opening:.4f} m at {d_closed})")
        pads = []
        for link, side in ((lo, -1.0), (hi, 1.0)):
            v = verts[link]
            inner = side * v[:, 1]
            pads.append(v[inner <= inner.min() + PAD_TOLERANCE])
        z_back = max(p[:, 2].min() for p in pads)
        z_front = min(p[:, 2].max() for p in pads)
        self.pad_z = (float(z_back), float(z_front))
        self.pad_depth = float(z_front - z_back)
        self.pad_width = float(min(np.ptp(p[:, 0]) for p in pads))
        self.tip_z = float(min(verts[lo][:, 2].max(), verts[hi][:, 2].max()))
        closed = [self._link_vertices(f, d_closed)[:, 2].max() for f in fingers]
        self.tip_z_closed = float(min(closed))
        half_gap, half_x = self.max_opening / 2, self.pad_width / 2
        T = self.part_poses(d_open)
        slot = []
        for i, p in enumerate(self._parts):  # surface samples: large faces have no vertex in the slot
            if p.link in fingers:
                continue
            pts = _points(T[i], trimesh.sample.sample_surface(self._meshes[i], _PALM_SAMPLES, seed=0)[0])
            z = pts[(np.abs(pts[:, 1]) < half_gap) & (np.abs(pts[:, 0]) < half_x), 2]
            if len(z):
                slot.append(z.max())
        self.palm_z = float(max(slot)) if slot else float(self.pad_z[0])

    def params(self, base: GripperParams | None = None) -> GripperParams:
        """The samplers' numbers from the measured geometry (see the module notes); ``min_width``
        (a grip limit, not geometry) is kept from ``base`` (default :class:`GripperParams`) but
        raised to ``min_opening``."""
        base = base or GripperParams()
        if not self.tip_z > 0:
            raise ValueError(f"{self.spec.urdf}: the TCP ({self.spec.tcp_offset.tolist()} in {self.spec.ee_link}) "
                             f"lies {-self.tip_z * 1000:.1f} mm beyond the fingertips")
        depth = min(2 * self.tip_z, self.pad_depth)
        return replace(base, max_width=self.max_opening, min_width=max(base.min_width, self.min_opening),
                       finger_depth=depth, finger_width=self.pad_width,
                       palm_clearance=max(-self.palm_z, depth / 2), tip_advance=self.tip_advance())

    def tip_advance(self, samples: int = 12) -> tuple:
        """((width, advance), ...) m, widths increasing: the fingertips' travel along the approach
        (+z) from the open drive to the drive at that opening, at ``samples`` drives from closed to
        open (:attr:`GripperParams.tip_advance`)."""
        out = []
        for d in np.linspace(self.closed_drive, self.open_drive, samples):
            tip = min(self._link_vertices(f, d)[:, 2].max() for f in self.finger_links)
            out.append((max(self.opening(d), 0.0), max(tip - self.tip_z, 0.0)))
        out.sort()
        return tuple((float(w), float(a)) for i, (w, a) in enumerate(out) if i == 0 or w > out[i - 1][0] + 1e-9)

    def summary(self) -> dict:
        """The measured numbers (m) as plain data."""
        return {"finger_links": list(self.finger_links), "max_opening": self.max_opening,
                "min_opening": self.min_opening, "pad_depth": self.pad_depth, "pad_width": self.pad_width,
                "pad_z": list(self.pad_z), "tip_z": self.tip_z, "tip_z_closed": self.tip_z_closed,
                "palm_z": self.palm_z}

    # ------------------------------------------------------------------ geometry
    def mesh(self, drive: float | None = None, opening: float | None = None,
             T_world_tcp: np.ndarray | None = None) -> trimesh.Trimesh:
        """The hand's collision meshes as one mesh, in the TCP frame or at ``T_world_tcp`` (4, 4)."""
        T = self.part_poses(self._drive(drive, opening))
        if T_world_tcp is not None:
            T = np.asarray(T_world_tcp, float) @ T
        parts = [m.copy().apply_transform(Ti) for m, Ti in zip(self._meshes, T)]
        return trimesh.util.concatenate(parts)

    # ------------------------------------------------------------------ queries
    def _place(self, T_world_tcp: np.ndarray, drive: float) -> None:
        T = np.asarray(T_world_tcp, float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"T_world_tcp must be a finite (4, 4) transform, got shape {T.shape}")
        X = T @ self.part_poses(drive)
        for p, Xi in zip(self._parts, X):
            p.obj.setRotation(np.ascontiguousarray(Xi[:3, :3]))
            p.obj.setTranslation(np.ascontiguousarray(Xi[:3, 3]))

    def contacts(self, T_world_tcp: np.ndarray, scene: CollisionScene | None = None, *,
                 drive: float | None = None, opening: float | None = None,
                 bodies: Mapping[str, Sequence[fcl.CollisionObject]] | None = None,
                 ignore: Iterable[str] = (), first_only: bool = False) -> list[tuple[str, str]]:
        """Every (gripper link, body) pair in contact with the hand at ``T_world_tcp`` (4, 4),
        sorted.

        Parameters
        ----------
        scene : CollisionScene, its boxes and meshes (grown by its margin) by their names
        drive, opening : the gripper's drive value or its pad gap (m); default fully open
        bodies : extra bodies by name, each a list of FCL objects already at their world pose
            (e.g. ``twin.fcl_objects()``: solid convex parts)
        ignore : body names to skip (in the scene and in ``bodies``)
        first_only : stop at the first contact found
        """
        self._place(T_world_tcp, self._drive(drive, opening))
        ignore = frozenset(ignore)
        found: list[tuple[str, str]] = []
        res = fcl.CollisionResult()
        if scene is not None and scene.names:
            def callback(o1, o2, _):
                res.contacts.clear()
                if not fcl.collide(o1, o2, self._req, res):
                    return False
                c = res.contacts[-1]
                g1, g2 = (c.o1, c.o2) if id(c.o1) in self._part_of_geom else (c.o2, c.o1)
                body = scene.name_of(g2)
                if body is None or body in ignore:
                    return False
                found.append((self._part_of_geom[id(g1)].link, body))
                return first_only

            for p in self._parts:
                scene.manager.collide(p.obj, None, callback)
                if first_only and found:
                    return found
        for name, objs in (bodies or {}).items():
            if name in ignore:
                continue
            for p in self._parts:
                for obj in objs:
                    res.contacts.clear()
                    if fcl.collide(p.obj, obj, self._req, res):
                        found.append((p.link, name))
                        if first_only:
                            return found
                        break
        return sorted(set(found))

    def in_collision(self, T_world_tcp: np.ndarray, scene: CollisionScene | None = None, *,
                     drive: float | None = None, opening: float | None = None,
                     bodies: Mapping[str, Sequence[fcl.CollisionObject]] | None = None,
                     ignore: Iterable[str] = ()) -> bool:
        """Whether the hand at ``T_world_tcp`` (4, 4), at ``drive`` or ``opening`` (default open),
        touches the scene or ``bodies`` (arguments as :meth:`contacts`)."""
        return bool(self.contacts(T_world_tcp, scene, drive=drive, opening=opening, bodies=bodies,
                                  ignore=ignore, first_only=True))


@lru_cache(maxsize=4)
def _cached_model(name: str) -> GripperModel:
    return GripperModel(load_robot_spec(name))
