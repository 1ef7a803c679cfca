"""`twinpick replay`: verify re-executes a record exactly, flags what it cannot reproduce, re-runs
perception side by side, renders a video, and never writes into the session it reads."""
import argparse
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from app.config import load_config
from app.orchestrator import run_session
from app.record import WORLD_STATE, RecordError
from app.replay import ReplayError, add_parser, main, open_record, rerun_perception, verify


def build_session(out: Path, seed: int = 0) -> Path:
    """A record as the task runner writes it: one built-in shape, perceived, picked and placed in the
    bin (seed 0: the soup can), each attempt's physics state saved."""
    config = load_config(None, ["objects.n_objects=1"])
    run_session(config, out, seed=seed)
    return out


def snapshot(root: Path) -> dict:
    return {str(p.relative_to(root)): (p.stat().st_mtime_ns, p.stat().st_size) for p in root.rglob("*")}


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    return build_session(tmp_path_factory.mktemp("rec") / "s")


def _copy(session: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "copy"
    shutil.copytree(session, dst)
    return dst


def test_the_record_places_its_object(session):
    outcome = json.loads((session / "objects/obj_000/outcome.json").read_text())
    assert outcome["picked"] and outcome["placed"]  # the fixture is a real pick and place


def test_verify_reproduces_the_final_poses_exactly(session, tmp_path):
    before = snapshot(session)
    video = tmp_path / "clip.mp4"
    from app.video import ViewerConfig
    res = verify(session, tmp_path / "out", video=video, viewer=ViewerConfig(width=96, height=72, fps=10))
    assert res["initial_state"] == "attempts"
    assert res["passed"] and res["n_placed"] == 1
    (row,) = res["objects"]
    assert row["placed"] and row["outcome_placed"] and row["in_bin_recorded"] and row["in_bin_replayed"]
    assert row["attempted_by"] == ["obj_000"]
    assert row["position_error_m"] < 1e-6 and row["rotation_error_deg"] < 1e-4  # bit for bit, up to float noise
    assert res["attempts"][0]["steps_disagreeing"] == 0 and res["attempts"][0]["start_gap_rad"] < 1e-9
    assert res["attempts"][0]["target_error_m"] < 1e-6 and res["placed_within_tolerance_at_attempt"] == 1
    saved = json.loads((tmp_path / "out" / "verify.json").read_text())
    assert saved["passed"] and saved["objects"][0]["name"] == row["name"]
    # the video: one frame at the start and one per 24 physics steps (10 fps at 240 Hz)
    n_steps = round(res["sim_seconds"] * 240)
    assert res["video"]["frames"] == 1 + n_steps // 24 and video.stat().st_size > 0
    assert snapshot(session) == before  # nothing in the session was written or touched


def test_verify_flags_a_final_pose_it_does_not_reproduce(session, tmp_path):
    s = _copy(session, tmp_path)
    truth = json.loads((s / "truth.json").read_text())
    truth["objects"][0]["poses"]["final"]["position"][0] += 0.05
    (s / "truth.json").write_text(json.dumps(truth))
    res = verify(s, None)
    (row,) = res["objects"]
    assert not res["passed"] and row["ok"] is False
    assert row["position_error_m"] == pytest.approx(0.05, abs=1e-3)


def test_verify_without_the_physics_state_says_it_starts_from_poses(session, tmp_path):
    s = _copy(session, tmp_path)
    for f in s.glob(f"objects/*/{WORLD_STATE}"):
        f.unlink()
    res = verify(s, None)
    assert res["initial_state"] == "poses"
    # the first motion touches nothing: it is reproduced; what follows is contact-rich, measured only
    first = res["attempts"][0]["steps"][0]
    assert first["name"] == "to_pregrasp" and first["agrees"]
    assert np.isfinite(res["objects"][0]["position_error_m"])


def _edit(path: Path, fn) -> None:
    data = json.loads(path.read_text())
    fn(data)
    path.write_text(json.dumps(data))


@pytest.mark.parametrize("case, message", [
    ("no_kind", "trajectory.json step 0: missing 'kind'"),
    ("bad_traj", "step 0: malformed 'trajectory'"),
    ("q_start", "'q_start' must be 6 finite joint values"),
    ("sequence", "'sequence' must be a non-negative integer"),
    ("newer", "newer than this reader supports"),
    ("config", "session.json: config: unknown key"),
    ("truth", "has no 'final' pose"),
])
def test_malformed_records_get_a_clear_error(session, tmp_path, case, message):
    s = _copy(session, tmp_path)
    traj, meta, truth = s / "objects/obj_000/trajectory.json", s / "session.json", s / "truth.json"
    edits = {
        "no_kind": (traj, lambda d: d["steps"][0].pop("kind")),
        "bad_traj": (traj, lambda d: d["steps"][0]["trajectory"].pop("positions")),
        "q_start": (traj, lambda d: d.update(q_start=[0.0, 1.0])),
        "sequence": (traj, lambda d: d.update(sequence="first")),
        "newer": (meta, lambda d: d.update(format="twinpick-session/2")),
        "config": (meta, lambda d: d["config"].update(warp_drive={"on": True})),
        "truth": (truth, lambda d: d["objects"][0]["poses"].pop("final")),
    }
    path, fn = edits[case]
    _edit(path, fn)
    with pytest.raises(RecordError, match=message.replace("(", r"\(").replace(")", r"\)")) as e:
        verify(s, None)
    assert str(path.name) in str(e.value)


def test_missing_session_and_outputs_inside_it_are_refused(session, tmp_path):
    with pytest.raises(RecordError, match="no such session folder"):
        verify(tmp_path / "nope", None)
    before = snapshot(session)
    with pytest.raises(ReplayError, match="never writes into the record"):
        verify(session, session / "replay")
    with pytest.raises(ReplayError, match="never writes into the record"):
        verify(session, None, video=session / "clip.mp4")
    assert snapshot(session) == before


def _cli(argv):
    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers(dest="command"))
    return parser.parse_args(["replay", *argv])


def test_cli_verify_and_summary(session, tmp_path, capsys):
    assert issubclass(ReplayError, RecordError)  # the CLI's handler prints it with exit status 2
    assert main(_cli([str(session)]), print) == 0
    assert "1 attempts" in capsys.readouterr().out
    assert main(_cli([str(session), "--verify", "--out", str(tmp_path / "v"), "--quiet"]), lambda m: None) == 0
    out = capsys.readouterr().out
    assert "PASSED" in out and (tmp_path / "v" / "verify.json").exists()
    with pytest.raises(ReplayError, match="--set applies to --rerun-perception"):
        main(_cli([str(session), "--verify", "--set", "generation.backend=hull"]), print)
    with pytest.raises(ReplayError, match="unknown video suffix"):
        main(_cli([str(session), "--video", str(tmp_path / "clip.avi")]), print)


def test_rerun_perception_side_by_side(session, tmp_path):
    before = snapshot(session)
    same = rerun_perception(session, [], tmp_path / "a")
    (row,) = same["objects"]
    assert row["recorded"]["object_id"] == "obj_000" and row["rerun"]["index"] == 0
    for k in ("chamfer_mm", "f_2cm", "f_5mm"):  # the same config and seed: the same mesh, the same figures
        assert row["rerun"][k] == pytest.approx(row["recorded"][k], abs=1e-6)
    assert row["recorded"]["f_2cm"] > 80 and row["recorded"]["chamfer_mm"] < 10
    hull = rerun_perception(session, ["generation.backend=hull"], tmp_path / "b")
    assert hull["backends"]["recorded"]["generation"] == "completion"
    assert hull["backends"]["rerun"]["generation"] == "hull"
    (row,) = hull["objects"]
    assert row["rerun"]["chamfer_mm"] != pytest.approx(row["recorded"]["chamfer_mm"], abs=1e-6)
    assert set(row["rerun"]["timings_ms"]) >= {"segmentation", "depth", "generation", "registration", "total"}
    saved = json.loads((tmp_path / "b" / "rerun_perception.json").read_text())
    assert saved["mean"]["rerun"]["f_2cm"] == pytest.approx(row["rerun"]["f_2cm"])
    assert snapshot(session) == before


def test_open_record_orders_attempts_by_sequence(session):
    rec = open_record(session)
    assert [a.sequence for a in rec.attempts] == [0]
    assert [s.name for s in rec.attempts[0].steps][:3] == ["to_pregrasp", "approach", "close"]


def test_a_record_from_before_the_pad_friction_replays_with_the_urdfs_pads(tmp_path):
    from app.config import Config
    from app.replay import record_config
    cfg = Config().to_dict()
    del cfg["robot"]["pad_friction"], cfg["robot"]["pad_spinning_friction"]
    old = record_config({"config": cfg}, tmp_path / "session.json")
    assert old.robot.pad_friction == 0.0 and old.robot.pad_spinning_friction == 0.0
    new = record_config({"config": Config().to_dict()}, tmp_path / "session.json")
    assert new.robot.pad_friction == Config().robot.pad_friction > 0
