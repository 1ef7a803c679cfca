import dataclasses
import json

import cv2
import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from app.config import Config
from perception.generation import GENERATOR_CONFIGS, GENERATORS, CompletionConfig, FreeSpace, Observation
from perception.generation.completion import surface_distance
from perception.metrics import surface_metrics
from perception.transforms import dict_to_matrix, pose_to_matrix
from robot.objects import builtin_object_set, load_object_set
from robot.world import World

X, Y = 0.43, -0.03  # the point the default camera looks at


def observe(world, model, T_world_link, rng, erode_px=1):
    """Place one object, let it settle, capture; the observation (truth mask eroded like a real
    segmentation's, or dilated for a negative ``erode_px``) and the true surface at its recorded
    pose."""
    obj = world.add_object(model, T_world_link)
    world.settle(1.0, 0.005)
    frame, render = world.capture(rng, "000")
    truth, kernel = (render.body == obj.body).astype(np.uint8), np.ones((3, 3), np.uint8)
    mask = (cv2.erode(truth, kernel, iterations=erode_px) if erode_px >= 0
            else cv2.dilate(truth, kernel, iterations=-erode_px))
    obs = Observation.from_frame(frame, mask.astype(bool), world.scene.table_height)
    true = obj.model.true_mesh()
    true.apply_transform(dict_to_matrix(obj.poses["000"]))
    world.remove_object(obj.name)
    return obs, true


def upright(world, yaw, lift=0.002):
    return pose_to_matrix([X, Y, world.scene.table_height + lift], Rotation.from_euler("z", yaw).as_quat())


def lying(world, radius, yaw):
    q = (Rotation.from_euler("z", yaw) * Rotation.from_euler("x", np.pi / 2)).as_quat()
    return pose_to_matrix([X, Y + 0.04, world.scene.table_height + radius + 0.002], q)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    """name -> (Observation, true mesh): a box, an upright can and a lying can (built-in shapes)."""
    models = {m.name: m for m in builtin_object_set(tmp_path_factory.mktemp("shapes"),
                                                   ["cracker_box", "soup_can"])}
    rng = np.random.default_rng(0)
    with World(Config().replace({"objects.n_objects": 1})) as world:
        return {
            "box": observe(world, models["cracker_box"], upright(world, 0.5), rng),
            "upright_can": observe(world, models["soup_can"], upright(world, 0.0), rng),
            "lying_can": observe(world, models["soup_can"], lying(world, 0.033, 0.7), rng),
            "wide_mask_can": observe(world, models["soup_can"], lying(world, 0.033, -0.4), rng, erode_px=-2),
            "table_height": world.scene.table_height,
        }


# the embedded generators (observed frame, no weights); hunyuan3d has its own tests (test_hunyuan3d.py)
@pytest.mark.parametrize("name", sorted(set(GENERATORS) & {"completion", "hull"}))
@pytest.mark.parametrize("scene", ["box", "upright_can", "lying_can"])
def test_every_generator_gives_a_closed_mesh_on_the_table(scenes, name, scene):
    obs, _ = scenes[scene]
    out = GENERATORS[name](obs, GENERATOR_CONFIGS[name]())
    mesh = out.mesh
    assert out.frame == "observed"
    assert mesh.is_watertight and mesh.volume > 0
    assert abs(mesh.bounds[0, 2] - scenes["table_height"]) < 0.004
    d = surface_distance(mesh, obs.points)
    assert np.mean(d < 0.005) > 0.8  # the observed surface is on the mesh's surface


@pytest.mark.parametrize("scene, kinds", [("box", {"box"}), ("upright_can", {"cylinder_upright", "revolution"}),
                                          ("lying_can", {"cylinder_lying"})])
def test_completion_recovers_simple_shapes(scenes, scene, kinds):
    obs, true = scenes[scene]
    out = GENERATORS["completion"](obs, CompletionConfig())
    m = surface_metrics(out.mesh, true)
    assert m["f_5mm"] >= 60.0 and m["chamfer_mm"] <= 5.0, (out.method, m)
    assert out.info["winner"] in kinds
    assert set(out.info["candidates"]) == set(CompletionConfig().candidates)


def test_a_mask_too_wide_is_tolerated(scenes):
    """A mask 2 px too wide lets in table and flying pixels: they are dropped, not modelled."""
    obs, true = scenes["wide_mask_can"]
    out = GENERATORS["completion"](obs, CompletionConfig())
    m = surface_metrics(out.mesh, true)
    assert m["f_5mm"] >= 60.0 and m["chamfer_mm"] <= 5.0, (out.method, m)


def test_completion_is_deterministic(scenes):
    obs, _ = scenes["lying_can"]
    a = GENERATORS["completion"](obs, CompletionConfig())
    b = GENERATORS["completion"](obs, CompletionConfig())
    assert a.method == b.method and np.allclose(a.mesh.vertices, b.mesh.vertices)
    json.dumps(a.info)  # the record can hold it


def test_carving_alone_completes_the_hidden_side(scenes):
    obs, true = scenes["lying_can"]
    out = GENERATORS["completion"](obs, CompletionConfig(candidates=("carve",)))
    assert out.method == "completion/carve" and out.mesh.is_watertight
    assert out.info["symmetry"]["horizontal"]["used"]  # the underside is the top mirrored
    m = surface_metrics(out.mesh, true)
    assert m["f_5mm"] >= 60.0 and m["chamfer_mm"] <= 5.0, m


def test_free_space_rejects_a_candidate_that_is_too_big(scenes):
    obs, true = scenes["box"]
    space = FreeSpace(obs)
    big = true.copy()
    centre = true.bounds.mean(axis=0)
    big.apply_translation(-centre)
    big.apply_scale(1.5)
    big.apply_translation(centre + [0.0, 0.0, (big.extents[2] - true.extents[2]) / 2])  # still on the table
    on_true, _ = trimesh.sample.sample_surface(true, 3000, seed=0)
    on_big, _ = trimesh.sample.sample_surface(big, 3000, seed=0)
    assert space.violation(on_true, margin=0.005).mean() < 0.02
    assert space.violation(on_big, margin=0.005).mean() > 0.2


def test_too_big_a_primitive_loses(scenes):
    obs, _ = scenes["box"]
    out = GENERATORS["completion"](obs, CompletionConfig())
    report = out.info["candidates"]
    assert report["box"]["violation"] < report["sphere"]["violation"]
    assert out.info["winner"] == "box"


@pytest.mark.parametrize("name", sorted(GENERATORS))
def test_too_few_points_is_a_clear_error(scenes, name):
    obs, _ = scenes["box"]
    few = Observation(points=obs.points[:12], T_world_camera=obs.T_world_camera, K=obs.K, mask=obs.mask,
                      depth=obs.depth, table_height=obs.table_height)
    with pytest.raises(ValueError, match="12 observed points"):
        GENERATORS[name](few, GENERATOR_CONFIGS[name]())


def test_support_plane_given_as_coefficients(scenes):
    """The support plane may be given as (a, b, c, d); the mesh rests on it."""
    obs, _ = scenes["upright_can"]
    h = obs.table_height
    given = Observation(points=obs.points, T_world_camera=obs.T_world_camera, K=obs.K, mask=obs.mask,
                         depth=obs.depth, table_plane=np.array([0.0, 0.0, -2.0, 2.0 * h]))  # either sign
    out = GENERATORS["completion"](given, CompletionConfig())
    assert abs(out.mesh.bounds[0, 2] - h) < 0.004


def test_unknown_candidate_is_named():
    with pytest.raises(ValueError, match="cone"):
        CompletionConfig(candidates=("box", "cone"))


def test_dev_set_banana_is_carved(ycb_dir):
    """An object no primitive explains: the lying banana of the YCB development set."""
    banana = next(m for m in load_object_set(ycb_dir) if m.name == "YcbBanana")
    with World(Config().replace({"objects.n_objects": 1})) as world:
        obs, true = observe(world, banana, upright(world, 0.3, lift=0.01), np.random.default_rng(1))
    out = GENERATORS["completion"](obs, CompletionConfig())
    assert out.method == "completion/carve"
    m = surface_metrics(out.mesh, true)
    assert m["f_5mm"] >= 60.0 and m["chamfer_mm"] <= 5.0, m


def test_carving_keeps_the_top_at_the_observed_surface(scenes):
    """A lying can seen obliquely: the rays just outside its far outline rise toward the camera
    above its top; the silhouette's tolerance band there is free in front of the surface, so the
    carving's top is the observed top (it was a lid a centimetre above it)."""
    obs, true = scenes["lying_can"]
    out = GENERATORS["completion"](obs, CompletionConfig(candidates=("carve",)))
    assert abs(out.mesh.bounds[1, 2] - true.bounds[1, 2]) <= 0.003, (out.mesh.bounds[1, 2], true.bounds[1, 2])


def test_what_hides_the_object_does_not_grow_the_carving_beyond_hidden_reach(scenes):
    """Something near the camera seen beyond the box's image (nearer readings outside its mask on
    the far side, as an occluder leaves) makes the space behind it unknown: without a bound the
    carving fills it; with ``hidden_reach`` it keeps within reach of the observed points."""
    from perception.generation.completion import _footprint
    obs, true = scenes["box"]
    m8 = obs.mask.astype(np.uint8)
    rows = np.nonzero(obs.mask)[0]
    far = cv2.dilate(m8, np.ones((3, 3), np.uint8), iterations=15).astype(bool) & ~obs.mask
    far[(rows.min() + rows.max()) // 2:] = False  # the far half of the image around it
    depth = obs.depth.copy()
    depth[far] = 0.3  # nearer than anything on the table: everything behind it is hidden
    hidden = Observation(points=obs.points, T_world_camera=obs.T_world_camera, K=obs.K, mask=obs.mask, depth=depth,
                         table_height=obs.table_height)
    cfg = CompletionConfig(candidates=("carve",))
    over = {r: np.abs(GENERATORS["completion"](hidden, dataclasses.replace(cfg, hidden_reach=r)).mesh.bounds
                      - true.bounds)[:, :2].max() for r in (0.03, 1.0)}
    bound = 0.03 + cfg.footprint_pad + cfg.voxel_size
    assert over[0.03] <= bound < over[1.0], over
    # the bound itself: grid columns within the reach of a column holding a point
    cols = _footprint(np.array([[0.0, 0.0, 0.0]]), np.array([-0.1, -0.1, 0.0]), np.array([51, 51, 5]), 0.004, 0.02)
    assert cols.sum() == (np.hypot(*np.mgrid[-25:26, -25:26]) <= 5).sum() and cols[25, 25]


def test_the_hidden_side_keeps_within_a_cone_below_what_was_seen(scenes):
    """An upright box seen from above: its back face is hidden below its top's far edge, and the
    rays past that edge leave the carving free to lean out behind it (up to ``hidden_reach``).
    Below a seen point it reaches at most ``hidden_pad + hidden_slope * drop``: 3 cm under the top
    the carved back stays within that cone of the true face (it was 2.4 cm out without it)."""
    from perception.generation.completion import _below_cones
    obs, true = scenes["box"]
    cfg = CompletionConfig(candidates=("carve",))
    out = {s: GENERATORS["completion"](obs, dataclasses.replace(cfg, hidden_slope=s)).mesh for s in (0.0, 0.4)}
    def top_band_out(mesh):  # how far the carving lies outside the box within 3 cm under its top
        top = mesh.vertices[:, 2] > true.bounds[1, 2] - 0.03
        return surface_distance(true, mesh.vertices[top]).max()
    bound = cfg.hidden_pad + 0.4 * 0.03 + cfg.voxel_size
    assert top_band_out(out[0.4]) <= bound < top_band_out(out[0.0]), (top_band_out(out[0.4]), top_band_out(out[0.0]))
    # the bound itself: one point at z = 40 mm over a 4 mm grid; a cell 2 layers (8 mm) below it is
    # allowed within 4 mm + 0.5 * 8 mm = 8 mm (2 cells) of its column, above it everything is
    cone = _below_cones(np.array([[0.0, 0.0, 0.04]]), np.array([-0.04, -0.04, 0.0]), np.array([21, 21, 13]),
                        0.004, 0.5, 0.004)
    r = np.hypot(*np.mgrid[-10:11, -10:11])
    assert (cone[:, :, 8] == (r <= 2.0)).all() and (cone[:, :, 10] == (r <= 1.0)).all()
    assert cone[:, :, 11:].all() and (cone[:, :, 0] == (r <= 6.0)).all()
