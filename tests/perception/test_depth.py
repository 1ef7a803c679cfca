"""Depth refinement against the clean render, and monocular alignment on synthetic predictions."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from app.config import Config
from perception.models import BackendUnavailable
from perception.depth import (DEPTH, DepthConfig, FilteredDepthConfig, align_median_ratio,
                              align_scale_shift_inverse)
from perception.frame import Frame, intrinsic_matrix
from perception.transforms import pose_to_matrix
from robot.objects import builtin_object_set
from robot.world import World

FLYING = 0.01  # m: a depth this far from the clean render is a flying pixel (or a bad fill)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """Built-in shapes standing on the table; noise on (flying pixels, dropouts, holes)."""
    models = {m.name: m for m in builtin_object_set(tmp_path_factory.mktemp("shapes"),
                                                    ["cracker_box", "soup_can", "coffee_mug", "mustard_bottle"])}
    world = World(Config())
    h = world.scene.table_height + 0.0005
    for name, (x, y, yaw) in {"cracker_box": (0.50, 0.05, 0.5), "soup_can": (0.35, -0.15, 0.0),
                              "coffee_mug": (0.33, 0.08, 2.0), "mustard_bottle": (0.48, -0.14, 0.0)}.items():
        world.add_object(models[name], pose_to_matrix([x, y, h], Rotation.from_euler("z", yaw).as_quat()))
    frame, render = world.capture(np.random.default_rng(0), "000")
    yield world, frame, render
    world.close()


def errors(depth, clean, mask):
    ok = mask & (depth > 0) & (clean > 0)
    return np.abs(depth[ok] - clean[ok]), ok


def test_filtered_is_closer_to_the_clean_render_than_the_sensor(scene):
    world, frame, render = scene
    for name, obj in world.objects.items():
        mask = render.body == obj.body
        sensor = DEPTH["sensor"](frame, mask, DepthConfig())
        filtered = DEPTH["filtered"](frame, mask, DepthConfig())
        es, ok_s = errors(sensor, render.depth, mask)
        ef, ok_f = errors(filtered, render.depth, mask)
        assert np.median(ef) < 0.7 * np.median(es), name
        assert np.percentile(ef, 90) < 0.7 * np.percentile(es, 90), name
        # flying pixels on the outline go, interior holes are filled: the coverage stays close
        assert ok_f.sum() >= 0.9 * ok_s.sum(), name
        flying = ok_s & (np.abs(sensor - render.depth) > FLYING)
        assert flying.sum() > 10, name  # the noise made some
        still = flying & (np.abs(filtered - render.depth) > FLYING) & (filtered > 0)
        assert still.sum() <= 0.2 * flying.sum(), name
        assert (ef > FLYING).mean() < 0.005, name


def test_outside_the_mask_is_zero(scene):
    world, frame, render = scene
    mask = render.body == world.objects["soup_can"].body
    for name, refine in DEPTH.items():
        try:
            out = refine(frame, mask, None)
        except BackendUnavailable as e:  # a models-extra backend here without torch or weights
            assert "pip install" in str(e) or "weights" in str(e) or "model" in str(e), name
            continue
        assert out.dtype == np.float32 and out.shape == frame.depth.shape
        assert not out[~mask].any(), name
    assert np.array_equal(DEPTH["sensor"](frame, mask, None)[mask], frame.depth[mask])


def test_empty_mask_and_bad_shapes(scene):
    _, frame, _ = scene
    assert not DEPTH["filtered"](frame, np.zeros(frame.depth.shape, bool), None).any()
    with pytest.raises(ValueError, match="mask"):
        DEPTH["filtered"](frame, np.zeros((3, 3), bool), None)
    with pytest.raises(TypeError, match="FilteredDepthConfig"):
        DEPTH["filtered"](frame, np.zeros(frame.depth.shape, bool), {"window_px": 5})


def synthetic_frame(depth):
    H, W = depth.shape
    return Frame(rgb=np.zeros((H, W, 3), np.uint8), depth=depth.astype(np.float32),
                 K=intrinsic_matrix(600, 600, W / 2, H / 2), T_world_camera=np.eye(4))


def test_steps_are_kept_and_holes_filled_by_size():
    rng = np.random.default_rng(0)
    H, W = 80, 100
    v, u = np.mgrid[0:H, 0:W]
    clean = np.where(u < 50, 0.80 + 0.0004 * v, 0.85 + 0.0004 * v).astype(np.float32)  # a 5 cm step
    noisy = clean + rng.normal(0, 0.0015, clean.shape).astype(np.float32)
    noisy[20:23, 20:23] = 0.0                # a small hole: filled
    noisy[40:60, 10:30] = 0.0                # a big one (400 px): stays empty
    noisy[10, 49], noisy[30, 50] = 0.825, 0.823  # flying pixels on the step
    mask = np.ones((H, W), bool)
    out = DEPTH["filtered"](synthetic_frame(noisy), mask, FilteredDepthConfig())
    assert (out[20:23, 20:23] > 0).all()
    assert abs(out[21, 21] - clean[21, 21]) < 0.002
    assert not out[45:55, 15:25].any()
    assert out[10, 49] == 0 or abs(out[10, 49] - clean[10, 49]) < 0.003
    assert out[30, 50] == 0 or abs(out[30, 50] - clean[30, 50]) < 0.003
    ok = out > 0
    err = np.abs(out - clean)[ok]
    assert np.median(err) < 0.6 * np.median(np.abs(noisy - clean)[noisy > 0])
    # no mixing across the step: the columns beside it keep their own side's depth
    for col in (48, 49, 50, 51):
        good = ok[:, col]
        assert np.abs(out[good, col] - clean[good, col]).max() < 0.006, col


# --------------------------------------------------------------------------- alignment
def test_median_ratio_recovers_the_scale():
    rng = np.random.default_rng(1)
    truth = rng.uniform(0.6, 1.2, (60, 80))
    sensor = truth + rng.normal(0, 0.001, truth.shape)
    sensor[rng.random(truth.shape) < 0.1] = 0.0          # missing readings
    pred = truth / 1.7
    pred[rng.random(truth.shape) < 0.05] *= 3.0          # prediction outliers
    mask = np.zeros(truth.shape, bool)
    mask[10:50, 10:70] = True
    aligned, scale = align_median_ratio(pred, sensor, mask)
    assert scale == pytest.approx(1.7, rel=2e-3)
    assert np.median(np.abs(aligned - truth)[mask]) < 0.002 and aligned.dtype == np.float32


def test_scale_shift_in_inverse_depth_recovers_both():
    rng = np.random.default_rng(2)
    truth = rng.uniform(0.6, 1.2, (60, 80))
    s, t = 2.5, -0.3                                     # 1 / z = s * pred + t
    pred = (1.0 / truth - t) / s
    sensor = truth + rng.normal(0, 0.001, truth.shape)
    sensor[rng.random(truth.shape) < 0.1] = 0.0
    flying = rng.random(truth.shape) < 0.05
    sensor[flying] = truth[flying] + 0.2                 # outliers in the sensor
    mask = np.ones(truth.shape, bool)
    aligned, scale, shift = align_scale_shift_inverse(pred, sensor, mask)
    assert scale == pytest.approx(s, rel=0.01) and shift == pytest.approx(t, abs=0.01)
    assert np.median(np.abs(aligned - truth)) < 0.001


def test_alignment_needs_enough_valid_pixels():
    pred = np.ones((10, 10))
    sensor = np.zeros((10, 10))
    sensor[0, :5] = 1.0
    mask = np.ones((10, 10), bool)
    with pytest.raises(ValueError, match="only 5 mask pixels"):
        align_median_ratio(pred, sensor, mask)
    with pytest.raises(ValueError, match="only 5 mask pixels"):
        align_scale_shift_inverse(pred, sensor, mask)
    with pytest.raises(ValueError, match="constant"):
        align_scale_shift_inverse(pred, np.ones((10, 10)), mask)
    with pytest.raises(ValueError, match="shape"):
        align_median_ratio(pred, np.ones((5, 5)), mask)


def test_config_fields_carry_units_and_bounds():
    from app.config import field_docs
    docs = field_docs(DepthConfig)
    assert "filtered.flying_threshold" in docs and "alignment.min_pixels" in docs
    for key, meta in docs.items():
        assert set(meta) == {"unit", "lo", "hi", "doc"}, key
