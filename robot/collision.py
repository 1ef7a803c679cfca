"""The FCL collision model of the robot and its environment, for grasp validation and planning.

- :class:`CollisionScene` — the environment: static boxes (table, bin pieces from
  :class:`robot.scene.StaticScene`) and named mesh bodies (the twin's registered objects), each an
  FCL geometry built once, all in one ``DynamicAABBTreeCollisionManager``. A scene may be grown by a
  clearance ``margin`` (m): boxes get ``half_extents + margin`` (exact on faces, square at edges),
  meshes have their vertices pushed ``margin`` along their vertex normals (exact on flat faces,
  approximate at sharp edges), once, when a body is added — so the margin costs nothing per query.
- :class:`RobotCollisionModel` — every link's ``<collision>`` elements (meshes as ``fcl.BVHModel``,
  boxes, cylinders and spheres as FCL primitives, each at its collision origin), forward kinematics
  from :mod:`robot.kinematics`, a self-collision exclusion list (computed once and cached), an
  optional attached object, and the queries ``in_collision``, ``is_valid``, ``collisions``,
  ``min_distance`` and ``tcp_step_count``.

What is checked
---------------
- Robot against the scene (grown by the scene's margin), through the broadphase managers: the
  robot's bodies in one manager, the scene's in another, and per query only the moving bodies'
  transforms are set. Links that no arm joint moves (the base) are checked against the scene's
  meshes — not its boxes, since the base stands on the table — and that verdict is cached until
  the scene changes.
- Robot against itself, exact (no margin), for every pair of links except the excluded pairs:
  (1) links with the same *anchor* (see :mod:`robot.kinematics`): their relative pose depends only
  on the gripper drive, so the gripper's own mechanism (fingers, knuckles, hand, the link they are
  mounted on) is never checked against itself; (2) adjacent links (parent and child, skipping links
  without geometry); (3) pairs whose relative pose depends on one arm joint and which do not touch
  anywhere on its range (swept at 0.5 degree steps); (4) pairs in contact in every one of
  ``CollisionConfig.exclusion_samples`` random configurations. (3) and (4) are computed once and
  cached in a JSON file keyed on the URDF's hash. Before FCL's narrow phase, a numpy sphere test
  (each link bounded by a few spheres around its triangles) discards the pairs that cannot touch.
- An attached object (the grasped mesh, fixed to the TCP) against the scene and against every link
  outside the gripper (the ee link's anchor group).

For speed the meshes of an anchor group (the gripper: ~50k triangles on the xArm) are merged into
one BVH in the anchor frame: for the initial (open) drive value once, and for other drive values
only the parts the drive does not move (the moving fingers stay separate objects), since a merged
BVH costs ~0.3 s to build. Part-by-part objects are posed lazily, only when a test needs them.

Meshes are surfaces: two BVH meshes collide when their triangles intersect, so a link entirely
inside an object mesh is not reported (a primitive is solid: a mesh inside a box is reported).
Dense edge checking (5 mm of TCP motion per step) makes that gap harmless along planned paths.

The models are not thread-safe: queries reuse internal buffers and FCL objects.

Usage::

    scene = CollisionScene.from_static_scene(world.scene, margin=config.planning.collision_margin)
    scene.add_mesh("obj_0", registered.mesh, np.eye(4))  # a registered mesh is in the world frame
    model = RobotCollisionModel(world.arm.spec, world.arm.T_world_base, scene)
    model.is_valid(q)  # the planner's validity checker
    model.tcp_step_count(a, b, config.planning.max_ee_step_m)  # its edge_extra
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

import fcl
import numpy as np
import trimesh
from scipy.cluster.vq import kmeans2

from robot.kinematics import CollisionElement, RobotKinematics

EXCLUSION_FORMAT = "twinpick-self-collision/1"
SPHERE_SIZE = 0.06  # m, target extent of the triangle clusters bounded by one prefilter sphere
MAX_SPHERES = 8  # per link or body
LIMIT_TOL = 1e-9  # rad or m, slack on the joint limits in is_valid
ONE_JOINT_STEP = float(np.deg2rad(0.5))  # rad, sweep step of pairs moved by one joint
MERGED_CACHE_SIZE = 8  # merged anchor-group meshes kept (per drive value)
GROWN_CACHE_SIZE = 256  # mesh bodies' BVHs kept (per mesh content and margin)


@dataclass(frozen=True)
class CollisionConfig:
    """Parameters of the robot collision model (the clearance is ``planning.collision_margin``)."""

    exclusion_samples: int = field(default=1000, metadata={
        "unit": "", "lo": 10, "hi": 100000,
        "doc": "random configurations sampled to find the link pairs that always touch (computed once, cached)"})
    cache_dir: str = field(default="", metadata={
        "unit": "", "lo": None, "hi": None,
        "doc": "folder for the cached exclusion list; empty: $TWINPICK_CACHE or ~/.cache/twinpick"})


def default_cache_dir() -> Path:
    """``$TWINPICK_CACHE`` or ``~/.cache/twinpick``."""
    return Path(os.environ.get("TWINPICK_CACHE") or Path.home() / ".cache" / "twinpick")


# --------------------------------------------------------------------------- geometry helpers
def _as_mesh(mesh) -> trimesh.Trimesh:
    if isinstance(mesh, trimesh.Trimesh):
        return mesh
    if isinstance(mesh, (tuple, list)) and len(mesh) == 2:
        return trimesh.Trimesh(np.asarray(mesh[0], float), np.asarray(mesh[1], int), process=False)
    raise TypeError(f"expected a trimesh.Trimesh or (vertices, faces), got {type(mesh).__name__}")


def bvh_model(vertices: np.ndarray, faces: np.ndarray) -> fcl.BVHModel:
    """An FCL BVH (OBBRSS) of a triangle mesh: (V, 3) float vertices, (F, 3) int faces."""
    v = np.ascontiguousarray(vertices, float)
    f = np.ascontiguousarray(faces, np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise ValueError(f"a mesh needs (V, 3) vertices and (F >= 1, 3) faces, got {v.shape} and {f.shape}")
    m = fcl.BVHModel()
    m.beginModel(len(v), len(f))
    m.addSubModel(v, f)
    m.endModel()
    return m


_GROWN: OrderedDict = OrderedDict()


def _grown_bvh(mesh: trimesh.Trimesh, margin: float, cached: bool = True) -> fcl.BVHModel:
    """The BVH of ``mesh`` grown by ``margin`` (m) along its vertex normals, built once per mesh
    content and margin: the twin's collision scenes are rebuilt for every planning query, from the
    same few bodies (building them took a quarter of a grasp's validation). Shared read-only by
    the scenes that hold it."""
    key = (hash(mesh.vertices), hash(mesh.faces), len(mesh.vertices), len(mesh.faces), float(margin))
    geom = _GROWN.get(key) if cached else None
    if geom is None:
        v = mesh.vertices
        if margin > 0:
            v = v + margin * mesh.vertex_normals
        geom = bvh_model(v, mesh.faces)
        if cached:
            _GROWN[key] = geom
            while len(_GROWN) > GROWN_CACHE_SIZE:
                _GROWN.popitem(last=False)
    else:
        _GROWN.move_to_end(key)
    return geom


def bounding_spheres(vertices: np.ndarray, faces: np.ndarray, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A few spheres whose union holds every triangle of a mesh.

    Triangles are clustered by centroid (k-means, k from the mesh's extent); each sphere bounds
    its cluster's triangle vertices, and a sphere holding a triangle's vertices holds the triangle.

    Returns
    -------
    centres : (k, 3) float, radii : (k,) float, in the mesh's frame
    """
    v = np.asarray(vertices, float)
    f = np.asarray(faces, int)
    tri = v[f]  # (F, 3, 3)
    extent = float(np.max(v.max(0) - v.min(0)))
    k = int(np.clip(np.ceil(extent / SPHERE_SIZE), 1, min(MAX_SPHERES, len(f))))
    if k > 1:
        _, label = kmeans2(tri.mean(1), k, minit="++", seed=seed)
    else:
        label = np.zeros(len(f), int)
    centres, radii = [], []
    for c in np.unique(label):
        pts = tri[label == c].reshape(-1, 3)
        centre = (pts.min(0) + pts.max(0)) / 2
        centres.append(centre)
        radii.append(float(np.sqrt(((pts - centre) ** 2).sum(1).max())))
    return np.array(centres), np.array(radii)


def _element_geometry(el: CollisionElement):
    """FCL geometry of a URDF collision element, its prefilter spheres and, for a mesh, its
    triangles, all in the element frame.

    Returns
    -------
    geometry : fcl.CollisionGeometry; centres : (k, 3); radii : (k,);
    mesh : ((V, 3) vertices, (F, 3) faces) or None for a primitive
    """
    if el.kind == "mesh":
        mesh = trimesh.load(str(el.mesh), force="mesh")
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise ValueError(f"{el.mesh}: no triangles to build a collision mesh from")
        v, f = np.asarray(mesh.vertices, float) * el.scale, np.asarray(mesh.faces, int)
        c, r = bounding_spheres(v, f)
        return bvh_model(v, f), c, r, (v, f)
    if el.kind == "box":
        return fcl.Box(*el.size), np.zeros((1, 3)), np.array([np.linalg.norm(el.size) / 2]), None
    if el.kind == "cylinder":
        return (fcl.Cylinder(el.radius, el.length), np.zeros((1, 3)), np.array([np.hypot(el.radius, el.length / 2)]),
                None)
    if el.kind == "sphere":
        return fcl.Sphere(el.radius), np.zeros((1, 3)), np.array([el.radius]), None
    raise ValueError(f"unsupported collision element kind {el.kind!r}")


def _set(obj: fcl.CollisionObject, T: np.ndarray) -> None:
    obj.setRotation(T[:3, :3])
    obj.setTranslation(T[:3, 3])


def _tf(T: np.ndarray) -> fcl.Transform:
    return fcl.Transform(np.asarray(T[:3, :3], float), np.asarray(T[:3, 3], float))


# --------------------------------------------------------------------------- the environment
@dataclass
class _Body:
    name: str
    kind: str  # "box" | "mesh"
    obj: fcl.CollisionObject
    geom: fcl.CollisionGeometry
    T_world_body: np.ndarray
    mesh: trimesh.Trimesh | None = None  # as given, before inflation
    half_extents: np.ndarray | None = None


class CollisionScene:
    """The environment: static boxes and named mesh bodies in one FCL broadphase manager.

    Parameters
    ----------
    margin : float, m — every body is grown by this clearance when added (see the module notes)

    Attributes
    ----------
    version : int, bumped on every change (models cache verdicts on it)
    """

    def __init__(self, margin: float = 0.0):
        if not (np.isfinite(margin) and margin >= 0):
            raise ValueError(f"margin must be a finite clearance >= 0 m, got {margin!r}")
        self.margin = float(margin)
        self.manager = fcl.DynamicAABBTreeCollisionManager()
        self.manager.setup()
        self._bodies: dict[str, _Body] = {}
        self._geom_name: dict[int, str] = {}
        self.version = 0

    @classmethod
    def from_static_scene(cls, scene, margin: float = 0.0) -> "CollisionScene":
        """The table and bin boxes of a :class:`robot.scene.StaticScene`."""
        out = cls(margin)
        for box in scene.boxes:
            out.add_box(box.name, box.T_world_box, box.half_extents)
        return out

    # ------------------------------------------------------------------ bodies
    def _check_new(self, name: str, T: np.ndarray) -> np.ndarray:
        if not isinstance(name, str) or not name:
            raise ValueError(f"a body needs a non-empty string name, got {name!r}")
        if name in self._bodies:
            raise ValueError(f"the scene already has a body {name!r}")
        return _check_pose(T, name)

    def add_box(self, name: str, T_world_box: np.ndarray, half_extents) -> None:
        """A box centred at ``T_world_box`` (4, 4) with (3,) ``half_extents`` (m), grown by the margin."""
        T = self._check_new(name, T_world_box)
        half = np.asarray(half_extents, float).reshape(-1)
        if half.shape != (3,) or np.any(half <= 0):
            raise ValueError(f"box {name!r}: half_extents must be 3 positive lengths (m), got {half_extents!r}")
        geom = fcl.Box(*(2 * (half + self.margin)))
        self._add(_Body(name, "box", fcl.CollisionObject(geom, _tf(T)), geom, T, half_extents=half))

    def add_mesh(self, name: str, mesh, T_world_body: np.ndarray) -> None:
        """A mesh body (trimesh.Trimesh or (vertices, faces) in its body frame, metres) at
        ``T_world_body`` (4, 4), as a BVH built once, grown by the margin along vertex normals."""
        T = self._check_new(name, T_world_body)
        mesh = _as_mesh(mesh)
        if len(mesh.faces) == 0:
            raise ValueError(f"mesh body {name!r} has no triangles")
        geom = _grown_bvh(mesh, self.margin)
        if id(geom) in self._geom_name:  # another body of this scene has the same mesh: its own BVH
            geom = _grown_bvh(mesh, self.margin, cached=False)
        self._add(_Body(name, "mesh", fcl.CollisionObject(geom, _tf(T)), geom, T, mesh=mesh))

    def _add(self, body: _Body) -> None:
        self._bodies[body.name] = body
        self._geom_name[id(body.geom)] = body.name
        self.manager.registerObject(body.obj)
        self.manager.update()
        self.version += 1

    def remove(self, name: str) -> None:
        """Remove a body; a clear error for an unknown name."""
        body = self._get(name)
        self.manager.unregisterObject(body.obj)
        self.manager.update()
        del self._bodies[name], self._geom_name[id(body.geom)]
        self.version += 1

    def set_pose(self, name: str, T_world_body: np.ndarray) -> None:
        """Move a body to ``T_world_body`` (4, 4)."""
        body = self._get(name)
        body.T_world_body = _check_pose(T_world_body, name)
        body.obj.setTransform(_tf(body.T_world_body))
        self.manager.update(body.obj)
        self.version += 1

    def pose(self, name: str) -> np.ndarray:
        """(4, 4) world pose of a body's frame."""
        return self._get(name).T_world_body.copy()

    def mesh(self, name: str) -> trimesh.Trimesh:
        """A mesh body's mesh as given (body frame, not grown by the margin)."""
        body = self._get(name)
        if body.mesh is None:
            raise ValueError(f"scene body {name!r} is a box, not a mesh")
        return body.mesh

    def kind(self, name: str) -> str:
        """"box" or "mesh"."""
        return self._get(name).kind

    @property
    def names(self) -> list[str]:
        return list(self._bodies)

    def __contains__(self, name: str) -> bool:
        return name in self._bodies

    def _get(self, name: str) -> _Body:
        if name not in self._bodies:
            raise KeyError(f"the scene has no body {name!r}; it has {sorted(self._bodies)}")
        return self._bodies[name]

    def name_of(self, geom) -> str | None:
        return self._geom_name.get(id(geom))

    def bodies(self) -> list[tuple[str, str, fcl.CollisionObject]]:
        """(name, kind, FCL object) of every body."""
        return [(b.name, b.kind, b.obj) for b in self._bodies.values()]


def _check_pose(T, name: str) -> np.ndarray:
    T = np.asarray(T, float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"{name!r}: pose must be a finite (4, 4) transform, got shape {T.shape}")
    return T.copy()


# --------------------------------------------------------------------------- the robot
@dataclass(eq=False)
class _Part:
    """One FCL object of the robot: a link's collision element, or the attached object."""

    name: str  # the link's (or the attached object's) name
    obj: fcl.CollisionObject
    geom: fcl.CollisionGeometry
    T_link_geom: np.ndarray  # (4, 4) element frame in the link frame (attached: in the ee-anchor frame)
    mesh: tuple[np.ndarray, np.ndarray] | None  # (V, 3), (F, 3) in the element frame; None: a primitive
    anchor: int = 0  # set per drive value by _rebuild
    rel: np.ndarray | None = None  # (4, 4) element frame in the anchor frame
    rigid: bool = True  # its pose in the anchor frame does not depend on the gripper drive
    lazy: bool = False  # its transform is set only when the self-collision test needs it
    stamp: int = -1  # the query whose transform the object holds (lazy parts)


@dataclass(eq=False)
class _EnvBody:
    """What the robot puts into its broadphase manager: one part, or the merged meshes of an
    anchor group (one BVH in the anchor frame per drive value)."""

    label: str
    obj: fcl.CollisionObject
    geom: fcl.CollisionGeometry
    anchor: int
    rel: np.ndarray
    members: list[_Part]
    direct: bool


class RobotCollisionModel:
    """FCL geometry of a robot's links, with its scene, for fast state validity checks.

    Parameters
    ----------
    spec : robot.arm.RobotSpec
    T_world_base : (4, 4) float, the robot's mount (``world.arm.T_world_base``)
    scene : CollisionScene or None (an empty scene); the model reads it at every query
    gripper : drive value the gripper holds (default ``spec.gripper.open``); see :meth:`set_gripper`
    config : CollisionConfig
    cache_dir : folder for the exclusion cache (overrides ``config.cache_dir``)

    Attributes
    ----------
    kinematics : RobotKinematics
    lower, upper : (n,) arm joint limits (rad; ±inf for continuous joints)
    geometry_links : names of the links with collision geometry
    gripper_links : frozenset, the links in the ee link's anchor group (never checked against the
        attached object or against each other)
    exclusion_reasons : dict frozenset({a, b}) -> "same anchor" | "adjacent" | "never in contact
        (one joint)" | "always in contact"; ``excluded`` is its key set
    """

    def __init__(self, spec, T_world_base: np.ndarray, scene: CollisionScene | None = None, *,
                 gripper: float | None = None, config: CollisionConfig = CollisionConfig(),
                 cache_dir: Path | str | None = None):
        self.spec = spec
        self.kinematics = kin = RobotKinematics.from_spec(spec, T_world_base)
        self.scene = scene if scene is not None else CollisionScene()
        self.config = config
        self.lower, self.upper = kin.lower.copy(), kin.upper.copy()
        self._lo_tol, self._hi_tol = self.lower - LIMIT_TOL, self.upper + LIMIT_TOL
        if spec.ee_link not in kin.link_index:
            raise ValueError(f"{spec.urdf}: ee_link {spec.ee_link!r} is not a link")
        self.T_ee_tcp = np.eye(4)
        self.T_ee_tcp[:3, 3] = spec.tcp_offset
        self._ee = kin.link_index[spec.ee_link]
        self._ee_anchor = kin.link_index[kin.anchor_of(spec.ee_link)]
        self._drive = float(spec.gripper.open if gripper is None else gripper)
        self._initial_drive = self._drive
        self._req = fcl.CollisionRequest(num_max_contacts=1)
        self._res = fcl.CollisionResult()

        # ---- geometry: one FCL object per collision element
        self._parts: list[_Part] = []
        self._part_by_geom: dict[int, _Part] = {}
        spheres: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for link in kin.links:
            cs, rs = [], []
            for el in kin.model.collisions.get(link, ()):
                geom, c, r, mesh = _element_geometry(el)
                part = _Part(link, fcl.CollisionObject(geom), geom, el.T_link_geom, mesh)
                self._parts.append(part)
                self._part_by_geom[id(geom)] = part
                cs.append(c @ el.T_link_geom[:3, :3].T + el.T_link_geom[:3, 3])
                rs.append(r)
            if cs:
                spheres[link] = (np.vstack(cs), np.concatenate(rs))
        if not self._parts:
            raise ValueError(f"{spec.urdf}: no link has <collision> geometry")
        g = spec.gripper
        drives = [kin.fk(np.zeros(kin.dof), d) for d in (g.open, (g.open + g.closed) / 2, g.closed)]
        for p in self._parts:
            i, a = kin.link_index[p.name], kin.link_index[kin.anchor_of(p.name)]
            rel = [np.linalg.inv(L[a]) @ L[i] for L in drives]
            p.rigid = all(np.allclose(r, rel[0], atol=1e-12) for r in rel[1:])
        self.geometry_links = [link for link in kin.links if link in spheres]
        self._link_spheres = spheres
        self._anchor_name = {link: kin.anchor_of(link) for link in kin.links}
        self._static_links = frozenset(l for l in self.geometry_links if self._anchor_name[l] == kin.links[0])
        self.gripper_links = frozenset(l for l in self.geometry_links
                                       if self._anchor_name[l] == kin.links[self._ee_anchor])

        # ---- self-collision exclusions
        self.exclusion_reasons = self._structural_exclusions()
        cache = Path(cache_dir) if cache_dir is not None else (
            Path(config.cache_dir) if config.cache_dir else default_cache_dir())
        for pair, reason in self._sampled_exclusions(cache).items():
            self.exclusion_reasons.setdefault(pair, reason)
        self.excluded = frozenset(self.exclusion_reasons)

        self._allowed: set[frozenset] = set()
        self._allowed_names: frozenset[str] = frozenset()
        self._attached: _Part | None = None
        self._attached_allow: frozenset[str] = frozenset()
        self._attached_spheres: tuple[np.ndarray, np.ndarray] | None = None
        self._attached_mesh: trimesh.Trimesh | None = None
        self._attached_removed: np.ndarray | None = None
        self._merged: OrderedDict = OrderedDict()
        self._tick = 0
        self._W = None
        self._hit = False
        self._collect: list | None = None
        self._rebuild()

    # ------------------------------------------------------------------ exclusions
    def _structural_exclusions(self) -> dict[frozenset, str]:
        kin = self.kinematics
        out: dict[frozenset, str] = {}
        links = self.geometry_links
        for i, a in enumerate(links):
            for b in links[i + 1:]:
                if self._anchor_name[a] == self._anchor_name[b]:
                    out[frozenset((a, b))] = "same anchor"
        for link in links:  # adjacency skips links without geometry
            p = kin.parent(link)
            while p is not None and p not in self._link_spheres:
                p = kin.parent(p)
            if p is not None:
                out.setdefault(frozenset((link, p)), "adjacent")
        return out

    def _candidate_pairs(self) -> list[tuple[str, str]]:
        links = self.geometry_links
        return [(a, b) for i, a in enumerate(links) for b in links[i + 1:]
                if frozenset((a, b)) not in self.exclusion_reasons]

    def _exclusion_key(self) -> str:
        h = hashlib.sha256()
        h.update(EXCLUSION_FORMAT.encode())
        h.update(Path(self.spec.urdf).read_bytes())
        h.update(json.dumps([list(self.spec.arm_joints), sorted(self.spec.gripper.joints.items()),
                             self.spec.gripper.open, self.spec.gripper.closed, self.config.exclusion_samples,
                             ONE_JOINT_STEP]).encode())
        return h.hexdigest()

    def _sampled_exclusions(self, cache_dir: Path) -> dict[frozenset, str]:
        """The sampled exclusions, from ``cache_dir`` when its entry matches the URDF's hash, else
        computed (:meth:`_one_joint_never`, :meth:`_always_in_contact`) and stored there."""
        key = self._exclusion_key()
        path = Path(cache_dir) / f"{self.spec.name}-self-collision-{key[:16]}.json"
        try:
            data = json.loads(path.read_text())
            if data.get("format") == EXCLUSION_FORMAT and data.get("key") == key:
                return {frozenset(p): reason for reason, pairs in data["excluded"].items() for p in pairs}
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            pass
        found = {p: "never in contact (one joint)" for p in self._one_joint_never()}
        for p in self._always_in_contact(self.config.exclusion_samples):
            found.setdefault(p, "always in contact")
        by_reason: dict[str, list] = {}
        for p, reason in found.items():
            by_reason.setdefault(reason, []).append(sorted(p))
        record = {"format": EXCLUSION_FORMAT, "robot": self.spec.name, "urdf": str(self.spec.urdf), "key": key,
                  "samples": self.config.exclusion_samples, "one_joint_step_rad": ONE_JOINT_STEP,
                  "excluded": {r: sorted(v) for r, v in by_reason.items()}}
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.NamedTemporaryFile("w", dir=path.parent, suffix=".tmp", delete=False) as f:
                json.dump(record, f, indent=1)
            os.replace(f.name, path)
        except OSError:
            pass  # an unwritable cache only costs recomputation
        return found

    def _pose_all_parts(self, q: np.ndarray, drive: float) -> None:
        L = self.kinematics.fk(q, drive)
        for p in self._parts:
            _set(p.obj, L[self.kinematics.link_index[p.name]] @ p.T_link_geom)

    def _touching(self, a: str, b: str, parts: dict[str, list[_Part]]) -> bool:
        return any(fcl.collide(pa.obj, pb.obj, self._req, fcl.CollisionResult()) for pa in parts[a] for pb in parts[b])

    def _one_joint_never(self) -> list[frozenset]:
        """Candidate pairs whose relative pose depends on a single arm joint (their anchors are
        parent and child of it) and the drive, and that do not touch anywhere on that joint's range
        at ``ONE_JOINT_STEP`` (other joints at home; drive open, half-way and closed)."""
        kin = self.kinematics
        parts = {l: [p for p in self._parts if p.name == l] for l in self.geometry_links}
        by_joint: dict[int, list] = {}
        for a, b in self._candidate_pairs():
            A, B = self._anchor_name[a], self._anchor_name[b]
            for x, y in ((A, B), (B, A)):
                step = kin.anchor_joint(x)
                if step is not None and step[1] == y:
                    by_joint.setdefault(step[0], []).append((a, b))
        g = self.spec.gripper
        never = []
        for k, pairs in by_joint.items():
            lo, hi = self.lower[k], self.upper[k]
            if hi - lo >= 2 * np.pi:
                lo, hi = -np.pi, np.pi
            touched = set()
            for drive in (g.open, (g.open + g.closed) / 2, g.closed):
                for v in np.linspace(lo, hi, int(np.ceil((hi - lo) / ONE_JOINT_STEP)) + 1):
                    q = self.spec.home.astype(float).copy()
                    q[k] = v
                    self._pose_all_parts(q, drive)
                    for a, b in pairs:
                        if (a, b) not in touched and self._touching(a, b, parts):
                            touched.add((a, b))
            never += [frozenset(p) for p in pairs if p not in touched]
        return never

    def _always_in_contact(self, n: int) -> list[frozenset]:
        """Candidate pairs in contact in each of ``n`` random configurations (seeded; joints
        uniform within limits, continuous ones in ±pi; drive uniform from open to closed)."""
        rng = np.random.default_rng(0)
        lo, hi = np.maximum(self.lower, -np.pi), np.minimum(self.upper, np.pi)
        g = self.spec.gripper
        parts = {l: [p for p in self._parts if p.name == l] for l in self.geometry_links}
        left = self._candidate_pairs()
        for _ in range(n):
            if not left:
                break
            self._pose_all_parts(rng.uniform(lo, hi), rng.uniform(min(g.open, g.closed), max(g.open, g.closed)))
            left = [(a, b) for a, b in left if self._touching(a, b, parts)]
        return [frozenset(p) for p in left]

    # ------------------------------------------------------------------ query structures
    def _merged_geometry(self, anchor: int, members: list[_Part], drive: float | None) -> fcl.BVHModel:
        """One BVH of several parts' meshes in their anchor frame, cached per (anchor, drive);
        ``drive`` None for parts that the drive does not move."""
        key = (anchor, drive, tuple(id(p) for p in members))
        geom = self._merged.get(key)
        if geom is None:
            vs, fs, n = [], [], 0
            for p in members:
                v, f = p.mesh
                vs.append(v @ p.rel[:3, :3].T + p.rel[:3, 3])
                fs.append(f + n)
                n += len(v)
            geom = bvh_model(np.vstack(vs), np.vstack(fs))
            self._merged[key] = geom
            while len(self._merged) > MERGED_CACHE_SIZE:
                self._merged.popitem(last=False)
        else:
            self._merged.move_to_end(key)
        return geom

    def _merge_groups(self, anchor: int, meshes: list[_Part]) -> list[tuple[list[_Part], float | None]]:
        """How an anchor group's mesh parts are merged: all of them at the initial drive value
        (the open gripper: built once), else the parts the drive does not move (built once) and
        the moving ones one by one — a merged BVH of ~50k triangles takes ~0.3 s to build, more
        than it saves over a few thousand queries."""
        full_key = (anchor, self._drive, tuple(id(p) for p in meshes))
        if self._drive == self._initial_drive or full_key in self._merged:
            return [(meshes, self._drive)]
        rigid = [p for p in meshes if p.rigid]
        return [(rigid, None)] + [([p], self._drive) for p in meshes if not p.rigid]

    def _rebuild(self) -> None:
        """The query path's structures for the current drive value and attachment."""
        kin = self.kinematics
        zeros = np.zeros(kin.dof)
        W0 = kin.anchor_transforms(zeros, self._drive).copy()
        L0 = kin.fk(zeros, self._drive)
        inv = {a: np.linalg.inv(W0[a]) for a in {kin.link_index[self._anchor_name[l]] for l in self.geometry_links}}
        for p in self._parts:
            p.anchor = kin.link_index[self._anchor_name[p.name]]
            p.rel = inv[p.anchor] @ L0[kin.link_index[p.name]] @ p.T_link_geom
            p.lazy, p.stamp = False, -1
        parts = list(self._parts)
        if self._attached is not None:
            self._attached.anchor, self._attached.rel = self._ee_anchor, self._attached.T_link_geom
            parts.append(self._attached)
        self._static_parts = [p for p in self._parts if p.name in self._static_links]
        for p in self._static_parts:
            _set(p.obj, W0[0] @ p.rel)
        # broadphase bodies: one per part, except the meshes of an anchor group, merged
        groups: dict[int, list[_Part]] = {}
        for p in self._parts:
            if p.name not in self._static_links:
                groups.setdefault(p.anchor, []).append(p)
        env: list[_EnvBody] = []
        for a, members in groups.items():
            meshes = [p for p in members if p.mesh is not None]
            singles = [p for p in members if p.mesh is None]
            for merged, drive in (self._merge_groups(a, meshes) if len(meshes) >= 2 else [([p], 0) for p in meshes]):
                if len(merged) < 2:
                    singles += merged
                    continue
                geom = self._merged_geometry(a, merged, drive)
                label = f"{kin.links[a]} group" if drive is not None else f"{kin.links[a]} rigid group"
                env.append(_EnvBody(label, fcl.CollisionObject(geom), geom, a, np.eye(4), merged, False))
                for p in merged:
                    p.lazy = True
            env += [_EnvBody(p.name, p.obj, p.geom, p.anchor, p.rel, [p], True) for p in singles]
        if self._attached is not None:
            p = self._attached
            env.append(_EnvBody(p.name, p.obj, p.geom, p.anchor, p.rel, [p], True))
        self._env = env
        self._env_objs = [b.obj for b in env]
        self._env_anchor = np.array([b.anchor for b in env], int)
        self._env_rel = np.array([b.rel for b in env])
        self._env_by_geom = {id(b.geom): b for b in env}
        self.robot_manager = fcl.DynamicAABBTreeCollisionManager()
        self.robot_manager.registerObjects(self._env_objs)
        self.robot_manager.setup()
        # self-collision: candidate link pairs, grouped into check units, and prefilter spheres
        names = list(self.geometry_links)
        sph_c, sph_r, sph_anchor, sph_body = [], [], [], []
        for i, name in enumerate(names):
            c, r = self._link_spheres[name]
            a = kin.link_index[self._anchor_name[name]]
            T = inv[a] @ L0[kin.link_index[name]]
            sph_c.append(c @ T[:3, :3].T + T[:3, 3])
            sph_r.append(r)
            sph_anchor += [a] * len(r)
            sph_body += [i] * len(r)
        pairs = self._candidate_pairs()
        if self._attached is not None:
            c, r = self._attached_spheres
            T = self._attached.rel
            names.append(self._attached.name)
            sph_c.append(c @ T[:3, :3].T + T[:3, 3])
            sph_r.append(r)
            sph_anchor += [self._ee_anchor] * len(r)
            sph_body += [len(names) - 1] * len(r)
            pairs += [(l, self._attached.name) for l in self.geometry_links if l not in self.gripper_links]
        sph_c = np.vstack(sph_c)
        S = len(sph_c)
        sph_h = np.concatenate([sph_c, np.ones((S, 1))], 1)
        self._sph_T = np.ascontiguousarray(sph_h.T)  # (4, S) homogeneous centres, anchor frames
        rows = 4 * np.array(sph_anchor)[None, :] + np.arange(3)[:, None]  # rows of W.reshape(4 L, 4)
        self._sph_flat = (rows * S + np.arange(S)[None, :]).ravel()  # -> (3, S) world centres
        sph_r = np.concatenate(sph_r)
        sph_body = np.array(sph_body)
        self._units = self._check_units(pairs, parts)
        index = {n: i for i, n in enumerate(names)}
        I, J, owner = [], [], []
        for a, b in pairs:
            ia, ib = np.flatnonzero(sph_body == index[a]), np.flatnonzero(sph_body == index[b])
            I.append(np.repeat(ia, len(ib)))
            J.append(np.tile(ib, len(ia)))
            owner.append(np.full(len(ia) * len(ib), self._unit_of[frozenset((a, b))]))
        empty = np.zeros(0, int)
        self._I = np.concatenate(I) if I else empty
        self._J = np.concatenate(J) if J else empty
        self._owner = np.concatenate(owner) if owner else empty
        self._rsum2 = (sph_r[self._I] + sph_r[self._J]) ** 2
        self._static_cache = None

    def _check_units(self, pairs: list[tuple[str, str]], parts: list[_Part]) -> list[tuple]:
        """Narrow-phase checks for the candidate link pairs: a merged anchor group is checked whole
        against a body when every link pair between them is a candidate, else part by part.

        Returns [(name_a, name_b, body_a, body_b, [(part_a, part_b), ...])], body_* an _EnvBody
        for a whole check (else None); sets ``self._unit_of``: frozenset pair -> unit index.
        """
        candidates = {frozenset(p) for p in pairs}
        body_of: dict[int, _EnvBody] = {}
        static = [_EnvBody(p.name, p.obj, p.geom, 0, p.rel, [p], True) for p in self._static_parts]
        for b in self._env + static:
            for p in b.members:
                body_of[id(p)] = b
        members = {n: [p for p in parts if p.name == n] for n in {x for pr in pairs for x in pr}}
        units: list[tuple] = []
        self._unit_of = {}
        whole: dict[tuple[int, int], int] = {}
        for a, b in pairs:
            pa_list, pb_list = members[a], members[b]
            ba = body_of.get(id(pa_list[0])) if len(pa_list) == 1 else None
            bb = body_of.get(id(pb_list[0])) if len(pb_list) == 1 else None
            merged = [x for x in (ba, bb) if x is not None and not x.direct]
            if merged and ba is not None and bb is not None and all(
                    frozenset((x.name, y.name)) in candidates for x in ba.members for y in bb.members):
                key = (id(ba), id(bb)) if id(ba) < id(bb) else (id(bb), id(ba))
                if key not in whole:
                    whole[key] = len(units)
                    units.append((ba.label, bb.label, ba, bb, [(x, y) for x in ba.members for y in bb.members]))
                self._unit_of[frozenset((a, b))] = whole[key]
            else:
                self._unit_of[frozenset((a, b))] = len(units)
                units.append((a, b, None, None, [(x, y) for x in pa_list for y in pb_list]))
        return units

    # ------------------------------------------------------------------ state
    @property
    def gripper(self) -> float:
        """The gripper drive value the model holds."""
        return self._drive

    def set_gripper(self, drive: float) -> None:
        """Hold the gripper at ``drive`` (rad or m, see robots.yaml) for the following queries
        (a new value rebuilds the merged gripper mesh once, tens of ms; recent values are cached)."""
        drive = float(drive)
        if not np.isfinite(drive):
            raise ValueError(f"gripper drive must be finite, got {drive!r}")
        if drive != self._drive:
            self._drive = drive
            self._rebuild()

    def allow(self, a: str, b: str) -> None:
        """Let ``a`` and ``b`` touch (robot link, attached object or scene body names), e.g. a
        finger and the object it closes on during a grasp approach. Undo with :meth:`disallow`."""
        self._allowed.add(frozenset((a, b)))
        self._allowed_changed()

    def disallow(self, a: str, b: str) -> None:
        self._allowed.discard(frozenset((a, b)))
        self._allowed_changed()

    def _allowed_changed(self) -> None:
        self._allowed_names = frozenset(n for p in self._allowed for n in p) | self._attached_allow
        self._static_cache = None

    def attach(self, name: str, mesh, T_tcp_object: np.ndarray, allow: Iterable[str] = ()) -> None:
        """Fix an object to the TCP while carrying it.

        Parameters
        ----------
        name : str, the object's name; a scene body of that name is taken out of the scene (it
            moves with the gripper now) and put back by :meth:`detach`
        mesh : trimesh.Trimesh or (vertices, faces), object frame, metres
        T_tcp_object : (4, 4) float, the object's frame in the TCP frame
        allow : scene body names the object may touch while attached (e.g. ``("table",)`` when
            planning starts with the object still resting on it)

        The object is not checked against the gripper links (:attr:`gripper_links`: fingers,
        knuckles, hand and the link they are mounted on); it is checked, exactly, against every
        other link, and against the scene as grown by the scene's margin.
        """
        if self._attached is not None:
            raise RuntimeError(f"{self._attached.name!r} is attached already; detach() it first")
        if name in self.kinematics.link_index:
            raise ValueError(f"an attached object cannot be named like the link {name!r}")
        mesh = _as_mesh(mesh)
        T = _check_pose(T_tcp_object, name)
        kin = self.kinematics
        zeros = np.zeros(kin.dof)
        W0 = kin.anchor_transforms(zeros, self._drive).copy()
        T_anchor_ee = np.linalg.inv(W0[self._ee_anchor]) @ kin.fk(zeros, self._drive)[self._ee]
        geom = bvh_model(mesh.vertices, mesh.faces)
        self._attached = _Part(name, fcl.CollisionObject(geom), geom, T_anchor_ee @ self.T_ee_tcp @ T,
                               (np.asarray(mesh.vertices, float), np.asarray(mesh.faces, int)))
        self._attached_spheres = bounding_spheres(mesh.vertices, mesh.faces)
        self._attached_allow = frozenset(allow)
        self._attached_mesh = mesh
        self._attached_removed = None
        if name in self.scene:
            self._attached_removed = self.scene.pose(name)
            self.scene.remove(name)
        self._part_by_geom[id(geom)] = self._attached
        self._allowed_changed()
        self._rebuild()

    def detach(self, T_world_object: np.ndarray | None = None) -> None:
        """Release the attached object: with ``T_world_object`` (4, 4) it goes into the scene there
        (its mesh as attached); without, a scene body taken out by :meth:`attach` is put back
        where it was."""
        if self._attached is None:
            return
        part, removed, mesh = self._attached, self._attached_removed, self._attached_mesh
        self._attached = self._attached_mesh = self._attached_removed = None
        self._attached_allow = frozenset()
        self._part_by_geom.pop(id(part.geom), None)
        if part.name not in self.scene:
            if T_world_object is not None:
                self.scene.add_mesh(part.name, mesh, T_world_object)
            elif removed is not None:
                self.scene.add_mesh(part.name, mesh, removed)
        self._allowed_changed()
        self._rebuild()

    @property
    def attached(self) -> str | None:
        """The attached object's name, or None."""
        return None if self._attached is None else self._attached.name

    # ------------------------------------------------------------------ kinematics
    def tcp_pose(self, q: np.ndarray) -> np.ndarray:
        """(4, 4) or (m, 4, 4) world pose of the TCP at ``q`` (n,) or (m, n)."""
        return self.kinematics.fk(q, self._drive, np.array([self._ee]))[..., 0, :, :] @ self.T_ee_tcp

    def tcp_step_count(self, a: np.ndarray, b: np.ndarray, max_ee_step: float) -> int:
        """Steps needed along the joint-space segment a -> b (each (n,)) so that no step moves the
        TCP more than ``max_ee_step`` (m). For ``PlanningProblem.edge_extra``; see
        :meth:`tcp_step_counts`."""
        return int(self.tcp_step_counts(np.asarray(a, float)[None], np.asarray(b, float)[None], max_ee_step)[0])

    def tcp_step_counts(self, a: np.ndarray, b: np.ndarray, max_ee_step: float) -> np.ndarray:
        """:meth:`tcp_step_count` of many segments a[i] -> b[i] ((m, n) each) in one batched forward
        kinematics call: the TCP path length, measured along a polyline through evenly spaced
        configurations (one per 0.1 rad of the largest joint change, 2 to 32 segments), over
        ``max_ee_step``. Returns (m,) int."""
        if not max_ee_step > 0:
            raise ValueError(f"max_ee_step must be > 0 m, got {max_ee_step!r}")
        a, b = np.atleast_2d(np.asarray(a, float)), np.atleast_2d(np.asarray(b, float))
        segments = np.clip(np.ceil(np.max(np.abs(b - a), axis=1) / 0.1), 2, 32).astype(np.intp)
        owner = np.repeat(np.arange(len(a)), segments + 1)
        first = np.repeat(np.cumsum(segments + 1) - (segments + 1), segments + 1)
        s = ((np.arange(len(owner)) - first) / segments[owner])[:, None]
        p = self.tcp_pose(a[owner] + s * (b - a)[owner])[:, :3, 3]
        d = np.linalg.norm(np.diff(p, axis=0), axis=1)
        d[np.flatnonzero(np.diff(owner))] = 0.0  # no length between one segment's end and the next's start
        length = np.bincount(owner[1:], weights=d, minlength=len(a))
        return np.ceil(length / max_ee_step).astype(np.intp)

    def within_limits(self, q: np.ndarray) -> bool:
        """Whether ``q`` (n,) lies within the joint limits."""
        q = np.asarray(q, float)
        return bool((q >= self._lo_tol).all() and (q <= self._hi_tol).all())

    # ------------------------------------------------------------------ queries
    def _update(self, q: np.ndarray) -> None:
        """Pose the broadphase bodies for ``q``; lazy parts wait for :meth:`_pose`."""
        self._tick += 1
        W = self._W = self.kinematics.anchor_transforms(q, self._drive)
        X = np.matmul(W[self._env_anchor], self._env_rel)
        R = np.ascontiguousarray(X[:, :3, :3])
        t = np.ascontiguousarray(X[:, :3, 3])
        for obj, Ri, ti in zip(self._env_objs, R, t):
            obj.setRotation(Ri)
            obj.setTranslation(ti)
        self.robot_manager.update()

    def _pose(self, p: _Part) -> None:
        if p.lazy and p.stamp != self._tick:
            T = self._W[p.anchor].dot(p.rel)
            p.obj.setRotation(np.ascontiguousarray(T[:3, :3]))
            p.obj.setTranslation(T[:3, 3].copy())
            p.stamp = self._tick

    def _last_contact(self) -> tuple:
        c = self._res.contacts[-1]
        self._res.contacts.clear()
        return c.o1, c.o2

    def _pair_allowed(self, a: str, b: str) -> bool:
        if frozenset((a, b)) in self._allowed:
            return True
        att = self._attached
        return att is not None and (a == att.name and b in self._attached_allow
                                    or b == att.name and a in self._attached_allow)

    def _env_callback(self, o1, o2, _) -> bool:
        if self._hit:
            return True
        if not fcl.collide(o1, o2, self._req, self._res):
            return False
        g1, g2 = self._last_contact()
        body = self._env_by_geom.get(id(g1))
        other, other_geom = o2, g2
        if body is None:
            body, other, other_geom = self._env_by_geom.get(id(g2)), o1, g1
        env_name = self.scene.name_of(other_geom)
        if body.direct or (env_name not in self._allowed_names and self._collect is None):
            hits = [(body.members[0].name if body.direct else body.label, env_name)]
            if body.direct and self._pair_allowed(hits[0][0], env_name):
                hits = []
        else:  # a merged group touched: which of its parts, and are they allowed?
            hits = []
            for p in body.members:
                self._pose(p)
                if fcl.collide(p.obj, other, self._req, self._res):
                    self._res.contacts.clear()
                    if not self._pair_allowed(p.name, env_name):
                        hits.append((p.name, env_name))
        if hits:
            if self._collect is None:
                self._hit = True
                return True
            self._collect.extend(hits)
        return False

    def _env_hit(self) -> bool:
        self._hit = False
        self.robot_manager.collide(self.scene.manager, None, self._env_callback)
        return self._hit

    def _static_pairs(self, first_only: bool) -> list[tuple[str, str]]:
        """The base (links no arm joint moves) against the scene's meshes (not its boxes: the base
        stands on the table)."""
        hits = []
        for name, kind, obj in self.scene.bodies():
            if kind == "box":
                continue
            for p in self._static_parts:
                if not self._pair_allowed(p.name, name) and fcl.collide(p.obj, obj, self._req, self._res):
                    self._res.contacts.clear()
                    hits.append((p.name, name))
                    if first_only:
                        return hits
        return hits

    def _static_hit(self) -> bool:
        """:meth:`_static_pairs`, cached until the scene, the drive or the exclusions change."""
        key = (id(self.scene), self.scene.version)
        if self._static_cache is None or self._static_cache[0] != key:
            self._static_cache = (key, bool(self._static_pairs(first_only=True)))
        return self._static_cache[1]

    def _self_hit(self, collect: list | None = None) -> bool:
        if not len(self._I):
            return False
        C = (self._W.reshape(-1, 4) @ self._sph_T).take(self._sph_flat).reshape(3, -1)  # (3, S) centres, world
        d = C.take(self._I, 1)
        d -= C.take(self._J, 1)
        d *= d
        d2 = d[0]
        d2 += d[1]
        d2 += d[2]
        near = self._owner[d2 <= self._rsum2]
        if not len(near):
            return False
        for k in sorted(set(near.tolist())):
            a, b, body_a, body_b, pairs = self._units[k]
            if body_a is not None and collect is None and not self._allowed:
                if fcl.collide(body_a.obj, body_b.obj, self._req, self._res):
                    self._res.contacts.clear()
                    return True
                continue
            for pa, pb in pairs:
                self._pose(pa)
                self._pose(pb)
                if fcl.collide(pa.obj, pb.obj, self._req, self._res):
                    self._res.contacts.clear()
                    if self._pair_allowed(pa.name, pb.name):
                        continue
                    if collect is None:
                        return True
                    collect.append((pa.name, pb.name))
        return False

    def _use(self, q, gripper) -> np.ndarray:
        if gripper is not None:
            self.set_gripper(gripper)
        q = np.asarray(q, float)
        if q.shape != (self.kinematics.dof,):
            raise ValueError(f"q must have shape ({self.kinematics.dof},) for joints {self.spec.arm_joints}, "
                             f"got {q.shape}")
        return q

    def in_collision(self, q: np.ndarray, gripper: float | None = None) -> bool:
        """Whether the robot at ``q`` (n,) touches the scene (grown by its margin) or itself.

        ``gripper`` sets the drive value first (and keeps it), see :meth:`set_gripper`.
        """
        self._update(self._use(q, gripper))
        return self._env_hit() or self._static_hit() or self._self_hit()

    def is_valid(self, q: np.ndarray) -> bool:
        """The planner's state validity checker: ``q`` (n,) within the joint limits and not in
        collision (clearance to the scene: the scene's margin; to itself: none).

        The links no joint moves (the base) are left out: a scene body touching them touches them
        in every configuration, which no motion changes (an object fallen against the base made
        every state of every plan invalid); the moving links are checked against it as against
        any body. :meth:`in_collision` and :meth:`collisions` still report the base's contacts."""
        q = np.asarray(q, float)
        if q.shape != self.lower.shape or not self.within_limits(q):
            return False
        self._update(q)
        return not (self._env_hit() or self._self_hit())

    def collisions(self, q: np.ndarray, gripper: float | None = None) -> list[tuple[str, str]]:
        """Every colliding pair at ``q`` (n,) as sorted (name, name) tuples (link, attached object
        and scene body names), for diagnostics."""
        self._update(self._use(q, gripper))
        found: list = []
        self._collect = found
        try:
            self._hit = False
            self.robot_manager.collide(self.scene.manager, None, self._env_callback)
        finally:
            self._collect = None
        found += self._static_pairs(first_only=False)
        self._self_hit(found)
        return sorted({tuple(sorted(p)) for p in found})

    def min_distance(self, q: np.ndarray, gripper: float | None = None) -> float:
        """Smallest distance (m) over the checked pairs at ``q`` (the scene as grown by its
        margin); 0 when in collision. A diagnostic: one FCL distance query per pair, slow (ms)."""
        if self.collisions(q, gripper):
            return 0.0
        req = fcl.DistanceRequest()
        best = np.inf
        parts = list(self._parts) + ([self._attached] if self._attached else [])
        for p in parts:
            self._pose(p)
        for p in parts:
            for body, kind, obj in self.scene.bodies():
                if p.name in self._static_links and kind == "box" or self._pair_allowed(p.name, body):
                    continue
                best = min(best, fcl.distance(p.obj, obj, req, fcl.DistanceResult()))
        for *_, pairs in self._units:
            for pa, pb in pairs:
                if not self._pair_allowed(pa.name, pb.name):
                    best = min(best, fcl.distance(pa.obj, pb.obj, req, fcl.DistanceResult()))
        return float(best)

