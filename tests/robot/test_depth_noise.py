import dataclasses

import numpy as np

from robot.depth_noise import DepthNoise


def plane(z0=0.8, shape=(120, 160)):
    d = np.full(shape, z0, dtype=np.float32)
    return d


def step_edge():
    d = plane(0.8)
    d[:, 80:] = 1.2  # a 40 cm jump down the middle
    return d


def model(config, **kw):
    return DepthNoise(dataclasses.replace(config.camera.noise, **kw), np.eye(3))


def test_disabled_is_identity(config, rng):
    d = step_edge()
    out = model(config, enabled=False).apply(d, rng)
    assert out.dtype == np.float32 and np.array_equal(out, d)


def test_seeded_and_deterministic(config):
    d = step_edge()
    a = model(config).apply(d, np.random.default_rng(3))
    b = model(config).apply(d, np.random.default_rng(3))
    c = model(config).apply(d, np.random.default_rng(4))
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_axial_noise_grows_with_distance_squared(config):
    m = model(config, edge_dropout=0, flying_pixels=0, hole_rate=0, quantization=0)
    stds = {}
    for z in (0.6, 1.2, 2.0):
        out = m.apply(plane(z, (200, 200)), np.random.default_rng(0))
        stds[z] = out.std()
        c = config.camera.noise
        expected = c.axial_base + c.axial_quadratic * (z - c.axial_offset) ** 2
        assert abs(stds[z] - expected) < 0.1 * expected
    assert stds[0.6] < stds[1.2] < stds[2.0]


def test_edges_drop_or_fly_and_flat_regions_keep_readings(config, rng):
    m = model(config, edge_dropout=0.5, flying_pixels=0.5, hole_rate=0, axial_base=0, axial_quadratic=0,
              quantization=0)
    out = m.apply(step_edge(), rng)
    edge_cols = out[:, 79:81]
    assert (edge_cols == 0).mean() > 0.3  # dropouts at the edge
    between = (edge_cols > 0.81) & (edge_cols < 1.19)
    assert between.mean() > 0.2  # flying pixels between both sides
    assert np.all(out[:, :70] == np.float32(0.8)) and np.all(out[:, 90:] == np.float32(1.2))


def test_holes_and_range(config, rng):
    m = model(config, hole_rate=0.002, hole_radius=3, edge_dropout=0, flying_pixels=0)
    out = m.apply(plane(0.8, (300, 300)), rng)
    missing = (out == 0).mean()
    assert 0.01 < missing < 0.2
    far = model(config, max_range=1.0).apply(plane(1.5), rng)
    assert np.all(far == 0)


def test_quantisation_steps_grow_with_depth(config, rng):
    q = 0.002
    m = model(config, quantization=q, axial_base=0.0005, axial_quadratic=0, edge_dropout=0, flying_pixels=0,
              hole_rate=0)
    for z in (0.5, 1.5):
        out = m.apply(plane(z, (100, 100)), rng).astype(float)
        levels = np.unique(out[out > 0])
        # readings sit on the disparity grid 1/z = k q
        assert np.allclose(np.round(1 / levels / q) * q, 1 / levels, atol=1e-6)
