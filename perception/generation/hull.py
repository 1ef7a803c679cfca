"""The baseline generator: the convex hull of the observed points extruded down to the table.

The observed points and their projections onto the support plane are hulled together, so the mesh
is closed, convex, rests on the table and contains every observed point. It over-fills concave
objects and the hidden side up to the observed outline.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from perception.generation.observation import Observation
from perception.transforms import invert, transform_points
from perception.types import GeneratedMesh


@dataclass(frozen=True)
class HullConfig:
    """Convex hull to the table."""

    below_table: float = field(default=0.005, metadata={
        "unit": "m", "lo": 0.0, "hi": 0.1, "doc": "observed points lower than this under the support plane are dropped as noise"})
    min_points: int = field(default=30, metadata={
        "unit": "", "lo": 4, "hi": 100000, "doc": "fewer observed points is an error"})


def generate_hull(obs: Observation, config: HullConfig | None = None) -> GeneratedMesh:
    """Convex hull of ``obs.points`` and their projections onto the support plane.

    Returns
    -------
    GeneratedMesh, frame "observed" (world, metres), method "hull".

    Raises
    ------
    ValueError for fewer than ``config.min_points`` points or points spanning no volume.
    """
    cfg = config or HullConfig()
    obs.check(cfg.min_points)
    T = obs.support_frame()
    pts = transform_points(invert(T), np.asarray(obs.points, float))
    pts = pts[pts[:, 2] > -cfg.below_table]
    if len(pts) < cfg.min_points:
        raise ValueError(f"{len(pts)} observed points above the support plane: the hull needs at least {cfg.min_points}")
    base = pts.copy()
    base[:, 2] = 0.0
    try:
        mesh = trimesh.convex.convex_hull(np.vstack([pts, base]))
    except Exception as e:  # qhull raises its own error types for flat input
        raise ValueError(f"the {len(pts)} observed points span no volume ({e})") from None
    if not mesh.volume > 0:
        raise ValueError(f"the {len(pts)} observed points span no volume")
    mesh.apply_transform(T)
    return GeneratedMesh(mesh=mesh, frame="observed", method="hull",
                         info={"n_points": int(len(pts)), "volume_m3": float(mesh.volume)})
