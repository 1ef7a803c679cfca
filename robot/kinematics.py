"""A robot's kinematic tree from its URDF, and vectorised forward kinematics in numpy.

No simulator: the URDF is parsed with ``xml.etree`` and every link's world transform is computed
from the arm joint vector ``q`` (rad, or m for prismatic joints) and the gripper drive value, so the
collision model (:mod:`robot.collision`) can evaluate thousands of states per second without a
BulletClient. Link frames are the URDF link frames (what PyBullet's ``getLinkState(...)[4:6]``
reports), the root link's frame is the robot's mount ``T_world_base``.

How joint values are set, as :class:`robot.arm.Arm` drives PyBullet:

- the arm joints, in the order of ``arm_joints``, from ``q``;
- every joint named in the gripper map, ``multiplier * drive`` (PyBullet ignores ``<mimic>``, so
  robots.yaml lists each coupled joint);
- any other ``<mimic>`` joint, ``multiplier * master + offset``;
- every other movable joint, 0.

Forward kinematics splits each link's transform into a part that the arm joints move and a rigid
remainder that depends only on the gripper drive (cached per drive value)::

    T_world_link = T_world_anchor(q) @ T_anchor_link(drive)

where the *anchor* of a link is its nearest ancestor (or itself) moved by an arm joint, or the root.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from perception.transforms import invert, rpy_to_matrix

JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed")
_DRIVE_CACHE_SIZE = 16


class UrdfError(ValueError):
    """A URDF that cannot be read or uses what this parser does not support; names the file."""


@dataclass(frozen=True)
class CollisionElement:
    """One ``<collision>`` element of a link.

    Attributes
    ----------
    kind : "mesh" | "box" | "cylinder" | "sphere"
    T_link_geom : (4, 4) float, the element's ``<origin>`` in the link frame
    mesh : Path of the resolved mesh file (kind "mesh"), else None
    scale : (3,) float, the mesh's ``scale`` (kind "mesh")
    size : (3,) float, a box's full edge lengths (m)
    radius, length : float, a cylinder's (along its z axis) or a sphere's radius (m)
    """

    kind: str
    T_link_geom: np.ndarray
    mesh: Path | None = None
    scale: np.ndarray = field(default_factory=lambda: np.ones(3))
    size: np.ndarray | None = None
    radius: float = 0.0
    length: float = 0.0


@dataclass(frozen=True)
class Joint:
    """A URDF joint.

    Attributes
    ----------
    name, type : str; type is one of :data:`JOINT_TYPES`
    parent, child : str, link names
    T_parent_joint : (4, 4) float, the joint's ``<origin>`` in the parent link frame
    axis : (3,) float, unit axis in the joint frame
    lower, upper : float, limits (rad or m; ±inf for continuous and fixed joints)
    mimic : (master joint name, multiplier, offset) or None
    """

    name: str
    type: str
    parent: str
    child: str
    T_parent_joint: np.ndarray
    axis: np.ndarray
    lower: float = -np.inf
    upper: float = np.inf
    mimic: tuple[str, float, float] | None = None


@dataclass(frozen=True)
class UrdfModel:
    """The parsed tree: ``links`` in topological order (root first), ``joints[i]`` the joint whose
    child is ``links[i + 1]``, and each link's collision elements."""

    name: str
    path: Path
    links: tuple[str, ...]
    joints: tuple[Joint, ...]
    collisions: dict[str, tuple[CollisionElement, ...]]

    @property
    def root(self) -> str:
        return self.links[0]


# --------------------------------------------------------------------------- parsing
def _floats(text: str | None, n: int, default: Sequence[float], what: str, path: Path) -> np.ndarray:
    if text is None:
        return np.asarray(default, float)
    try:
        v = np.array([float(s) for s in text.split()])
    except ValueError:
        raise UrdfError(f"{path}: {what} {text!r} is not {n} numbers") from None
    if v.shape != (n,):
        raise UrdfError(f"{path}: {what} {text!r} is not {n} numbers")
    return v


def _origin(el: ET.Element | None, path: Path, what: str) -> np.ndarray:
    T = np.eye(4)
    if el is not None:
        T[:3, :3] = rpy_to_matrix(_floats(el.get("rpy"), 3, (0, 0, 0), f"{what} origin rpy", path))
        T[:3, 3] = _floats(el.get("xyz"), 3, (0, 0, 0), f"{what} origin xyz", path)
    return T


def mesh_search_paths(urdf: Path) -> list[Path]:
    """Where mesh filenames are looked up, as PyBullet does: the URDF's folder, then pybullet_data."""
    import pybullet_data  # a path only; no simulator is started

    return [Path(urdf).resolve().parent, Path(pybullet_data.getDataPath())]


def resolve_mesh(filename: str, urdf: Path, search_paths: Iterable[Path] | None = None) -> Path:
    """The file a URDF mesh ``filename`` names.

    ``package://pkg/rest`` and ``file://`` prefixes are stripped; relative names are tried against
    each search path (default :func:`mesh_search_paths`) and, for ``package://`` names, also with
    the package folder dropped (``rest`` alone), as ROS would find the package folder itself.

    Raises
    ------
    UrdfError naming the URDF, the filename and the places tried.
    """
    paths = list(search_paths) if search_paths is not None else mesh_search_paths(urdf)
    name = filename.strip()
    rels = []
    if name.startswith("package://"):
        rest = name[len("package://"):]
        rels = [rest]
        if "/" in rest:
            rels.append(rest.split("/", 1)[1])
    elif name.startswith("file://"):
        rels = [name[len("file://"):]]
    else:
        rels = [name]
    tried = []
    for rel in rels:
        p = Path(rel)
        candidates = [p] if p.is_absolute() else [Path(base) / p for base in paths]
        for c in candidates:
            tried.append(str(c))
            if c.is_file():
                return c.resolve()
    raise UrdfError(f"{urdf}: mesh {filename!r} not found; tried {tried}")


def _collision_element(el: ET.Element, link: str, urdf: Path, search_paths) -> CollisionElement:
    T = _origin(el.find("origin"), urdf, f"link {link!r} collision")
    geom = el.find("geometry")
    shape = None if geom is None else next(iter(geom), None)
    if shape is None:
        raise UrdfError(f"{urdf}: link {link!r} has a <collision> without <geometry>")
    what = f"link {link!r} collision {shape.tag}"
    try:
        if shape.tag == "mesh":
            fn = shape.get("filename")
            if not fn:
                raise UrdfError(f"{urdf}: {what} has no filename")
            scale = _floats(shape.get("scale"), 3, (1, 1, 1), f"{what} scale", urdf)
            return CollisionElement("mesh", T, mesh=resolve_mesh(fn, urdf, search_paths), scale=scale)
        if shape.tag == "box":
            return CollisionElement("box", T, size=_floats(shape.get("size"), 3, None, f"{what} size", urdf))
        if shape.tag == "cylinder":
            return CollisionElement("cylinder", T, radius=float(shape.get("radius")), length=float(shape.get("length")))
        if shape.tag == "sphere":
            return CollisionElement("sphere", T, radius=float(shape.get("radius")))
    except (TypeError, ValueError) as e:
        if isinstance(e, UrdfError):
            raise
        raise UrdfError(f"{urdf}: {what} has missing or malformed attributes ({e})") from None
    raise UrdfError(f"{urdf}: {what}: unsupported geometry (expected mesh, box, cylinder or sphere)")


def _joint(el: ET.Element, urdf: Path) -> Joint:
    name = el.get("name")
    jtype = el.get("type")
    if jtype not in JOINT_TYPES:
        raise UrdfError(f"{urdf}: joint {name!r} has type {jtype!r}; supported: {list(JOINT_TYPES)}")
    parent, child = el.find("parent"), el.find("child")
    if parent is None or child is None or not parent.get("link") or not child.get("link"):
        raise UrdfError(f"{urdf}: joint {name!r} needs <parent link=...> and <child link=...>")
    axis = _floats(el.find("axis").get("xyz") if el.find("axis") is not None else None, 3, (1, 0, 0),
                   f"joint {name!r} axis", urdf)
    if jtype != "fixed":
        norm = np.linalg.norm(axis)
        if norm < 1e-12:
            raise UrdfError(f"{urdf}: joint {name!r} has a zero axis")
        axis = axis / norm
    lower, upper = -np.inf, np.inf
    lim = el.find("limit")
    if jtype in ("revolute", "prismatic"):
        if lim is None:
            raise UrdfError(f"{urdf}: {jtype} joint {name!r} needs a <limit>")
        lower, upper = float(lim.get("lower", 0.0)), float(lim.get("upper", 0.0))
    mimic = None
    m = el.find("mimic")
    if m is not None:
        if not m.get("joint"):
            raise UrdfError(f"{urdf}: joint {name!r} has a <mimic> without joint=")
        mimic = (m.get("joint"), float(m.get("multiplier", 1.0)), float(m.get("offset", 0.0)))
    origin = _origin(el.find("origin"), urdf, f"joint {name!r}")
    return Joint(name, jtype, parent.get("link"), child.get("link"), origin, axis, lower, upper, mimic)


def parse_urdf(path: Path, search_paths: Iterable[Path] | None = None) -> UrdfModel:
    """Links, joints and collision elements of a URDF, the tree sorted root first.

    Raises
    ------
    UrdfError for an unreadable file, an unsupported joint or geometry, a missing mesh, or a link
    graph that is not a single tree.
    """
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as e:
        raise UrdfError(f"{path}: cannot read the URDF ({e})") from None
    if root.tag != "robot":
        raise UrdfError(f"{path}: the top element is <{root.tag}>, expected <robot>")
    search_paths = list(search_paths) if search_paths is not None else mesh_search_paths(path)
    link_names = [el.get("name") for el in root.findall("link")]
    collisions = {}
    for el in root.findall("link"):
        name = el.get("name")
        collisions[name] = tuple(_collision_element(c, name, path, search_paths) for c in el.findall("collision"))
    joints = [_joint(el, path) for el in root.findall("joint")]
    known = set(link_names)
    by_child: dict[str, Joint] = {}
    for j in joints:
        for link in (j.parent, j.child):
            if link not in known:
                raise UrdfError(f"{path}: joint {j.name!r} names an unknown link {link!r}")
        if j.child in by_child:
            raise UrdfError(f"{path}: link {j.child!r} is the child of two joints")
        by_child[j.child] = j
    names = {j.name for j in joints}
    for j in joints:
        if j.mimic and j.mimic[0] not in names:
            raise UrdfError(f"{path}: joint {j.name!r} mimics an unknown joint {j.mimic[0]!r}")
    roots = [n for n in link_names if n not in by_child]
    if len(roots) != 1:
        raise UrdfError(f"{path}: expected one root link, found {roots}")
    children: dict[str, list[Joint]] = {n: [] for n in link_names}
    for j in joints:
        children[j.parent].append(j)
    order, stack = [], [roots[0]]
    while stack:  # depth-first, URDF order: every link after its parent
        link = stack.pop()
        order.append(link)
        stack.extend(j.child for j in reversed(children[link]))
    ordered_joints = [by_child[n] for n in order[1:]]
    if len(order) != len(link_names):
        raise UrdfError(f"{path}: links {sorted(known - set(order))} are not connected to the root")
    return UrdfModel(root.get("name", path.stem), path, tuple(order), tuple(ordered_joints), collisions)


# --------------------------------------------------------------------------- kinematics
def _skew(a: np.ndarray) -> np.ndarray:
    return np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]], float)


class RobotKinematics:
    """Forward kinematics of every link of a URDF, for arm joints ``q`` and a gripper drive value.

    Parameters
    ----------
    model : UrdfModel
    arm_joints : joint names, the order of ``q``
    gripper_joints : joint name -> multiplier of the drive value
    T_world_base : (4, 4) float, world pose of the root link frame (the mount)

    Attributes
    ----------
    links : tuple of link names; ``fk`` returns transforms in this order
    link_index : dict link name -> index into ``links``
    lower, upper : (n,) arm joint limits (±inf for continuous joints)
    """

    def __init__(self, model: UrdfModel, arm_joints: Sequence[str], gripper_joints: dict[str, float] | None = None,
                 T_world_base: np.ndarray | None = None):
        self.model = model
        self.links = model.links
        self.link_index = {n: i for i, n in enumerate(self.links)}
        self.T_world_base = np.eye(4) if T_world_base is None else np.asarray(T_world_base, float).copy()
        if self.T_world_base.shape != (4, 4):
            raise ValueError(f"T_world_base must be (4, 4), got shape {self.T_world_base.shape}")
        joints = {j.name: j for j in model.joints}
        self.arm_joints = tuple(arm_joints)
        self.gripper_joints = dict(gripper_joints or {})
        for n in (*self.arm_joints, *self.gripper_joints):
            if n not in joints:
                raise ValueError(f"{model.path}: no joint {n!r}; joints: {sorted(joints)}")
            if joints[n].type == "fixed":
                raise ValueError(f"{model.path}: joint {n!r} is fixed and cannot be driven")
        overlap = set(self.arm_joints) & set(self.gripper_joints)
        if overlap:
            raise ValueError(f"joints {sorted(overlap)} are both arm and gripper joints")
        self._parent = np.array([-1] + [self.link_index[j.parent] for j in model.joints])
        arm = [joints[n] for n in self.arm_joints]
        self.lower = np.array([j.lower for j in arm])
        self.upper = np.array([j.upper for j in arm])
        # anchors: the root and the child link of each arm joint, processed in tree order
        arm_child = {self.link_index[j.child]: k for k, j in enumerate(arm)}
        anchor_of = np.zeros(len(self.links), int)
        for i in range(1, len(self.links)):
            anchor_of[i] = i if i in arm_child else anchor_of[self._parent[i]]
        self._anchor_of = anchor_of
        self._chain = sorted(arm_child.items())  # (child link index, arm joint k), tree order
        self._chain_parent_anchor = [anchor_of[self._parent[i]] for i, _ in self._chain]
        n = len(arm)
        self._axes = np.array([j.axis for j in arm]).reshape(n, 3)
        self._rev = np.array([j.type in ("revolute", "continuous") for j in arm], float)
        self._pris = np.array([j.type == "prismatic" for j in arm], float)
        self._all_revolute = bool(self._rev.all())
        self._drive_cache: OrderedDict[float, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        # buffers of the single-configuration path (so that FK is a handful of numpy calls)
        self._coef = np.zeros((4, n))  # rows: 1, cos, sin, prismatic displacement
        self._coef[0] = 1.0
        self._coef_view = self._coef.T[:, None, :]
        self._M = np.empty((n, 1, 16))
        self._M_views = [self._M[k, 0].reshape(4, 4) for k in range(n)]
        self._W = np.zeros((len(self.links), 4, 4))
        self._W[0] = self.T_world_base
        self._W_views = [self._W[i] for i in range(len(self.links))]
        self._steps = [(self._W_views[pa], self._M_views[k], self._W_views[child])
                       for (child, k), pa in zip(self._chain, self._chain_parent_anchor)]
        self._all = np.arange(len(self.links))

    @classmethod
    def from_spec(cls, spec, T_world_base: np.ndarray, search_paths: Iterable[Path] | None = None) -> "RobotKinematics":
        """The kinematics of a :class:`robot.arm.RobotSpec` mounted at ``T_world_base`` (4, 4)."""
        return cls(parse_urdf(spec.urdf, search_paths), spec.arm_joints, spec.gripper.joints, T_world_base)

    @property
    def dof(self) -> int:
        return len(self.arm_joints)

    # ------------------------------------------------------------------ joint values
    def joint_values(self, q: np.ndarray, drive: float = 0.0) -> dict[str, float]:
        """Every movable joint's value (rad or m) for arm joints ``q`` (n,) and the gripper drive."""
        q = self._check_q(q)
        if q.ndim != 1:
            raise ValueError(f"joint_values takes one configuration (n,), got shape {q.shape}")
        values = dict(zip(self.arm_joints, map(float, q)))
        values.update({n: m * float(drive) for n, m in self.gripper_joints.items()})
        pending = [j for j in self.model.joints if j.type != "fixed" and j.name not in values]
        for _ in range(len(pending) + 1):  # mimic chains resolve in at most len(pending) passes
            left = []
            for j in pending:
                if j.mimic is None:
                    values[j.name] = 0.0
                elif j.mimic[0] in values:
                    values[j.name] = j.mimic[1] * values[j.mimic[0]] + j.mimic[2]
                else:
                    left.append(j)
            pending = left
            if not pending:
                break
        if pending:
            raise UrdfError(f"{self.model.path}: mimic joints {[j.name for j in pending]} form a cycle")
        return values

    def _check_q(self, q) -> np.ndarray:
        q = np.asarray(q, float)
        if q.shape[-1:] != (self.dof,) or q.ndim > 2:
            raise ValueError(f"q must have shape ({self.dof},) or (m, {self.dof}) for joints {self.arm_joints}, "
                             f"got shape {q.shape}")
        return q

    # ------------------------------------------------------------------ forward kinematics
    def fk_tree(self, q: np.ndarray, drive: float = 0.0) -> np.ndarray:
        """(L, 4, 4) world transforms of every link, joint by joint (the reference implementation,
        a Python loop over the joints; :meth:`fk` is the fast path)."""
        values = self.joint_values(q, drive)
        W = np.empty((len(self.links), 4, 4))
        W[0] = self.T_world_base
        for i, j in enumerate(self.model.joints, start=1):
            W[i] = W[self._parent[i]] @ j.T_parent_joint @ _motion(j, values.get(j.name, 0.0))
        return W

    def _drive_terms(self, drive: float) -> tuple[np.ndarray, np.ndarray]:
        """Per drive value, cached: (n, 4, 16) ``P`` and (L, 4, 4) ``T_anchor_link``.

        Arm joint k moves its child anchor by ``A_k @ motion_k(q_k)`` (``A_k``: parent anchor ->
        joint frame at q_k = 0). For a revolute joint with unit axis a and skew matrix K, Rodrigues'
        ``R = cos I + sin K + (1 - cos) a a^T`` makes that product linear in (1, cos, sin, d)::

            A_k @ motion_k = P[k, 0] + cos q P[k, 1] + sin q P[k, 2] + d P[k, 3]

        with d the displacement of a prismatic joint (cos = 1, sin = 0 there).
        """
        key = float(drive)
        hit = self._drive_cache.get(key)
        if hit is not None:
            self._drive_cache.move_to_end(key)
            return hit
        W0 = self.fk_tree(np.zeros(self.dof), key)
        inv = {a: invert(W0[a]) for a in set(self._anchor_of.tolist())}
        rel = np.array([inv[self._anchor_of[i]] @ W0[i] for i in range(len(self.links))])
        P = np.zeros((self.dof, 4, 4, 4))
        for (child, k), pa in zip(self._chain, self._chain_parent_anchor):
            A = inv[pa] @ W0[child]  # W0[child] is the joint frame at q_k = 0
            Ar, a = A[:3, :3], self._axes[k]
            if self._rev[k]:
                aat = np.outer(a, a)
                P[k, 0, :3, :3] = Ar @ aat
                P[k, 1, :3, :3] = Ar - Ar @ aat
                P[k, 2, :3, :3] = Ar @ _skew(a)
            else:
                P[k, 0, :3, :3] = Ar
                P[k, 3, :3, 3] = Ar @ a
            P[k, 0, :3, 3] = A[:3, 3]
            P[k, 0, 3, 3] = 1.0
        hit = (P.reshape(self.dof, 4, 16), rel)
        self._drive_cache[key] = hit
        while len(self._drive_cache) > _DRIVE_CACHE_SIZE:
            self._drive_cache.popitem(last=False)
        return hit

    def anchor_transforms(self, q: np.ndarray, drive: float = 0.0) -> np.ndarray:
        """(..., L, 4, 4) world transform of each link's anchor (only the anchor slots are
        meaningful). For one configuration the result is an internal buffer, valid until the next
        call: copy it to keep it."""
        P, _ = self._drive_terms(drive)
        q = np.asarray(q, float)
        if q.shape == (self.dof,):
            coef = self._coef
            if self._all_revolute:
                np.cos(q, out=coef[1])
                np.sin(q, out=coef[2])
            else:
                theta = q * self._rev
                np.cos(theta, out=coef[1])
                np.sin(theta, out=coef[2])
                np.multiply(q, self._pris, out=coef[3])
            np.matmul(self._coef_view, P, out=self._M)
            for parent, step, child in self._steps:
                parent.dot(step, out=child)  # ndarray.dot: the cheapest call for 4 x 4
            return self._W
        q = self._check_q(q)
        lead = q.shape[:-1]
        coef = np.empty(lead + (self.dof, 1, 4))
        theta = q * self._rev
        coef[..., 0, 0] = 1.0
        coef[..., 0, 1] = np.cos(theta)
        coef[..., 0, 2] = np.sin(theta)
        coef[..., 0, 3] = q * self._pris
        M = (coef @ P).reshape(lead + (self.dof, 4, 4))
        W = np.zeros(lead + (len(self.links), 4, 4))
        W[..., 0, :, :] = self.T_world_base
        for (child, k), pa in zip(self._chain, self._chain_parent_anchor):
            W[..., child, :, :] = W[..., pa, :, :] @ M[..., k, :, :]
        return W

    def fk(self, q: np.ndarray, drive: float = 0.0, links: np.ndarray | None = None) -> np.ndarray:
        """World transforms of links, vectorised. Not thread-safe (reuses internal buffers).

        Parameters
        ----------
        q : (n,) or (m, n) arm joint values (rad; m for prismatic joints)
        drive : gripper drive value (rad or m, see robots.yaml)
        links : optional (k,) int indices into :attr:`links` (default all)

        Returns
        -------
        (L, 4, 4) or (m, L, 4, 4) float (L = k when ``links`` is given), URDF link frames in the world.
        """
        W = self.anchor_transforms(q, drive)
        _, rel = self._drive_terms(drive)
        idx = self._all if links is None else np.asarray(links, int)
        return np.matmul(W[..., self._anchor_of[idx], :, :], rel[idx])

    def link_transform(self, q: np.ndarray, link: str, drive: float = 0.0) -> np.ndarray:
        """(4, 4) or (m, 4, 4) world transform of one named link."""
        if link not in self.link_index:
            raise ValueError(f"{self.model.path}: no link {link!r}; links: {list(self.links)}")
        return self.fk(q, drive, np.array([self.link_index[link]]))[..., 0, :, :]

    def anchor_of(self, link: str) -> str:
        """The link's anchor: its nearest ancestor-or-self moved by an arm joint, or the root."""
        return self.links[self._anchor_of[self.link_index[link]]]

    def anchor_joint(self, anchor: str) -> tuple[int, str] | None:
        """For an anchor moved by arm joint k: (k, the anchor of that joint's parent link); None
        for the root. The relative pose of two such anchors depends on q[k] (and the drive) only."""
        i = self.link_index[anchor]
        for (child, k), pa in zip(self._chain, self._chain_parent_anchor):
            if child == i:
                return k, self.links[pa]
        return None

    def subtree(self, link: str) -> list[str]:
        """``link`` and all its descendants."""
        i0 = self.link_index[link]
        out = []
        for i, name in enumerate(self.links):
            k = i
            while k > 0 and k != i0:
                k = self._parent[k]
            if k == i0:
                out.append(name)
        return out

    def parent(self, link: str) -> str | None:
        i = self.link_index[link]
        return None if i == 0 else self.links[self._parent[i]]


def _motion(joint: Joint, value: float) -> np.ndarray:
    """(4, 4) motion of a joint at ``value`` in its own frame."""
    T = np.eye(4)
    if joint.type in ("revolute", "continuous"):
        K = _skew(joint.axis)
        T[:3, :3] = np.eye(3) + np.sin(value) * K + (1 - np.cos(value)) * (K @ K)
    elif joint.type == "prismatic":
        T[:3, 3] = joint.axis * value
    return T
