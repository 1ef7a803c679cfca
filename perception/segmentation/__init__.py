"""Segmentation: one RGB-D frame and a prompt -> the objects on the table, as masks.

Protocol (every backend in :data:`SEGMENTERS`)::

    segment(frame, prompt, config, *, workspace, truth=None, exclude_ids=frozenset())
        -> SegmentationResult

- ``frame`` : perception.frame.Frame
- ``prompt`` : str, what to select, by measurable attributes (see :mod:`.prompt`)
- ``config`` : :class:`SegmentationConfig` (a backend also takes its own subsection)
- ``workspace`` : (2, 3) float, world frame, m: ``[[xmin, ymin, zmin], [xmax, ymax, zmax]]``, the
  axis-aligned region where objects may be (the calibrated table workspace, ``zmin`` the table
  top); what lies outside (the bin, the robot base) is calibrated scene, not objects
- ``truth`` : (H, W) int body ids of the simulator's segmentation buffer (background -1); read
  by the ``oracle`` backend only
- ``exclude_ids`` : body ids that are not objects (table, bin, robot); oracle only

Usage::

    from perception.segmentation import SEGMENTERS, SegmentationConfig
    cfg = SegmentationConfig()
    result = SEGMENTERS[cfg.backend](frame, "the red one on the left", cfg, workspace=bounds)
    for det in result.detections: ...
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np


@dataclass
class SegmentationResult:
    """What a segmentation backend returns.

    detections : list of perception.types.Detection, the objects the prompt selected
    message : str, what the prompt matched (or why nothing), for the log and the record
    table_plane : (4,) float or None, world plane ``a x + b y + c z + d = 0``, unit normal up
    timings_ms : dict, stage -> milliseconds (``total`` included)
    n_found : int, objects found before the prompt selected among them
    gpu_peak_mb : dict, stage -> peak CUDA memory allocated during it, MiB (neural backends; 0.0
        on the CPU; empty for the others)
    """

    detections: list
    message: str
    table_plane: np.ndarray | None = None
    timings_ms: dict = field(default_factory=dict)
    n_found: int = 0
    gpu_peak_mb: dict = field(default_factory=dict)


# the backends import SegmentationResult from here, so they are imported after it
from perception.segmentation.geometric import GeometricConfig, segment as segment_geometric  # noqa: E402
from perception.segmentation.oracle import segment as segment_oracle  # noqa: E402
# optional (torch, transformers): its module imports neither until it runs
from perception.segmentation.florence2_sam2 import Florence2Sam2Config, segment as segment_florence2_sam2  # noqa: E402


@dataclass(frozen=True)
class SegmentationConfig:
    """The segmentation stage's section."""

    backend: Literal["geometric", "oracle", "florence2_sam2"] = field(default="geometric", metadata={
        "unit": "", "lo": None, "hi": None,
        "doc": "geometric: table plane + clustering (default); oracle: simulator masks, debugging only; "
               "florence2_sam2: the paper's Florence-2 boxes + SAM2 masks (needs the models extra and weights)"})
    geometric: GeometricConfig = GeometricConfig()
    florence2_sam2: Florence2Sam2Config = Florence2Sam2Config()


SEGMENTERS = {"geometric": segment_geometric, "oracle": segment_oracle, "florence2_sam2": segment_florence2_sam2}

__all__ = ["SEGMENTERS", "SegmentationConfig", "SegmentationResult", "GeometricConfig", "Florence2Sam2Config"]
