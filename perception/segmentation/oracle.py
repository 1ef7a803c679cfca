"""Oracle segmentation: masks straight from the simulator's segmentation buffer.

For debugging and ablations only (never the default): it reads ``truth``, the (H, W) body ids the
renderer wrote, which no real camera has. Every Detection it returns has source "oracle" and
``attributes["oracle"] = True`` so the session record shows where the masks came from. Prompts
select by the same measured attributes as the geometric backend.
"""
from __future__ import annotations

import time

import numpy as np

from perception.segmentation import SegmentationResult
from perception.segmentation.geometric import _config, check_workspace, fit_table_plane
from perception.segmentation.prompt import measure, select
from perception.types import Detection


def segment(frame, prompt: str = "", config=None, *, workspace, truth=None,
            exclude_ids=frozenset()) -> SegmentationResult:
    """One Detection per body id in ``truth`` other than the background (-1) and ``exclude_ids``.

    Parameters
    ----------
    frame : perception.frame.Frame
    prompt : str, see :mod:`perception.segmentation.prompt`
    config : SegmentationConfig or GeometricConfig (its plane settings fit the table plane for
        the height attributes)
    workspace : (2, 3) float, world, m; checked, not used to drop bodies (exclude them by id)
    truth : (H, W) int, body id per pixel, -1 background (Render.body)
    exclude_ids : set of int, bodies that are not objects (table, bin, robot)

    Raises
    ------
    ValueError when ``truth`` is None or does not match the frame's size.
    """
    if truth is None:
        raise ValueError("oracle segmentation needs truth= the simulator's (H, W) body-id buffer; "
                         "it is for debugging only, use the 'geometric' backend otherwise")
    truth = np.asarray(truth)
    if truth.shape != frame.depth.shape:
        raise ValueError(f"oracle segmentation: truth {truth.shape} does not match the frame {frame.depth.shape}")
    cfg = _config(config)
    check_workspace(workspace)
    t0 = time.perf_counter()
    exclude = {int(i) for i in exclude_ids}
    valid = frame.depth > 0
    P, _ = frame.points_world(valid)
    P_img = np.zeros(frame.depth.shape + (3,))
    P_img[valid] = P
    background = valid & np.isin(truth, list(exclude | {-1}))
    try:
        plane, _ = fit_table_plane(P_img[background] if background.sum() >= 100 else P, cfg)
    except ValueError:
        plane = np.array([0.0, 0.0, 1.0, -float(np.asarray(workspace, float)[0, 2])])
    cam = np.asarray(frame.T_world_camera, float)[:3, 3]
    detections = []
    for body in np.unique(truth):
        if body < 0 or int(body) in exclude:
            continue
        mask = truth == body
        attrs = measure(frame.rgb, mask, P_img[mask & valid], plane, cam)
        attrs.update(oracle=True, body=int(body))
        x0, y0, x1, y1 = attrs["box_px"]
        detections.append(Detection(label=f"{attrs['colour']} object", score=1.0, box=np.array([x0, y0, x1, y1]),
                                    mask=mask, source="oracle", attributes=attrs))
    detections.sort(key=lambda det: det.attributes["u_px"])
    chosen, msg = select(detections, prompt)
    total = (time.perf_counter() - t0) * 1e3
    n = len(detections)
    return SegmentationResult(chosen, f"oracle (simulator masks, debugging only): {n} object{'s' * (n != 1)}; {msg}",
                              plane, {"total": round(total, 2)}, n)
