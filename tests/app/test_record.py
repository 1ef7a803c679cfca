"""Tests of the twinpick-session/1 record writer and reader."""
import json
import warnings

import numpy as np
import pytest

from app.record import (FORMAT, RecordError, SessionReader, SessionWriter, bin_frame_id, frame_id, main_frame_id,
                        object_id, write_json_atomic)

CAMERA = {"width": 8, "height": 6, "K": np.array([[10.0, 0, 4], [0, 10.0, 3], [0, 0, 1]]),
          "near": 0.01, "far": 5.0}
SESSION_KEYS = {"format", "status", "seed", "config", "versions", "started", "finished",
                "robot", "camera"}


def make_writer(root, **kw):
    return SessionWriter(root, seed=7, config={"a": 1, "nested": {"b": [1, 2]}},
                         robot="panda", camera=CAMERA, **kw)


def pose(x):
    return {"position": [x, 0.0, 0.1], "orientation_xyzw": [0.0, 0.0, 0.0, 1.0]}


def meta(root):
    return json.loads((root / "session.json").read_text())


def snapshot(root):
    return {str(p.relative_to(root)): (p.stat().st_mtime_ns, p.stat().st_size)
            for p in sorted(root.rglob("*"))}


def write_full(root):
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)
    depth = rng.uniform(0.2, 2.0, (6, 8))
    depth[0, 0] = 0.0
    T = np.eye(4)
    T[:3, 3] = [0.1, -0.2, 1.3]
    mask = rng.random((6, 8)) > 0.5
    truth = {"objects": [{"name": "mug", "urdf": "/x/mug.urdf", "global_scaling": 1.0,
                          "poses": {frame_id(0): pose(0.1), "final": pose(0.3)}}],
             "bin": {**pose(0.5), "inner_extents": [0.3, 0.2, 0.1]}, "table": {"height": 0.0}}
    with make_writer(root) as w:
        assert meta(root)["status"] == "running"
        w.event("capture", "frame", frame=frame_id(0))
        w.write_frame(frame_id(0), rgb, depth, CAMERA["K"], T)
        w.write_truth(truth)
        w.event("perceive", "done", object=object_id(0), score=np.float32(0.5))
        w.write_object_json(object_id(0), "perception.json",
                            {"frame": "000", "score": 0.9, "timings_ms": {"seg": np.float64(1.5)},
                             "registration": {"scale": 1.0, "T_world_mesh": np.eye(4),
                                              "fitness": float("nan"), "rmse": 0.002}})
        w.write_object_json(object_id(0), "outcome.json",
                            {"picked": True, "placed": False, "reason": "dropped"})
        w.write_mask(object_id(0), mask)
        w.write_summary({"attempts": 1, "successes": 0, "success_rate": 0.0})
    return rgb, depth.astype(np.float32), T, mask, truth


def test_ids():
    assert frame_id(0) == "000" and frame_id(12) == "012"
    assert object_id(3) == "obj_003"


def test_round_trip(tmp_path):
    root = tmp_path / "s"
    rgb, depth, T, mask, truth = write_full(root)
    r = SessionReader(root)
    assert r.root == root
    m = r.meta
    assert SESSION_KEYS <= m.keys()
    assert m["format"] == FORMAT and m["status"] == "complete" and m["seed"] == 7
    assert m["config"] == {"a": 1, "nested": {"b": [1, 2]}} and m["robot"] == "panda"
    assert {"python", "numpy", "twinpick"} <= m["versions"].keys()
    assert m["started"].endswith("+00:00") and m["finished"] >= m["started"]
    assert set(m["camera"]) == {"width", "height", "K", "near", "far"}
    assert np.array_equal(m["camera"]["K"], CAMERA["K"])

    assert r.frame_ids() == ["000"]
    f = r.frame("000")
    assert f["rgb"].dtype == np.uint8 and np.array_equal(f["rgb"], rgb)
    assert f["depth"].dtype == np.float32 and np.array_equal(f["depth"], depth)
    assert np.array_equal(f["K"], CAMERA["K"]) and np.array_equal(f["T_world_camera"], T)

    ev = r.events()
    assert [(e["stage"], e["event"], e["object"]) for e in ev] == [
        ("capture", "frame", None), ("perceive", "done", "obj_000")]
    assert ev[0]["frame"] == "000" and ev[1]["score"] == 0.5
    assert 0 <= ev[0]["t"] <= ev[1]["t"]

    assert r.truth() == truth
    assert r.object_ids() == ["obj_000"]
    p = r.object_json("obj_000", "perception.json")
    assert p["registration"]["T_world_mesh"] == np.eye(4).tolist()
    assert p["registration"]["fitness"] is None  # NaN -> null
    assert p["timings_ms"] == {"seg": 1.5}
    assert r.object_json("obj_000", "outcome.json")["reason"] == "dropped"
    assert r.object_json("obj_000", "grasp.json") is None
    got = r.mask("obj_000")
    assert got.dtype == bool and np.array_equal(got, mask)
    assert r.summary() == {"attempts": 1, "successes": 0, "success_rate": 0.0}


def test_optional_files_absent(tmp_path):
    w = make_writer(tmp_path / "s", versions={"x": "1"})
    r = SessionReader(tmp_path / "s")
    assert r.meta["versions"] == {"x": "1"} and r.meta["finished"] is None
    assert r.events() == [] and r.frame_ids() == [] and r.object_ids() == []
    assert r.summary() is None and r.mask("obj_000") is None
    with pytest.raises(RecordError, match="truth.json"):
        r.truth()
    with pytest.raises(RecordError, match="rgb.png"):
        r.frame("001")
    w.finish()


def test_aborted_on_exception(tmp_path):
    root = tmp_path / "s"
    with pytest.raises(KeyboardInterrupt):
        with make_writer(root) as w:
            w.event("plan", "start")
            raise KeyboardInterrupt
    m = meta(root)
    assert m["status"] == "aborted" and m["finished"] is not None
    assert len(SessionReader(root).events()) == 1


def test_finish_again_updates(tmp_path):
    w = make_writer(tmp_path / "s")
    w.finish("aborted")
    w.finish("complete")
    assert meta(tmp_path / "s")["status"] == "complete"
    with pytest.raises(RecordError):
        w.finish("running")


def test_bad_config_creates_nothing(tmp_path):
    with pytest.raises(RecordError, match="session.json"):
        SessionWriter(tmp_path / "s", seed=0, config={"f": object()}, robot="r", camera=CAMERA)
    assert not (tmp_path / "s").exists()
    with pytest.raises(RecordError, match="camera"):
        SessionWriter(tmp_path / "s", seed=0, config={}, robot="r", camera={"width": 1})


def test_config_copied(tmp_path):
    config = {"a": 1}
    w = SessionWriter(tmp_path / "s", seed=0, config=config, robot="r", camera=CAMERA)
    config["a"] = 2
    w.finish()
    assert meta(tmp_path / "s")["config"] == {"a": 1}


def test_refuses_non_empty_folder(tmp_path):
    root = tmp_path / "s"
    root.mkdir()
    make_writer(root).finish()  # an empty folder is fine
    before = (root / "session.json").read_text()
    with pytest.raises(RecordError, match=str(root)):
        make_writer(root)
    assert (root / "session.json").read_text() == before


def test_interrupted_record_loads(tmp_path):
    root = tmp_path / "s"
    w = make_writer(root)
    for i in range(3):
        w.event("capture", "frame", i=i)
    w.write_truth({"objects": [], "bin": {}, "table": {"height": 0.0}})
    # simulate a crash: half an event line, a stray temporary file, no finish()
    with open(root / "events.jsonl", "a") as fh:
        fh.write('{"t": 1.5, "stage": "gra')
    (root / ".truth.json.abc.tmp").write_text('{"objects": [')
    (root / "truth.json.tmp").write_text('{"objects": [')
    (root / "frames").mkdir()
    (root / "frames" / "000.tmp").mkdir()
    r = SessionReader(root)
    assert r.meta["status"] == "running"
    with pytest.warns(UserWarning, match="truncated"):
        ev = r.events()
    assert [e["i"] for e in ev] == [0, 1, 2]
    assert r.truth()["table"] == {"height": 0.0}
    assert r.frame_ids() == []
    w.finish("aborted")  # only to close the writer's file


def test_malformed_middle_line(tmp_path):
    root = tmp_path / "s"
    w = make_writer(root)
    w.event("a", "x")
    with open(root / "events.jsonl", "a") as fh:
        fh.write("{not json\n")
    w.event("a", "y")
    w.finish()
    with pytest.raises(RecordError, match=r"events\.jsonl.*line 2"):
        SessionReader(root).events()


def test_complete_last_line_without_newline_is_kept(tmp_path):
    root = tmp_path / "s"
    make_writer(root).finish()
    (root / "events.jsonl").write_text('{"t": 0, "stage": "s", "object": null, "event": "e"}')
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert SessionReader(root).events()[0]["event"] == "e"


@pytest.mark.parametrize("fmt, match", [("twinpick-session/2", "newer"),
                                        ("other/1", "unknown"), (None, "unknown")])
def test_format_checked(tmp_path, fmt, match):
    root = tmp_path / "s"
    make_writer(root).finish()
    m = meta(root)
    m["format"] = fmt
    (root / "session.json").write_text(json.dumps(m))
    with pytest.raises(RecordError, match=match) as e:
        SessionReader(root)
    assert "session.json" in str(e.value)


def test_missing_or_broken_session_json(tmp_path):
    root = tmp_path / "s"
    root.mkdir()
    with pytest.raises(RecordError, match="session.json"):
        SessionReader(root)
    (root / "session.json").write_text("{")
    with pytest.raises(RecordError, match="session.json"):
        SessionReader(root)
    with pytest.raises(RecordError, match="nowhere"):
        SessionReader(tmp_path / "nowhere")


def test_broken_frame_file_named(tmp_path):
    root = tmp_path / "s"
    write_full(root)
    (root / "frames" / "000" / "depth.npy").write_bytes(b"garbage")
    with pytest.raises(RecordError, match="depth.npy"):
        SessionReader(root).frame("000")
    (root / "objects" / "obj_000" / "outcome.json").write_text("[1,")
    with pytest.raises(RecordError, match="outcome.json"):
        SessionReader(root).object_json("obj_000", "outcome.json")


def test_reader_never_writes(tmp_path):
    root = tmp_path / "s"
    write_full(root)
    with open(root / "events.jsonl", "a") as fh:
        fh.write('{"t"')
    before = snapshot(root)
    r = SessionReader(root)
    with pytest.warns(UserWarning):
        r.events()
    r.truth(), r.summary(), r.mask("obj_000"), r.object_json("obj_000", "perception.json")
    for f in r.frame_ids():
        r.frame(f)
    r.object_json("obj_001", "grasp.json"), r.mask("obj_001")
    assert snapshot(root) == before


def test_write_json_atomic(tmp_path):
    path = tmp_path / "x.json"
    write_json_atomic(path, {"a": np.arange(3), "b": np.int64(4), "c": np.bool_(True),
                             "d": (1.0, float("inf")), "e": tmp_path})
    assert json.loads(path.read_text()) == {"a": [0, 1, 2], "b": 4, "c": True,
                                            "d": [1.0, None], "e": str(tmp_path)}
    before = path.read_text()
    with pytest.raises(RecordError, match="x.json"):
        write_json_atomic(path, {"a": object()})
    assert path.read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.json"]


def test_writer_validates(tmp_path):
    w = make_writer(tmp_path / "s")
    with pytest.raises(RecordError):
        w.write_frame("../x", np.zeros((6, 8, 3), np.uint8), np.zeros((6, 8)), np.eye(3), np.eye(4))
    with pytest.raises(RecordError, match="depth"):
        w.write_frame("000", np.zeros((6, 8, 3), np.uint8), np.zeros((5, 8)), np.eye(3), np.eye(4))
    with pytest.raises(RecordError, match="rgb"):
        w.write_frame("000", np.zeros((6, 8, 3)), np.zeros((6, 8)), np.eye(3), np.eye(4))
    with pytest.raises(RecordError, match="events.jsonl"):
        w.event("s", "e", bad=object())
    w.finish()
    assert SessionReader(tmp_path / "s").events() == []
    assert not list((tmp_path / "s").rglob("*.tmp"))


def test_a_frame_of_another_camera_is_named_in_its_camera_json(tmp_path):
    """The camera over the bin's frames sit beside the main camera's under ``<fid>_bin`` and say
    so in camera.json; a frame without the key is the main camera's; a malformed name is an error."""
    root = tmp_path / "s"
    w = make_writer(root)
    rgb, depth = np.zeros((6, 8, 3), np.uint8), np.ones((6, 8))
    w.write_frame("000", rgb, depth, CAMERA["K"], np.eye(4))
    w.write_frame(bin_frame_id("000"), rgb, depth, CAMERA["K"], np.eye(4), camera="bin")
    w.finish("complete")
    r = SessionReader(root)
    assert r.frame_ids() == ["000", "000_bin"]
    assert main_frame_id("000_bin") == "000" == main_frame_id("000")
    assert r.frame("000")["camera"] == "main" and r.frame("000_bin")["camera"] == "bin"
    cam = root / "frames" / "000_bin" / "camera.json"
    assert json.loads(cam.read_text())["camera"] == "bin"
    cam.write_text(json.dumps({**json.loads(cam.read_text()), "camera": 3}))
    with pytest.raises(RecordError, match="camera.json: camera must be a name"):
        r.frame("000_bin")
