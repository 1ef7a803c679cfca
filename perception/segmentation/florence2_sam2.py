"""The paper's segmentation: Florence-2 boxes, each refined to a mask by SAM2 (optional backend).

Needs the ``models`` extra (torch, transformers >= 4.56) and the weights of both models, found by
:func:`perception.models.resolve_weights` (a folder, ``weights_dir``, or the Hugging Face cache;
never downloaded unless ``allow_download``). Nothing here imports torch until the backend runs.

Steps, for one frame:

1. **Boxes** — Florence-2 (``Florence2ForConditionalGeneration``, e.g. the converted
   ``florence-community/Florence-2-base``): task ``<OD>`` (``task: od``; the prompt then selects
   among the objects by label words and by the measured attributes of :mod:`.prompt`), or
   ``<CAPTION_TO_PHRASE_GROUNDING>`` with the prompt as the phrase (``task: grounding``; the model
   selects, an empty prompt falls back to ``<OD>``). Generation is greedy beam search
   (``num_beams``), boxes come out of ``post_process_generation`` in pixels.
2. **Masks** — SAM2 (``Sam2Model``, e.g. ``facebook/sam2.1-hiera-tiny``) with every box as a box
   prompt, one image encoding for all. Pre- and post-processing are written here with OpenCV (the
   transformers SAM2 image processor needs torchvision): the image is resized to the model's square
   input and normalised with the checkpoint's ``preprocessor_config.json`` (ImageNet statistics by
   default), boxes scaled by the same factors, the low-resolution mask logits resized bilinearly to
   the frame and thresholded at ``mask_threshold``, and each mask clipped to its box.
3. **Filters** — what no depth camera pixel supports is dropped with its reason in the message:
   masks with fewer than ``min_depth_pixels`` pixels with depth, masks whose back-projected
   points lie outside the calibrated ``workspace`` (fewer than ``min_workspace_fraction`` inside:
   the bin, the robot), masks no higher than ``min_height`` above the table plane (the table
   itself, which ``<OD>`` reports as an object), duplicates (mask IoU above ``nms_iou`` with a
   better-scored one). The table plane is fitted (RANSAC, :func:`.geometric.fit_table_plane`) on
   the workspace pixels outside every mask.
4. **Attributes** (:func:`.prompt.measure`) and prompt selection, as in the other backends.

The loaded models are cached per (folder, device, dtype) (one entry each: the first call of a run
loads, the later ones reuse them; ``timings_ms["load"]`` shows which).
"""
from __future__ import annotations

import functools
import json
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from perception.models import (BackendUnavailable, DevicePreference, GpuPeak, device_field, require,
                               resolve_weights, torch_device)
from perception.params import spec as _spec
from perception.segmentation import SegmentationResult
from perception.segmentation.geometric import GeometricConfig, check_workspace, fit_table_plane
from perception.segmentation.prompt import FILLER_WORDS, measure, parse, select
from perception.types import Detection

NAME = "florence2_sam2"
#: SAM2's input normalisation when the checkpoint has no preprocessor_config.json (ImageNet)
SAM2_MEAN = (0.485, 0.456, 0.406)
SAM2_STD = (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class Florence2Sam2Config:
    """Parameters of the Florence-2 + SAM2 segmenter."""

    florence_model: str = field(default="florence-community/Florence-2-base", metadata=_spec(
        doc="Florence-2 checkpoint: Hugging Face id or folder (transformers-native, e.g. florence-community/Florence-2-large)"))
    sam2_model: str = field(default="facebook/sam2.1-hiera-tiny", metadata=_spec(
        doc="SAM2 checkpoint: Hugging Face id or folder (e.g. facebook/sam2.1-hiera-small)"))
    weights_dir: str = field(default="", metadata=_spec(
        doc="folder of downloaded models, looked in before the Hugging Face cache ('' : the cache only)"))
    allow_download: bool = field(default=False, metadata=_spec(
        doc="let huggingface_hub download missing weights (off: local files only; HF_HUB_OFFLINE wins)"))
    device: DevicePreference = device_field()
    task: Literal["od", "grounding"] = field(default="od", metadata=_spec(
        doc="od: <OD> boxes, the prompt selects by label and attributes; grounding: the prompt is Florence-2's phrase"))
    num_beams: int = field(default=3, metadata=_spec("", 1, 16, "beam width of Florence-2's generation"))
    max_new_tokens: int = field(default=1024, metadata=_spec("tokens", 16, 4096, "longest generated answer"))
    mask_threshold: float = field(default=0.0, metadata=_spec("logit", -20.0, 20.0, "SAM2 mask logits above this are the object"))
    min_depth_pixels: int = field(default=50, metadata=_spec("px", 1, None, "mask pixels with depth a detection needs"))
    min_workspace_fraction: float = field(default=0.5, metadata=_spec("", 0.0, 1.0, "share of a mask's points that must lie in the workspace"))
    min_height: float = field(default=0.005, metadata=_spec("m", 0.0, 0.5, "a detection must reach this high above the table plane (drops the table)"))
    nms_iou: float = field(default=0.7, metadata=_spec("", 0.0, 1.0, "a mask overlapping a better one by more than this IoU is a duplicate"))
    seed: int = field(default=0, metadata=_spec("", 0, None, "RANSAC seed of the table plane"))


def _config(config) -> Florence2Sam2Config:
    if config is None:
        return Florence2Sam2Config()
    if isinstance(config, Florence2Sam2Config):
        return config
    sub = getattr(config, NAME, None)
    if isinstance(sub, Florence2Sam2Config):
        return sub
    raise TypeError(f"{NAME} segmentation needs a Florence2Sam2Config or a section with .{NAME}, got {config!r}")


# --------------------------------------------------------------------------- models
@functools.lru_cache(maxsize=1)
def _load_florence(path: str, device: str, dtype: str):
    """(model, processor) of a Florence-2 folder on ``device`` in ``dtype`` (names), eval mode."""
    torch = require("torch", NAME)
    transformers = require("transformers", NAME)
    if not hasattr(transformers, "Florence2ForConditionalGeneration"):
        raise _too_old(transformers, "Florence2ForConditionalGeneration")
    try:
        processor = transformers.AutoProcessor.from_pretrained(path, local_files_only=True)
        model = transformers.Florence2ForConditionalGeneration.from_pretrained(
            path, local_files_only=True, dtype=getattr(torch, dtype))
    except (OSError, ValueError, KeyError) as e:
        raise _bad_folder(path, "Florence-2", e) from e
    return model.to(device).eval(), processor


@functools.lru_cache(maxsize=1)
def _load_sam2(path: str, device: str, dtype: str):
    """(model, preprocessing dict) of a SAM2 folder: input size (h, w), mean, std, rescale."""
    torch = require("torch", NAME)
    transformers = require("transformers", NAME)
    if not hasattr(transformers, "Sam2Model"):
        raise _too_old(transformers, "Sam2Model")
    try:
        model = transformers.Sam2Model.from_pretrained(path, local_files_only=True, dtype=getattr(torch, dtype))
    except (OSError, ValueError, KeyError) as e:
        raise _bad_folder(path, "SAM2", e) from e
    side = int(model.config.prompt_encoder_config.image_size)
    pre = {"size": (side, side), "mean": SAM2_MEAN, "std": SAM2_STD, "rescale": 1 / 255}
    f = Path(path) / "preprocessor_config.json"
    if f.is_file():
        data = json.loads(f.read_text())
        size = data.get("size") or {}
        pre.update(size=(int(size.get("height", side)), int(size.get("width", side))),
                   mean=tuple(data.get("image_mean", SAM2_MEAN)), std=tuple(data.get("image_std", SAM2_STD)),
                   rescale=float(data.get("rescale_factor", 1 / 255)))
    return model.to(device).eval(), pre


def _too_old(transformers, what: str) -> BackendUnavailable:
    return BackendUnavailable(f"the {NAME} backend needs transformers with {what} (>= 4.56), found "
                              f"{transformers.__version__}: pip install 'twinpick[models]'")


def _bad_folder(path: str, what: str, e: Exception) -> BackendUnavailable:
    first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    return BackendUnavailable(f"the {NAME} backend cannot load {what} from {path}: {first}")


def _models(cfg: Florence2Sam2Config):
    """Both models (cached), the device and dtype, and the time to find and load them (ms)."""
    t0 = time.perf_counter()
    fpath = resolve_weights(cfg.florence_model, cfg.weights_dir, backend=NAME, allow_download=cfg.allow_download)
    spath = resolve_weights(cfg.sam2_model, cfg.weights_dir, backend=NAME, allow_download=cfg.allow_download)
    require("torch", NAME)
    require("transformers", NAME)
    device, dtype = torch_device(cfg.device)
    dname = str(dtype).removeprefix("torch.")
    florence = _load_florence(fpath, str(device), dname)
    sam2 = _load_sam2(spath, str(device), dname)
    return florence, sam2, device, dtype, 1e3 * (time.perf_counter() - t0)


# --------------------------------------------------------------------------- stages
def detect_boxes(florence, rgb: np.ndarray, task: str, prompt: str, cfg: Florence2Sam2Config, device, dtype
                 ) -> tuple[np.ndarray, list[str]]:
    """Florence-2's labelled boxes.

    Parameters
    ----------
    florence : (model, processor) from the loader
    rgb : (H, W, 3) uint8
    task : "<OD>" or "<CAPTION_TO_PHRASE_GROUNDING>"
    prompt : the phrase for grounding (ignored for <OD>)

    Returns
    -------
    boxes : (N, 4) float, x0, y0, x1, y1 in pixels (continuous, clipped to the image)
    labels : N str
    """
    torch = require("torch", NAME)
    model, processor = florence
    text = task + (prompt if task == "<CAPTION_TO_PHRASE_GROUNDING>" else "")
    inputs = processor(text=text, images=np.ascontiguousarray(rgb), return_tensors="pt")
    inputs = {k: (v.to(device, dtype) if v.is_floating_point() else v.to(device)) for k, v in inputs.items()}
    with torch.inference_mode():
        ids = model.generate(**inputs, max_new_tokens=cfg.max_new_tokens, num_beams=cfg.num_beams, do_sample=False)
    generated = processor.batch_decode(ids, skip_special_tokens=False)[0]
    H, W = rgb.shape[:2]
    parsed = processor.post_process_generation(generated, task=task, image_size=(W, H))[task]
    boxes = np.asarray(parsed.get("bboxes", []), float).reshape(-1, 4)
    labels = [str(s).strip() for s in parsed.get("labels", [])][:len(boxes)]
    labels += [""] * (len(boxes) - len(labels))
    boxes[:, [0, 2]] = np.clip(boxes[:, [0, 2]], 0, W)
    boxes[:, [1, 3]] = np.clip(boxes[:, [1, 3]], 0, H)
    ok = (boxes[:, 2] - boxes[:, 0] >= 1) & (boxes[:, 3] - boxes[:, 1] >= 1)
    return boxes[ok], [lab for lab, k in zip(labels, ok) if k]


def sam2_masks(sam2, rgb: np.ndarray, boxes: np.ndarray, cfg: Florence2Sam2Config, device, dtype
               ) -> tuple[np.ndarray, np.ndarray]:
    """SAM2 masks for box prompts, without the torchvision image processor.

    Parameters
    ----------
    sam2 : (model, preprocessing dict) from the loader
    rgb : (H, W, 3) uint8
    boxes : (N, 4) float, x0, y0, x1, y1 pixels

    Returns
    -------
    masks : (N, H, W) bool, each inside its box (pixels whose centre lies in it)
    scores : (N,) float in [0, 1], SAM2's predicted IoU
    """
    torch = require("torch", NAME)
    model, pre = sam2
    H, W = rgb.shape[:2]
    n = len(boxes)
    if n == 0:
        return np.zeros((0, H, W), bool), np.zeros(0)
    th, tw = pre["size"]
    img = cv2.resize(rgb, (tw, th), interpolation=cv2.INTER_LINEAR).astype(np.float32) * np.float32(pre["rescale"])
    img = (img - np.asarray(pre["mean"], np.float32)) / np.asarray(pre["std"], np.float32)
    pixel_values = torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)))[None].to(device, dtype)
    scaled = np.asarray(boxes, np.float64) * np.array([tw / W, th / H, tw / W, th / H])
    input_boxes = torch.tensor(scaled[None], dtype=torch.float32, device=device).to(dtype)
    with torch.inference_mode():
        out = model(pixel_values=pixel_values, input_boxes=input_boxes, multimask_output=False)
    logits = out.pred_masks[0, :, 0].float().cpu().numpy()  # (N, h, w) low resolution
    scores = np.clip(out.iou_scores[0, :, 0].float().cpu().numpy(), 0.0, 1.0)
    masks = np.zeros((n, H, W), bool)
    for k in range(n):
        full = cv2.resize(logits[k], (W, H), interpolation=cv2.INTER_LINEAR)
        x0, y0, x1, y1 = _box_pixels(boxes[k], W, H)
        masks[k, y0:y1, x0:x1] = full[y0:y1, x0:x1] > cfg.mask_threshold
    return masks, scores


def _box_pixels(box, W: int, H: int) -> tuple[int, int, int, int]:
    """Integer pixel bounds (x1, y1 exclusive) of the pixels whose centres lie in a continuous box."""
    x0, y0, x1, y1 = (float(v) for v in box)
    return (max(int(np.ceil(x0 - 0.5)), 0), max(int(np.ceil(y0 - 0.5)), 0),
            min(int(np.ceil(x1 - 0.5)), W), min(int(np.ceil(y1 - 0.5)), H))


def _world_points(frame) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) world point of every pixel (0 without depth) and the (H, W) valid mask."""
    z = np.asarray(frame.depth, np.float32)
    valid = z > 0
    pts, _ = frame.points_world(valid)
    P = np.zeros(z.shape + (3,))
    P[valid] = pts
    return P, valid


def _label_filter(detections: list, prompt: str) -> tuple[list, str, str]:
    """Detections whose Florence-2 label shares a word with the prompt (all when none does), the
    prompt without those words, and a note."""
    words = [w for w in re.findall(r"[a-z]+", (prompt or "").lower()) if w not in FILLER_WORDS]
    q = parse(" ".join(words))
    candidates = set(q.ignored)  # words the attribute grammar does not know
    label_words = {w for d in detections for w in re.findall(r"[a-z]+", d.label.lower())}
    hits = candidates & label_words
    if not hits:
        return detections, prompt, ""
    keep = [d for d in detections if hits & set(re.findall(r"[a-z]+", d.label.lower()))]
    rest = " ".join(w for w in words if w not in hits)
    return keep, rest, f"label {', '.join(sorted(hits))}: {len(keep)} of {len(detections)}; "


def segment(frame, prompt: str = "", config=None, *, workspace, truth=None,
            exclude_ids=frozenset()) -> SegmentationResult:
    """Florence-2 boxes refined to SAM2 masks; the objects on the table the prompt selects.

    Parameters
    ----------
    frame : perception.frame.Frame
    prompt : str; task ``od``: label words (as Florence-2 names objects, e.g. "cup") and the
        attribute grammar of :mod:`perception.segmentation.prompt`; task ``grounding``: the phrase
    config : SegmentationConfig or Florence2Sam2Config (None: defaults)
    workspace : (2, 3) float, world, m, where objects may be (see :mod:`perception.segmentation`)
    truth, exclude_ids : ignored (the oracle's inputs; accepted so every backend is called alike)

    Returns
    -------
    SegmentationResult with Detections of source "florence2_sam2" (label: Florence-2's; score:
    SAM2's predicted IoU; ``attributes["florence_box"]``: the detector's box, pixels);
    ``timings_ms``: load, detect, masks, filter, total (total without load: the inference);
    ``gpu_peak_mb``: detect, masks (0.0 on the CPU). The message lists every dropped box and why.

    Raises
    ------
    perception.models.BackendUnavailable when torch / transformers or the weights are missing.
    """
    cfg = _config(config)
    ws = check_workspace(workspace)
    rgb = np.asarray(frame.rgb)
    z = np.asarray(frame.depth, np.float32)
    if z.ndim != 2 or rgb.shape[:2] != z.shape or rgb.ndim != 3:
        raise ValueError(f"frame: depth {z.shape} and rgb {rgb.shape} do not match")
    florence, sam2, device, dtype, load_ms = _models(cfg)
    grounding = cfg.task == "grounding" and bool((prompt or "").strip())
    task = "<CAPTION_TO_PHRASE_GROUNDING>" if grounding else "<OD>"
    timings = {"load": load_ms}
    peaks = {}
    with GpuPeak(device) as g:
        boxes, labels = detect_boxes(florence, rgb, task, prompt, cfg, device, dtype)
    timings["detect"], peaks["detect"] = g.ms, g.peak_mb
    with GpuPeak(device) as g:
        masks, scores = sam2_masks(sam2, rgb, boxes, cfg, device, dtype)
    timings["masks"], peaks["masks"] = g.ms, g.peak_mb

    t0 = time.perf_counter()
    P, valid = _world_points(frame)
    inside = valid & np.all((P >= ws[0]) & (P <= ws[1]), axis=-1)
    dropped = []
    candidates = []
    for k in range(len(boxes)):
        m = masks[k]
        name = labels[k] or "object"
        n_depth = int((m & valid).sum())
        if n_depth < cfg.min_depth_pixels:
            dropped.append(f"'{name}' ({n_depth} px with depth < {cfg.min_depth_pixels})")
            continue
        frac = float((m & inside).sum() / n_depth)
        if frac < cfg.min_workspace_fraction:
            dropped.append(f"'{name}' (outside the workspace: {frac:.0%} of its points inside)")
            continue
        candidates.append(k)
    # table plane from the workspace pixels outside every mask
    free = inside & ~masks.any(0) if len(masks) else inside
    plane = None
    pts = P[free] if free.sum() >= 100 else P[inside]
    if len(pts) >= 3:
        try:
            plane, _ = fit_table_plane(pts, GeometricConfig(seed=cfg.seed))
        except ValueError:
            plane = None
    if plane is None:
        plane = np.array([0.0, 0.0, 1.0, -float(ws[0, 2])])
    cam = np.asarray(frame.T_world_camera, float)[:3, 3]
    detections = []
    for k in sorted(candidates, key=lambda i: -scores[i]):
        m = masks[k]
        name = labels[k] or "object"
        dup = next((d for d in detections if _iou(d.mask, m) > cfg.nms_iou), None)
        if dup is not None:
            dropped.append(f"'{name}' (duplicate of '{dup.label}')")
            continue
        attrs = measure(rgb, m, P[m & valid], plane, cam)
        if attrs["height_m"] < cfg.min_height:
            dropped.append(f"'{name}' (height {attrs['height_m'] * 1e3:.0f} mm above the table < "
                           f"{cfg.min_height * 1e3:.0f} mm)")
            continue
        attrs["florence_box"] = [round(float(v), 1) for v in boxes[k]]
        detections.append(Detection(label=name, score=round(float(scores[k]), 3), box=np.array(attrs["box_px"]),
                                    mask=m, source=NAME, attributes=attrs))
    detections.sort(key=lambda d: d.attributes["u_px"])
    found = len(detections)
    if grounding:
        chosen, msg = detections, f'Florence-2 grounded "{prompt}"'
    else:
        by_label, rest, note = _label_filter(detections, prompt)
        chosen, msg = select(by_label, rest)
        msg = note + msg
    timings["filter"] = 1e3 * (time.perf_counter() - t0)
    timings["total"] = timings["detect"] + timings["masks"] + timings["filter"]
    n_boxes = len(boxes)
    text = (f"{NAME}: {n_boxes} box{'es' * (n_boxes != 1)}, {found} object{'s' * (found != 1)} on the table"
            + (f" (dropped {'; '.join(dropped)})" if dropped else "") + f"; {msg}")
    return SegmentationResult(chosen, text, plane, {k: round(v, 2) for k, v in timings.items()}, found,
                              gpu_peak_mb={k: round(v, 1) for k, v in peaks.items()})


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 0.0
