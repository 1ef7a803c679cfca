"""Object sets: folders of objects, one subfolder each holding ``model.urdf`` beside its meshes (the
layout of the YCB development set and of the pybullet-object-models collection), or the built-in
household shapes of :mod:`robot.shapes` written into a folder of that layout.

The *true shape* of an object is the union of its URDF visual geometry, each element placed by its
``<origin>`` and scaled by its mesh ``scale``, in the base-link frame, times ``global_scaling``.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import trimesh

from perception.transforms import rpy_to_matrix
from robot import shapes


class ObjectSetError(ValueError):
    """A missing or broken object folder, URDF or mesh; the message names the file."""


@dataclass(frozen=True)
class ObjectModel:
    """An object that can be loaded into a world.

    name : str, the folder name; urdf : absolute Path of model.urdf; global_scaling : float
    """

    name: str
    urdf: Path
    global_scaling: float = 1.0

    def true_mesh(self) -> trimesh.Trimesh:
        """The true surface in the base-link frame (metres); cached per URDF."""
        return _visual_mesh(self.urdf, self.global_scaling).copy()


def load_object_set(folder: Path) -> list[ObjectModel]:
    """Every ``<folder>/<name>/model.urdf``, sorted by name, each checked to parse and to name
    mesh files that exist."""
    folder = Path(folder).expanduser().resolve()
    if not folder.is_dir():
        raise ObjectSetError(f"--objects {folder}: not a folder")
    models = []
    for sub in sorted(p for p in folder.iterdir() if p.is_dir()):
        urdf = sub / "model.urdf"
        if urdf.exists():
            _visual_elements(urdf)  # raises ObjectSetError naming the broken file
            models.append(ObjectModel(sub.name, urdf))
    if not models:
        raise ObjectSetError(f"--objects {folder}: no subfolder holds a model.urdf "
                             "(expected <folder>/<object>/model.urdf beside its meshes)")
    return models


def builtin_object_set(folder: Path, names=None) -> list[ObjectModel]:
    """Write the built-in household shapes into ``folder`` (e.g. the session's ``assets/``) and
    return them as an object set."""
    paths = shapes.write_builtin_set(Path(folder), names)
    return [ObjectModel(p.parent.name, p.resolve()) for p in paths]


def _visual_elements(urdf: Path) -> list[tuple[np.ndarray, str, object]]:
    """(4, 4) origin, kind and geometry (mesh path and scale, or primitive size) of each visual."""
    try:
        root = ET.parse(urdf).getroot()
    except (ET.ParseError, OSError) as e:
        raise ObjectSetError(f"{urdf}: cannot parse URDF ({e})") from None
    out = []
    for link in root.findall("link"):
        for vis in link.findall("visual"):
            T = np.eye(4)
            origin = vis.find("origin")
            if origin is not None:
                T[:3, :3] = rpy_to_matrix([float(v) for v in origin.get("rpy", "0 0 0").split()])
                T[:3, 3] = [float(v) for v in origin.get("xyz", "0 0 0").split()]
            g = vis.find("geometry")
            if g is None or len(g) == 0:
                raise ObjectSetError(f"{urdf}: a <visual> has no <geometry>")
            el = g[0]
            if el.tag == "mesh":
                path = urdf.parent / el.get("filename", "").replace("package://", "")
                if not path.exists():
                    raise ObjectSetError(f"{urdf}: visual mesh {path} does not exist")
                scale = np.array([float(v) for v in el.get("scale", "1 1 1").split()])
                out.append((T, "mesh", (path, scale)))
            elif el.tag == "box":
                out.append((T, "box", [float(v) for v in el.get("size").split()]))
            elif el.tag == "cylinder":
                out.append((T, "cylinder", (float(el.get("radius")), float(el.get("length")))))
            elif el.tag == "sphere":
                out.append((T, "sphere", float(el.get("radius"))))
            else:
                raise ObjectSetError(f"{urdf}: unsupported visual geometry <{el.tag}>")
    if not out:
        raise ObjectSetError(f"{urdf}: no <visual> geometry")
    return out


@lru_cache(maxsize=64)
def _visual_mesh(urdf: Path, global_scaling: float) -> trimesh.Trimesh:
    parts = []
    for T, kind, geom in _visual_elements(urdf):
        if kind == "mesh":
            path, scale = geom
            try:
                mesh = trimesh.load(path, force="mesh", process=False)
            except Exception as e:  # trimesh raises many types for broken files
                raise ObjectSetError(f"{path}: cannot load mesh ({e})") from None
            if len(mesh.faces) == 0:
                raise ObjectSetError(f"{path}: mesh has no faces")
            mesh.apply_scale(scale)  # per-axis scale, applied in the mesh's own frame
        elif kind == "box":
            mesh = trimesh.creation.box(geom)
        elif kind == "cylinder":
            mesh = trimesh.creation.cylinder(geom[0], geom[1])
        else:
            mesh = trimesh.creation.icosphere(4, geom)
        mesh.apply_transform(T)
        parts.append(mesh)
    mesh = trimesh.util.concatenate(parts) if len(parts) > 1 else parts[0]
    mesh.apply_scale(global_scaling)
    return mesh
