"""Perception of a frame through the configured stages, and one smoke test over every registered
backend of every stage."""
import itertools
import json

import numpy as np
import pytest

from app.config import Config
from app.perceive import perceive, record_perceived
from app.record import SessionReader, SessionWriter, object_id
from perception.models import BackendUnavailable
from perception.depth import DEPTH
from perception.generation import GENERATORS
from perception.metrics import surface_metrics
from perception.registration import REGISTRATION
from perception.segmentation import SEGMENTERS
from perception.transforms import dict_to_matrix
from robot.objects import builtin_object_set
from robot.world import World


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    models = {m.name: m for m in builtin_object_set(tmp_path_factory.mktemp("assets"))}
    world = World(Config())
    rng = np.random.default_rng(5)
    world.place_objects([models["cracker_box"], models["soup_can"]], 2, rng)
    frame, render = world.capture(rng, "000")
    yield world, frame, render
    world.close()


def truth_of(world, name, frame_id="000"):
    obj = world.objects[name]
    mesh = obj.model.true_mesh()
    mesh.apply_transform(dict_to_matrix(obj.poses[frame_id]))
    return mesh


def exclude(world):
    return {world.arm.body, *world.static_ids.values()}


def test_default_pipeline_finds_and_reconstructs_both(scene):
    world, frame, render = scene
    result = perceive(frame, Config(), "", truth=render.body, exclude_ids=exclude(world))
    assert len(result.objects) == 2 and all(p.ok for p in result.objects)
    for name in world.objects:
        true = truth_of(world, name)
        best = max((surface_metrics(p.registered.mesh, true) for p in result.objects), key=lambda m: m["f_2cm"])
        # Table I's targets per object: F@2cm >= 92 %, Chamfer <= 5 mm (the lying box: 100 %, 4.7 mm)
        assert best["f_2cm"] >= 92 and best["chamfer_mm"] <= 5.0, (name, best)
    for p in result.objects:
        assert set(p.timings_ms) == {"segmentation", "depth", "generation", "registration", "total"}


def test_prompt_selects_and_reports_no_match(scene):
    world, frame, render = scene
    result = perceive(frame, Config(), "purple")
    assert result.objects == [] and "purple" in result.message


@pytest.mark.parametrize("seg,depth,gen,reg", list(itertools.product(SEGMENTERS, DEPTH, GENERATORS, REGISTRATION)))
def test_every_registered_backend_runs(scene, seg, depth, gen, reg):
    world, frame, render = scene
    cfg = Config().replace({"segmentation.backend": seg, "depth.backend": depth, "generation.backend": gen,
                            "registration.backend": reg})
    try:
        result = perceive(frame, cfg, "", truth=render.body, exclude_ids=exclude(world))
    except BackendUnavailable as e:  # a models-extra backend, here without torch or weights: its one sentence
        assert "pip install" in str(e) or "weights" in str(e) or "model" in str(e)
        pytest.skip(str(e))
    assert len(result.objects) == 2
    for p in result.objects:
        assert p.registered is not None and p.registered.mesh.is_watertight, p.reason
        assert p.detection.source == seg


def test_record_marks_the_oracle_and_keeps_failures(scene, tmp_path):
    world, frame, render = scene
    cfg = Config().replace({"segmentation.backend": "oracle"})
    result = perceive(frame, cfg, "", truth=render.body, exclude_ids=exclude(world))
    with SessionWriter(tmp_path / "s", seed=0, config=cfg.to_dict(), robot="xarm6", camera=world.camera.info()) as rec:
        for k, p in enumerate(result.objects):
            record_perceived(rec, object_id(k), "000", p)
    r = SessionReader(tmp_path / "s")
    for oid in r.object_ids():
        pj = r.object_json(oid, "perception.json")
        assert pj["oracle"] is True and pj["frame"] == "000"
        assert set(pj["registration"]) >= {"scale", "T_world_mesh", "fitness", "rmse"}
        assert "total" in pj["timings_ms"] and r.mask(oid).any()
        assert (tmp_path / "s" / "objects" / oid / "mesh_world.obj").exists()


def test_a_generation_that_does_not_register_falls_back_on_its_runner_up(scene, monkeypatch):
    """The generator's choice is a mesh 10 cm off (it cannot register); the runner-up, the real
    completion, does: it is used and the record says so."""
    from perception.types import GeneratedMesh
    world, frame, _ = scene
    real = GENERATORS["completion"]

    def off_first(obs, cfg=None):
        g = real(obs, cfg)
        wrong = GeneratedMesh(g.mesh.copy().apply_translation([0.1, 0.0, 0.0]), "observed", "completion/wrong")
        return GeneratedMesh(wrong.mesh, "observed", "completion/wrong", alternatives=[g])
    monkeypatch.setitem(GENERATORS, "completion", off_first)
    res = perceive(frame, Config(), "")
    assert len(res.objects) == 2 and all(p.ok for p in res.objects), [p.reason for p in res.objects]
    for p in res.objects:
        fb = p.stage_info["registration_fallback"]
        assert fb["from"] == "completion/wrong" and fb["to"] == p.generated.method != "completion/wrong"
        assert "fitness" in fb["reason"] or "moved" in fb["reason"]


def _perceived(points, pixels, mesh=None):
    """A PerceivedObject with ``pixels`` mask pixels, observed ``points`` and, given a mesh, registered."""
    from app.perceive import PerceivedObject
    from perception.types import Detection, RegisteredMesh
    mask = np.zeros(100 * 100, bool)
    mask[:pixels] = True
    reg = None if mesh is None else RegisteredMesh(mesh, 1.0, np.eye(4), 1.0, 0.001)
    return PerceivedObject(Detection("red object", 0.9, np.array([0, 0, 100, 100]), mask.reshape(100, 100)),
                           registered=reg, points=np.asarray(points, float))


def test_a_piece_segmentation_cut_off_an_object_is_marked_a_fragment_of_it():
    """A sliver of a box's face (its points on the box's mesh) is a fragment of the box: not ok, no
    target; a neighbour 3 cm away and one that the box's mesh swallows (inside, off its surface)
    are not; nor is anything with the check off."""
    import trimesh
    from app.perceive import mark_fragments
    rng = np.random.default_rng(0)
    box = trimesh.creation.box([0.07, 0.16, 0.21])
    face = np.column_stack([np.full(200, 0.035), rng.uniform(-0.08, 0.08, 200), rng.uniform(-0.1, 0.1, 200)])
    sliver = face[:40] + rng.normal(0, 0.002, (40, 3))
    near = face[:40] + [0.03, 0, 0]  # a thin object standing 3 cm in front of the face
    inside = rng.uniform(-0.02, 0.02, (40, 3))
    objs = [_perceived(sliver, 300), _perceived(face, 5000, box), _perceived(near, 400, box.copy().apply_translation([0.04, 0, 0])),
            _perceived(inside, 200)]
    objs[2].registered.mesh = trimesh.creation.box([0.01, 0.16, 0.21]).apply_translation([0.07, 0, 0])
    assert mark_fragments(objs, 0.01, 0.8) == [0]
    assert objs[0].fragment_of == 1 and not objs[0].ok and "fragment of the frame's object 1" in objs[0].reason
    assert objs[1].ok and objs[2].ok and objs[3].fragment_of is None
    for o in objs:
        o.fragment_of = None
    assert mark_fragments(objs, 0.01, 0.0) == []


def test_two_pieces_of_one_colour_either_side_of_a_nearer_object_are_one():
    """A brown handle (a bar along x) and a brown head 8 cm beyond its end, a drill standing in
    front of the gap: one object, the head a fragment of the handle, whose mesh and points take
    the head's. Seen table between them, another colour, or the bar lying across the line: two."""
    import trimesh
    from app.perceive import join_occluded_pieces
    from perception.frame import Frame
    K = np.array([[500.0, 0, 160], [0, 500.0, 120], [0, 0, 1]])
    T = np.eye(4)  # the camera at the origin looking along +z; the "table" at z = 1.2 m

    def scene(occluded=True, colours=("brown", "brown"), bar_along_x=True):
        depth = np.full((240, 320), 1.2, np.float32)
        rng = np.random.default_rng(0)
        if bar_along_x:
            bar = np.c_[rng.uniform(-0.16, -0.04, 300), rng.uniform(-0.01, 0.01, 300), rng.uniform(0.98, 1.0, 300)]
        else:
            bar = np.c_[rng.uniform(-0.06, -0.04, 300), rng.uniform(-0.06, 0.06, 300), rng.uniform(0.98, 1.0, 300)]
        head = np.c_[rng.uniform(0.04, 0.07, 100), rng.uniform(-0.02, 0.02, 100), rng.uniform(0.98, 1.0, 100)]
        if occluded:
            depth[:, 140:181] = 0.8  # the drill, nearer, over the gap (x -0.032 .. 0.034 at z = 1)
        frame = Frame(np.zeros((240, 320, 3), np.uint8), depth, K, T, "000")
        objs = []
        for pts, px, c in ((bar, 3000, colours[0]), (head, 800, colours[1])):
            box = trimesh.creation.box(np.ptp(pts, axis=0) + 0.004)  # its registered mesh: the points' box
            o = _perceived(pts, px, box.apply_translation((pts.min(axis=0) + pts.max(axis=0)) / 2))
            o.detection.attributes["colour"] = c
            objs.append(o)
        return frame, objs

    frame, objs = scene()
    assert join_occluded_pieces(objs, frame, 0.1) == [(1, 0)]
    assert objs[1].fragment_of == 0 and not objs[1].ok and "hidden behind something nearer" in objs[1].reason
    mesh = objs[0].registered.mesh  # both boxes and the hidden part between them, one closed mesh
    assert len(objs[0].points) == 400 and mesh.is_watertight and len(mesh.split(only_watertight=False)) == 1
    assert mesh.bounds[0, 0] < -0.12 and mesh.bounds[1, 0] > 0.06  # from the bar's box to the head's
    for kw in ({"occluded": False}, {"colours": ("brown", "yellow")}, {"bar_along_x": False}):
        frame, objs = scene(**kw)
        assert join_occluded_pieces(objs, frame, 0.1) == [] and objs[1].ok, kw
    frame, objs = scene()
    assert join_occluded_pieces(objs, frame, 0.05) == [] and join_occluded_pieces(objs, frame, 0.0) == []


def test_perceived_in_worker_processes_the_objects_are_the_same(scene):
    from app.workers import Workers
    world, frame, render = scene
    alone = perceive(frame, Config(), "", seed=3)
    with Workers(2) as workers:
        assert workers.wait()
        side_by_side = perceive(frame, Config(), "", seed=3, workers=workers)
        assert workers.parallel, workers.broken
    assert len(side_by_side.objects) == len(alone.objects) == 2
    for a, b in zip(alone.objects, side_by_side.objects):
        assert a.ok and b.ok and a.generated.method == b.generated.method
        assert np.array_equal(a.registered.mesh.vertices, b.registered.mesh.vertices)
        assert np.array_equal(a.registered.T_world_mesh, b.registered.T_world_mesh)


def test_a_screened_object_gets_no_mesh_and_keeps_the_reason(scene):
    world, frame, render = scene
    seen = []

    def screen(points):
        seen.append(len(points))
        return "left out by the test" if len(seen) == 1 else None

    result = perceive(frame, Config(), "", screen=screen)
    assert len(seen) == 2 and all(n > 100 for n in seen)
    first, second = result.objects
    assert first.registered is None and first.generated is None and not first.ok
    assert first.reason == "left out by the test" and len(first.points) == seen[0]
    assert "generation" not in first.timings_ms and second.ok
