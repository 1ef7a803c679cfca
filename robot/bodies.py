"""Twin bodies: a registered mesh becomes a URDF body for the twin.

:func:`make_body` takes the registered mesh (world frame, metres) and writes, into a folder::

    <name>_<hash>.urdf         one link "baseLink": <contact> friction, <inertial> (mass, diagonal
                               tensor), <visual> and <collision> meshes
    visual_<hash>.obj          the repaired surface simplified to ``visual_face_budget`` faces
    collision_<hash>.obj       the convex decomposition, each convex part its own ``o partN``
                               object (PyBullet builds a compound of convex hulls from it)

Steps
-----
1. Repair (trimesh): merge vertices, drop degenerate and duplicate faces, make the winding
   consistent and the normals outward, fill small holes. A mesh still not watertight is replaced
   by its convex hull for mass, inertia and collision, and the body's ``repair`` says so.
2. Simplify the visual mesh (quadric decimation, fast_simplification via trimesh) to the face
   budget; the decomposition gets its own, usually equal, budget.
3. Convex decomposition by the configured backend, falling back in the order of
   :data:`FALLBACK`: ``"coacd"`` → ``"vhacd"`` (PyBullet's V-HACD) → ``"hull"`` (one convex hull).
   CoACD and V-HACD run in a forked child process, which gives them a real time budget
   (``decompose_timeout_s``; a C call cannot be interrupted in-process), keeps their console
   output and any crash out of this process, and keeps CoACD's statically linked C++ runtime out
   of it (importing open3d after coacd in one process fails with ``std::bad_cast``). Where this
   process has loaded coacd itself, CoACD runs in a fresh interpreter instead: a fork would
   inherit its OpenMP runtime and hang. A result
   that misses the mesh (bounding box off by more than ``max(3 mm, 10 %)`` of its extent, or hull
   volumes summing to under half the mesh volume) counts as a failure.
4. Mass = volume × density, clamped to ``[min_mass, max_mass]``; the inertia tensor about the
   centre of mass from the (repaired) mesh, scaled to that mass.

Frames
------
The *body frame* (the URDF base link) sits at the mesh's centre of mass on its principal axes of
inertia, chosen as near the world's axes as the tensor allows: ``T_world_body = [R | com_world]``,
every written mesh is the registered mesh moved into that frame, and the ``<inertial>`` has a
zero origin and a diagonal tensor. So PyBullet's centre-of-mass frame is the link frame (it would
otherwise rotate it onto the principal axes it computes), which also matters for contact: Bullet
wraps a shape whose inertial frame is rotated in a compound whose children keep the default
1 mm collision margin, which :mod:`robot.twin` cannot zero (bodies would float 1 mm high).
Poses are still read through ``getDynamicsInfo``'s local inertial frame.

Every file is named by the SHA-1 of its content (first 12 hex digits) because PyBullet caches
collision shapes by file path for the life of a client — by the mesh's path and, as measured with
pybullet 3.2.7, by the URDF's path too: a regenerated body written under an old name loads the old
shape. Identical content gets the same names, so rewriting a body changes nothing.
"""
from __future__ import annotations

import hashlib
import multiprocessing
import os
import pickle
import re
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Literal

import numpy as np
import trimesh

from perception.transforms import dict_to_matrix, invert, pose_dict, transform_points

#: What each decomposition backend falls back to when it fails, is missing or times out.
FALLBACK: dict[str, str | None] = {"coacd": "vhacd", "vhacd": "hull", "hull": None}
TWIN_RGBA = (0.55, 0.70, 0.85, 1.0)  # colour of twin bodies in the GUI
_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")
_MIN_PART_VOLUME = 1e-10  # m^3: a convex part smaller than this (a sliver) is dropped
_FIT_TOL = (0.003, 0.10)  # m and fraction of the extent: a decomposition's bounding box tolerance
_URDF = """<?xml version="1.0"?>
<!-- twinpick twin body: body frame at the centre of mass, on the principal axes; metres, kg -->
<robot name="{name}">
  <link name="baseLink">
    <contact>
      <lateral_friction value="{lateral}"/>
      <spinning_friction value="{spinning}"/>
      <rolling_friction value="{rolling}"/>
    </contact>
    <inertial>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <mass value="{mass!r}"/>
      <inertia ixx="{I[0]:.9e}" ixy="0" ixz="0" iyy="{I[1]:.9e}" iyz="0" izz="{I[2]:.9e}"/>
    </inertial>
    <visual>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <geometry><mesh filename="{visual}" scale="1 1 1"/></geometry>
      <material name="twin"><color rgba="{rgba}"/></material>
    </visual>
    <collision>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <geometry><mesh filename="{collision}" scale="1 1 1"/></geometry>
    </collision>
  </link>
</robot>
"""


class BodyError(ValueError):
    """A mesh that cannot become a body (empty, non-finite, flat, a bad name); names the body."""


@dataclass(frozen=True)
class BodyConfig:
    """Parameters of twin bodies (mass, friction, meshes, convex decomposition)."""

    density: float = field(default=500.0, metadata={
        "unit": "kg/m^3", "lo": 1.0, "hi": 20000.0,
        "doc": "uniform density of a twin body (household objects: 400-600; water 1000)"})
    min_mass: float = field(default=0.01, metadata={
        "unit": "kg", "lo": 1e-4, "hi": 100.0, "doc": "mass clamp, low end"})
    max_mass: float = field(default=3.0, metadata={
        "unit": "kg", "lo": 1e-4, "hi": 1000.0, "doc": "mass clamp, high end"})
    lateral_friction: float = field(default=0.8, metadata={
        "unit": "", "lo": 0.0, "hi": 5.0, "doc": "Coulomb friction coefficient"})
    spinning_friction: float = field(default=0.001, metadata={
        "unit": "m", "lo": 0.0, "hi": 1.0, "doc": "torsional friction about the contact normal"})
    rolling_friction: float = field(default=0.001, metadata={
        "unit": "m", "lo": 0.0, "hi": 1.0, "doc": "rolling resistance"})
    visual_face_budget: int = field(default=2000, metadata={
        "unit": "faces", "lo": 20, "hi": 1000000, "doc": "the visual mesh is simplified to at most this"})
    decomposition: Literal["coacd", "vhacd", "hull"] = field(default="coacd", metadata={
        "unit": "", "lo": None, "hi": None,
        "doc": "convex decomposition backend; falls back coacd -> vhacd -> hull"})
    decompose_face_budget: int = field(default=2000, metadata={
        "unit": "faces", "lo": 20, "hi": 1000000,
        "doc": "the mesh handed to the decomposition is simplified to at most this (time grows with it)"})
    decompose_timeout_s: float = field(default=3.0, metadata={
        "unit": "s", "lo": 0.001, "hi": 600.0,
        "doc": "time budget of one decomposition backend before falling back to the next"})
    coacd_threshold: float = field(default=0.08, metadata={
        "unit": "", "lo": 0.01, "hi": 1.0,
        "doc": "CoACD concavity threshold: lower keeps more detail with more parts (CoACD default 0.05)"})
    refine_threshold: float = field(default=0.03, metadata={
        "unit": "", "lo": 0.0, "hi": 1.0,
        "doc": "CoACD concavity threshold of a body decomposed again because its parts hide a concavity a grasp needs (0: never)"})
    coacd_max_convex_hull: int = field(default=12, metadata={
        "unit": "parts", "lo": -1, "hi": 256, "doc": "CoACD most convex parts after merging (-1: no limit)"})
    coacd_resolution: int = field(default=500, metadata={
        "unit": "samples", "lo": 100, "hi": 100000,
        "doc": "CoACD surface samples for the concavity metric (CoACD default 2000)"})
    coacd_mcts_iterations: int = field(default=30, metadata={
        "unit": "", "lo": 1, "hi": 10000, "doc": "CoACD tree-search iterations per cut (default 150)"})
    coacd_mcts_nodes: int = field(default=10, metadata={
        "unit": "", "lo": 1, "hi": 1000, "doc": "CoACD tree-search children per node (default 20)"})
    coacd_mcts_max_depth: int = field(default=2, metadata={
        "unit": "", "lo": 1, "hi": 10, "doc": "CoACD tree-search depth (default 3)"})
    coacd_preprocess_mode: Literal["off", "auto", "on"] = field(default="off", metadata={
        "unit": "", "lo": None, "hi": None,
        "doc": "CoACD manifold remeshing; the repaired mesh is closed, so off (auto/on remesh: slower, coarser)"})
    coacd_preprocess_resolution: int = field(default=30, metadata={
        "unit": "voxels", "lo": 10, "hi": 200, "doc": "CoACD remeshing grid when preprocessing"})
    vhacd_resolution: int = field(default=50000, metadata={
        "unit": "voxels", "lo": 10000, "hi": 64000000, "doc": "V-HACD voxel count (fallback backend)"})
    max_hull_vertices: int = field(default=64, metadata={
        "unit": "vertices", "lo": 8, "hi": 1024, "doc": "V-HACD most vertices per convex part"})
    seed: int = field(default=0, metadata={
        "unit": "", "lo": 0, "hi": None, "doc": "seed of CoACD's random search"})


def refined(config: BodyConfig, body: "TwinBody | None" = None) -> BodyConfig | None:
    """The config a body is decomposed again with when its convex parts hide a concavity a grasp
    needs (CoACD at ``refine_threshold``), or None when that would not be finer (or is off), or,
    given the ``body`` made with ``config``, when its decomposition was a fallback (the configured
    backend timed out or failed: a finer CoACD would not do better)."""
    if not config.refine_threshold or (config.decomposition == "coacd"
                                       and config.refine_threshold >= config.coacd_threshold):
        return None
    if body is not None and body.decomposition != config.decomposition:
        return None
    return replace(config, decomposition="coacd", coacd_threshold=config.refine_threshold)


@dataclass(frozen=True, eq=False)
class TwinBody:
    """A twin body written to disk.

    Attributes
    ----------
    name : str
    urdf : Path, the body's URDF (load with ``URDF_USE_INERTIA_FROM_FILE``)
    visual_obj, collision_obj : Path, its meshes (body frame, metres)
    T_world_body : (4, 4) float, world pose to load the body's base-link frame at (the centre
        of mass on the principal axes, where the registered mesh is)
    mass : float, kg
    inertia : (3, 3) float, kg m^2, about the centre of mass in the body frame (diagonal: the
        principal moments; in the world, ``R @ inertia @ R.T`` with ``R = T_world_body[:3, :3]``)
    com_world : (3,) float, m, centre of mass in the world (the body-frame origin)
    volume : float, m^3, of the repaired mesh (or of its convex hull, see ``repair``)
    n_convex : int, convex parts in ``collision_obj``
    decomposition : str, the backend that produced them ("coacd" | "vhacd" | "hull")
    repair : str, "watertight" or "convex hull: ..." when the repair could not close the mesh
    notes : tuple of str, fallbacks and clamps, each with its reason
    timings_ms : dict, {"repair", "simplify", "decompose", "write"} in ms
    """

    name: str
    urdf: Path
    visual_obj: Path
    collision_obj: Path
    T_world_body: np.ndarray
    mass: float
    inertia: np.ndarray
    com_world: np.ndarray
    volume: float
    n_convex: int
    decomposition: str
    repair: str
    notes: tuple[str, ...] = ()
    timings_ms: dict = field(default_factory=dict)

    def to_dict(self, relative_to: Path | None = None) -> dict:
        """Plain data for the session record; paths relative to ``relative_to`` when inside it."""
        def rel(p: Path) -> str:
            if relative_to is not None:
                try:
                    return str(Path(p).resolve().relative_to(Path(relative_to).resolve()))
                except ValueError:
                    pass
            return str(p)
        return {"name": self.name, "urdf": rel(self.urdf), "visual_obj": rel(self.visual_obj),
                "collision_obj": rel(self.collision_obj), "T_world_body": pose_dict(self.T_world_body),
                "mass": float(self.mass), "inertia": np.asarray(self.inertia, float).tolist(),
                "com_world": [float(v) for v in self.com_world], "volume": float(self.volume),
                "n_convex": int(self.n_convex), "decomposition": self.decomposition, "repair": self.repair,
                "notes": list(self.notes), "timings_ms": {k: float(v) for k, v in self.timings_ms.items()}}

    @classmethod
    def from_dict(cls, data: dict, root: Path | None = None) -> "TwinBody":
        """Inverse of :meth:`to_dict`; relative paths are taken from ``root``."""
        def path(s: str) -> Path:
            p = Path(s)
            return p if p.is_absolute() or root is None else Path(root) / p
        return cls(name=data["name"], urdf=path(data["urdf"]), visual_obj=path(data["visual_obj"]),
                   collision_obj=path(data["collision_obj"]), T_world_body=dict_to_matrix(data["T_world_body"]),
                   mass=float(data["mass"]), inertia=np.asarray(data["inertia"], float),
                   com_world=np.asarray(data["com_world"], float), volume=float(data["volume"]),
                   n_convex=int(data["n_convex"]), decomposition=data["decomposition"], repair=data["repair"],
                   notes=tuple(data.get("notes", ())), timings_ms=dict(data.get("timings_ms", {})))


# --------------------------------------------------------------------------- the stage
def make_body(mesh: trimesh.Trimesh, folder: Path, name: str, config: BodyConfig = BodyConfig()) -> TwinBody:
    """Turn a registered mesh into a twin body written into ``folder``.

    Parameters
    ----------
    mesh : trimesh.Trimesh, the registered mesh, world frame, metres (not modified)
    folder : Path, created if missing; receives the hash-named URDF and meshes
    name : str, the body's name (letters, digits, ``_ . -``), the start of the URDF's file name
    config : BodyConfig

    Returns
    -------
    TwinBody

    Raises
    ------
    BodyError naming the body: no faces, non-finite vertices, a flat or point-like mesh, a bad name.
    """
    if not isinstance(name, str) or not _NAME.match(name):
        raise BodyError(f"body name {name!r}: use letters, digits, '_', '.' or '-' (it names files)")
    timings = {}
    notes: list[str] = []
    t = time.perf_counter()
    surface, solid, repair = repair_mesh(mesh, name)
    timings["repair"] = _ms(t)

    t = time.perf_counter()
    visual, note = simplify_mesh(surface, config.visual_face_budget)
    if note:
        notes.append(f"visual mesh: {note}")
    if solid is surface and config.decompose_face_budget == config.visual_face_budget:
        coarse = visual
    else:
        coarse, _ = simplify_mesh(solid, config.decompose_face_budget)
    timings["simplify"] = _ms(t)

    t = time.perf_counter()
    if solid is not surface:  # the solid is already one convex hull
        config = replace(config, decomposition="hull")
    parts, method, tried = decompose(coarse, solid, config)
    notes += tried
    timings["decompose"] = _ms(t)

    t = time.perf_counter()
    mass, inertia_world, note = mass_properties(solid, config)
    if note:
        notes.append(note)
    moments, axes = principal_axes(inertia_world)
    T_world_body = np.eye(4)
    T_world_body[:3, :3], T_world_body[:3, 3] = axes, solid.center_mass
    T_body_world = invert(T_world_body)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    vis_text = obj_text([visual], T_body_world, "visual")
    col_text = obj_text(parts, T_body_world, "part")
    visual_obj = folder / f"visual_{content_hash(vis_text)}.obj"
    collision_obj = folder / f"collision_{content_hash(col_text)}.obj"
    _write(visual_obj, vis_text)
    _write(collision_obj, col_text)
    urdf_text = _URDF.format(name=name, lateral=config.lateral_friction, spinning=config.spinning_friction,
                             rolling=config.rolling_friction, mass=float(mass), I=moments,
                             visual=visual_obj.name, collision=collision_obj.name,
                             rgba=" ".join(f"{c:.3g}" for c in TWIN_RGBA))
    urdf = folder / f"{name}_{content_hash(urdf_text)}.urdf"
    _write(urdf, urdf_text)
    timings["write"] = _ms(t)
    return TwinBody(name=name, urdf=urdf, visual_obj=visual_obj, collision_obj=collision_obj,
                    T_world_body=T_world_body, mass=mass, inertia=np.diag(moments),
                    com_world=T_world_body[:3, 3].copy(), volume=float(solid.volume), n_convex=len(parts),
                    decomposition=method, repair=repair, notes=tuple(notes), timings_ms=timings)


# --------------------------------------------------------------------------- repair and simplification
def check_mesh(mesh, name: str) -> None:
    """Raise :class:`BodyError` naming ``name`` for a mesh no body can be made from."""
    if not isinstance(mesh, trimesh.Trimesh):
        raise BodyError(f"body {name!r}: expected a trimesh.Trimesh, got {type(mesh).__name__}")
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    if len(f) == 0 or len(v) < 3:
        raise BodyError(f"body {name!r}: the mesh has no faces ({len(v)} vertices, {len(f)} faces)")
    if not np.all(np.isfinite(v)):
        bad = int(np.sum(~np.all(np.isfinite(v), axis=1)))
        raise BodyError(f"body {name!r}: the mesh has {bad} non-finite (NaN or inf) vertices")
    if f.min() < 0 or f.max() >= len(v):
        raise BodyError(f"body {name!r}: faces index vertices out of range [0, {len(v)})")
    used = v[np.unique(f)]
    axes = np.linalg.svd(used - used.mean(axis=0), full_matrices=False)[2]
    spans = np.ptp((used - used.mean(axis=0)) @ axes.T, axis=0)  # along the principal directions, m
    if spans[1] <= 1e-6:
        raise BodyError(f"body {name!r}: the mesh is a point or a line ({spans[0]:.3g} m long)")
    if spans[2] <= 1e-6:
        raise BodyError(f"body {name!r}: the mesh is flat ({spans[2]:.3g} m thick), it encloses no volume")


def repair_mesh(mesh: trimesh.Trimesh, name: str) -> tuple[trimesh.Trimesh, trimesh.Trimesh, str]:
    """Repair a copy of ``mesh``.

    Returns
    -------
    surface : the repaired mesh (for the visual)
    solid : ``surface`` when it is watertight with a positive volume, else its convex hull
        (for mass, inertia and the decomposition)
    repair : "watertight" or "convex hull: <why>"

    Raises
    ------
    BodyError (see :func:`check_mesh`), also for a mesh with no volume even as a convex hull.
    """
    check_mesh(mesh, name)
    m = trimesh.Trimesh(np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64), process=False)
    m.merge_vertices()
    m.update_faces(m.nondegenerate_faces())
    m.update_faces(m.unique_faces())
    m.remove_unreferenced_vertices()
    if len(m.faces) == 0:
        raise BodyError(f"body {name!r}: every face of the mesh is degenerate")
    trimesh.repair.fix_normals(m, multibody=True)
    if not m.is_watertight:
        trimesh.repair.fill_holes(m)
    if m.is_watertight and m.is_winding_consistent and m.volume > 0:
        return m, m, "watertight"
    why = "not watertight after repair" if not m.is_watertight else "no positive volume after repair"
    try:
        hull = m.convex_hull
    except Exception as e:  # qhull raises its own error types for flat input
        raise BodyError(f"body {name!r}: the mesh is flat, no convex hull ({e})") from None
    if not hull.volume > 1e-12:
        raise BodyError(f"body {name!r}: the mesh encloses no volume (convex hull {hull.volume:.3g} m^3)")
    return m, hull, f"convex hull: {why}"


def simplify_mesh(mesh: trimesh.Trimesh, face_count: int) -> tuple[trimesh.Trimesh, str]:
    """Quadric decimation to at most ``face_count`` faces (fast_simplification, through trimesh).

    Returns the mesh (``mesh`` itself when already small enough) and a note ("" when none): the
    mesh is returned unsimplified, with a note, when fast_simplification is not installed.
    """
    if len(mesh.faces) <= face_count:
        return mesh, ""
    try:
        out = mesh.simplify_quadric_decimation(face_count=int(face_count))
    except ImportError:
        return mesh, f"not simplified ({len(mesh.faces)} faces): pip install fast-simplification"
    out.merge_vertices()
    out.update_faces(out.nondegenerate_faces())
    out.remove_unreferenced_vertices()
    return out, ""


# --------------------------------------------------------------------------- convex decomposition
def decompose(coarse: trimesh.Trimesh, solid: trimesh.Trimesh, config: BodyConfig
              ) -> tuple[list[trimesh.Trimesh], str, list[str]]:
    """Convex parts (world frame) of ``coarse`` (the simplified ``solid``), by the configured
    backend and then its fallbacks (:data:`FALLBACK`).

    Returns the parts (each a closed convex trimesh), the backend that made them, and a note for
    each backend that failed.
    """
    method: str | None = config.decomposition
    if method not in DECOMPOSERS:
        raise ValueError(f"decomposition {method!r}: expected one of {sorted(DECOMPOSERS)}")
    notes = []
    while method is not None:
        try:
            source = solid if method == "hull" else coarse
            parts = [p for p in (_convex_part(v) for v, _ in DECOMPOSERS[method](source, config)) if p is not None]
            _check_fit(parts, solid)
            return parts, method, notes
        except Exception as e:  # any failure of a backend means: try the next one
            notes.append(f"{method} failed ({e}); fell back to {FALLBACK[method]}")
            method = FALLBACK[method]
    raise RuntimeError("the convex hull of a closed mesh failed")  # unreachable: hull always fits


def _coacd(mesh: trimesh.Trimesh, config: BodyConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    kwargs = dict(threshold=config.coacd_threshold, max_convex_hull=config.coacd_max_convex_hull,
                  preprocess_mode=config.coacd_preprocess_mode,
                  preprocess_resolution=config.coacd_preprocess_resolution, resolution=config.coacd_resolution,
                  mcts_nodes=config.coacd_mcts_nodes, mcts_iterations=config.coacd_mcts_iterations,
                  mcts_max_depth=config.coacd_mcts_max_depth, seed=config.seed)
    # A forked child inherits the OpenMP runtime of a coacd loaded here, whose threads it lacks: it
    # would hang. Fork only while this process has not loaded coacd, else start a fresh interpreter.
    return run_isolated(_coacd_child, (np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int32), kwargs),
                        config.decompose_timeout_s, fresh="coacd" in sys.modules)


def _coacd_child(vertices: np.ndarray, faces: np.ndarray, kwargs: dict) -> list:
    import coacd  # only ever imported in the child (see the module notes)
    coacd.set_log_level("error")
    parts = coacd.run_coacd(coacd.Mesh(vertices, faces), **kwargs)
    return [(np.asarray(v, float), np.asarray(f, np.int64)) for v, f in parts]


def _vhacd(mesh: trimesh.Trimesh, config: BodyConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    return run_isolated(_vhacd_child, (np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64),
                                       config.vhacd_resolution, config.max_hull_vertices),
                        config.decompose_timeout_s)


def _vhacd_child(vertices: np.ndarray, faces: np.ndarray, resolution: int, max_vertices: int) -> list:
    import pybullet
    with tempfile.TemporaryDirectory(prefix="twinpick-vhacd-") as tmp:
        src, dst, log = (os.path.join(tmp, n) for n in ("in.obj", "out.obj", "log.txt"))
        Path(src).write_text(obj_text([trimesh.Trimesh(vertices, faces, process=False)], np.eye(4), "mesh"))
        pybullet.vhacd(src, dst, log, resolution=int(resolution), maxNumVerticesPerCH=int(max_vertices))
        return [(p.vertices, p.faces) for p in read_obj_parts(Path(dst))]


def _hull(mesh: trimesh.Trimesh, config: BodyConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    return [(np.asarray(mesh.convex_hull.vertices), None)]


#: The decomposition backends: name -> callable (mesh, config) -> [(vertices, faces or None)].
DECOMPOSERS: dict[str, Callable] = {"coacd": _coacd, "vhacd": _vhacd, "hull": _hull}


def _convex_part(vertices: np.ndarray) -> trimesh.Trimesh | None:
    """The closed, outward-wound convex hull of a part's vertices; None for a sliver."""
    try:
        hull = trimesh.convex.convex_hull(np.asarray(vertices, float))
    except Exception:  # flat or degenerate vertex sets: qhull refuses them
        return None
    return hull if hull.volume > _MIN_PART_VOLUME else None


def _check_fit(parts: list[trimesh.Trimesh], solid: trimesh.Trimesh) -> None:
    """Raise ValueError when convex parts clearly miss the mesh they approximate."""
    if not parts:
        raise ValueError("no convex parts")
    lo = np.min([p.bounds[0] for p in parts], axis=0)
    hi = np.max([p.bounds[1] for p in parts], axis=0)
    tol = np.maximum(_FIT_TOL[0], _FIT_TOL[1] * solid.extents)
    off = np.maximum(np.abs(lo - solid.bounds[0]), np.abs(hi - solid.bounds[1]))
    if np.any(off > tol):
        raise ValueError(f"parts' bounding box is off by {np.round(off * 1000, 1).tolist()} mm")
    ratio = sum(p.volume for p in parts) / solid.volume
    if ratio < 0.5:
        raise ValueError(f"parts hold {ratio:.0%} of the mesh volume")


def run_isolated(fn: Callable, args: tuple, timeout_s: float, fresh: bool = False):
    """``fn(*args)`` (a module-level function, picklable arguments) in a child process with its
    console output discarded.

    Parameters
    ----------
    fresh : run it in a fresh interpreter (``python -c``: ~0.5 s to import this module) instead of
        a fork of this process (~50 ms); for a library whose runtime does not survive a fork once
        this process loaded it. Also where ``fork`` does not exist.

    Raises
    ------
    TimeoutError after ``timeout_s`` seconds (the child is killed); RuntimeError when the child
    raised (with its message) or died (with its exit code).
    """
    if fresh or "fork" not in multiprocessing.get_all_start_methods():
        return _run_fresh(fn, args, timeout_s)
    ctx = multiprocessing.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child_main, args=(send, fn, args), daemon=True)
    proc.start()
    send.close()
    try:
        if not recv.poll(timeout_s):
            raise TimeoutError(f"timed out after {timeout_s:g} s")
        ok, value = recv.recv()
    except EOFError:
        proc.join(1.0)
        raise RuntimeError(f"the worker process died (exit code {proc.exitcode})") from None
    finally:
        recv.close()
        if proc.is_alive():
            proc.kill()
        proc.join()
    if not ok:
        raise RuntimeError(value)
    return value


def _child_main(conn, fn: Callable, args: tuple) -> None:
    null = os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 1)
    os.dup2(null, 2)
    try:
        result = (True, fn(*args))
    except BaseException as e:  # report every failure to the parent, which falls back
        result = (False, f"{type(e).__name__}: {e}")
    conn.send(result)
    conn.close()


_FRESH_CHILD = """
import os, pickle, sys
fn, args = pickle.load(sys.stdin.buffer)
out = os.fdopen(os.dup(1), "wb")
null = os.open(os.devnull, os.O_WRONLY)
os.dup2(null, 1)
os.dup2(null, 2)
try:
    result = (True, fn(*args))
except BaseException as e:
    result = (False, f"{type(e).__name__}: {e}")
pickle.dump(result, out)
out.close()
"""


def _run_fresh(fn: Callable, args: tuple, timeout_s: float):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    try:
        done = subprocess.run([sys.executable, "-c", _FRESH_CHILD], input=pickle.dumps((fn, args)),
                              stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, timeout=timeout_s, env=env)
    except subprocess.TimeoutExpired:
        raise TimeoutError(f"timed out after {timeout_s:g} s") from None
    try:
        ok, value = pickle.loads(done.stdout)
    except Exception:  # no result: the interpreter died before writing one
        raise RuntimeError(f"the worker process died (exit code {done.returncode})") from None
    if not ok:
        raise RuntimeError(value)
    return value


# --------------------------------------------------------------------------- mass and files
def mass_properties(solid: trimesh.Trimesh, config: BodyConfig) -> tuple[float, np.ndarray, str]:
    """Mass (kg, volume × density clamped to the config's range), the (3, 3) inertia tensor about
    the centre of mass in the mesh's axes (kg m^2) scaled to that mass, and a note when clamped."""
    raw = float(solid.volume) * config.density
    mass = float(np.clip(raw, config.min_mass, config.max_mass))
    inertia = np.asarray(solid.moment_inertia, float) * (mass / float(solid.mass))  # trimesh: density 1
    inertia = (inertia + inertia.T) / 2
    note = "" if mass == raw else f"mass clamped from {raw:.4g} kg to {mass:.4g} kg"
    return mass, inertia, note


def principal_axes(inertia: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Principal moments (3,) and axes (3, 3) rotation, columns = axes, of a symmetric (3, 3)
    tensor: ``inertia = axes @ diag(moments) @ axes.T``. Axes stay as near the input axes as the
    tensor allows (off-diagonal terms below 1e-9 of the trace count as zero: no arbitrary turn of
    a symmetric body about its axis).
    """
    inertia = np.asarray(inertia, float)
    off = abs(inertia[0, 1]) + abs(inertia[0, 2]) + abs(inertia[1, 2])
    if off <= 1e-9 * np.trace(inertia):
        return np.diag(inertia).copy(), np.eye(3)
    moments, axes = np.linalg.eigh(inertia)
    perm = np.argmax(np.abs(axes), axis=1)  # the eigenvector nearest each input axis
    if len(set(perm)) == 3:
        moments, axes = moments[perm], axes[:, perm]
    axes = axes * np.where(np.diag(axes) < 0, -1.0, 1.0)
    if np.linalg.det(axes) < 0:
        axes[:, 2] *= -1
    return moments, axes


def obj_text(parts: list[trimesh.Trimesh], T_body_world: np.ndarray, prefix: str) -> str:
    """Wavefront OBJ of world-frame ``parts`` moved into the body frame by ``T_body_world``
    (4, 4), each part its own ``o <prefix>N`` object."""
    lines, base = ["# twinpick twin body mesh (metres, body frame)"], 1
    for i, m in enumerate(parts):
        lines.append(f"o {prefix}{i}")
        v = np.round(transform_points(T_body_world, m.vertices), 7) + 0.0  # + 0.0: no "-0.0000000"
        lines += [f"v {x:.7f} {y:.7f} {z:.7f}" for x, y, z in v]
        lines += [f"f {a} {b} {c}" for a, b, c in np.asarray(m.faces) + base]
        base += len(m.vertices)
    return "\n".join(lines) + "\n"


def read_obj_parts(path: Path) -> list[trimesh.Trimesh]:
    """The objects (``o`` / ``g`` groups) of a Wavefront OBJ as separate meshes (1-based global
    vertex indices, as PyBullet's and this module's writers use; polygons become triangle fans)."""
    verts, groups = [], []
    try:
        text = Path(path).read_text()
    except OSError as e:
        raise BodyError(f"{path}: cannot read mesh ({e})") from None
    for line in text.splitlines():
        if line.startswith(("o ", "g ")) or (line.startswith("f ") and not groups):
            groups.append([])
        if line.startswith("v "):
            verts.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            idx = [int(tok.split("/")[0]) - 1 for tok in line.split()[1:]]
            groups[-1] += [[idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1)]  # fan of a polygon
    v = np.asarray(verts, float).reshape(-1, 3)
    parts = []
    for faces in groups:
        if faces:
            f = np.asarray(faces, np.int64)
            used, inverse = np.unique(f, return_inverse=True)
            parts.append(trimesh.Trimesh(v[used], inverse.reshape(-1, 3), process=False))
    return parts


def content_hash(text: str) -> str:
    """First 12 hex digits of the SHA-1 of ``text``."""
    return hashlib.sha1(text.encode()).hexdigest()[:12]


def _write(path: Path, text: str) -> None:
    """Write to a temporary name beside ``path``, then rename (never a half-written file)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1000.0
