"""The paper's depth: Depth Anything v2 on the RGB image, aligned to the sensor over the mask
(optional backend ``depth_anything_v2`` of :data:`perception.depth.DEPTH`).

Needs the ``models`` extra (torch, transformers) and a checkpoint of
``DepthAnythingForDepthEstimation`` found by :func:`perception.models.resolve_weights` (a folder,
``weights_dir``, or the Hugging Face cache; never downloaded unless ``allow_download``). Nothing
here imports torch until the backend runs.

1. **Prediction** on the whole image: resized as the checkpoint's ``preprocessor_config.json`` says
   (DPT's rule: the side whose scale is nearer 1 reaches ``size``, the other keeps the aspect
   ratio, both rounded to a multiple of ``ensure_multiple_of``; 518 and 14 by default), normalised
   (ImageNet statistics by default) with OpenCV, not the transformers image processor (whose fast
   variant needs torchvision); the prediction is resized bilinearly back to the frame.
2. **Alignment** to the sensor depth over the mask (:mod:`perception.depth`):
   - *metric* checkpoints (``depth_estimation_type: metric``, e.g.
     ``depth-anything/Depth-Anything-V2-Metric-Indoor-Small-hf``) predict metres up to a scale:
     :func:`~perception.depth.align_median_ratio`, the paper's median ratio;
   - *relative* ones (e.g. ``depth-anything/Depth-Anything-V2-Small-hf``) predict a disparity-like
     quantity: :func:`~perception.depth.align_scale_shift_inverse`, scale and shift in inverse
     depth.
   ``kind: auto`` takes the checkpoint's ``depth_estimation_type`` (transformers' default,
   "relative", when the checkpoint does not say).

The result follows the depth protocol — (H, W) float32 metres inside the mask, 0 outside — as a
:class:`DepthMap`, an ``ndarray`` that also carries ``info`` (timings, GPU peak, the fitted scale
and shift). The loaded model is cached per (folder, device, dtype) (one entry).
"""
from __future__ import annotations

import functools
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from perception.models import (BackendUnavailable, DevicePreference, GpuPeak, device_field, require,
                               resolve_weights, torch_device)
from perception.params import spec as _spec

NAME = "depth_anything_v2"
#: DPT / Depth Anything preprocessing when the checkpoint has no preprocessor_config.json
DEFAULT_PREPROCESSING = {"size": (518, 518), "keep_aspect_ratio": True, "ensure_multiple_of": 14,
                         "mean": (0.485, 0.456, 0.406), "std": (0.229, 0.224, 0.225), "rescale": 1 / 255}


@dataclass(frozen=True)
class DepthAnythingConfig:
    """Parameters of the Depth Anything v2 backend (the alignment's are the depth section's ``alignment``)."""

    model: str = field(default="depth-anything/Depth-Anything-V2-Metric-Indoor-Small-hf", metadata=_spec(
        doc="checkpoint: Hugging Face id or folder (relative: depth-anything/Depth-Anything-V2-Small-hf)"))
    weights_dir: str = field(default="", metadata=_spec(
        doc="folder of downloaded models, looked in before the Hugging Face cache ('' : the cache only)"))
    allow_download: bool = field(default=False, metadata=_spec(
        doc="let huggingface_hub download missing weights (off: local files only; HF_HUB_OFFLINE wins)"))
    device: DevicePreference = device_field()
    kind: Literal["auto", "metric", "relative"] = field(default="auto", metadata=_spec(
        doc="metric: median-ratio alignment; relative: scale and shift in inverse depth; auto: the checkpoint's depth_estimation_type"))


class DepthMap(np.ndarray):
    """An (H, W) float32 z-depth in metres (0 = none) that carries what produced it.

    info : dict — ``timings_ms`` {"load", "predict", "align", "total"} (total without load),
    ``gpu_peak_mb`` {"predict"} (0.0 on the CPU), ``kind`` ("metric" | "relative"), ``scale``
    (and ``shift`` for relative), ``model`` (the folder), ``input_px`` [h, w] of the network input.
    Views and arithmetic keep ``info``; ``np.asarray(d)`` is the plain array.
    """

    def __new__(cls, depth: np.ndarray, info: dict) -> "DepthMap":
        obj = np.asarray(depth, np.float32).view(cls)
        obj.info = info
        return obj

    def __array_finalize__(self, obj) -> None:
        self.info = getattr(obj, "info", {})


def _section(config):
    """(DepthAnythingConfig, AlignmentConfig) from the depth section or the backend's own."""
    from perception.depth import AlignmentConfig  # perception.depth imports this module
    if config is None:
        return DepthAnythingConfig(), AlignmentConfig()
    if isinstance(config, DepthAnythingConfig):
        return config, AlignmentConfig()
    sub = getattr(config, NAME, None)
    if isinstance(sub, DepthAnythingConfig):
        return sub, getattr(config, "alignment", AlignmentConfig())
    raise TypeError(f"{NAME} depth needs a DepthAnythingConfig or a section with .{NAME}, got {config!r}")


@functools.lru_cache(maxsize=1)
def _load(path: str, device: str, dtype: str):
    """(model, preprocessing dict) of a Depth Anything folder on ``device`` in ``dtype``, eval mode."""
    torch = require("torch", NAME)
    transformers = require("transformers", NAME)
    try:
        model = transformers.DepthAnythingForDepthEstimation.from_pretrained(
            path, local_files_only=True, dtype=getattr(torch, dtype))
    except (OSError, ValueError, KeyError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise BackendUnavailable(f"the {NAME} backend cannot load Depth Anything from {path}: {first}") from e
    pre = dict(DEFAULT_PREPROCESSING)
    f = Path(path) / "preprocessor_config.json"
    if f.is_file():
        data = json.loads(f.read_text())
        size = data.get("size") or {}
        pre.update(size=(int(size.get("height", 518)), int(size.get("width", 518))),
                   keep_aspect_ratio=bool(data.get("keep_aspect_ratio", True)),
                   ensure_multiple_of=int(data.get("ensure_multiple_of", 14)),
                   mean=tuple(data.get("image_mean", pre["mean"])), std=tuple(data.get("image_std", pre["std"])),
                   rescale=float(data.get("rescale_factor", 1 / 255)))
    return model.to(device).eval(), pre


def input_size(height: int, width: int, pre: dict) -> tuple[int, int]:
    """The network input (h, w) for an image of ``height`` x ``width`` px (DPT's resize rule)."""
    th, tw = pre["size"]
    m = max(int(pre["ensure_multiple_of"]), 1)
    sh, sw = th / height, tw / width
    if pre["keep_aspect_ratio"]:
        s = sw if abs(1 - sw) < abs(1 - sh) else sh
        sh = sw = s

    def multiple(x):
        y = int(round(x / m) * m)
        return max(y, m)
    return multiple(sh * height), multiple(sw * width)


def predict(model, pre: dict, rgb: np.ndarray, device, dtype) -> tuple[np.ndarray, tuple[int, int]]:
    """The network's raw prediction resized to the image: (H, W) float32 (metres up to a scale for
    metric checkpoints, a disparity-like value for relative ones), and the input size (h, w)."""
    torch = require("torch", NAME)
    H, W = rgb.shape[:2]
    h, w = input_size(H, W, pre)
    img = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_CUBIC).astype(np.float32) * np.float32(pre["rescale"])
    img = (img - np.asarray(pre["mean"], np.float32)) / np.asarray(pre["std"], np.float32)
    x = torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)))[None].to(device, dtype)
    with torch.inference_mode():
        out = model(pixel_values=x).predicted_depth
    pred = out.reshape(out.shape[-2:]).float().cpu().numpy()
    return cv2.resize(pred, (W, H), interpolation=cv2.INTER_LINEAR).astype(np.float32), (h, w)


def kind_of(model, cfg: DepthAnythingConfig) -> str:
    """"metric" or "relative": the config's choice, else the checkpoint's ``depth_estimation_type``."""
    if cfg.kind != "auto":
        return cfg.kind
    kind = getattr(model.config, "depth_estimation_type", None) or "relative"
    if kind not in ("metric", "relative"):
        raise ValueError(f"{NAME}: the checkpoint's depth_estimation_type is {kind!r}; set depth.{NAME}.kind "
                         f"to metric or relative")
    return kind


def align(pred: np.ndarray, sensor: np.ndarray, mask: np.ndarray, kind: str, alignment) -> tuple[np.ndarray, dict]:
    """Metric depth from a prediction: median ratio (metric) or inverse-depth scale and shift (relative).

    Returns the aligned (H, W) float32 metres (0 where undefined) and {"scale"[, "shift"]}.
    """
    from perception.depth import align_median_ratio, align_scale_shift_inverse
    if kind == "metric":
        out, s = align_median_ratio(pred, sensor, mask, alignment.min_pixels)
        return out, {"scale": s}
    out, s, t = align_scale_shift_inverse(pred, sensor, mask, alignment.min_pixels, alignment.iterations)
    return out, {"scale": s, "shift": t}


def refine(frame, mask: np.ndarray, config=None) -> DepthMap:
    """Depth Anything v2's depth of the object, at the sensor's scale, inside ``mask``.

    Parameters
    ----------
    frame : perception.frame.Frame (``rgb`` predicted from; ``depth``, (H, W) m, aligned to)
    mask : (H, W) bool, the object's pixels
    config : DepthConfig (its ``depth_anything_v2`` and ``alignment``) or DepthAnythingConfig
        (default alignment); None: defaults

    Returns
    -------
    DepthMap, (H, W) float32 z-depth, m; 0 outside the mask and where the aligned prediction is
    not positive; ``info`` as :class:`DepthMap` says

    Raises
    ------
    ValueError when the mask does not match the frame or has fewer than ``alignment.min_pixels``
    pixels with both a sensor depth and a prediction; perception.models.BackendUnavailable when
    torch / transformers or the weights are missing.
    """
    cfg, alignment = _section(config)
    sensor = np.asarray(frame.depth, np.float32)
    mask = np.asarray(mask)
    if mask.shape != sensor.shape:
        raise ValueError(f"depth refinement: mask {mask.shape} does not match the depth {sensor.shape}")
    mask = mask.astype(bool)
    rgb = np.asarray(frame.rgb)
    if rgb.shape[:2] != sensor.shape:
        raise ValueError(f"frame: rgb {rgb.shape} and depth {sensor.shape} do not match")
    t0 = time.perf_counter()
    path = resolve_weights(cfg.model, cfg.weights_dir, backend=NAME, allow_download=cfg.allow_download)
    require("torch", NAME)
    require("transformers", NAME)
    device, dtype = torch_device(cfg.device)
    model, pre = _load(path, str(device), str(dtype).removeprefix("torch."))
    load_ms = 1e3 * (time.perf_counter() - t0)
    kind = kind_of(model, cfg)
    with GpuPeak(device) as g:
        pred, size = predict(model, pre, rgb, device, dtype)
    t1 = time.perf_counter()
    aligned, fit = align(pred, sensor, mask, kind, alignment)
    out = np.where(mask, aligned, np.float32(0.0)).astype(np.float32)
    align_ms = 1e3 * (time.perf_counter() - t1)
    info = {"timings_ms": {"load": round(load_ms, 2), "predict": round(g.ms, 2), "align": round(align_ms, 2),
                           "total": round(g.ms + align_ms, 2)},
            "gpu_peak_mb": {"predict": round(g.peak_mb, 1)}, "kind": kind, **fit, "model": path,
            "input_px": list(size)}
    return DepthMap(out, info)
