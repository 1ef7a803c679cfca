"""Mesh metrics (the paper's Table II): Chamfer distance and F-score between two surfaces.

Both surfaces are sampled uniformly by area (``n_samples`` points each, seeded), and closest points
are found with a k-d tree between the two sample sets:

- ``chamfer_mm``: the mean of the two mean closest-point distances (pred -> true and true -> pred),
  in millimetres;
- ``f_<tau>``: the F-score at threshold ``tau`` in percent, the harmonic mean of precision (the
  fraction of pred samples within ``tau`` of the true surface) and recall (the fraction of true
  samples within ``tau`` of pred). ``f_2cm`` uses 20 mm, ``f_5mm`` 5 mm.

Both meshes must be in the same frame and unit (metres), e.g. the registered mesh and the true
surface placed at its true pose. The measure is symmetric in its two arguments.
"""
from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial import cKDTree

F_THRESHOLDS = {"f_2cm": 0.02, "f_5mm": 0.005}  # m, the F-score thresholds reported


def surface_metrics(pred: trimesh.Trimesh, true: trimesh.Trimesh, n_samples: int = 10_000,
                    seed: int = 0) -> dict:
    """Chamfer distance and F-scores between the surfaces of ``pred`` and ``true``.

    Parameters
    ----------
    pred, true : trimesh.Trimesh, same frame, metres; need not be watertight
    n_samples : int, surface samples per mesh
    seed : int, seeds the surface sampling: both meshes are sampled with it, so identical meshes
        give identical samples (0 mm, 100 %) and the same seed gives the same figures

    Returns
    -------
    dict with ``chamfer_mm`` (float, mm), ``f_2cm`` and ``f_5mm`` (float, percent),
    ``precision_<tau>`` and ``recall_<tau>`` (percent) for each F threshold.
    """
    if n_samples < 1:
        raise ValueError(f"n_samples must be positive, got {n_samples}")
    for name, mesh in (("pred", pred), ("true", true)):
        if len(mesh.faces) == 0 or not mesh.area > 0:
            raise ValueError(f"{name} mesh has no surface ({len(mesh.faces)} faces, area {mesh.area})")
    p = _sample(pred, n_samples, seed)
    t = _sample(true, n_samples, seed)
    d_pt = cKDTree(t).query(p)[0]  # pred -> true
    d_tp = cKDTree(p).query(t)[0]  # true -> pred
    out = {"chamfer_mm": float(1000.0 * 0.5 * (d_pt.mean() + d_tp.mean()))}
    for key, tau in F_THRESHOLDS.items():
        precision = float(np.mean(d_pt <= tau))
        recall = float(np.mean(d_tp <= tau))
        f = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
        suffix = key[2:]
        out[key] = 100.0 * f
        out[f"precision_{suffix}"] = 100.0 * precision
        out[f"recall_{suffix}"] = 100.0 * recall
    return out


def _sample(mesh: trimesh.Trimesh, n: int, seed: int) -> np.ndarray:
    """(n, 3) points uniformly on the surface by area, seeded."""
    points, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(points, float)
