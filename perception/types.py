"""The values that flow between perception stages: small, typed, serialisable records.

Frames: "world" is the simulator's world frame (z up); "camera" is the OpenCV camera frame.
A mesh is a ``trimesh.Trimesh`` in metres unless it is in a generator's canonical frame.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import trimesh


@dataclass
class Detection:
    """One segmented object.

    label : str, e.g. "red box" or the prompt word that selected it
    score : float in [0, 1]
    box : (4,) int, x0, y0, x1, y1 pixel bounds (x1, y1 exclusive)
    mask : (H, W) bool
    source : str, the backend that produced it ("geometric", "oracle", ...)
    attributes : measured attributes (colour name, size, position) used to match prompts
    """

    label: str
    score: float
    box: np.ndarray
    mask: np.ndarray
    source: str = ""
    attributes: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready summary (the mask is stored separately as mask.png)."""
        return {"label": self.label, "score": float(self.score), "box": [int(v) for v in self.box],
                "source": self.source, "attributes": self.attributes, "pixels": int(self.mask.sum())}


@dataclass
class GeneratedMesh:
    """A generator's output.

    mesh : closed trimesh.Trimesh
    frame : "canonical" — centred, unit size, arbitrary orientation (like Hunyuan3D's output): it
        needs registration with scale; "observed" — already in the world frame at metric scale: it
        needs ICP refinement only.
    method : which generator / primitive produced it; info : diagnostics (fit residuals, ...)
    alternatives : the generator's runners-up (GeneratedMesh, best first), which a registration
        that fails on ``mesh`` may fall back on (:func:`app.perceive.perceive_detection`)
    """

    mesh: trimesh.Trimesh
    frame: Literal["canonical", "observed"]
    method: str = ""
    info: dict = field(default_factory=dict)
    alternatives: list = field(default_factory=list)


@dataclass
class RegisteredMesh:
    """A mesh placed in the world: ``mesh_world = T_world_mesh @ (scale * mesh)``.

    mesh : trimesh.Trimesh, world frame, metres
    scale : float, the uniform scale applied to the generator's mesh
    T_world_mesh : (4, 4) float, rigid part
    fitness : float in [0, 1], fraction of observed points within the inlier distance of the mesh
    rmse : float, m, RMS distance of the inliers
    success : bool, False when fitness or rmse miss the thresholds (the mesh must not be used)
    reason : str, why it failed ("" on success)
    """

    mesh: trimesh.Trimesh
    scale: float
    T_world_mesh: np.ndarray
    fitness: float
    rmse: float
    success: bool = True
    reason: str = ""

    def to_dict(self) -> dict:
        """perception.json's "registration" entry."""
        return {"scale": float(self.scale), "T_world_mesh": np.asarray(self.T_world_mesh).tolist(),
                "fitness": float(self.fitness), "rmse": float(self.rmse), "success": bool(self.success),
                "reason": self.reason}
