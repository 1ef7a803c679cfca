"""Tests of grasping.samplers (antipodal, centroid) and the grasping.grasp value type, on simple
shapes standing on a table at z = 0.75 and on the YCB development set."""
from __future__ import annotations

import json
import math

import numpy as np
import open3d as o3d
import pytest
import trimesh

from grasping.grasp import GRIPPERS, Grasp, GripperParams
from grasping.samplers import (SAMPLER_CONFIGS, SAMPLERS, AntipodalConfig, CentroidConfig,
                               sample_antipodal, sample_centroid)
from robot.arm import top_down
from robot.shapes import BUILTIN_SHAPES, visual_mesh

TABLE = 0.75
XY = np.array([0.4, 0.05])
GRIPPER = GRIPPERS["xarm6"]
MU = AntipodalConfig().friction_coefficient


def _on_table(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Translate ``mesh`` so its bottom rests on the table at XY."""
    lo, hi = mesh.bounds
    mesh.apply_translation([XY[0] - (lo[0] + hi[0]) / 2, XY[1] - (lo[1] + hi[1]) / 2, TABLE - lo[2]])
    return mesh


def _shape(name: str) -> trimesh.Trimesh:
    if name == "box":
        return _on_table(trimesh.creation.box(extents=[0.06, 0.16, 0.21]))
    if name == "cylinder":
        return _on_table(trimesh.creation.cylinder(radius=0.033, height=0.10, sections=64))
    if name == "sphere":
        return _on_table(trimesh.creation.icosphere(subdivisions=3, radius=0.033))
    if name == "lying_cylinder":
        m = trimesh.creation.cylinder(radius=0.033, height=0.10, sections=64)
        m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
        return _on_table(m)
    if name == "mug":
        return _on_table(visual_mesh(BUILTIN_SHAPES["coffee_mug"]))
    raise KeyError(name)


SHAPES = ["box", "cylinder", "sphere", "lying_cylinder", "mug"]


def _scene(mesh):
    s = o3d.t.geometry.RaycastingScene()
    s.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    return s


def _surface(mesh, points):
    """(N,) distance of points to the mesh surface (m) and (N, 3) normals of the closest faces."""
    s = _scene(mesh)
    q = o3d.core.Tensor(np.asarray(points, np.float32))
    faces = s.compute_closest_points(q)["primitive_ids"].numpy().astype(int)
    return s.compute_distance(q).numpy(), mesh.face_normals[faces]


def _lowest_finger(grasp: Grasp, g: GripperParams) -> float:
    corners = np.array([[sx * g.finger_width / 2, sy * g.max_width / 2, z] for sx in (-1, 1)
                        for sy in (-1, 1) for z in (-g.palm_clearance, g.finger_depth / 2)])
    return float((grasp.T_world_tcp[2, 3] + corners @ grasp.T_world_tcp[2, :3]).min())


def _check_common(mesh, grasps, g=GRIPPER, min_height=0.005):
    """Properties every sampler's grasps have."""
    scores = [gr.score for gr in grasps]
    assert scores == sorted(scores, reverse=True)
    contacts = np.concatenate([gr.contacts for gr in grasps])
    dist, _ = _surface(mesh, contacts)
    assert dist.max() <= 1e-3
    for gr in grasps:
        R = gr.T_world_tcp[:3, :3]
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.isclose(np.linalg.det(R), 1.0)
        z, y = gr.approach, gr.closing_axis
        assert np.isclose(np.linalg.norm(z), 1.0) and abs(z @ y) < 1e-9
        assert g.min_width <= gr.width <= g.max_width
        assert np.isclose(np.linalg.norm(gr.contacts[1] - gr.contacts[0]), gr.width, atol=1e-9)
        # contacts[1] - contacts[0] is along +y, and both lie between the open fingers
        assert (gr.contacts[1] - gr.contacts[0]) @ y > 0
        assert np.all(np.abs((gr.contacts - gr.position) @ y) <= g.max_width / 2 + 1e-9)
        assert _lowest_finger(gr, g) >= TABLE + min_height - 1e-9


# --------------------------------------------------------------------------- antipodal
@pytest.mark.parametrize("name", SHAPES)
def test_antipodal_candidates_are_antipodal_and_feasible(name):
    mesh = _shape(name)
    grasps = sample_antipodal(mesh, AntipodalConfig(), GRIPPER, rng=np.random.default_rng(1),
                              table_height=TABLE, n=64)
    assert 10 <= len(grasps) <= 64
    _check_common(mesh, grasps)
    cos_cone = math.cos(math.atan(MU)) - 1e-6
    for gr in grasps:
        # TCP between the contacts, or backed off along -z by at most half a pad
        shift = (gr.contacts.mean(axis=0) - gr.position) @ gr.approach
        assert np.allclose(gr.position + shift * gr.approach, gr.contacts.mean(axis=0), atol=1e-9)
        assert -1e-9 <= shift <= GRIPPER.finger_depth / 2 and np.isclose(shift, gr.info["pad_shift"])
        _, normals = _surface(mesh, gr.contacts)
        y = gr.closing_axis
        assert normals[0] @ -y >= cos_cone and normals[1] @ y >= cos_cone
        assert gr.approach[2] <= math.cos(AntipodalConfig().max_tilt) + 1e-9  # never from below
        assert gr.sampler == "antipodal" and 0.0 <= gr.score <= 1.0


def test_antipodal_box_uses_the_narrow_side_and_prefers_top_down():
    mesh = _shape("box")
    grasps = sample_antipodal(mesh, AntipodalConfig(), GRIPPER, rng=np.random.default_rng(0), table_height=TABLE)
    widths = np.array([gr.width for gr in grasps])
    # 0.16 and 0.21 exceed the opening: only the 0.06 pair of faces (up to the friction cone's slant)
    assert np.all(widths >= 0.06 - 1e-6) and np.all(widths <= 0.06 / math.cos(math.atan(MU)) + 1e-6)
    assert np.all(np.abs(grasps[0].closing_axis[0]) > 0.85)
    assert grasps[0].approach[2] < -0.9
    # the palm stays above the box's top (0.96) for the top-down ones
    best = grasps[0]
    palm = best.position - GRIPPER.palm_clearance * best.approach
    assert palm[2] > mesh.bounds[1, 2]


@pytest.mark.parametrize("name", ["box", "cylinder", "lying_cylinder"])
def test_antipodal_open_gripper_stays_out_of_the_object(name):
    """The open fingers and the palm at the grasp pose (and the fingertips and palm along the
    approach) lie outside the (watertight) object, up to the pad tolerance."""
    mesh = _shape(name)
    cfg = AntipodalConfig()
    grasps = sample_antipodal(mesh, cfg, GRIPPER, rng=np.random.default_rng(2), table_height=TABLE)
    g = GRIPPER
    xs, half = np.linspace(-g.finger_width / 2, g.finger_width / 2, 3), g.max_width / 2
    fingers = [(x, s * (half + 0.002), z) for x in xs for s in (-1, 1)
               for z in np.linspace(-g.palm_clearance, g.finger_depth / 2, 6)]
    palm = [(x, y, -g.palm_clearance - 0.001) for x in xs for y in np.linspace(-half, half, 9)]
    probes = np.array(fingers + palm)
    probes = np.concatenate([probes - [0, 0, s] for s in np.linspace(0, cfg.standoff, 5)])  # along the approach
    pts = np.concatenate([probes @ gr.T_world_tcp[:3, :3].T + gr.T_world_tcp[:3, 3] for gr in grasps])
    inside = _scene(mesh).compute_occupancy(o3d.core.Tensor(pts.astype(np.float32))).numpy() > 0
    depth, _ = _surface(mesh, pts[inside])
    assert len(grasps) >= 10 and (depth.max(initial=0.0) <= cfg.pad_tolerance)


def test_antipodal_respects_the_table_clearance():
    mesh = _shape("sphere")
    cfg = AntipodalConfig(min_height_above_table=0.02)
    grasps = sample_antipodal(mesh, cfg, GRIPPER, rng=np.random.default_rng(0), table_height=TABLE)
    assert grasps
    assert min(_lowest_finger(gr, GRIPPER) for gr in grasps) >= TABLE + 0.02 - 1e-9


def test_antipodal_near_duplicates_are_suppressed():
    mesh = _shape("cylinder")
    grasps = sample_antipodal(mesh, AntipodalConfig(nms_distance=0.01, nms_angle=0.3), GRIPPER,
                              rng=np.random.default_rng(0), table_height=TABLE)
    for i, a in enumerate(grasps):
        for b in grasps[:i]:
            assert not (np.linalg.norm(a.position - b.position) < 0.01 and a.approach @ b.approach >= math.cos(0.3)
                        and abs(a.closing_axis @ b.closing_axis) >= math.cos(0.3))


# --------------------------------------------------------------------------- centroid
@pytest.mark.parametrize("name", ["sphere", "cylinder", "lying_cylinder", "mug"])
def test_centroid_samples_are_near_the_centroid(name):
    mesh = _shape(name)
    cfg = CentroidConfig(clear_top=False)
    grasps = sample_centroid(mesh, cfg, GRIPPER, rng=np.random.default_rng(0), table_height=TABLE)
    assert len(grasps) >= 10
    _check_common(mesh, grasps)
    for gr in grasps:
        offset = gr.position - mesh.centroid
        assert np.linalg.norm(offset[:2]) <= 5 * cfg.translation_sigma * math.sqrt(2)
        assert offset[2] <= 5 * cfg.translation_sigma                      # raised only for the table
        assert gr.approach[2] < -math.cos(5 * cfg.rotation_sigma)          # near top-down
        assert gr.sampler == "centroid"


def test_centroid_without_perturbation_is_robot_top_down_at_the_centroid():
    mesh = _shape("cylinder")
    cfg = CentroidConfig(translation_sigma=0.0, rotation_sigma=0.0, clear_top=False)
    grasps = sample_centroid(mesh, cfg, GRIPPER, rng=np.random.default_rng(3), table_height=TABLE, n=8)
    assert len(grasps) == 8
    for gr in grasps:
        yaw = math.atan2(gr.T_world_tcp[1, 0], gr.T_world_tcp[0, 0])
        assert abs(yaw) <= math.pi / 2 + 1e-9
        assert np.allclose(gr.T_world_tcp, top_down(mesh.centroid, yaw), atol=1e-9)
        assert np.isclose(gr.width, 0.066, atol=1e-3)                         # the diameter


def test_centroid_clear_top_raises_the_palm_above_the_object():
    mesh = _shape("box")
    grasps = sample_centroid(mesh, CentroidConfig(), GRIPPER, rng=np.random.default_rng(0), table_height=TABLE)
    assert grasps
    for gr in grasps:
        assert (gr.position - GRIPPER.palm_clearance * gr.approach)[2] >= mesh.bounds[1, 2]
        assert gr.width < 0.084


def test_centroid_keeps_the_first_collision_free_grasp():
    mesh = _shape("sphere")
    kwargs = dict(rng=np.random.default_rng(0), table_height=TABLE)
    everything = sample_centroid(mesh, CentroidConfig(), GRIPPER, **kwargs)
    kwargs["rng"] = np.random.default_rng(0)
    seen = []

    def free(grasp):  # "collides" when the TCP is on the +x side of the centroid
        seen.append(grasp)
        return grasp.position[0] < mesh.centroid[0]

    kept = sample_centroid(mesh, CentroidConfig(), GRIPPER, is_collision_free=free, **kwargs)
    expected = [gr for gr in everything if gr.position[0] < mesh.centroid[0]]
    assert kept and all(gr.position[0] < mesh.centroid[0] for gr in kept)
    m = min(len(kept), len(expected))
    assert m > 0 and [gr.to_dict() for gr in kept[:m]] == [gr.to_dict() for gr in expected[:m]]
    assert seen[0].to_dict() == everything[0].to_dict()                        # checked in score order
    assert sample_centroid(mesh, CentroidConfig(), GRIPPER, is_collision_free=lambda g: False,
                           rng=np.random.default_rng(0), table_height=TABLE) == []


# --------------------------------------------------------------------------- both
@pytest.mark.parametrize("name", sorted(SAMPLERS))
def test_every_sampler_is_deterministic_given_a_seed(name):
    mesh, cfg = _shape("mug"), SAMPLER_CONFIGS[name]()
    run = lambda seed: [g.to_dict() for g in SAMPLERS[name](mesh, cfg, GRIPPER, rng=np.random.default_rng(seed),
                                                             table_height=TABLE, n=32)]
    first = run(7)
    assert first and first == run(7)
    assert first != run(8)


@pytest.mark.parametrize("name", sorted(SAMPLERS))
def test_every_sampler_returns_empty_for_an_ungraspable_object(name):
    cube = _on_table(trimesh.creation.box(extents=[0.3, 0.3, 0.3]))
    out = SAMPLERS[name](cube, SAMPLER_CONFIGS[name](), GRIPPER, rng=np.random.default_rng(0), table_height=TABLE)
    assert out == []


@pytest.mark.parametrize("name", sorted(SAMPLERS))
def test_every_sampler_rejects_a_missing_or_empty_mesh(name):
    f, cfg = SAMPLERS[name], SAMPLER_CONFIGS[name]()
    for bad in (None, trimesh.Trimesh()):
        with pytest.raises(ValueError, match="mesh"):
            f(bad, cfg, GRIPPER, rng=np.random.default_rng(0), table_height=TABLE)
    with pytest.raises(ValueError, match="n must be"):
        f(_shape("sphere"), cfg, GRIPPER, rng=np.random.default_rng(0), table_height=TABLE, n=0)


@pytest.mark.parametrize("name", sorted(SAMPLERS))
def test_every_sampler_honours_n_and_the_collision_check(name):
    mesh, cfg = _shape("lying_cylinder"), SAMPLER_CONFIGS[name]()
    out = SAMPLERS[name](mesh, cfg, GRIPPER, rng=np.random.default_rng(0), table_height=TABLE, n=5)
    assert len(out) == 5
    high = lambda g: g.position[2] > TABLE + 0.035
    out = SAMPLERS[name](mesh, cfg, GRIPPER, rng=np.random.default_rng(0), table_height=TABLE, is_collision_free=high)
    assert out and all(high(g) for g in out)


def test_config_and_gripper_validation():
    with pytest.raises(ValueError, match="friction_coefficient"):
        AntipodalConfig(friction_coefficient=-1.0)
    with pytest.raises(ValueError, match="weights"):
        AntipodalConfig(w_align=0, w_centre=0, w_clearance=0, w_top=0)
    with pytest.raises(ValueError, match="translation_sigma"):
        CentroidConfig(translation_sigma=-0.1)
    with pytest.raises(ValueError, match="min_width"):
        GripperParams(min_width=0.1, max_width=0.08)
    with pytest.raises(ValueError, match="palm_clearance"):
        GripperParams(finger_depth=0.04, palm_clearance=0.01)


# --------------------------------------------------------------------------- Grasp
def test_grasp_poses_and_record_round_trip():
    T = top_down([0.4, 0.1, 0.8], yaw=0.3)
    gr = Grasp(T, 0.05, 0.9, [[0.4, 0.075, 0.8], [0.4, 0.125, 0.8]], approach_offset=0.12,
               sampler="antipodal", info={"align": np.float64(0.5), "angles": np.array([0.1, 0.2])})
    assert np.allclose(gr.approach, [0, 0, -1])
    assert np.allclose(gr.pregrasp()[:3, 3], [0.4, 0.1, 0.92])                 # backed off up along -z
    assert np.allclose(gr.pregrasp(0.05)[:3, 3], [0.4, 0.1, 0.85])
    assert np.allclose(gr.lift(0.1)[:3, 3], [0.4, 0.1, 0.9]) and np.allclose(gr.lift(0.1)[:3, :3], T[:3, :3])
    d = json.loads(json.dumps(gr.to_dict()))
    assert set(d["pose"]) == {"position", "orientation_xyzw"}
    back = Grasp.from_dict({**d, "valid": True, "checks": {}, "reason": ""})
    assert np.allclose(back.T_world_tcp, T, atol=1e-12) and back.to_dict() == d
    with pytest.raises(ValueError, match="width"):
        Grasp.from_dict({"pose": d["pose"], "score": 1.0, "contacts": d["contacts"]})


def test_grasp_rejects_improper_rotations():
    T = np.diag([1.0, 1.0, -1.0, 1.0])  # a reflection
    with pytest.raises(ValueError, match="proper"):
        Grasp(T, 0.05, 1.0, np.zeros((2, 3)))
    with pytest.raises(ValueError, match="contacts"):
        Grasp(np.eye(4), 0.05, 1.0, np.zeros((3, 3)))


# --------------------------------------------------------------------------- YCB
@pytest.mark.parametrize("obj", ["YcbMasterChefCan", "YcbCrackerBox", "YcbTennisBall"])
def test_antipodal_on_ycb_true_meshes(ycb_dir, obj):
    from robot.objects import load_object_set
    model = next(m for m in load_object_set(ycb_dir) if m.name == obj)
    mesh = _on_table(model.true_mesh())
    grasps = sample_antipodal(mesh, AntipodalConfig(), GRIPPER, rng=np.random.default_rng(0), table_height=TABLE)
    assert len(grasps) >= 10
    _check_common(mesh, grasps)


def test_antipodal_keeps_the_closed_fingertips_off_the_table():
    """A low bar (a hammer handle, 3 cm wide, 2.6 cm high): the xArm's fingertips swing ~13 mm
    forward as it closes on 3 cm, so top-down grasps back the TCP off; closed to the grasp width
    (FCL, the measured gripper) no finger touches the table, and the contacts stay on the pads."""
    from grasping.gripper import GripperModel
    from robot.collision import CollisionScene
    hand = GripperModel.for_robot("xarm6")
    g = hand.params()
    bar = _on_table(trimesh.creation.box(extents=[0.03, 0.20, 0.026]))
    grasps = sample_antipodal(bar, AntipodalConfig(), g, rng=np.random.default_rng(0), table_height=TABLE)
    top_down = [gr for gr in grasps if gr.approach[2] < -0.95 and abs(gr.closing_axis[0]) > 0.9]
    assert len(top_down) >= 5
    table = CollisionScene(0.0)
    T = np.eye(4)
    T[:3, 3] = [XY[0], XY[1], TABLE - 0.05]
    table.add_box("table", T, [0.5, 0.5, 0.05])
    for gr in grasps:
        drive = hand.drive_for_opening(gr.width)
        assert not hand.in_collision(gr.T_world_tcp, table, drive=drive), hand.contacts(gr.T_world_tcp, table, drive=drive)
        ahead = (gr.contacts - gr.position) @ gr.approach
        assert np.all(ahead <= g.finger_depth / 2 + g.advance(gr.width) + 1e-9)
    # without the advance (a gripper whose fingertips do not move) the same bar's grasps sit lower
    flat = sample_antipodal(bar, AntipodalConfig(), GripperParams(**{**g.__dict__, "tip_advance": ()}),
                            rng=np.random.default_rng(0), table_height=TABLE)
    assert min(gr.position[2] for gr in flat) < min(gr.position[2] for gr in top_down) - 0.005


def test_gripper_params_tip_advance_is_checked_and_interpolated():
    g = GripperParams(tip_advance=((0.01, 0.012), (0.05, 0.008), (0.08, 0.0)))
    assert g.advance(0.03) == pytest.approx(0.010)
    assert g.advance(0.0) == pytest.approx(0.012) and g.advance(0.2) == pytest.approx(0.0)
    assert np.all(GripperParams().advance(np.array([0.01, 0.05])) == 0.0)
    with pytest.raises(ValueError, match="tip_advance"):
        GripperParams(tip_advance=((0.05, 0.01), (0.01, 0.0)))


def test_antipodal_checks_at_most_max_collision_checks_candidates():
    calls = []

    def nothing_is_free(grasp):
        calls.append(grasp)
        return False

    cfg = AntipodalConfig(max_collision_checks=40)
    out = sample_antipodal(_shape("lying_cylinder"), cfg, GRIPPER, rng=np.random.default_rng(0), table_height=TABLE,
                           n=8, is_collision_free=nothing_is_free)
    assert out == [] and len(calls) == 40
