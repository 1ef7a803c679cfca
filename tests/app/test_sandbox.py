"""Tests of app.sandbox: an object from a mesh file, an object folder or a session record goes into
the twin; every candidate lands in grasps.json in the exact schema, a PNG is drawn; bad input gets
an error naming it."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import trimesh

from app.config import Config, load_config
from app.record import SessionWriter
from app.sandbox import SandboxConfig, SandboxError, format_table, resting_pose, run_sandbox
from perception.transforms import dict_to_matrix
from robot.objects import ObjectModel, ObjectSetError
from robot.shapes import BUILTIN_SHAPES, visual_mesh, write_builtin_set

GRASP_KEYS = {"pose", "width", "score", "valid", "checks", "reason"}
CHECK_KEYS = {"collision", "reachable", "physics"}


def _check_outputs(out, result, candidates):
    data = json.loads((out / "grasps.json").read_text())
    assert set(data) == {"grasps", "seconds"} and data["seconds"] > 0
    assert 0 < len(data["grasps"]) <= candidates
    assert len(data["grasps"]) == result["n_candidates"]
    for g in data["grasps"]:
        assert set(g) == GRASP_KEYS
        assert set(g["checks"]) == CHECK_KEYS
        assert set(g["pose"]) == {"position", "orientation_xyzw"}
        assert isinstance(g["valid"], bool) and isinstance(g["reason"], str)
        assert all(v in (True, False, None) for v in g["checks"].values())
    valid = [g["valid"] for g in data["grasps"]]
    assert valid == sorted(valid, reverse=True)  # ranked: valid ones first
    assert sum(valid) == result["n_valid"]
    image = cv2.imread(str(out / "grasps.png"))
    cfg = SandboxConfig()
    assert image is not None and image.shape == (cfg.image_height, cfg.image_width, 3)
    assert image.std() > 5  # a picture, not a blank
    assert (out / "body").is_dir() and any((out / "body").glob("*.urdf"))
    return data


def test_sandbox_with_a_mesh_file_writes_every_candidate_and_a_png(tmp_path):
    path = tmp_path / "can.obj"
    visual_mesh(BUILTIN_SHAPES["soup_can"]).export(path)
    out = tmp_path / "out"
    result = run_sandbox(Config(), mesh=path, candidates=24, seed=1, out=out)
    data = _check_outputs(out, result, 24)
    assert result["n_valid"] >= 5
    assert data["grasps"][0]["valid"] and data["grasps"][0]["checks"] == {"collision": True, "reachable": True,
                                                                           "physics": True}
    table = format_table(result)
    assert "can" in table and "rank" in table and len(table.splitlines()) >= 3


def test_a_body_whose_convex_hull_hides_the_grasps_is_decomposed_again(tmp_path, dumbbell):
    """One hull fills the dumbbell's waist and gaps, so every candidate meets it; the sandbox
    decomposes the body finer (body/ then holds that body alone) and finds valid grasps."""
    path = tmp_path / "dumbbell.obj"
    dumbbell().export(path)
    out = tmp_path / "out"
    config = load_config(None, ["bodies.decomposition=hull"])
    result = run_sandbox(config, mesh=path, candidates=32, seed=0, out=out)
    _check_outputs(out, result, 32)
    assert result["body"]["decomposition"] == "coacd" and result["body"]["n_convex"] >= 3
    assert result["n_valid"] >= 3
    assert len(list((out / "body").glob("*.urdf"))) == 1 and len(list((out / "body").glob("collision_*"))) == 1


def test_sandbox_with_an_object_folder(tmp_path):
    (urdf,) = write_builtin_set(tmp_path / "objects", ["cracker_box"])
    out = tmp_path / "out"
    result = run_sandbox(Config(), object_dir=urdf.parent, candidates=8, seed=0, out=out)
    _check_outputs(out, result, 8)
    assert result["object"] == "cracker_box"
    # upright (its URDF frame's z up), resting on the table
    mesh = trimesh.load(next((out / "body").glob("visual_*.obj")), force="mesh")
    mesh.apply_transform(dict_to_matrix(result["body"]["T_world_body"]))
    true = ObjectModel("cracker_box", urdf).true_mesh()
    assert mesh.bounds[0, 2] == pytest.approx(Config().world.table_height, abs=1e-3)
    assert mesh.extents[2] == pytest.approx(true.extents[2], abs=1e-3)


def _session(root, mesh: trimesh.Trimesh | None, object_id: str = "obj_000"):
    cfg = Config()
    cam = {"width": 4, "height": 4, "K": np.eye(3).tolist(), "near": 0.1, "far": 3.0}
    with SessionWriter(root, seed=0, config=cfg.to_dict(), robot="xarm6", camera=cam) as rec:
        d = rec.object_dir(object_id)
        if mesh is not None:
            mesh.export(d / "mesh_world.obj")
    return root


def test_sandbox_with_a_session_object(tmp_path):
    mesh = visual_mesh(BUILTIN_SHAPES["soup_can"])
    mesh.apply_transform(resting_pose(mesh, np.random.default_rng(0), Config().world, Config().world.table_height))
    session = _session(tmp_path / "session", mesh)
    out = tmp_path / "out"
    result = run_sandbox(Config(), session=session, object_id="obj_000", candidates=8, out=out)
    _check_outputs(out, result, 8)
    assert result["object"] == "obj_000"
    # used as registered: the body sits where the session's mesh is
    assert np.allclose(result["body"]["com_world"][:2], mesh.centroid[:2], atol=0.003)


def test_bad_input_gets_an_error_naming_it(tmp_path):
    missing = tmp_path / "nope.obj"
    with pytest.raises(SandboxError, match="nope.obj"):
        run_sandbox(Config(), mesh=missing, out=tmp_path / "a")
    session = _session(tmp_path / "session", None)
    with pytest.raises(SandboxError, match="obj_007.*obj_000"):
        run_sandbox(Config(), session=session, object_id="obj_007", out=tmp_path / "b")
    with pytest.raises(SandboxError, match="mesh_world.obj"):
        run_sandbox(Config(), session=session, object_id="obj_000", out=tmp_path / "c")
    with pytest.raises(ObjectSetError, match="model.urdf"):
        run_sandbox(Config(), object_dir=tmp_path, out=tmp_path / "d")
    with pytest.raises(SandboxError, match="exactly one"):
        run_sandbox(Config(), out=tmp_path / "e")
    big = tmp_path / "mm.obj"
    trimesh.creation.box([60.0, 60.0, 100.0]).export(big)  # millimetres
    with pytest.raises(SandboxError, match="mm.obj.*metres"):
        run_sandbox(Config(), mesh=big, out=tmp_path / "g")
    with pytest.raises(SandboxError, match="--candidates"):
        run_sandbox(Config(), mesh=missing, candidates=0, out=tmp_path / "f")
