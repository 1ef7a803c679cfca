"""Segmentation backends and prompts, on simulated frames with depth noise on.

A detection is checked against the truth mask ``render.body == body`` (the pixels the object
occupies in view); truth is read only here, never by the geometric backend.
"""
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from app.config import Config
from perception.models import BackendUnavailable
from perception.segmentation import SEGMENTERS, GeometricConfig, SegmentationConfig
from perception.segmentation.geometric import check_workspace
from perception.segmentation.prompt import COLOUR_NAMES, colour_names, parse, select
from perception.transforms import pose_to_matrix
from perception.types import Detection
from robot.objects import ObjectModel, builtin_object_set, load_object_set
from robot.world import World

PRIMITIVE_URDF = """<?xml version="1.0"?>
<robot name="{name}"><link name="baseLink">
  <inertial><origin xyz="0 0 {hz}"/><mass value="0.1"/>
    <inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>
  <visual><origin xyz="0 0 {hz}"/><geometry>{geom}</geometry>
    <material name="m"><color rgba="{rgba}"/></material></visual>
  <collision><origin xyz="0 0 {hz}"/><geometry>{geom}</geometry></collision>
</link></robot>
"""


def primitive(folder: Path, name: str, kind: str, size, rgba) -> ObjectModel:
    """A one-link URDF box (x, y, z), sphere (r) or cylinder (r, length), its origin at the bottom."""
    if kind == "box":
        geom, hz = f'<box size="{size[0]} {size[1]} {size[2]}"/>', size[2] / 2
    elif kind == "sphere":
        geom, hz = f'<sphere radius="{size}"/>', size
    else:
        geom, hz = f'<cylinder radius="{size[0]}" length="{size[1]}"/>', size[1] / 2
    d = folder / name
    d.mkdir(parents=True, exist_ok=True)
    (d / "model.urdf").write_text(PRIMITIVE_URDF.format(name=name, hz=hz, geom=geom, rgba=" ".join(map(str, rgba))))
    return ObjectModel(name, d / "model.urdf")


def place(world, model, x, y, yaw=0.0, name=None):
    T = pose_to_matrix([x, y, world.scene.table_height + 0.0005], Rotation.from_euler("z", yaw).as_quat())
    return world.add_object(model, T, name)


def workspace(world, margin=0.05, xmax=None, ymin=None):
    """The calibrated workspace: config's x, y ranges grown by ``margin``, z from the table top."""
    w = world.config.world
    h = world.scene.table_height
    return np.array([[w.workspace_x[0] - margin, (ymin if ymin is not None else w.workspace_y[0] - margin), h],
                     [(xmax if xmax is not None else w.workspace_x[1] + margin), w.workspace_y[1] + margin, h + 0.5]])


def table_point_at_pixel(world, u, v):
    cam = world.camera
    d = cam.T_world_camera[:3, :3] @ np.linalg.inv(cam.K) @ np.array([u + 0.5, v + 0.5, 1.0])
    o = cam.T_world_camera[:3, 3]
    return o + (world.scene.table_height - o[2]) / d[2] * d


def iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


def check_found_once(world, render, detections, min_iou=0.8, min_pixels=150):
    """Every object with at least ``min_pixels`` in view is matched by exactly one detection, with
    IoU >= ``min_iou``; no detection lies mostly on a non-object (table, bin, robot)."""
    ious = {}
    for name, obj in world.objects.items():
        truth = render.body == obj.body
        if truth.sum() < min_pixels:
            continue
        scores = [iou(d.mask, truth) for d in detections]
        matches = [s for s in scores if s >= 0.5]
        assert len(matches) == 1, f"{name}: {len(matches)} detections overlap it (IoUs {np.round(scores, 3)})"
        assert matches[0] >= min_iou, f"{name}: IoU {matches[0]:.3f} < {min_iou}"
        ious[name] = round(float(matches[0]), 3)
    object_ids = {o.body for o in world.objects.values()}
    for d in detections:
        on_objects = np.isin(render.body[d.mask], list(object_ids)).mean()
        assert on_objects > 0.8, f"{d.label}: only {on_objects:.0%} of its mask is on objects"
    return ious


# --------------------------------------------------------------------------- scenes
@pytest.fixture(scope="module")
def hard_scene(tmp_path_factory):
    """A strawberry-sized sphere, a thin flat box, a black box, a can touching a box, and a box
    at the image border (partly out of view); noise on."""
    folder = tmp_path_factory.mktemp("hard")
    world = World(Config())
    place(world, primitive(folder, "berry", "sphere", 0.015, (0.8, 0.1, 0.15, 1)), 0.33, 0.10)
    place(world, primitive(folder, "thin", "box", (0.12, 0.08, 0.015), (0.2, 0.4, 0.8, 1)), 0.50, 0.08, 0.4)
    place(world, primitive(folder, "dark", "box", (0.06, 0.06, 0.08), (0.05, 0.05, 0.05, 1)), 0.33, -0.15)
    place(world, primitive(folder, "can", "cylinder", (0.035, 0.10), (0.9, 0.8, 0.1, 1)), 0.45, -0.05)
    place(world, primitive(folder, "box", "box", (0.08, 0.06, 0.12), (0.2, 0.7, 0.3, 1)), 0.45 + 0.035 + 0.0405, -0.05)
    edge = table_point_at_pixel(world, 636, 300)
    place(world, primitive(folder, "edge", "box", (0.10, 0.10, 0.06), (0.9, 0.5, 0.1, 1)), edge[0], edge[1], 0.3)
    frame, render = world.capture(np.random.default_rng(0), "000")
    # this workspace reaches past the image's right border, where the "edge" box stands
    ws = workspace(world, xmax=edge[0] + 0.08, ymin=edge[1] - 0.08)
    yield world, frame, render, ws
    world.close()


@pytest.fixture(scope="module")
def prompt_scene(tmp_path_factory):
    """Well apart: two red cubes (left and right in the image), a large blue box, a yellow can
    (nearest the camera), a tall green cylinder."""
    folder = tmp_path_factory.mktemp("prompt")
    world = World(Config())
    red = primitive(folder, "red_cube", "box", (0.04, 0.04, 0.04), (0.85, 0.1, 0.1, 1))
    place(world, red, 0.32, 0.12, name="red_left")    # +y appears on the image's left
    place(world, red, 0.52, -0.12, name="red_right")
    place(world, primitive(folder, "blue_box", "box", (0.14, 0.10, 0.08), (0.15, 0.3, 0.85, 1)), 0.50, 0.10)
    place(world, primitive(folder, "yellow_can", "cylinder", (0.03, 0.07), (0.95, 0.85, 0.1, 1)), 0.32, -0.18)
    place(world, primitive(folder, "green_tall", "cylinder", (0.02, 0.20), (0.1, 0.7, 0.2, 1)), 0.42, -0.02)
    frame, render = world.capture(np.random.default_rng(1), "000")
    yield world, frame, render, workspace(world)
    world.close()


def geometric(frame, prompt, ws):
    return SEGMENTERS["geometric"](frame, prompt, SegmentationConfig(), workspace=ws)


# --------------------------------------------------------------------------- geometric
def test_geometric_finds_ycb_objects_once(ycb_dir):
    models = load_object_set(ycb_dir)
    with World(Config()) as world:
        rng = np.random.default_rng(1)
        world.place_objects(models, 4, rng)
        frame, render = world.capture(rng, "000")
        res = geometric(frame, "", workspace(world))
        ious = check_found_once(world, render, res.detections)
        assert len(ious) == 4 and res.n_found == len(res.detections) == 4
        assert res.table_plane is not None and abs(res.table_plane[2]) > 0.99
        assert abs(-res.table_plane[3] / res.table_plane[2] - world.scene.table_height) < 0.003


def test_geometric_finds_builtin_shapes_once(tmp_path):
    models = builtin_object_set(tmp_path)
    with World(Config()) as world:
        rng = np.random.default_rng(4)
        world.place_objects(models, 4, rng)
        frame, render = world.capture(rng, "000")
        res = geometric(frame, "all", workspace(world))
        assert len(check_found_once(world, render, res.detections)) == 4
        for d in res.detections:
            assert d.source == "geometric" and 0 < d.score <= 1
            x0, y0, x1, y1 = d.box
            v, u = np.nonzero(d.mask)
            assert (x0, y0, x1, y1) == (u.min(), v.min(), u.max() + 1, v.max() + 1)
            a = d.attributes
            assert a["colour"] in COLOUR_NAMES and a["height_m"] > 0.01 and a["volume_m3"] > 0
            assert len(a["centroid_world"]) == 3 and a["distance_m"] > 0.3


def test_hard_cases_are_found_once(hard_scene):
    world, frame, render, ws = hard_scene
    res = geometric(frame, "", ws)
    ious = check_found_once(world, render, res.detections)
    assert set(ious) == set(world.objects), ious
    by_colour = {d.attributes["colour"]: d for d in res.detections}
    assert by_colour["black"].attributes["height_m"] == pytest.approx(0.08, abs=0.01)   # dark box
    assert by_colour["blue"].attributes["height_m"] == pytest.approx(0.015, abs=0.005)  # thin box
    assert by_colour["red"].attributes["height_m"] == pytest.approx(0.03, abs=0.006)    # berry


@pytest.mark.parametrize("seed", [0, 1])
def test_one_colour_objects_apart_in_depth_are_two_objects(tmp_path, seed):
    """A red can 2 cm in front of a red box (the chips can and the cracker box of a clutter
    bench): the image joins them (no crease, one colour), their points do not."""
    red = (0.75, 0.1, 0.1, 1)
    with World(Config()) as world:
        place(world, primitive(tmp_path, "box", "box", (0.06, 0.16, 0.21), red), 0.417, -0.208)
        place(world, primitive(tmp_path, "can", "cylinder", (0.0375, 0.25), red), 0.324, -0.203)
        frame, render = world.capture(np.random.default_rng(seed), "000")
        joined = SEGMENTERS["geometric"](frame, "", GeometricConfig(split_cell=0.0), workspace=workspace(world))
        assert len(joined.detections) == 1  # what the split mends
        res = geometric(frame, "", workspace(world))
        assert len(check_found_once(world, render, res.detections, min_iou=0.95)) == 2


def test_image_border_object_is_cut_at_the_border(hard_scene):
    world, frame, render, ws = hard_scene
    truth = render.body == world.objects["edge"].body
    assert truth[:, -1].any()  # it is partly out of view
    det = max(geometric(frame, "", ws).detections, key=lambda d: iou(d.mask, truth))
    assert iou(det.mask, truth) >= 0.8 and det.box[2] == frame.depth.shape[1]


def test_nothing_outside_the_workspace(hard_scene):
    world, frame, render, ws = hard_scene
    # a workspace on the table's far-left corner, where nothing stands
    h = world.scene.table_height
    res = geometric(frame, "", [[0.75, 0.45, h], [0.84, 0.6, h + 0.5]])
    assert res.detections == [] and res.n_found == 0
    assert "nothing" in res.message


def test_bad_workspace_is_named():
    with pytest.raises(ValueError, match="workspace"):
        check_workspace([[0, 0, 0], [1, -1, 1]])
    with pytest.raises(ValueError, match="workspace"):
        check_workspace([0, 0, 0])


# --------------------------------------------------------------------------- prompts on a scene
def picked(res, world, render):
    """Names of the true objects the selected detections cover most."""
    out = []
    for d in res.detections:
        ids, counts = np.unique(render.body[d.mask], return_counts=True)
        body = ids[np.argmax(counts)]
        out.append(next(n for n, o in world.objects.items() if o.body == body))
    return sorted(out)


@pytest.mark.parametrize("prompt,expected", [
    ("", ["blue_box", "green_tall", "red_left", "red_right", "yellow_can"]),
    ("objects", ["blue_box", "green_tall", "red_left", "red_right", "yellow_can"]),
    ("red", ["red_left", "red_right"]),
    ("the red one on the left", ["red_left"]),
    ("rightmost red cube", ["red_right"]),
    ("blue", ["blue_box"]),
    ("largest", ["blue_box"]),
    ("the smallest object", ["red_left"]),  # same volume as red_right, farther away: ties by order
    ("tallest", ["green_tall"]),
    ("nearest", ["yellow_can"]),
    ("farthest", ["blue_box"]),
    ("left", ["red_left"]),
    ("yellow or green", ["green_tall", "yellow_can"]),
])
def test_prompts_select_by_attributes(prompt_scene, prompt, expected):
    world, frame, render, ws = prompt_scene
    res = geometric(frame, prompt, ws)
    assert res.n_found == 5, res.message
    if prompt == "the smallest object":  # both red cubes are equally small: either is right
        assert picked(res, world, render)[0] in ("red_left", "red_right")
        return
    assert picked(res, world, render) == expected, res.message


def test_prompt_matching_nothing_says_so(prompt_scene):
    world, frame, render, ws = prompt_scene
    res = geometric(frame, "purple", ws)
    assert res.detections == []
    assert 'prompt "purple" matched none of 5 objects' in res.message
    for colour in ("red", "blue", "yellow", "green"):
        assert colour in res.message


def test_unknown_words_are_noted(prompt_scene):
    world, frame, render, ws = prompt_scene
    res = geometric(frame, "the blue gizmo", ws)
    assert picked(res, world, render) == ["blue_box"] and "'gizmo'" in res.message
    res = geometric(frame, "banana", ws)
    assert len(res.detections) == 5 and "selecting all" in res.message


# --------------------------------------------------------------------------- oracle
def test_oracle_is_the_truth_and_marked(prompt_scene):
    world, frame, render, ws = prompt_scene
    exclude = set(world.static_ids.values()) | {world.arm.body}
    res = SEGMENTERS["oracle"](frame, "", SegmentationConfig(backend="oracle"), workspace=ws,
                               truth=render.body, exclude_ids=exclude)
    assert len(res.detections) == len(world.objects)
    for d in res.detections:
        body = d.attributes["body"]
        assert body not in exclude and np.array_equal(d.mask, render.body == body)
        assert d.source == "oracle" and d.attributes["oracle"] is True
    assert "debugging" in res.message
    red = SEGMENTERS["oracle"](frame, "red", None, workspace=ws, truth=render.body, exclude_ids=exclude)
    assert picked(red, world, render) == ["red_left", "red_right"]


def test_oracle_without_truth_is_an_error(prompt_scene):
    _, frame, _, ws = prompt_scene
    with pytest.raises(ValueError, match="truth"):
        SEGMENTERS["oracle"](frame, "", None, workspace=ws)


def test_every_registered_backend_runs(prompt_scene):
    world, frame, render, ws = prompt_scene
    exclude = set(world.static_ids.values()) | {world.arm.body}
    for name, segment in SEGMENTERS.items():
        try:
            res = segment(frame, "", SegmentationConfig(backend=name), workspace=ws, truth=render.body,
                          exclude_ids=exclude)
        except BackendUnavailable as e:  # a models-extra backend here without torch or weights
            assert "pip install" in str(e) or "weights" in str(e) or "model" in str(e), name
            continue
        assert len(res.detections) == 5, name
        assert res.timings_ms["total"] > 0 and res.message
        for d in res.detections:
            assert d.mask.shape == frame.depth.shape and d.mask.dtype == bool
            assert isinstance(d.to_dict()["attributes"]["colour"], str)


def test_geometric_accepts_its_own_section(prompt_scene):
    _, frame, _, ws = prompt_scene
    res = SEGMENTERS["geometric"](frame, "", GeometricConfig(seed=3), workspace=ws)
    assert res.n_found == 5
    with pytest.raises(TypeError, match="GeometricConfig"):
        SEGMENTERS["geometric"](frame, "", {"seed": 3}, workspace=ws)


# --------------------------------------------------------------------------- prompt unit tests
def fake(label_colour, **attrs):
    return Detection(label=f"{label_colour} object", score=1.0, box=np.zeros(4, int), mask=np.zeros((2, 2), bool),
                     attributes={"colour": label_colour, "colour_fractions": {label_colour: 1.0}, **attrs})


@pytest.mark.parametrize("rgb,name", [
    ((220, 30, 30), "red"), ((230, 130, 20), "orange"), ((240, 220, 30), "yellow"), ((40, 180, 50), "green"),
    ((30, 160, 160), "cyan"), ((30, 60, 200), "blue"), ((120, 40, 180), "purple"), ((230, 80, 170), "pink"),
    ((120, 75, 40), "brown"), ((235, 235, 230), "white"), ((128, 128, 128), "grey"), ((13, 13, 13), "black"),
    ((40, 20, 15), "black"),
])
def test_colour_names(rgb, name):
    assert COLOUR_NAMES[colour_names(np.array([rgb], np.uint8))[0]] == name


def test_parse_sorts_words():
    q = parse("Pick the RED one on the left, please!")
    assert q.colours == ["red"] and q.pickers == ["left"] and q.ignored == []
    q = parse("grey gray mug")
    assert q.colours == ["grey"] and q.ignored == ["mug"]
    assert parse("").selects_all and parse("all objects").selects_all
    with pytest.raises(TypeError, match="prompt"):
        parse(3)


def test_select_combines_filters_and_pickers():
    dets = [fake("red", u_px=100.0, volume_m3=1e-4, height_m=0.05, distance_m=0.9),
            fake("red", u_px=400.0, volume_m3=5e-4, height_m=0.10, distance_m=0.8),
            fake("blue", u_px=50.0, volume_m3=9e-4, height_m=0.20, distance_m=1.0)]
    assert select(dets, "red left")[0] == [dets[0]]
    assert select(dets, "left")[0] == [dets[2]]
    assert select(dets, "the large red one")[0] == [dets[1]]
    assert select(dets, "biggest")[0] == [dets[2]]
    assert select(dets, "closest")[0] == [dets[1]]
    # two pickers: the best sum of ranks (blue is leftmost and largest)
    assert select(dets, "largest on the left")[0] == [dets[2]]
    chosen, msg = select(dets, "green")
    assert chosen == [] and msg == 'prompt "green" matched none of 3 objects (colours: red, blue)'
    chosen, msg = select([], "red")
    assert chosen == [] and "matched none of 0 objects" in msg


def test_a_frame_without_depth_gives_a_message():
    from perception.frame import Frame, intrinsic_matrix
    frame = Frame(np.zeros((48, 64, 3), np.uint8), np.zeros((48, 64), np.float32),
                  intrinsic_matrix(60, 60, 32, 24), np.eye(4))
    res = SEGMENTERS["geometric"](frame, "", None, workspace=[[-1, -1, 0], [1, 1, 1]])
    assert res.detections == [] and res.table_plane is None and "no table plane" in res.message


def test_config_fields_carry_units_and_bounds():
    from app.config import field_docs
    docs = field_docs(SegmentationConfig)
    assert "geometric.edge_jump" in docs and "backend" in docs
    for key, meta in docs.items():
        assert set(meta) == {"unit", "lo", "hi", "doc"}, key
