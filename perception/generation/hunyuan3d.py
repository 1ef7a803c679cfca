"""Hunyuan3D-2 shape generation accelerated by FlashVDM (the paper's generator; optional extra).

One masked RGBA crop of the object goes through hy3dgen's ``Hunyuan3DDiTFlowMatchingPipeline``:
the DINOv2 conditioner encodes it, ``steps`` flow-matching steps of the DiT (3-5 for the distilled
"turbo" model, 50 for the base one) sample the shape latents, and the VAE decodes them into an
occupancy field that marching cubes turns into a mesh. Shape only, no texture. The mesh is checked
(hy3dgen returns None when the field has no surface), made watertight and returned in the
*canonical* frame (centred in the [-box, box]^3 cube, unit-ish size, Hunyuan's orientation), so
registration (:mod:`perception.registration`, ``fpfh_ransac_icp``) fits its scale and pose.

Decoding (``decoding``) is the paper's ablation: ``"flashvdm"`` (hierarchical, coarse-to-fine
octree decoding with FlashVDM's adaptive key-value selection), ``"hierarchical"`` (the same octree,
every latent attended to) or ``"dense"`` (every point of the ``octree_resolution``^3 grid).

Install and weights
-------------------
``pip install -e '.[models]' && pip install --no-deps hy3dgen==2.0.2``: hy3dgen's own requirements
are its demo apps' and texture stage's (gradio, rembg, onnxruntime, pymeshlab, opencv-python, ...);
shape generation needs only torch, transformers, diffusers and einops, which the extra lists.
Weights are the folder ``<weights>/<dit_subfolder>`` (config.yaml and model[.<variant>].safetensors)
and ``<weights>/<vae_subfolder>``, where ``<weights>`` is ``model`` itself when it is a folder, else
found in ``weights_dir`` or the Hugging Face cache (:func:`perception.models.resolve_weights`).
Nothing is downloaded unless ``allow_download``, and then only those two subfolders.

hy3dgen pitfalls handled here
-----------------------------
- It defaults to CUDA and float16: the device and dtype are always passed (float32 on the CPU).
- ``enable_flashvdm`` downloads a turbo VAE from the Hub whenever the weights folder is *named* like
  an official repository ("Hunyuan3D-2", "Hunyuan3D-2mini", ...), and ``enable_flashvdm(False)``
  does the same for the plain VAE: it is called with ``replace_vae=False`` only, the dense decoder is
  chosen on the VAE directly, and the turbo VAE is loaded here from the local ``vae_subfolder``.
- A missing weights folder makes hy3dgen try a download: the folders are checked first.
- Its conditioner imports torchvision, which does not load beside every torch build (torch 2.13.0
  CPU here: "operator torchvision::nms does not exist"), for four tensor transforms; its package
  imports pymeshlab for post-processors this backend does not use. When either does not import,
  a minimal stand-in is put in ``sys.modules`` for the duration of hy3dgen's import only (see
  :func:`_stand_ins`): the transforms are reimplemented on torch (torchvision's definitions: resize
  of the short side, bilinear with antialiasing; centre crop; normalisation); the pymeshlab
  stand-in raises if anything calls it.
- FlashVDM decodes one shape at a time: one PIL image is passed, never a list.

Usage::

    obs = Observation.from_frame(frame, mask, table_height=0.75)     # holds frame.rgb
    generated = GENERATORS["hunyuan3d"](obs, Hunyuan3DConfig(weights_dir="~/models"))
    generated.frame == "canonical"; generated.info["timings_ms"], generated.info["peak_gpu_mb"]
"""
from __future__ import annotations

import enum
import functools
import importlib
import importlib.machinery
import importlib.util
import os
import sys
import time
import types
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import trimesh
from scipy import ndimage

from perception.generation.observation import Observation
from perception.models import DevicePreference, device_field
from perception.params import spec as _spec
from perception.types import GeneratedMesh

BACKEND = "hunyuan3d"
HY3DGEN = "hy3dgen==2.0.2"  # the version whose source this backend was written against
INSTALL = f"pip install -e '.[models]' && pip install --no-deps {HY3DGEN}"


@dataclass(frozen=True)
class Hunyuan3DConfig:
    """Hunyuan3D-2 + FlashVDM (see the module docstring)."""

    model: str = field(default="tencent/Hunyuan3D-2", metadata=_spec(
        doc="Hugging Face id of the weights repository, or a folder holding the subfolders below"))
    weights_dir: str = field(default="", metadata=_spec(
        doc="folder of downloaded models searched for <model>, <owner>--<name> or <name> before the Hugging Face cache"))
    dit_subfolder: str = field(default="hunyuan3d-dit-v2-0-turbo", metadata=_spec(
        doc="the DiT (with its conditioner and VAE): hunyuan3d-dit-v2-0-turbo (distilled), hunyuan3d-dit-v2-0 (50 steps), ..."))
    vae_subfolder: str = field(default="hunyuan3d-vae-v2-0-turbo", metadata=_spec(
        doc="VAE loaded in place of the DiT's own (FlashVDM's turbo VAE); empty: keep the DiT folder's VAE"))
    variant: str = field(default="fp16", metadata=_spec(
        doc="weights file model.<variant>.safetensors; empty: model.safetensors"))
    allow_download: bool = field(default=False, metadata=_spec(
        doc="download the two subfolders into the Hugging Face cache when they are not local (HF_HUB_OFFLINE still wins)"))
    device: DevicePreference = device_field()
    steps: int = field(default=5, metadata=_spec("", 1, 200, "flow-matching steps: 3-5 for the distilled turbo DiT, 50 for the base one"))
    guidance_scale: float = field(default=5.0, metadata=_spec(
        "", 0.0, 50.0, "classifier-free guidance (the turbo DiT takes it as an embedded input instead)"))
    octree_resolution: int = field(default=380, metadata=_spec("cells", 16, 1024, "decoding grid cells per axis (finest level)"))
    decoding: Literal["flashvdm", "hierarchical", "dense"] = field(default="flashvdm", metadata=_spec(
        doc="flashvdm: octree + adaptive key-value selection; hierarchical: octree only; dense: the full grid"))
    topk_mode: Literal["mean", "merge"] = field(default="mean", metadata=_spec(
        doc="FlashVDM's key-value selection: top-k by mean similarity, or the union of active tokens"))
    surface: Literal["mc", "dmc"] = field(default="mc", metadata=_spec(
        doc="surface extraction: mc (marching cubes, scikit-image) or dmc (differentiable, needs the diso package)"))
    num_chunks: int = field(default=200000, metadata=_spec("queries", 1000, 10_000_000, "field queries decoded per batch (GPU memory against speed)"))
    box: float = field(default=1.01, metadata=_spec("canonical units", 0.5, 2.0, "the field is decoded in the cube [-box, box]^3"))
    mc_level: float = field(default=0.0, metadata=_spec("logit", -10.0, 10.0, "iso-level of the occupancy logits"))
    border_ratio: float = field(default=0.15, metadata=_spec("", 0.0, 0.9, "the object fills 1 - this of the conditioning image"))
    crop_margin: int = field(default=8, metadata=_spec("px", 0, 256, "the RGBA crop extends this far around the mask's bounding box"))
    min_mask_pixels: int = field(default=64, metadata=_spec("px", 1, 1_000_000, "a smaller mask is an error"))
    min_points: int = field(default=30, metadata=_spec("", 3, 100000, "fewer observed points is an error (registration needs them)"))
    watertight_voxels: int = field(default=128, metadata=_spec(
        "voxels", 16, 1024, "a mesh that hole filling cannot close is re-meshed on a grid of this many voxels along its longest side"))
    seed: int = field(default=0, metadata=_spec("", 0, None, "seeds the initial latents"))


# --------------------------------------------------------------------------- the stage
def generate_hunyuan3d(obs: Observation, config: Hunyuan3DConfig | None = None) -> GeneratedMesh:
    """Generate the object's shape from its masked RGB crop with Hunyuan3D-2 + FlashVDM.

    Parameters
    ----------
    obs : Observation with ``rgb`` ((H, W, 3) uint8) and ``mask`` ((H, W) bool) of one object
    config : Hunyuan3DConfig (defaults when None)

    Returns
    -------
    GeneratedMesh, frame "canonical" (centred in [-box, box]^3, arbitrary orientation: registration
    fits scale and pose), method "hunyuan3d"; ``info`` holds ``timings_ms`` and ``peak_gpu_mb`` per
    stage (load, sample: conditioner + flow-matching steps, decode: VAE + volume decoding + surface
    extraction, watertight), the device and dtype, the settings used and the repair done.

    Raises
    ------
    perception.models.BackendUnavailable when torch, transformers or hy3dgen are missing or the
    weights are not found (one sentence: what to install, which folder is missing);
    ValueError for fewer than ``config.min_points`` observed points, an observation without RGB or
    with a too small mask, and when the model generates no surface.
    """
    cfg = config or Hunyuan3DConfig()
    from perception.models import GpuPeak, torch_device

    obs.check(cfg.min_points)
    crop = rgba_crop(obs, cfg.crop_margin, cfg.min_mask_pixels)
    torch = _require_runtime()
    root = weights_folder(cfg)
    device, dtype = torch_device(cfg.device)
    timings, peaks = {}, {}

    def stage(name, peak):
        timings[name], peaks[name] = 1e3 * peak.seconds, peak.peak_mb

    misses = _pipeline.cache_info().misses
    with GpuPeak(device) as peak:
        pipe = _pipeline(root, cfg.dit_subfolder, cfg.vae_subfolder, cfg.variant, str(device), str(dtype))
    loaded = _pipeline.cache_info().misses > misses
    stage("load", peak)
    _set_decoding(pipe, cfg)
    from PIL import Image

    image = Image.fromarray(crop, "RGBA")
    generator = torch.Generator("cpu").manual_seed(int(cfg.seed))
    with GpuPeak(device) as peak:
        latents = pipe(image=image, num_inference_steps=cfg.steps, guidance_scale=cfg.guidance_scale,
                       generator=generator, box_v=cfg.box, octree_resolution=cfg.octree_resolution,
                       mc_level=cfg.mc_level, num_chunks=cfg.num_chunks, output_type="latent", enable_pbar=False)
    stage("sample", peak)
    with GpuPeak(device) as peak:
        meshes = pipe._export(latents, "trimesh", cfg.box, cfg.mc_level, cfg.num_chunks, cfg.octree_resolution,
                              None, enable_pbar=False)
    stage("decode", peak)
    raw = meshes[0] if isinstance(meshes, list) and meshes else meshes
    if raw is None or len(raw.faces) == 0 or len(raw.vertices) == 0:
        raise ValueError(f"hunyuan3d generated no surface: the decoded occupancy never crosses mc_level "
                         f"{cfg.mc_level} inside the [-{cfg.box}, {cfg.box}]^3 cube (octree_resolution "
                         f"{cfg.octree_resolution}, {cfg.steps} steps, decoding {cfg.decoding!r})")
    t = time.perf_counter()
    mesh, repair = make_watertight(raw, cfg.watertight_voxels)
    timings["watertight"], peaks["watertight"] = 1e3 * (time.perf_counter() - t), 0.0
    return GeneratedMesh(mesh=mesh, frame="canonical", method=BACKEND, info={
        "timings_ms": timings, "peak_gpu_mb": peaks, "device": str(device), "dtype": str(dtype).replace("torch.", ""),
        "weights": root, "dit_subfolder": cfg.dit_subfolder, "vae_subfolder": cfg.vae_subfolder,
        "loaded": loaded, "steps": cfg.steps, "decoding": cfg.decoding, "octree_resolution": cfg.octree_resolution,
        "crop_px": [int(crop.shape[1]), int(crop.shape[0])], "raw_faces": int(len(raw.faces)),
        "faces": int(len(mesh.faces)), "repair": repair, "volume": float(mesh.volume)})


# --------------------------------------------------------------------------- input
def rgba_crop(obs: Observation, margin: int = 8, min_pixels: int = 1) -> np.ndarray:
    """The object's masked RGBA crop: ``obs.rgb`` inside the mask's bounding box grown by ``margin``
    px (clipped to the image), alpha 255 on the mask and 0 elsewhere.

    Returns
    -------
    (h, w, 4) uint8

    Raises
    ------
    ValueError when ``obs.rgb`` is missing or not (H, W, 3) like the mask, or the mask holds fewer
    than ``min_pixels`` pixels.
    """
    mask = np.asarray(obs.mask, bool)
    if obs.rgb is None:
        raise ValueError("the hunyuan3d generator needs the frame's colour image: Observation.rgb is None")
    rgb = np.asarray(obs.rgb)
    if rgb.ndim != 3 or rgb.shape[2] < 3 or rgb.shape[:2] != mask.shape:
        raise ValueError(f"Observation.rgb must be (H, W, 3) like the mask {mask.shape}, got {rgb.shape}")
    n = int(mask.sum())
    if n < min_pixels:
        raise ValueError(f"the mask holds {n} pixels: the hunyuan3d generator needs at least {min_pixels}")
    if rgb.dtype != np.uint8:
        rgb = np.clip(np.round(rgb * 255.0 if rgb.max() <= 1.0 else rgb), 0, 255).astype(np.uint8)
    v, u = np.nonzero(mask)
    v0, v1 = max(v.min() - margin, 0), min(v.max() + 1 + margin, mask.shape[0])
    u0, u1 = max(u.min() - margin, 0), min(u.max() + 1 + margin, mask.shape[1])
    out = np.zeros((v1 - v0, u1 - u0, 4), np.uint8)
    out[..., :3] = rgb[v0:v1, u0:u1, :3]
    out[..., 3] = np.where(mask[v0:v1, u0:u1], 255, 0)
    return out


# --------------------------------------------------------------------------- output
def make_watertight(mesh: trimesh.Trimesh, voxels: int = 128) -> tuple[trimesh.Trimesh, str]:
    """A watertight copy of a generated mesh, and what was done.

    Vertices are merged, degenerate and duplicate faces dropped, the largest connected part kept
    (marching cubes leaves floaters), normals made consistent and outward, and every hole (the
    field cut by the decoding cube, octree cells left out) capped by a fan around its centroid. A
    mesh still not closed (a non-manifold boundary) is re-meshed: voxelised with ``voxels`` cells
    along its longest side, its inside filled, marching cubes on the padded grid.

    Returns
    -------
    (trimesh.Trimesh watertight with positive volume, "as generated" | "cleaned" | "holes capped" |
    "voxel re-mesh (<n> voxels)")

    Raises
    ------
    ValueError when nothing with a volume is left.
    """
    m = trimesh.Trimesh(np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64), process=False)
    if len(m.faces) == 0:
        raise ValueError("the generated mesh has no faces")
    was_watertight = m.is_watertight and m.volume > 0
    m.merge_vertices()
    m.update_faces(m.nondegenerate_faces())
    m.update_faces(m.unique_faces())
    m.remove_unreferenced_vertices()
    if len(m.faces) == 0:
        raise ValueError("every face of the generated mesh is degenerate")
    parts = m.split(only_watertight=False, repair=False)
    if len(parts) > 1:
        m = max(parts, key=lambda p: p.area)
    trimesh.repair.fix_normals(m, multibody=False)
    how = "as generated" if was_watertight and len(parts) == 1 else "cleaned"
    if not m.is_watertight and _cap_holes(m):
        trimesh.repair.fix_normals(m, multibody=False)
        how = "holes capped"
    if m.is_watertight and m.is_winding_consistent and m.volume > 0:
        return m, how
    return _voxel_remesh(m, voxels), f"voxel re-mesh ({voxels} voxels)"


def _cap_holes(m: trimesh.Trimesh) -> bool:
    """Close every boundary loop of ``m`` in place with a fan of triangles around the loop's
    centroid, wound like the faces beside it; False (``m`` untouched) when the boundary is not a set
    of simple loops (a vertex on two loops, an edge of three faces)."""
    edges = np.asarray(m.edges)  # directed, as the faces run
    once = trimesh.grouping.group_rows(m.edges_sorted, require_count=1)
    if len(once) == 0 or len(trimesh.grouping.group_rows(m.edges_sorted, require_count=2)) * 2 + len(once) != len(edges):
        return False
    boundary = edges[once]
    nxt = dict(zip(boundary[:, 0].tolist(), boundary[:, 1].tolist()))
    if len(nxt) != len(boundary):  # a vertex starts two boundary edges
        return False
    verts, faces = [np.asarray(m.vertices, float)], [np.asarray(m.faces, np.int64)]
    n, seen = len(m.vertices), set()
    for start in list(nxt):
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen:
            seen.add(v)
            loop.append(v)
            v = nxt.get(v, -1)
            if v < 0:
                return False
        if v != start or len(loop) < 3:
            return False
        loop = np.array(loop)
        verts.append(np.asarray(m.vertices, float)[loop].mean(axis=0, keepdims=True))
        # the faces beside hold a -> b: the cap runs b -> a
        faces.append(np.column_stack([np.roll(loop, -1), loop, np.full(len(loop), n)]))
        n += 1
    m.vertices, m.faces = np.vstack(verts), np.vstack(faces)
    return True


CLOSING_VOXELS = 2  # the voxel re-mesh closes gaps in the voxelised surface up to twice this wide


def _voxel_remesh(mesh: trimesh.Trimesh, voxels: int) -> trimesh.Trimesh:
    """Voxelise ``mesh``'s surface, close it (dilate, fill the inside, erode back:
    :data:`CLOSING_VOXELS`), keep the largest solid and run marching cubes on the padded grid."""
    from skimage.measure import marching_cubes

    pitch = float(np.max(mesh.extents)) / voxels
    if not pitch > 0:
        raise ValueError("the generated mesh is a point: no volume to re-mesh")
    grid = mesh.voxelized(pitch)
    pad = CLOSING_VOXELS + 1
    shell = np.pad(grid.matrix, pad)
    occ = ndimage.binary_fill_holes(ndimage.binary_dilation(shell, iterations=CLOSING_VOXELS))
    occ = ndimage.binary_erosion(occ, iterations=CLOSING_VOXELS) | shell
    labels, n = ndimage.label(occ)
    if n == 0:
        raise ValueError("the generated mesh encloses no volume, even voxelised")
    occ = labels == 1 + int(np.argmax(np.bincount(labels.ravel())[1:]))
    verts, faces, _, _ = marching_cubes(occ.astype(np.float32), 0.5)
    # grid index i sits at the centre of the voxel of matrix index i - pad
    origin = np.asarray(grid.transform, float)[:3, 3]
    out = trimesh.Trimesh((verts - pad) * pitch + origin, faces, process=True)
    if out.volume < 0:
        out.invert()
    if not (out.is_watertight and out.volume > 0):
        raise ValueError("the generated mesh could not be closed, even by voxel re-meshing")
    return out


# --------------------------------------------------------------------------- weights
def weights_folder(cfg: Hunyuan3DConfig) -> str:
    """The local folder holding ``cfg.dit_subfolder`` (and ``cfg.vae_subfolder``), each with its
    config.yaml and weights file; downloaded (those subfolders only) only when
    ``cfg.allow_download`` and HF_HUB_OFFLINE is not set.

    Raises
    ------
    BackendUnavailable naming what is missing and where it was looked for.
    """
    from perception.models import BackendUnavailable, resolve_weights

    subfolders = [s for s in (cfg.dit_subfolder, cfg.vae_subfolder) if s]
    try:
        root = resolve_weights(cfg.model, cfg.weights_dir, backend=BACKEND, allow_download=False)
    except BackendUnavailable:
        if not _may_download(cfg):
            raise
        root = _download(cfg.model, subfolders)
    missing = _missing_files(root, subfolders, cfg.variant)
    if missing and _may_download(cfg) and not Path(cfg.model).expanduser().is_dir():
        root = _download(cfg.model, subfolders)
        missing = _missing_files(root, subfolders, cfg.variant)
    if missing:
        raise BackendUnavailable(f"the {BACKEND} backend cannot find {', '.join(str(f) for f in missing)} "
                                 f"in the weights of {cfg.model!r} ({root}): set generation.hunyuan3d.dit_subfolder, "
                                 f"vae_subfolder and variant to what the folder holds, or put the files there")
    return root


def _missing_files(root: str, subfolders: list[str], variant: str) -> list[Path]:
    """The files hy3dgen reads from ``root/<subfolder>`` (config.yaml, the weights) that do not exist."""
    name = f"model.{variant}.safetensors" if variant else "model.safetensors"
    files = [Path(root) / s / f for s in subfolders for f in ("config.yaml", name)]
    return [f for f in files if not f.is_file()]


def _may_download(cfg: Hunyuan3DConfig) -> bool:
    offline = os.environ.get("HF_HUB_OFFLINE", "").strip().lower() in ("1", "true", "yes", "on")
    return cfg.allow_download and not offline


def _download(model: str, subfolders: list[str]) -> str:
    """Download only ``subfolders`` of the Hub repository ``model`` (the whole repository holds
    every DiT, VAE and texture model, tens of GB)."""
    from perception.models import BackendUnavailable, require

    hub = require("huggingface_hub", BACKEND)
    try:
        return hub.snapshot_download(model, allow_patterns=[f"{s}/*" for s in subfolders])
    except Exception as e:  # RepositoryNotFoundError, connection errors, ...
        raise BackendUnavailable(f"the {BACKEND} backend could not download {', '.join(subfolders)} of {model!r} "
                                 f"({type(e).__name__}: {e})") from e


# --------------------------------------------------------------------------- runtime
def _require_runtime():
    """Import torch and transformers, and check hy3dgen is installed, or say what to install."""
    from perception.models import BackendUnavailable, require

    def installed(module: str) -> bool:
        try:
            return importlib.util.find_spec(module) is not None
        except ValueError:  # in sys.modules without a spec
            return False

    missing = []
    try:
        require("torch", BACKEND)
    except BackendUnavailable:
        missing.append("torch")
    for module in ("transformers", "diffusers", "einops"):
        if missing:  # without torch, importing these would record it as absent for the rest of the process
            ok = installed(module)
        else:
            try:
                ok = require(module, BACKEND) is not None
            except BackendUnavailable:
                ok = False
        if not ok:
            missing.append(module)
    if not installed("hy3dgen"):
        missing.append("hy3dgen")
    if missing:
        raise BackendUnavailable(f"the {BACKEND} backend needs {', '.join(missing)}: {INSTALL}")
    return sys.modules["torch"]


def _shapegen():
    """``hy3dgen.shapegen``, imported with the stand-ins it may need (see :func:`_stand_ins`)."""
    from perception.models import BackendUnavailable

    if "hy3dgen.shapegen" in sys.modules:
        return sys.modules["hy3dgen.shapegen"]
    try:
        # hy3dgen's own dependencies first, so that none of them sees the stand-ins (diffusers and
        # transformers record at import which optional packages exist)
        for module in ("torch", "diffusers.utils.torch_utils", "diffusers.configuration_utils",
                       "diffusers.schedulers.scheduling_utils", "transformers", "einops"):
            importlib.import_module(module)
        from transformers import CLIPVisionConfig, CLIPVisionModelWithProjection, Dinov2Config, Dinov2Model  # noqa: F401
        with _stand_ins():
            return importlib.import_module("hy3dgen.shapegen")
    except ImportError as e:
        raise BackendUnavailable(f"the {BACKEND} backend cannot import hy3dgen.shapegen, it needs "
                                 f"{getattr(e, 'name', None) or e}: {INSTALL}") from e


@functools.lru_cache(maxsize=1)
def _pipeline(root: str, dit_subfolder: str, vae_subfolder: str, variant: str, device: str, dtype: str):
    """The loaded pipeline, kept for the next object (loading takes seconds); keyed by every
    argument, one pipeline at a time."""
    import torch

    shapegen = _shapegen()
    from hy3dgen.shapegen.models.autoencoders import ShapeVAE

    torch_dtype = getattr(torch, dtype.replace("torch.", ""))
    root = str(Path(root).resolve())  # absolute: hy3dgen joins it under $HY3DGEN_MODELS otherwise
    pipe = shapegen.Hunyuan3DDiTFlowMatchingPipeline.from_pretrained(
        root, device=device, dtype=torch_dtype, use_safetensors=True, variant=variant or None, subfolder=dit_subfolder)
    if vae_subfolder:
        pipe.vae = ShapeVAE.from_pretrained(root, device=device, dtype=torch_dtype, use_safetensors=True,
                                            variant=variant or None, subfolder=vae_subfolder)
    return pipe


def _set_decoding(pipe, cfg: Hunyuan3DConfig) -> None:
    """Choose the volume decoder and surface extractor on the loaded pipeline, never touching the
    Hub (``replace_vae=False``; the dense decoder is set on the VAE: ``enable_flashvdm(False)``
    would fetch a VAE for official folder names).

    "hierarchical" is FlashVDM's octree decoding with its key-value selection turned off (every
    latent attended to): hy3dgen 2.0.2's own ``HierarchicalVolumeDecoding`` casts the fine grid's
    cell size to the integer dtype of the cell indices, so every refined query lands on one corner
    of the cube and the mesh is lost.
    """
    import torch.nn.functional as F
    from hy3dgen.shapegen.models.autoencoders import (CrossAttentionProcessor, FlashVDMCrossAttentionProcessor,
                                                      SurfaceExtractors)

    class FullAttention(FlashVDMCrossAttentionProcessor):
        """FlashVDM's processor interface, attending to every latent."""

        def __call__(self, attn, q, k, v):
            self.topk = False
            return F.scaled_dot_product_attention(q, k, v)

    if cfg.decoding == "dense":
        pipe.vae.enable_flashvdm_decoder(enabled=False)
        pipe.vae.geo_decoder.set_cross_attention_processor(CrossAttentionProcessor())
    else:  # adaptive_kv_selection=True is FlashVDM's octree decoder (False: hy3dgen's broken one)
        pipe.enable_flashvdm(enabled=True, adaptive_kv_selection=True, topk_mode=cfg.topk_mode, mc_algo=cfg.surface,
                             replace_vae=False)
        if cfg.decoding == "hierarchical":
            pipe.vae.volume_decoder.processor = FullAttention()
    pipe.vae.surface_extractor = SurfaceExtractors[cfg.surface]()


# --------------------------------------------------------------------------- import stand-ins
@contextmanager
def _stand_ins():
    """Put minimal stand-ins for torchvision and pymeshlab into ``sys.modules`` while hy3dgen is
    imported, for those that do not import themselves, and take them out again afterwards (hy3dgen's
    modules keep their reference; any later ``import torchvision`` fails as it would have)."""
    added = []
    for name, build in (("torchvision", _torchvision_stand_in), ("pymeshlab", _pymeshlab_stand_in)):
        if name in sys.modules:
            continue
        try:
            importlib.import_module(name)
            continue
        except Exception:  # ImportError, or torchvision's RuntimeError beside a torch it was not built for
            for key in [k for k in sys.modules if k == name or k.startswith(name + ".")]:
                del sys.modules[key]
        for key, module in build().items():
            sys.modules[key] = module
            added.append(key)
    try:
        yield
    finally:
        for key in added:
            sys.modules.pop(key, None)


def _torchvision_stand_in() -> dict[str, types.ModuleType]:
    """``torchvision.transforms`` as hy3dgen's image encoders use it on (B, 3, H, W) tensors:
    Compose, Resize(int, BILINEAR, antialias), CenterCrop(int), Normalize(mean, std), with
    torchvision's definitions."""
    import torch
    import torch.nn.functional as F

    class InterpolationMode(enum.Enum):
        NEAREST = "nearest"
        BILINEAR = "bilinear"
        BICUBIC = "bicubic"

    class Compose:
        def __init__(self, transforms):
            self.transforms = list(transforms)

        def __call__(self, x):
            for t in self.transforms:
                x = t(x)
            return x

    class Resize:
        """The shorter side to ``size`` (the longer one ``int(size * long / short)``), or to
        (h, w)."""

        def __init__(self, size, interpolation=InterpolationMode.BILINEAR, max_size=None, antialias=True):
            self.size, self.mode, self.antialias = size, InterpolationMode(interpolation).value, antialias

        def __call__(self, x):
            h, w = x.shape[-2:]
            if isinstance(self.size, int):
                short, long = (h, w) if h <= w else (w, h)
                new_short, new_long = self.size, int(self.size * long / short)
                size = (new_short, new_long) if h <= w else (new_long, new_short)
            else:
                size = tuple(self.size)
            lead = x.shape[:-3]
            y = x.reshape(-1, *x.shape[-3:])
            kw = {} if self.mode == "nearest" else {"align_corners": False,
                                                     "antialias": bool(self.antialias) and self.mode != "nearest"}
            y = F.interpolate(y, size=size, mode=self.mode, **kw)
            return y.reshape(*lead, *y.shape[-3:])

    class CenterCrop:
        def __init__(self, size):
            self.size = (size, size) if isinstance(size, int) else tuple(size)

        def __call__(self, x):
            h, w = x.shape[-2:]
            th, tw = self.size
            if th > h or tw > w:
                raise ValueError(f"CenterCrop {self.size} is larger than the image {(h, w)}")
            top, left = int(round((h - th) / 2.0)), int(round((w - tw) / 2.0))
            return x[..., top:top + th, left:left + tw]

    class Normalize:
        def __init__(self, mean, std, inplace=False):
            self.mean, self.std = list(mean), list(std)

        def __call__(self, x):
            mean = torch.as_tensor(self.mean, dtype=x.dtype, device=x.device).view(-1, 1, 1)
            std = torch.as_tensor(self.std, dtype=x.dtype, device=x.device).view(-1, 1, 1)
            return (x - mean) / std

    transforms = types.ModuleType("torchvision.transforms")
    transforms.__doc__ = "twinpick's stand-in for the four torchvision transforms hy3dgen's conditioner uses"
    for obj in (InterpolationMode, Compose, Resize, CenterCrop, Normalize):
        setattr(transforms, obj.__name__, obj)
    package = types.ModuleType("torchvision")
    package.__path__ = []  # a package, so that "from torchvision import transforms" resolves
    package.transforms = transforms
    for module in (package, transforms):
        module.__spec__ = importlib.machinery.ModuleSpec(module.__name__, None, is_package=module is package)
    return {"torchvision": package, "torchvision.transforms": transforms}


def _pymeshlab_stand_in() -> dict[str, types.ModuleType]:
    """``pymeshlab`` for hy3dgen's post-processors' annotations; using it raises."""
    class MeshSet:
        def __init__(self, *args, **kwargs):
            raise ImportError(f"pymeshlab is not installed: hy3dgen's mesh post-processors need it "
                              f"(the {BACKEND} backend does not use them)")

    module = types.ModuleType("pymeshlab")
    module.__spec__ = importlib.machinery.ModuleSpec("pymeshlab", None)
    module.MeshSet = MeshSet
    module.Mesh = MeshSet
    return {"pymeshlab": module}
