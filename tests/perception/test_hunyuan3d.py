"""The hunyuan3d generator: input crop, watertight output, config and the one-sentence errors (no
torch needed), and the whole backend on tiny random hy3dgen models saved as weights folders
(``pytest -m models``, the ``models`` extra)."""
import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml

from app.config import ConfigError, load_config
from perception.generation import GENERATOR_CONFIGS, GENERATORS, Observation
from perception.generation.hunyuan3d import (INSTALL, Hunyuan3DConfig, generate_hunyuan3d, make_watertight,
                                             rgba_crop, weights_folder)
from perception.models import DEVICE_PREFERENCES, BackendUnavailable

ROOT = Path(__file__).resolve().parents[2]


def _observation(rng, shape=(48, 64), box=(10, 30, 20, 50)):
    """An observation whose mask is a filled rectangle (rows v0:v1, columns u0:u1) of a random image."""
    mask = np.zeros(shape, bool)
    v0, v1, u0, u1 = box
    mask[v0:v1, u0:u1] = True
    rgb = rng.integers(0, 256, (*shape, 3), dtype=np.uint8)
    return Observation(points=rng.normal(size=(100, 3)), T_world_camera=np.eye(4), K=np.eye(3), mask=mask,
                       depth=np.ones(shape, np.float32), rgb=rgb)


# --------------------------------------------------------------------------- no torch needed
def test_registered_and_configurable():
    assert GENERATORS["hunyuan3d"] is generate_hunyuan3d and GENERATOR_CONFIGS["hunyuan3d"] is Hunyuan3DConfig
    cfg = load_config(None, ["generation.backend=hunyuan3d", "generation.hunyuan3d.steps=50",
                             "generation.hunyuan3d.decoding=dense", "generation.hunyuan3d.device=cpu"])
    assert cfg.generation.backend == "hunyuan3d"
    h = cfg.generation.hunyuan3d
    assert (h.steps, h.decoding, h.device, h.octree_resolution) == (50, "dense", "cpu", 380)
    # the device choices are the shared runtime's
    import typing
    assert set(typing.get_args(typing.get_type_hints(Hunyuan3DConfig)["device"])) == set(DEVICE_PREFERENCES)


@pytest.mark.parametrize("override,key", [
    ("generation.hunyuan3d.decoding=sparse", "generation.hunyuan3d.decoding"),
    ("generation.hunyuan3d.steps=0", "generation.hunyuan3d.steps"),
    ("generation.hunyuan3d.octree_resolution=8", "generation.hunyuan3d.octree_resolution"),
    ("generation.hunyuan3d.device=tpu", "generation.hunyuan3d.device"),
    ("generation.hunyuan3d.allow_download=yes please", "generation.hunyuan3d.allow_download"),
    ("generation.hunyuan3d.weights=/x", "generation.hunyuan3d.weights"),
])
def test_config_errors_name_the_key(override, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_config(None, [override])


def test_importing_the_pipeline_does_not_import_torch():
    code = ("import sys, perception.generation, app.perceive, app.config; "
            "bad = [m for m in ('torch', 'transformers', 'diffusers', 'hy3dgen') if m in sys.modules]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True)


def test_missing_extra_is_one_sentence(rng, monkeypatch, tmp_path):
    obs = _observation(rng)
    folder = tmp_path / "weights"
    _fake_files(folder, Hunyuan3DConfig())
    for module in ("torch", "hy3dgen"):  # as if not installed, whether they are or not
        monkeypatch.setitem(sys.modules, module, None)
    with pytest.raises(BackendUnavailable) as e:
        generate_hunyuan3d(obs, Hunyuan3DConfig(model=str(folder)))
    msg = str(e.value)
    assert "torch" in msg and "hy3dgen" in msg and INSTALL in msg and "\n" not in msg
    assert "--no-deps hy3dgen==2.0.2" in msg


def test_missing_weights_are_one_sentence(tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hf"))
    # a folder without the subfolders: names the missing files
    (tmp_path / "Hunyuan3D-2").mkdir()
    with pytest.raises(BackendUnavailable) as e:
        weights_folder(Hunyuan3DConfig(model=str(tmp_path / "Hunyuan3D-2")))
    msg = str(e.value)
    assert "hunyuan3d-dit-v2-0-turbo/config.yaml" in msg and "model.fp16.safetensors" in msg and "\n" not in msg
    # a folder that does not exist: names it
    with pytest.raises(BackendUnavailable) as e:
        weights_folder(Hunyuan3DConfig(model=str(tmp_path / "nowhere")))
    assert str(tmp_path / "nowhere") in str(e.value) and "\n" not in str(e.value)
    # the model id found nowhere: names it and where it was looked for (the cache needs huggingface_hub)
    if importlib.util.find_spec("huggingface_hub") is not None:
        with pytest.raises(BackendUnavailable) as e:
            weights_folder(Hunyuan3DConfig(weights_dir=str(tmp_path / "none")))
        msg = str(e.value)
        assert "tencent/Hunyuan3D-2" in msg and str(tmp_path / "none") in msg and "\n" not in msg
    # found in weights_dir under its last name, with the files a variant names
    cfg = Hunyuan3DConfig(weights_dir=str(tmp_path), variant="")
    _fake_files(tmp_path / "Hunyuan3D-2", cfg)
    assert Path(weights_folder(cfg)) == tmp_path / "Hunyuan3D-2"
    with pytest.raises(BackendUnavailable, match="model.fp16.safetensors"):
        weights_folder(Hunyuan3DConfig(weights_dir=str(tmp_path)))


def _fake_files(folder: Path, cfg: Hunyuan3DConfig) -> None:
    for sub in (cfg.dit_subfolder, cfg.vae_subfolder):
        (folder / sub).mkdir(parents=True, exist_ok=True)
        (folder / sub / "config.yaml").write_text("{}\n")
        (folder / sub / (f"model.{cfg.variant}.safetensors" if cfg.variant else "model.safetensors")).write_bytes(b"")


def test_rgba_crop(rng):
    obs = _observation(rng, box=(10, 30, 20, 50))
    crop = rgba_crop(obs, margin=4)
    assert crop.shape == (20 + 8, 30 + 8, 4) and crop.dtype == np.uint8
    np.testing.assert_array_equal(crop[..., :3], obs.rgb[6:34, 16:54])
    np.testing.assert_array_equal(crop[..., 3] == 255, obs.mask[6:34, 16:54])
    assert set(np.unique(crop[..., 3])) == {0, 255}
    # the margin is clipped at the image border
    edge = _observation(rng, box=(0, 5, 60, 64))
    assert rgba_crop(edge, margin=10).shape == (15, 14, 4)
    with pytest.raises(ValueError, match="at least 1000"):
        rgba_crop(obs, min_pixels=1000)
    with pytest.raises(ValueError, match="100 observed points"):  # before anything is loaded
        generate_hunyuan3d(obs, Hunyuan3DConfig(min_points=200))
    obs.rgb = None
    with pytest.raises(ValueError, match="Observation.rgb is None"):
        rgba_crop(obs)


def test_observation_from_frame_keeps_rgb(rng):
    from perception.frame import Frame
    depth = np.full((24, 32), 0.5, np.float32)
    rgb = rng.integers(0, 256, (24, 32, 3), dtype=np.uint8)
    K = np.array([[30.0, 0, 16], [0, 30.0, 12], [0, 0, 1]])
    frame = Frame(rgb, depth, K, np.eye(4))
    mask = np.zeros((24, 32), bool)
    mask[5:15, 5:20] = True
    obs = Observation.from_frame(frame, mask, table_height=0.0)
    assert obs.rgb is rgb and len(obs.points) == mask.sum()


def test_make_watertight_repairs():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    closed, how = make_watertight(sphere)
    assert how == "as generated" and closed.is_watertight
    # a floater from marching cubes is dropped, a one-triangle hole capped
    floater = trimesh.creation.icosphere(subdivisions=1, radius=0.05)
    floater.apply_translation([0.9, 0, 0])
    both = trimesh.util.concatenate([sphere, floater])
    holed = trimesh.Trimesh(both.vertices, np.delete(both.faces, 7, axis=0), process=False)
    fixed, how = make_watertight(holed)
    assert how == "holes capped" and fixed.is_watertight and fixed.is_winding_consistent
    assert fixed.volume == pytest.approx(sphere.volume, rel=0.01) and np.abs(fixed.vertices).max() < 0.51
    # a cap cut off (the field cut by the decoding cube): sealed flat where it was cut
    keep = sphere.triangles_center[:, 2] < 0.3
    cut = trimesh.Trimesh(sphere.vertices, sphere.faces[keep], process=False)
    fixed, how = make_watertight(cut)
    assert how == "holes capped" and fixed.is_watertight and fixed.volume > 0
    assert fixed.volume == pytest.approx(trimesh.convex.convex_hull(cut.vertices[np.unique(cut.faces)]).volume, rel=0.03)
    # two holes touching at a vertex (no simple loop to cap): re-meshed on voxels, closed, same size
    faces = sphere.faces
    a = 0
    b = next(i for i in range(1, len(faces)) if len(set(faces[a]) & set(faces[i])) == 1)
    pinched = trimesh.Trimesh(sphere.vertices, np.delete(faces, [a, b], axis=0), process=False)
    fixed, how = make_watertight(pinched, voxels=64)
    assert how == "voxel re-mesh (64 voxels)" and fixed.is_watertight
    assert fixed.volume == pytest.approx(sphere.volume, rel=0.08)
    np.testing.assert_allclose(fixed.bounds, sphere.bounds, atol=2 * 1.0 / 64)
    with pytest.raises(ValueError, match="no faces"):
        make_watertight(trimesh.Trimesh(np.zeros((3, 3)), np.zeros((0, 3), int)))


# --------------------------------------------------------------------------- tiny random models
# The VAE's decoder head is set so that its occupancy logits are sum_i cos(pi x_i) - 1.5 (plus the
# small contribution of the random cross-attention to the latents): a closed, rounded cube whose
# surface crosses the axes at +-2/3, so the generated mesh can be checked. Everything else (the
# DINOv2 conditioner, the DiT, the VAE transformer) is random.
NUM_FREQS = 4
TINY = {"latents": 32, "embed": 8, "width": 32, "heads": 2, "dino": 32, "image": 56, "crop": 64}


def _tiny_weights(folder: Path, *, guidance_embed=True, no_surface=False, variant="fp16", seed=0,
                  dit="dit-tiny", vae="vae-tiny") -> Path:
    """Build, save and return a weights folder of tiny random models in hy3dgen's layout."""
    import safetensors.torch
    import torch
    from perception.generation.hunyuan3d import _shapegen

    shapegen = _shapegen()
    from hy3dgen.shapegen.models import Hunyuan3DDiT, ShapeVAE, SingleImageEncoder

    torch.manual_seed(seed)
    t = TINY
    dino = {"hidden_size": t["dino"], "num_hidden_layers": 1, "num_attention_heads": 2,
            "intermediate_size": 2 * t["dino"], "image_size": t["image"], "patch_size": 14, "model_type": "dinov2"}
    vae_params = {"num_latents": t["latents"], "embed_dim": t["embed"], "width": t["width"], "heads": t["heads"],
                  "num_decoder_layers": 1, "num_freqs": NUM_FREQS, "include_pi": True, "qkv_bias": True,
                  "qk_norm": False, "geo_decoder_ln_post": False, "scale_factor": 1.0}
    dit_params = {"in_channels": t["embed"], "context_in_dim": t["dino"], "hidden_size": 32, "mlp_ratio": 2.0,
                  "num_heads": 2, "depth": 1, "depth_single_blocks": 1, "axes_dim": [16], "theta": 10000,
                  "qkv_bias": True, "guidance_embed": guidance_embed}
    cond_params = {"main_image_encoder": {"type": "DinoImageEncoder",
                                          "kwargs": {"config": dino, "image_size": t["image"], "use_cls_token": True}}}
    config = {
        "model": {"target": "hy3dgen.shapegen.models.Hunyuan3DDiT", "params": dit_params},
        "vae": {"target": "hy3dgen.shapegen.models.ShapeVAE", "params": vae_params},
        "conditioner": {"target": "hy3dgen.shapegen.models.SingleImageEncoder", "params": cond_params},
        "scheduler": {"target": "hy3dgen.shapegen.schedulers.FlowMatchEulerDiscreteScheduler",
                      "params": {"num_train_timesteps": 1000}},
        "image_processor": {"target": "hy3dgen.shapegen.preprocessors.ImageProcessorV2",
                            "params": {"size": t["crop"], "border_ratio": 0.15}},
    }
    model, cond = Hunyuan3DDiT(**dit_params), SingleImageEncoder(**cond_params)
    dit_vae, vae_model = ShapeVAE(**vae_params), ShapeVAE(**vae_params)
    for v in (dit_vae, vae_model):
        _blob_head(v.geo_decoder, no_surface)
    dtype = torch.float16 if variant == "fp16" else torch.float32
    name = f"model.{variant}.safetensors" if variant else "model.safetensors"

    def save(tensors, path):
        path.parent.mkdir(parents=True, exist_ok=True)
        safetensors.torch.save_file({k: v.detach().to(dtype).contiguous() for k, v in tensors.items()}, str(path))

    save({f"{part}.{k}": v for part, m in (("model", model), ("vae", dit_vae), ("conditioner", cond))
          for k, v in m.state_dict().items()}, folder / dit / name)
    (folder / dit / "config.yaml").write_text(yaml.safe_dump(config))
    save(vae_model.state_dict(), folder / vae / name)
    (folder / vae / "config.yaml").write_text(yaml.safe_dump({"target": config["vae"]["target"], "params": vae_params}))
    assert shapegen is not None
    return folder


def _blob_head(geo_decoder, no_surface: bool) -> None:
    """Occupancy logits 5 (sum_i cos(pi x_i) - 1.5) (+ the damped random attention), or -100 everywhere."""
    import torch

    with torch.no_grad():
        q = geo_decoder.query_proj
        q.weight[0] = 0.0
        for i in range(3):  # the Fourier features are [x (3), sin (3 x F), cos (3 x F)], axis-major
            q.weight[0, 3 + 3 * NUM_FREQS + i * NUM_FREQS] = 5.0
        q.bias[0] = -7.5  # x 5: a thin band of |logit| < 0.95, which the octree refines
        block = geo_decoder.cross_attn_decoder
        for layer in (block.attn.c_proj, block.mlp.c_proj):
            layer.weight.mul_(0.01)
            layer.bias.mul_(0.01)
        out = geo_decoder.output_proj
        out.weight.zero_()
        out.weight[0, 0] = 1.0
        out.bias.fill_(-100.0 if no_surface else 0.0)


def _tiny_config(folder: Path, **kw) -> Hunyuan3DConfig:
    base = dict(model=str(folder), dit_subfolder="dit-tiny", vae_subfolder="vae-tiny", device="cpu", steps=3,
                octree_resolution=64, num_chunks=20000, crop_margin=4, min_mask_pixels=16)
    base.update(kw)
    return Hunyuan3DConfig(**base)


def _cube_observation(rng):
    """A red square on a grey background, as the generator's input."""
    obs = _observation(rng, shape=(80, 96), box=(20, 60, 30, 70))
    obs.rgb[:] = 128
    obs.rgb[obs.mask] = [200, 30, 30]
    return obs


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    pytest.importorskip("torch")
    pytest.importorskip("hy3dgen")
    return _tiny_weights(tmp_path_factory.mktemp("hunyuan3d") / "tiny")


@pytest.mark.models
def test_tiny_model_whole_path(tiny, rng):
    import torch
    from perception.generation.hunyuan3d import _pipeline

    cfg = _tiny_config(tiny)
    g = generate_hunyuan3d(_cube_observation(rng), cfg)
    assert g.frame == "canonical" and g.method == "hunyuan3d"
    assert g.mesh.is_watertight and g.mesh.volume > 0
    # the decoded occupancy's surface: crossing the axes at +-2/3, inside the decoding cube
    np.testing.assert_allclose(g.mesh.extents, [4 / 3] * 3, atol=0.06)
    # (hy3dgen scales marching-cubes vertices by grid points, not cells: up to a cell off-centre)
    np.testing.assert_allclose(g.mesh.bounds.mean(axis=0), 0.0, atol=2.02 / 64 * 1.2)
    info = g.info
    assert info["device"] == "cpu" and info["dtype"] == "float32" and info["loaded"]
    assert set(info["timings_ms"]) == {"load", "sample", "decode", "watertight"} == set(info["peak_gpu_mb"])
    assert all(v >= 0 for v in info["timings_ms"].values()) and info["peak_gpu_mb"]["decode"] == 0.0
    # the fp16 weights were loaded through from_pretrained onto the CPU in float32
    pipe = _pipeline(info["weights"], "dit-tiny", "vae-tiny", "fp16", "cpu", str(torch.float32))
    for module in (pipe.model, pipe.vae, pipe.conditioner):
        assert {(p.device.type, p.dtype) for p in module.parameters()} == {("cpu", torch.float32)}
    # the next object reuses the loaded pipeline; the same seed gives the same mesh
    again = generate_hunyuan3d(_cube_observation(rng), cfg)
    assert not again.info["loaded"]
    np.testing.assert_allclose(again.mesh.vertices, g.mesh.vertices)


@pytest.mark.models
def test_tiny_model_steps(tiny, rng):
    import torch
    from perception.generation.hunyuan3d import _pipeline

    obs = _cube_observation(rng)
    generate_hunyuan3d(obs, _tiny_config(tiny))  # loaded (or already)
    pipe = _pipeline(str(tiny), "dit-tiny", "vae-tiny", "fp16", "cpu", str(torch.float32))
    for steps in (1, 5):
        calls = []
        hook = pipe.model.register_forward_hook(lambda m, args, out: calls.append(args[0].shape[0]))
        try:
            g = generate_hunyuan3d(obs, _tiny_config(tiny, steps=steps, octree_resolution=32))
        finally:
            hook.remove()
        assert calls == [1] * steps  # the distilled DiT: one call per step, the guidance embedded
        assert g.mesh.is_watertight and g.info["steps"] == steps


@pytest.mark.models
def test_tiny_model_decodings_agree(tiny, rng):
    obs = _cube_observation(rng)
    meshes = {}
    for decoding, resolution in (("dense", 64), ("hierarchical", 128), ("flashvdm", 128)):
        # the octree: 63 then 126 cells (near the surface only); the dense grid: 64 cells
        g = generate_hunyuan3d(obs, _tiny_config(tiny, decoding=decoding, octree_resolution=resolution, steps=1))
        assert g.mesh.is_watertight and g.info["decoding"] == decoding
        meshes[decoding] = g.mesh
    import open3d as o3d

    ref = o3d.t.geometry.RaycastingScene()
    ref.add_triangles(o3d.core.Tensor(meshes["dense"].vertices.astype(np.float32)),
                      o3d.core.Tensor(meshes["dense"].faces.astype(np.uint32)))
    for decoding, mesh in meshes.items():  # the same surface, whichever decoder (within a dense cell)
        d = ref.compute_distance(o3d.core.Tensor(mesh.sample(2000, seed=0).astype(np.float32))).numpy()
        assert d.mean() < 2.02 / 64, (decoding, d.mean())
    assert len(meshes["flashvdm"].faces) > 2 * len(meshes["dense"].faces)  # the finer octree level


@pytest.mark.models
def test_tiny_model_classifier_free_guidance(tmp_path, rng):
    pytest.importorskip("hy3dgen")
    folder = _tiny_weights(tmp_path / "cfg", guidance_embed=False, variant="", seed=1)
    g = generate_hunyuan3d(_cube_observation(rng), _tiny_config(folder, variant="", guidance_scale=3.0, steps=2))
    assert g.mesh.is_watertight and g.info["dtype"] == "float32"


@pytest.mark.models
def test_tiny_model_without_surface_is_a_clear_error(tmp_path, rng):
    pytest.importorskip("hy3dgen")
    folder = _tiny_weights(tmp_path / "empty", no_surface=True)
    with pytest.raises(ValueError, match="generated no surface.*mc_level 0.0"):
        generate_hunyuan3d(_cube_observation(rng), _tiny_config(folder))


@pytest.mark.models
def test_official_folder_name_never_downloads(tmp_path, rng, monkeypatch):
    """A folder named like the official repository makes hy3dgen's enable_flashvdm fetch its turbo
    VAE from the Hub; the backend loads the configured VAE subfolder from the folder instead."""
    pytest.importorskip("hy3dgen")
    import huggingface_hub

    folder = _tiny_weights(tmp_path / "Hunyuan3D-2", dit="hunyuan3d-dit-v2-0-turbo", vae="hunyuan3d-vae-v2-0-turbo")

    def no_download(*args, **kwargs):
        raise AssertionError(f"tried to download {args} {kwargs}")

    monkeypatch.setattr(huggingface_hub, "snapshot_download", no_download)
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    for decoding in ("flashvdm", "dense"):
        g = generate_hunyuan3d(_cube_observation(rng), Hunyuan3DConfig(
            weights_dir=str(tmp_path), device="cpu", steps=2, octree_resolution=64, decoding=decoding,
            min_mask_pixels=16))
        assert g.mesh.is_watertight and Path(g.info["weights"]) == folder


@pytest.mark.models
def test_torchvision_stand_in_transforms():
    """The stand-in reproduces torchvision's Resize (short side), CenterCrop and Normalize."""
    import torch
    import torch.nn.functional as F
    from perception.generation.hunyuan3d import _torchvision_stand_in

    T = _torchvision_stand_in()["torchvision.transforms"]
    x = torch.rand(2, 3, 40, 60)
    y = T.Resize(20, T.InterpolationMode.BILINEAR, antialias=True)(x)
    assert y.shape == (2, 3, 20, 30)
    torch.testing.assert_close(y, F.interpolate(x, size=(20, 30), mode="bilinear", align_corners=False, antialias=True))
    assert T.Resize(20)(torch.rand(1, 3, 61, 40)).shape == (1, 3, 30, 20)  # int(20 * 61 / 40)
    c = T.CenterCrop(20)(torch.arange(30 * 25.0).view(1, 1, 30, 25))
    assert c.shape == (1, 1, 20, 20) and c[0, 0, 0, 0].item() == 5 * 25 + 2  # top round(5), left round(2.5) = 2
    n = T.Normalize([0.5, 0.25, 0.0], [0.5, 0.25, 1.0])(torch.ones(1, 3, 2, 2))
    torch.testing.assert_close(n[0, :, 0, 0], torch.tensor([1.0, 3.0, 1.0]))
    composed = T.Compose([T.Resize(20), T.CenterCrop(20)])(x)
    assert composed.shape == (2, 3, 20, 20)
    # hy3dgen's conditioner got the stand-in only where torchvision does not import
    from perception.generation.hunyuan3d import _shapegen
    _shapegen()
    conditioner = sys.modules["hy3dgen.shapegen.models.conditioner"]
    try:
        import torchvision  # noqa: F401
        real = True
    except Exception:
        real = False
    assert ("stand-in" in (conditioner.transforms.__doc__ or "")) != real
    assert "torchvision" not in sys.modules or real
