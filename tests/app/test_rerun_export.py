"""app/rerun_export.py: a record becomes a Rerun .rrd with frames, masks, meshes, grasps and TCP
paths on the frame and attempt timelines; rerun-sdk missing is one clear sentence."""
import builtins

import numpy as np
import pytest

from app.rerun_export import INSTALL_HINT, ExportError, export, gripper_outline
from app.replay import open_record
from robot.arm import load_robot_spec
from robot.kinematics import RobotKinematics
from test_replay import build_session, snapshot


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    return build_session(tmp_path_factory.mktemp("rr") / "s")


def test_gripper_outline_spans_the_width():
    T = np.eye(4)
    T[:3, 3] = [0.4, 0.0, 0.8]
    fingers, stem = gripper_outline(T, 0.06, 0.02, -0.03)
    assert np.allclose(fingers[0], [0.4, -0.03, 0.82]) and np.allclose(fingers[-1], [0.4, 0.03, 0.82])
    assert np.allclose(stem[1], [0.4, 0.0, 0.8 - 0.07])


def test_export_writes_an_rrd_with_every_kind_of_entity(session, tmp_path):
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    before = snapshot(session)
    path = tmp_path / "s.rrd"
    info = export(open_record(session), path)
    assert path.stat().st_size > 0 and not list(tmp_path.glob(".*.tmp"))
    # the first frame, the one after the attempt, and the runner's last look before the end, each
    # with the camera over the bin's
    fids = open_record(session).reader.frame_ids()
    assert info["frames"] == len(fids) == 6 and sum(f.endswith("_bin") for f in fids) == 3 and info["attempts"] == 1
    chunks = list(RrdReader(path).stream())
    by_entity = {}
    for ch in chunks:
        by_entity.setdefault(ch.entity_path, []).append(ch)
    steps = open_record(session).attempts[0].steps
    k = next(i for i, st in enumerate(steps) if st.name == "transfer")
    transfer = f"/world/objects/obj_000/trajectory/{k:02d}_transfer"
    for entity in ("/world/scene", "/world/camera", "/world/camera/rgb", "/world/camera/depth",
                   "/world/camera/masks", "/world/bin_camera", "/world/bin_camera/rgb", "/world/bin_camera/depth", "/world/objects/obj_000/mesh", "/world/objects/obj_000/grasp", transfer):
        assert entity in by_entity, (entity, sorted(by_entity))
    assert "attempt" in by_entity[transfer][0].timeline_names
    # one TCP path per executed arm step
    n_arm = sum(st.kind == "arm" for st in steps)
    assert sum(1 for e in by_entity if e.startswith("/world/objects/obj_000/trajectory/")) == n_arm
    assert snapshot(session) == before


def test_tcp_paths_follow_the_kinematics(session):
    rec = open_record(session)
    spec = load_robot_spec(rec.config.robot.name)
    kin = RobotKinematics.from_spec(spec, np.asarray(rec.reader.meta["robot"]["T_world_base"]))
    step = next(s for s in rec.attempts[0].steps if s.name == "approach")
    from app.rerun_export import _tcp_path
    T_ee_tcp = np.eye(4)
    T_ee_tcp[:3, 3] = spec.tcp_offset
    pts = _tcp_path(kin, spec.ee_link, T_ee_tcp, step.trajectory.positions)
    grasp = rec.reader.object_json("obj_000", "grasp.json")["grasp"]["pose"]["position"]
    assert np.linalg.norm(pts[-1] - grasp) < 0.006  # the approach ends at the grasp (IK tolerance 5 mm)
    # a straight approach from the pre-grasp: every TCP point on the segment between its ends
    a, b = pts[0], pts[-1]
    t = np.clip((pts - a) @ (b - a) / np.dot(b - a, b - a), 0, 1)
    assert np.linalg.norm(b - a) > 0.03 and np.abs(np.linalg.norm(a + t[:, None] * (b - a) - pts, axis=1)).max() < 0.003


def test_missing_rerun_is_one_sentence(session, tmp_path, monkeypatch):
    real = builtins.__import__

    def no_rerun(name, *args, **kwargs):
        if name == "rerun" or name.startswith("rerun."):
            raise ImportError("No module named 'rerun'")
        return real(name, *args, **kwargs)
    monkeypatch.setattr(builtins, "__import__", no_rerun)
    with pytest.raises(ExportError, match="rerun-sdk") as e:
        export(open_record(session), tmp_path / "s.rrd")
    assert INSTALL_HINT in str(e.value) and not (tmp_path / "s.rrd").exists()


def test_an_object_perceived_beside_the_bin_is_logged_on_the_camera_over_it(tmp_path, monkeypatch):
    """An object perceived in the camera over the bin's frame (beside the bin, "003_bin"): its mask
    goes on that camera's images, its mesh and grasp on that frame's time."""
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    from app.cli import main
    from app.record import SessionReader
    from test_orchestrator import _bounce_out
    _bounce_out(monkeypatch, spots=([-0.075, 0.40],))
    out = tmp_path / "s"
    assert main(["run", "--n-objects", "1", "--seed", "0", "--out", str(out), "--quiet"]) == 0
    rec = SessionReader(out)
    beside = [o for o in rec.object_ids() if str(rec.object_json(o, "perception.json")["frame"]).endswith("_bin")]
    assert beside
    export(open_record(out), tmp_path / "s.rrd")
    chunks = list(RrdReader(tmp_path / "s.rrd").stream())
    entities = {ch.entity_path for ch in chunks}
    assert "/world/bin_camera/masks" in entities and f"/world/objects/{beside[0]}/mesh" in entities
    # the first perception's entities are cleared once the object is perceived again (flat clears)
    cleared = {ch.entity_path for ch in chunks if "Clear:is_recursive" in str(ch)}
    first = rec.object_ids()[0]
    assert {f"/world/objects/{first}/mesh", f"/world/objects/{first}/grasp"} <= cleared
    assert not any(e.startswith(f"/world/objects/{beside[-1]}/") for e in cleared)
