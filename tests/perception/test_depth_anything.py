"""The depth_anything_v2 depth backend: alignment and resizing without torch; the whole code path
on tiny Depth Anything models built here (marked ``models``: run with ``-m models``).

The tiny models (a 2-layer, 8-wide DINOv2 backbone and DPT head), randomly initialised, are saved
with ``save_pretrained`` (with a preprocessor_config.json as a checkpoint has it) and loaded back
by the backend from the folder. Their predictions are meaningless: the tests assert the protocol
(types, shapes, zero outside the mask), metres in a plausible range after alignment to a
synthetic sensor depth, and that a known injected prediction is aligned back to the true depth.
"""
import numpy as np
import pytest

from perception.depth import DEPTH, AlignmentConfig, DepthConfig
from perception.depth_anything import (DEFAULT_PREPROCESSING, DepthAnythingConfig, DepthMap, align, input_size)
from perception.frame import Frame, intrinsic_matrix

H, W = 48, 64


def sensor_scene(seed: int = 0) -> tuple[Frame, np.ndarray, np.ndarray]:
    """A slanted plane 0.8-1.2 m away with a box 10 cm nearer; the sensor depth with noise and
    holes; the object mask (the box); and the true depth."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[:H, :W]
    true = (0.8 + 0.4 * u / W + 0.05 * v / H).astype(np.float32)
    mask = np.zeros((H, W), bool)
    mask[10:38, 16:48] = True
    true[mask] -= 0.1
    sensor = true + rng.normal(0, 0.002, true.shape).astype(np.float32)
    sensor[rng.random(true.shape) < 0.05] = 0.0
    rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    return Frame(rgb, sensor, intrinsic_matrix(60, 60, W / 2, H / 2), np.eye(4)), mask, true


def test_config_section_and_bad_sections():
    cfg = DepthConfig(backend="depth_anything_v2")
    assert DEPTH[cfg.backend].__module__ == "perception.depth_anything"
    assert cfg.depth_anything_v2.model == "depth-anything/Depth-Anything-V2-Metric-Indoor-Small-hf"
    assert cfg.depth_anything_v2.kind == "auto" and cfg.depth_anything_v2.allow_download is False
    frame, mask, _ = sensor_scene()
    with pytest.raises(TypeError, match="DepthAnythingConfig"):
        DEPTH["depth_anything_v2"](frame, mask, {"model": "x"})
    with pytest.raises(ValueError, match="mask"):
        DEPTH["depth_anything_v2"](frame, np.ones((3, 3), bool), None)


def test_input_size_follows_the_dpt_rule():
    # 640 x 480: the height's scale (518 / 480) is nearer 1 than the width's, 518 x 691 -> multiple of 14
    assert input_size(480, 640, DEFAULT_PREPROCESSING) == (518, 686)
    assert input_size(1080, 1920, DEFAULT_PREPROCESSING) == (518, 924)
    square = dict(DEFAULT_PREPROCESSING, keep_aspect_ratio=False)
    assert input_size(480, 640, square) == (518, 518)


def test_alignment_recovers_a_known_scale_and_shift():
    frame, mask, true = sensor_scene()
    metric, fit = align(true / 2.5, frame.depth, mask, "metric", AlignmentConfig())
    assert fit["scale"] == pytest.approx(2.5, rel=2e-3)
    assert np.abs(metric[mask] - true[mask]).max() < 0.005
    s, t = 3.0, -0.4  # a disparity-like prediction: 1 / z = s * pred + t
    pred = (1.0 / true - t) / s
    pred[~mask] = 7.0  # outside the mask nothing counts
    rel, fit = align(pred, frame.depth, mask, "relative", AlignmentConfig())
    assert fit["scale"] == pytest.approx(s, rel=0.02) and fit["shift"] == pytest.approx(t, abs=0.02)
    assert np.abs(rel[mask] - true[mask]).max() < 0.005
    with pytest.raises(ValueError, match="need at least"):
        align(pred, np.zeros_like(frame.depth), mask, "metric", AlignmentConfig())


def test_depth_map_is_the_protocol_array_with_info():
    d = DepthMap(np.ones((2, 3)), {"kind": "metric"})
    assert d.dtype == np.float32 and d.shape == (2, 3) and d.info["kind"] == "metric"
    assert d[:1].info["kind"] == "metric" and type(np.asarray(d)) is np.ndarray


# --------------------------------------------------------------------------- tiny models
def save_tiny(folder, kind: str) -> None:
    transformers = pytest.importorskip("transformers")
    torch = pytest.importorskip("torch")
    torch.manual_seed(0)
    backbone = transformers.Dinov2Config(image_size=28, patch_size=14, hidden_size=8, num_hidden_layers=2,
                                         num_attention_heads=2, intermediate_size=16,
                                         out_features=["stage1", "stage2"], reshape_hidden_states=False)
    config = transformers.DepthAnythingConfig(backbone_config=backbone, reassemble_hidden_size=8, patch_size=14,
                                              neck_hidden_sizes=[8, 8], reassemble_factors=[2, 1],
                                              fusion_hidden_size=8, head_hidden_size=8,
                                              depth_estimation_type=kind, max_depth=20)
    transformers.DepthAnythingForDepthEstimation(config).eval().save_pretrained(folder)
    # the image processor's settings as a checkpoint has them, at a small input size
    (folder / "preprocessor_config.json").write_text(
        '{"image_processor_type": "DPTImageProcessor", "size": {"height": 42, "width": 42}, "keep_aspect_ratio": true, '
        '"ensure_multiple_of": 14, "image_mean": [0.485, 0.456, 0.406], "image_std": [0.229, 0.224, 0.225], '
        '"rescale_factor": 0.00392156862745098}')


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("depth_weights")
    for kind in ("metric", "relative"):
        save_tiny(root / f"da-{kind}", kind)
    return root


def section(folder, **kw) -> DepthConfig:
    return DepthConfig(backend="depth_anything_v2",
                       depth_anything_v2=DepthAnythingConfig(model=str(folder), device="cpu", **kw))


@pytest.mark.models
@pytest.mark.parametrize("kind", ["metric", "relative"])
def test_whole_backend_gives_metres_inside_the_mask(tiny, kind):
    frame, mask, true = sensor_scene()
    out = DEPTH["depth_anything_v2"](frame, mask, section(tiny / f"da-{kind}"))
    assert isinstance(out, np.ndarray) and out.dtype == np.float32 and out.shape == (H, W)
    assert not out[~mask].any() and np.all(np.isfinite(out))
    assert out.info["kind"] == kind  # from the checkpoint's depth_estimation_type
    assert out.info["input_px"] == [42, 56]
    assert set(out.info["timings_ms"]) == {"load", "predict", "align", "total"}
    assert out.info["gpu_peak_mb"] == {"predict": 0.0}
    good = out[mask] > 0
    assert good.mean() > 0.9
    # a random network: its depth is no good, but alignment brings it to the sensor's metres
    assert np.all((out[mask][good] > 0.3) & (out[mask][good] < 3.0))
    assert np.median(out[mask][good]) == pytest.approx(np.median(frame.depth[mask & (frame.depth > 0)]), rel=0.1)


@pytest.mark.models
def test_a_known_prediction_is_aligned_back(tiny, monkeypatch):
    import perception.depth_anything as da
    frame, mask, true = sensor_scene()
    real_predict = da.predict

    def known(model, pre, rgb, device, dtype):
        _, size = real_predict(model, pre, rgb, device, dtype)  # the network still runs
        return (true / 4.0).astype(np.float32), size
    monkeypatch.setattr(da, "predict", known)
    out = DEPTH["depth_anything_v2"](frame, mask, section(tiny / "da-metric"))
    assert out.info["scale"] == pytest.approx(4.0, rel=2e-3)
    assert np.abs(out[mask] - true[mask]).max() < 0.005
    # a relative checkpoint read as metric when the config says so, and the reverse
    forced = DEPTH["depth_anything_v2"](frame, mask, section(tiny / "da-relative", kind="metric"))
    assert forced.info["kind"] == "metric" and np.abs(forced[mask] - true[mask]).max() < 0.005

    def disparity(model, pre, rgb, device, dtype):
        _, size = real_predict(model, pre, rgb, device, dtype)
        return ((1.0 / true + 0.3) / 2.0).astype(np.float32), size
    monkeypatch.setattr(da, "predict", disparity)
    rel = DEPTH["depth_anything_v2"](frame, mask, section(tiny / "da-relative"))
    assert rel.info["kind"] == "relative"
    assert rel.info["scale"] == pytest.approx(2.0, rel=0.02) and rel.info["shift"] == pytest.approx(-0.3, abs=0.02)
    assert np.abs(rel[mask] - true[mask]).max() < 0.005
