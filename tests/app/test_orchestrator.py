"""`twinpick run` end to end: the record it writes is complete and geometrically consistent."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from app.cli import main
from app.record import SessionReader
from perception.frame import back_project
from perception.transforms import dict_to_matrix, transform_points
from robot.objects import ObjectModel
from robot.shapes import write_builtin_set


def depth_to_truth_medians(session: Path) -> dict[str, float]:
    """Per object: median distance of the frame's observed points near it to its true surface."""
    rec = SessionReader(session)
    truth = rec.truth()
    f = rec.frame(rec.frame_ids()[0])
    pts = transform_points(f["T_world_camera"], back_project(f["depth"], f["K"])[0])
    out = {}
    for o in truth["objects"]:
        urdf = Path(o["urdf"]) if Path(o["urdf"]).is_absolute() else session / o["urdf"]
        mesh = ObjectModel(o["name"], urdf, o["global_scaling"]).true_mesh()
        mesh.apply_transform(dict_to_matrix(o["poses"]["000"]))
        lo, hi = mesh.bounds[0] - 0.01, mesh.bounds[1] + 0.01
        near = pts[np.all((pts >= lo) & (pts <= hi), axis=1)]
        near = near[near[:, 2] > lo[2] + 0.012]
        if len(near) >= 50:
            samples, _ = trimesh.sample.sample_surface(mesh, 20000, seed=0)
            out[o["name"]] = float(np.median(cKDTree(samples).query(near)[0]))
    return out


def check_complete(session: Path, n: int):
    rec = SessionReader(session)
    assert rec.meta["format"] == "twinpick-session/1" and rec.meta["status"] == "complete"
    for key in ("seed", "config", "versions", "started", "finished", "robot", "camera"):
        assert key in rec.meta
    assert rec.meta["config"]["objects"]["n_objects"] == n
    truth = rec.truth()
    assert len(truth["objects"]) == n
    frames = rec.frame_ids()
    for o in truth["objects"]:
        assert set(o["poses"]) == set(frames) | {"final"}
    assert [e["event"] for e in rec.events()][-1] == "end"
    s = rec.summary()
    for key in ("attempts", "successes", "success_rate", "percent_cleared", "makespan_s", "compute_s", "motion_s",
                "stages_ms", "disagreements", "truth_successes"):
        assert key in s, key
    assert s["makespan_s"] == pytest.approx(s["compute_s"] + s["motion_s"])
    # every attempt has its grasp and outcome; executed ones their steps; claims are checked against the truth
    attempted = [o for o in rec.object_ids() if rec.object_json(o, "outcome.json")]
    assert len(attempted) == s["attempts"]
    in_bin = 0
    for oid in attempted:
        out = rec.object_json(oid, "outcome.json")
        assert rec.object_json(oid, "grasp.json") is not None
        assert out["truth"]["agree"] == (out["placed"] == out["truth"]["in_bin"])
        assert out["truth"]["margin_m"] is None or out["truth"]["margin_m"] >= 0 or not out["truth"]["in_bin"]
        if out["sequence"] is not None:
            traj = rec.object_json(oid, "trajectory.json")
            assert traj["sequence"] == out["sequence"] and traj["steps"][0]["kind"] == "arm"
        in_bin += out["truth"]["in_bin"]
    assert s["truth_successes"] == in_bin
    assert len(s["disagreements"]) == sum(not rec.object_json(o, "outcome.json")["truth"]["agree"] for o in attempted)
    return s


def test_run_builtin_shapes(tmp_path):
    """The whole loop on built-in shapes: objects end in the bin, and the runner's claims are the truth."""
    out = tmp_path / "s"
    assert main(["run", "--n-objects", "3", "--seed", "7", "--out", str(out), "--quiet"]) == 0
    s = check_complete(out, 3)
    assert s["truth_successes"] >= 2 and s["claimed_placed"] == s["truth_successes"], s["failures"]
    assert not s["disagreements"]
    truth = json.loads((out / "truth.json").read_text())
    for o in truth["objects"]:
        assert not Path(o["urdf"]).is_absolute() and (out / o["urdf"]).exists()  # written into the session
    medians = depth_to_truth_medians(out)
    assert len(medians) >= 3 and max(medians.values()) <= 0.006, medians


def test_run_dev_set_is_consistent(tmp_path, ycb_dir):
    out = tmp_path / "X"
    assert main(["run", "--objects", str(ycb_dir), "--n-objects", "3", "--seed", "7", "--out", str(out), "--quiet"]) == 0
    check_complete(out, 3)
    medians = depth_to_truth_medians(out)
    assert len(medians) == 3 and max(medians.values()) <= 0.006, medians


def test_interrupted_run_is_marked_aborted(tmp_path, monkeypatch):
    from robot.world import World

    def boom(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(World, "capture", boom)
    out = tmp_path / "s"
    assert main(["run", "--n-objects", "1", "--out", str(out), "--quiet"]) == 130
    rec = SessionReader(out)
    assert rec.meta["status"] == "aborted"
    assert [e["event"] for e in rec.events()][:2] == ["start", "placed"]


def test_ctrl_c_mid_pick_leaves_a_readable_aborted_record(tmp_path, monkeypatch):
    import app.orchestrator as orch

    def interrupted(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(orch, "attempt", interrupted)
    out = tmp_path / "s"
    assert main(["run", "--n-objects", "2", "--seed", "1", "--out", str(out), "--quiet"]) == 130
    rec = SessionReader(out)
    assert rec.meta["status"] == "aborted" and rec.summary()["status"] == "aborted"
    assert rec.frame_ids() == ["000", "000_bin"] and len(rec.object_ids()) >= 1  # what was perceived is kept
    assert all("final" in o["poses"] for o in rec.truth()["objects"])


def _run_two_attempts_each(tmp_path, n_objects: int, *extra: str) -> tuple[SessionReader, dict]:
    """``twinpick run`` on built-in shapes, two attempts per object (``extra``: more arguments);
    (the record, its summary)."""
    out = tmp_path / "s"
    assert main(["run", "--n-objects", str(n_objects), "--seed", "2", "--out", str(out), "--quiet",
                 "--set", "run.max_attempts_per_object=2", "--set", "run.max_dry_attempts=2", *extra]) == 0
    rec = SessionReader(out)
    return rec, rec.summary()


def test_a_failing_stage_is_recorded_and_the_run_goes_on(tmp_path, monkeypatch):
    """A stage raising (a bug, a bad mesh) fails that attempt with its reason; the run ends normally
    after the configured retries."""
    import grasping.samplers as samplers

    def broken(*a, **k):
        raise RuntimeError("sampler exploded")
    monkeypatch.setitem(samplers.SAMPLERS, "antipodal", broken)
    rec, s = _run_two_attempts_each(tmp_path, 1)
    assert rec.meta["status"] == "complete" and s["attempts"] == 2 and s["successes"] == 0
    assert all("sampler exploded" in f["reason"] for f in s["failures"])
    # looked again before the retry (each frame with the camera over the bin's)
    assert rec.frame_ids() == ["000", "000_bin", "001", "001_bin"] and s["frames"] == 2
    assert {t["attempts"] for t in s["tracks"]} == {2}


def test_objects_that_never_register_are_tracked_by_their_masks_and_skipped(tmp_path, monkeypatch):
    """Generation failing on every object (no mesh, so no twin body): the tracks are matched by
    the masks' points, each looked at again up to the attempt limit, and the run ends normally."""
    import perception.generation as generation

    def no_mesh(*a, **k):
        raise ValueError("generation: too few points")
    monkeypatch.setitem(generation.GENERATORS, "completion", no_mesh)
    # perceived in this process: worker processes would not see the patch
    rec, s = _run_two_attempts_each(tmp_path, 2, "--set", "run.perception_workers=1")
    assert rec.meta["status"] == "complete" and s["successes"] == 0
    assert len(s["tracks"]) == 2 and {t["attempts"] for t in s["tracks"]} == {2}


def test_an_object_that_fails_before_moving_is_tried_again_once_the_scene_changed(tmp_path, monkeypatch):
    """One attempt per object (run.max_attempts_per_object=1), and the first object tried fails
    before the robot moves (as when its neighbour hides every grasp) while the other is on the
    table: it is not skipped but tried again after the other was placed, and placed."""
    import app.orchestrator as orchestrator
    from app.pick import AttemptResult
    real, tried = orchestrator.attempt, []

    def hidden_while_both_on_table(world, twin, target, **kw):
        tried.append(target)
        if len(tried) == 1:
            return AttemptResult(reason="no grasp candidates on the mesh (made so by the test)")
        return real(world, twin, target, **kw)
    monkeypatch.setattr(orchestrator, "attempt", hidden_while_both_on_table)
    out = tmp_path / "s"
    assert main(["run", "--n-objects", "2", "--seed", "0", "--out", str(out), "--quiet",
                 "--set", "run.max_attempts_per_object=1"]) == 0
    rec = SessionReader(out)
    s = rec.summary()
    first = next(t for t in s["tracks"] if tried[0] in t["objects"])
    assert s["attempts"] == 3 and first["attempts"] == 2 and first["placed"], (s["failures"], s["tracks"])
    assert s["successes"] == 2 == len(s["objects_in_bin"]), (s["failures"], s["disagreements"])
    assert [f["reason"] for f in s["failures"]] == ["no grasp candidates on the mesh (made so by the test)"]
    # each object folder records one attempt: the same perception, tried again, got a new id
    assert len([o for o in rec.object_ids() if rec.object_json(o, "outcome.json")]) == 3
    again = rec.object_json(tried[-1], "perception.json")
    assert tried[-1] != tried[0] and again["renewed_from"] == tried[0] and again["body_from"] == tried[0]
    assert again["frame"] == rec.object_json(tried[0], "perception.json")["frame"]
    assert not rec.object_json(tried[0], "outcome.json")["placed"]


def _bounce_out(monkeypatch, spots=([0.33, -0.15], [0.50, 0.08])) -> list:
    """The first placement ends with the object back on the table (moved there, as when it bounces
    out of the bin), at the one of ``spots`` (world x, y) furthest from where it stood; returns the
    list the moved object's name goes in."""
    import app.orchestrator as orchestrator
    real, moved = orchestrator.attempt, []

    def bounced_out(world, twin, target, **kw):
        res = real(world, twin, target, **kw)
        if res.placed and not moved:
            name = next(iter(world.objects))
            body = world.objects[name].body
            pos, orn = world.client.getBasePositionAndOrientation(body)
            start = np.asarray(world.objects[name].poses["000"]["position"][:2])
            spot = max(spots, key=lambda xy: np.linalg.norm(start - np.asarray(xy)))  # away from it
            world.client.resetBasePositionAndOrientation(body, [*spot, pos[2] - 0.05], orn)
            for _ in range(240):
                world.client.stepSimulation()
            moved.append(name)
        return res
    monkeypatch.setattr(orchestrator, "attempt", bounced_out)
    return moved


def test_a_placed_object_seen_back_on_the_table_is_not_claimed_placed(tmp_path, monkeypatch):
    """Without the camera over the bin: the first placement ends with the object back on the table
    (made so, :func:`_bounce_out`): the next perception sees an object of its colour and size
    where none was, so the claim is revised (not placed: no disagreement with the truth) and it is
    tried again."""
    moved = _bounce_out(monkeypatch)
    out = tmp_path / "s"
    assert main(["run", "--n-objects", "1", "--seed", "0", "--out", str(out), "--quiet",
                 "--set", "camera.bin_camera.enabled=false"]) == 0
    rec = SessionReader(out)
    s = rec.summary()
    assert moved and s["attempts"] == 2 and s["claimed_placed"] == 1 == s["truth_successes"], s["failures"]
    assert s["disagreements"] == [] and len(s["objects_in_bin"]) == 1
    first = rec.object_json(s["failures"][0]["object"], "outcome.json")
    assert not first["placed"] and first["revised"]["placed"] and "seen on the table" in first["reason"]
    assert any(e["event"] == "revised" for e in rec.events())


def test_a_placement_the_camera_over_the_bin_shows_is_not_revised_by_a_look_alike_on_the_table(tmp_path, monkeypatch):
    """Both frames are taken together: where the camera over the bin shows the object arrive (made
    so here, though it bounced out), an object of its colour and size newly seen on the table is
    taken for another one, and the claim stands (a disagreement with the truth, which this test
    makes; in the records the look-alike was another object every time). Without that camera's
    word the same scene is revised (the test above)."""
    import app.orchestrator as orchestrator
    moved = _bounce_out(monkeypatch)
    asked = []
    real_seen_again = orchestrator.Runner._seen_again
    monkeypatch.setattr(orchestrator.Runner, "_bin_seen",
                        lambda self, oid, before: {"pixels": 5000, "needed": 500, "across_wall": 0, "in_bin": True})
    monkeypatch.setattr(orchestrator.Runner, "_seen_again",
                        lambda self, *a: asked.append(a[1]) or real_seen_again(self, *a))
    out = tmp_path / "s"
    assert main(["run", "--n-objects", "1", "--seed", "0", "--out", str(out), "--quiet"]) == 0
    rec = SessionReader(out)
    s = rec.summary()
    # the look-alike is tried as an object of its own, and placed
    assert moved and s["attempts"] == 2 and s["claimed_placed"] == 2 and s["truth_successes"] == 1
    first = s["disagreements"]
    assert len(first) == 1 and first[0]["placed"] and not first[0]["truth_placed"]
    assert "revised" not in rec.object_json(first[0]["object"], "outcome.json")
    assert first[0]["object"] not in asked  # never matched to a look-alike
    assert not any(e["event"] == "revised" for e in rec.events())


def test_a_placement_the_camera_over_the_bin_does_not_show_is_revised(tmp_path, monkeypatch):
    """With the camera over the bin (the default): the object bounced out onto the table (made so)
    never shows in the bin, so the claim is revised by that camera's frame; it is tried again and
    placed; no disagreement. Its frames are recorded beside the main camera's."""
    moved = _bounce_out(monkeypatch)
    out = tmp_path / "s"
    assert main(["run", "--n-objects", "1", "--seed", "0", "--out", str(out), "--quiet"]) == 0
    rec = SessionReader(out)
    s = rec.summary()
    assert moved and s["attempts"] == 2 and s["claimed_placed"] == 1 == s["truth_successes"], s["failures"]
    assert s["disagreements"] == []
    first = rec.object_json(s["failures"][0]["object"], "outcome.json")
    assert not first["placed"] and first["revised"]["placed"] and "camera over the bin" in first["reason"]
    assert first["bin_seen"]["pixels"] < first["bin_seen"]["needed"]
    second = rec.object_json(next(o for o in rec.object_ids() if rec.object_json(o, "outcome.json")
                                  and rec.object_json(o, "outcome.json")["placed"]), "outcome.json")
    assert second["bin_seen"]["in_bin"] and second["bin_seen"]["pixels"] >= second["bin_seen"]["needed"]
    bins = [f for f in rec.frame_ids() if f.endswith("_bin")]
    assert bins and all(rec.frame(f)["camera"] == "bin" for f in bins)
    assert rec.frame("000")["camera"] == "main" and f"{rec.frame_ids()[0]}_bin" in bins


def _seen_partly(monkeypatch) -> None:
    """The camera over the bin sees a quarter of what an arrival needs of each object (made so:
    its smallest silhouette asked four times over), its middle where it truly saw it."""
    import app.orchestrator as orchestrator
    real = orchestrator.Runner._bin_seen

    def partly(self, oid, before):
        seen = real(self, oid, before)
        if seen is not None and seen["pixels"] >= seen["needed"]:
            seen.update(needed=4 * (seen["pixels"] + seen["across_wall"]), in_bin=False)
        return seen
    monkeypatch.setattr(orchestrator.Runner, "_bin_seen", partly)


def test_a_placement_seen_only_partly_in_the_bin_and_not_on_the_table_lies_hidden_in_it(tmp_path, monkeypatch):
    """The camera over the bin sees a quarter of what it asks of an arrival (made so): the claim is
    revised (not seen in the bin), but the next perception does not see the object on the table,
    so it lies hidden in the bin: placed again, a success, no disagreement, a twin body in the bin.
    With ``run.bin_hidden_fraction=0`` the same scene stays revised: a disagreement."""
    _seen_partly(monkeypatch)
    for fraction, hidden in ((0.1, True), (0.0, False)):
        out = tmp_path / f"s{fraction}"
        assert main(["run", "--n-objects", "1", "--seed", "0", "--out", str(out), "--quiet",
                     "--set", f"run.bin_hidden_fraction={fraction}"]) == 0
        rec = SessionReader(out)
        s = rec.summary()
        oid = rec.object_ids()[0]
        outcome = rec.object_json(oid, "outcome.json")
        assert s["attempts"] == 1 and s["truth_successes"] == 1, s["failures"]
        assert outcome["bin_seen"]["pixels"] < outcome["bin_seen"]["needed"] and not outcome["bin_seen"]["in_bin"]
        if hidden:
            assert s["claimed_placed"] == 1 and s["disagreements"] == []
            assert s["successes"] == 1 - s["collisions"]  # a success unless the arm touched something
            assert outcome["placed"] and "camera over the bin" not in outcome["reason"] and outcome["truth"]["agree"]
            assert outcome["revised"]["placed"] is False and "camera over the bin" in outcome["revised"]["reason"]
            assert "hidden" in outcome["notes"][-1]
            assert [e["placed"] for e in rec.events() if e["event"] == "revised"] == [False, True]
            assert any(e["event"] == "in_bin" and e["object"] == oid for e in rec.events())
        else:
            assert s["claimed_placed"] == 0 and len(s["disagreements"]) == 1
            assert not outcome["placed"] and "camera over the bin" in outcome["reason"]


def test_a_placement_seen_only_partly_in_the_bin_that_lies_on_the_table_is_no_placement(tmp_path, monkeypatch):
    """The object bounced out onto the table (made so) and the camera over the bin saw some of its
    colours arrive (made so): seen on the table again, it is no placement; tried again and placed."""
    moved = _bounce_out(monkeypatch)
    import app.orchestrator as orchestrator
    monkeypatch.setattr(orchestrator.Runner, "_bin_seen",
                        lambda self, oid, before: {"pixels": 3000, "needed": 4000, "across_wall": 0,
                                                   "centre_m": [0.0, 0.0, 0.03], "in_bin": False})
    out = tmp_path / "s"
    assert main(["run", "--n-objects", "1", "--seed", "0", "--out", str(out), "--quiet",
                 "--set", "run.max_attempts=2"]) == 0
    rec = SessionReader(out)
    s = rec.summary()
    first_oid = s["failures"][0]["object"]
    first = rec.object_json(first_oid, "outcome.json")
    assert moved and not first["placed"] and "camera over the bin" in first["reason"]
    assert not first["truth"]["in_bin"] and first["truth"]["agree"]
    assert not any(e["event"] == "revised" and e["placed"] and e["object"] == first_oid for e in rec.events())
    # the second placement, truly in the bin and as partly seen, is not on the table: hidden in the bin
    assert s["claimed_placed"] == 1 == s["truth_successes"] and s["disagreements"] == []


def test_an_object_fallen_beside_the_bin_is_perceived_there_by_the_camera_over_it_and_placed(tmp_path, monkeypatch):
    """The first placement ends with the object on the table beside the bin's -x wall (made so),
    outside the main camera's view: the camera over the bin does not show it in the bin (revised)
    and shows it beside it, where it is perceived (in that camera's frame) and picked again."""
    moved = _bounce_out(monkeypatch, spots=([-0.075, 0.40],))
    out = tmp_path / "s"
    assert main(["run", "--n-objects", "1", "--seed", "0", "--out", str(out), "--quiet"]) == 0
    rec = SessionReader(out)
    s = rec.summary()
    assert moved and s["attempts"] == 2 and s["claimed_placed"] == 1 == s["truth_successes"], s["failures"]
    assert s["disagreements"] == [] and len(s["objects_in_bin"]) == 1
    first, second = (o for o in rec.object_ids() if rec.object_json(o, "outcome.json"))
    assert "camera over the bin" in rec.object_json(first, "outcome.json")["reason"]
    p = rec.object_json(second, "perception.json")
    assert p["frame"].endswith("_bin") and rec.frame(p["frame"])["camera"] == "bin"
    assert rec.object_json(second, "outcome.json")["placed"] and rec.mask(second).shape == (480, 640)
    assert any(e["event"] == "beside_bin" and e["objects"] == 1 for e in rec.events())
    from app.replay import rerun_perception  # perceives the bin's frame as the runner did: the same mesh
    again = rerun_perception(out, [], tmp_path / "again")
    row = next(r for r in again["objects"] if r["recorded"]["object_id"] == second)
    assert row["frame"] == p["frame"] and row["rerun"]["ok"]
    assert row["rerun"]["chamfer_mm"] == pytest.approx(row["recorded"]["chamfer_mm"], abs=1e-6)


def _dropped_on_the_way(monkeypatch, *, bin_change_px: int) -> None:
    """Every placement reports a drop during the transfer instead (the object lies in the bin), and
    the main camera's part of the bin changed by ``bin_change_px``."""
    import app.orchestrator as orchestrator
    real = orchestrator.attempt

    def dropped_on_the_way(world, twin, target, **kw):
        res = real(world, twin, target, **kw)
        if res.placed:
            res.placed, res.reason = False, "dropped during the transfer (made so by the test)"
            res.T_world_released = None  # a drop: where it went is not known
        return res
    monkeypatch.setattr(orchestrator, "attempt", dropped_on_the_way)
    monkeypatch.setattr(orchestrator.Runner, "_bin_change", lambda self: bin_change_px)


def test_an_object_dropped_into_the_bin_during_the_transfer_is_claimed_placed(tmp_path, monkeypatch):
    """Without the camera over the bin: the attempt reports a drop during the transfer while the object is in the bin (made so
    here); the camera's part of the bin changed (made so) and the object is no longer on the
    table: the claim is revised to placed, no disagreement, and the object is not tried again.
    With the change below ``run.bin_drop_pixels`` the claim stays a drop (a disagreement)."""
    _dropped_on_the_way(monkeypatch, bin_change_px=5000)
    for limit, revised in ((1500, True), (100000, False)):
        out = tmp_path / f"s{limit}"
        assert main(["run", "--n-objects", "1", "--seed", "0", "--out", str(out), "--quiet",
                     "--set", f"run.bin_drop_pixels={limit}", "--set", "camera.bin_camera.enabled=false"]) == 0
        rec = SessionReader(out)
        s = rec.summary()
        assert s["attempts"] == 1 and s["truth_successes"] == 1 and len(s["objects_in_bin"]) == 1, s["failures"]
        oid = rec.object_ids()[0]
        outcome = rec.object_json(oid, "outcome.json")
        if revised:
            assert s["claimed_placed"] == 1 and s["disagreements"] == [] and s["successes"] == 0
            assert outcome["placed"] and outcome["revised"]["placed"] is False
            assert any(e["event"] == "revised" and e["placed"] for e in rec.events())
        else:
            assert s["claimed_placed"] == 0 and len(s["disagreements"]) == 1
            assert not outcome["placed"] and "revised" not in outcome


def test_a_drop_the_camera_over_the_bin_shows_in_it_is_claimed_placed(tmp_path, monkeypatch):
    """The attempt reports a drop during the transfer while the object is in the bin (made so), and
    the main camera's part of the bin did not change (made so): the camera over the bin shows it
    arrive, so the claim is revised to placed; no disagreement."""
    _dropped_on_the_way(monkeypatch, bin_change_px=0)
    out = tmp_path / "s"
    assert main(["run", "--n-objects", "1", "--seed", "0", "--out", str(out), "--quiet"]) == 0
    rec = SessionReader(out)
    s = rec.summary()
    outcome = rec.object_json(rec.object_ids()[0], "outcome.json")
    assert s["attempts"] == 1 and s["truth_successes"] == 1 and s["disagreements"] == [] and s["successes"] == 0
    assert outcome["placed"] and outcome["revised"]["placed"] is False and outcome["bin_seen"]["in_bin"]
    assert "camera over the bin" in outcome["notes"][-1]


def test_an_object_wedged_in_the_open_hand_that_left_it_on_the_way_home_is_claimed_placed(tmp_path, monkeypatch):
    """Without the camera over the bin: wedged in the open hand after the release (made so), gone from it at home and not seen on
    the table (it is in the bin): claimed placed, though the camera's part of the bin did not
    change (made so); still in the hand at home (made so), it stays no placement."""
    import app.orchestrator as orchestrator
    real = orchestrator.attempt
    left = {}

    def wedged(world, twin, target, **kw):
        res = real(world, twin, target, **kw)
        if res.placed:
            res.placed, res.reason = False, "the object stayed in the hand after the release (made so by the test)"
            res.left_on_way_home = left["home"]
        return res
    monkeypatch.setattr(orchestrator, "attempt", wedged)
    monkeypatch.setattr(orchestrator.Runner, "_bin_change", lambda self: 0)
    for gone in (True, False):
        left["home"] = gone
        out = tmp_path / f"s{gone}"
        assert main(["run", "--n-objects", "1", "--seed", "0", "--out", str(out), "--quiet",
                     "--set", "camera.bin_camera.enabled=false"]) == 0
        rec = SessionReader(out)
        s = rec.summary()
        outcome = rec.object_json(rec.object_ids()[0], "outcome.json")
        assert s["truth_successes"] == 1 and outcome["placed"] is gone
        assert (s["disagreements"] == []) is gone and s["claimed_placed"] == int(gone)


def test_a_dropped_object_seen_on_the_table_again_is_no_placement_whatever_the_bin_shows(tmp_path, monkeypatch):
    """A drop during the transfer (made so) while the camera's part of the bin changed (made so),
    the object lying on the table afterwards, a new track of its colour and size (made so: put
    back on the table 10 cm from where it stood): no placement; tried again and placed."""
    import app.orchestrator as orchestrator
    real, calls = orchestrator.attempt, []

    def dropped_back_on_the_table(world, twin, target, **kw):
        name = next(iter(world.objects))
        T0 = world.object_pose(name)
        res = real(world, twin, target, **kw)
        calls.append(target)
        if res.placed and len(calls) == 1:
            T = T0.copy()  # 10 cm from where it stood, toward the workspace's middle: a new track
            middle = np.array([np.mean(world.config.world.workspace_x), np.mean(world.config.world.workspace_y)])
            T[:2, 3] += 0.1 * (middle - T0[:2, 3]) / np.linalg.norm(middle - T0[:2, 3])
            world.set_object_pose(name, T)
            world.step(60)
            res.placed, res.reason = False, "dropped during the transfer (made so by the test)"
        return res
    monkeypatch.setattr(orchestrator, "attempt", dropped_back_on_the_table)
    monkeypatch.setattr(orchestrator.Runner, "_bin_change", lambda self: 5000)
    out = tmp_path / "s"
    assert main(["run", "--n-objects", "1", "--seed", "0", "--out", str(out), "--quiet"]) == 0
    rec = SessionReader(out)
    s = rec.summary()
    first = rec.object_json(calls[0], "outcome.json")
    assert not first["placed"] and "revised" not in first
    assert len(calls) == 2 and s["claimed_placed"] == 1 == s["truth_successes"] and s["disagreements"] == []


def _transfers_stop_short(monkeypatch, n_stops: int, fraction: float, final_error: float = 0.5) -> None:
    """The first ``n_stops`` transfers run ``fraction`` of their trajectory and report a following
    error, ``final_error`` rad from their goal."""
    import app.pick
    from robot.planning import Trajectory
    from robot.steps import Step
    real, stops = app.pick.execute_step, [0]

    def stopping(world, step, *args, **kw):
        if step.name != "transfer" or stops[0] >= n_stops:
            return real(world, step, *args, **kw)
        stops[0] += 1
        tr = step.trajectory
        k = max(2, int(fraction * len(tr.times)))
        short = Trajectory(tr.times[:k], tr.positions[:k], 0 * tr.velocities[:k], 0 * tr.accelerations[:k], tr.method)
        o = real(world, Step.arm("transfer", short, carrying=step.carrying), *args, **kw)
        o.success, o.reason = False, "tracking error 0.400 rad > 0.3 rad (made so by the test)"
        o.details["final_error_rad"] = final_error
        return o
    monkeypatch.setattr(app.pick, "execute_step", stopping)


def test_a_transfer_that_stops_on_the_way_is_planned_again_from_there(tmp_path, monkeypatch):
    _transfers_stop_short(monkeypatch, 1, 0.4)
    out = tmp_path / "s"
    assert main(["run", "--n-objects", "1", "--seed", "0", "--out", str(out), "--quiet"]) == 0
    rec = SessionReader(out)
    s = rec.summary()
    assert s["attempts"] == 1 and s["claimed_placed"] == 1 == s["truth_successes"] and s["disagreements"] == []
    oid = rec.object_ids()[0]
    names = [st["name"] for st in rec.object_json(oid, "trajectory.json")["steps"]]
    assert names.count("transfer") == 2 and names.index("lower_into_bin") > names.index("transfer") + 1
    assert any("planned again" in n for n in rec.object_json(oid, "outcome.json")["notes"])


def test_a_transfer_that_only_did_not_settle_at_its_goal_arrived(tmp_path, monkeypatch):
    """Not settled 0.02 rad from the goal (the load pressing on the pile): lowered from there, no
    second transfer."""
    _transfers_stop_short(monkeypatch, 1, 1.0, final_error=0.02)
    out = tmp_path / "s"
    assert main(["run", "--n-objects", "1", "--seed", "0", "--out", str(out), "--quiet"]) == 0
    rec = SessionReader(out)
    s = rec.summary()
    assert s["attempts"] == 1 and s["claimed_placed"] == 1 == s["truth_successes"]
    names = [st["name"] for st in rec.object_json(rec.object_ids()[0], "trajectory.json")["steps"]]
    assert names.count("transfer") == 1 and names[names.index("transfer") + 1] == "lower_into_bin"


def test_a_transfer_that_stops_short_of_the_bin_twice_is_no_placement(tmp_path, monkeypatch):
    """Let go where it stopped, the object is not claimed placed (it was claimed before: released
    wherever the arm stood); it is perceived again and the next attempt places it."""
    from app.pick import TRANSFER_STOPPED
    _transfers_stop_short(monkeypatch, 2, 0.15)  # over the table
    out = tmp_path / "s"
    assert main(["run", "--n-objects", "1", "--seed", "0", "--out", str(out), "--quiet"]) == 0
    rec = SessionReader(out)
    s = rec.summary()
    assert s["disagreements"] == [] and s["claimed_placed"] == 1 == s["truth_successes"], s["failures"]
    first = rec.object_json(rec.object_ids()[0], "outcome.json")
    assert first["reason"].startswith(TRANSFER_STOPPED) and not first["placed"] and first["picked"]
    names = [st["name"] for st in rec.object_json(rec.object_ids()[0], "trajectory.json")["steps"]]
    assert "lower_into_bin" not in names and names[names.index("transfer", names.index("transfer") + 1) + 1] == "open"


def test_a_body_whose_parts_hide_the_grasps_is_decomposed_again_and_picked(tmp_path, monkeypatch):
    """No grasp valid at first, each refused only by the target's convex parts while its mesh is
    clear (made so here): the runner decomposes the body again, finer, in place of the old one
    (body/ keeps one URDF), validates again, the refused grasps among the new samples, and picks it."""
    from grasping.validation import GraspValidator
    plain, calls, given = GraspValidator.validate, [], []

    def first_refused(self, grasps, twin, target, **kw):
        given.append(list(grasps))  # kept alive: ids stay unique
        results = plain(self, grasps, twin, target, **kw)
        if not calls:
            for r in results:
                r.checks.update(collision=False, reachable=None, physics=None)
                r.info["collision_contacts"] = [["left_finger", target]]
        calls.append(target)
        return results
    monkeypatch.setattr(GraspValidator, "validate", first_refused)
    write_builtin_set(tmp_path / "objects", ["mustard_bottle"])  # not convex: CoACD finds parts
    out = tmp_path / "s"
    assert main(["run", "--objects", str(tmp_path / "objects"), "--n-objects", "1", "--seed", "1", "--out", str(out),
                 "--quiet", "--set", "bodies.decomposition=hull"]) == 0
    rec = SessionReader(out)
    s = rec.summary()
    assert s["successes"] == 1 and len(calls) >= 2 and calls[0] == calls[1], (s["failures"], calls)
    hidden_again = {id(g) for g in given[0]} & {id(g) for g in given[1]}  # the same Grasp objects, not look-alikes
    assert hidden_again and len(given[1]) > len(hidden_again), (len(given[0]), len(given[1]), len(hidden_again))
    refined = [e for e in rec.events() if e["event"] == "refined"]
    assert len(refined) == 1 and refined[0]["object"] == calls[0]
    outcome = rec.object_json(calls[0], "outcome.json")
    assert outcome["placed"] and any("decomposed again at CoACD threshold" in n for n in outcome["notes"])
    assert len(list((out / "objects" / calls[0] / "body").glob("*.urdf"))) == 1


def _first_validation_unreachable(monkeypatch) -> list[str]:
    """Make every candidate of the run's first grasp validation unreachable; returns the targets
    validated, in order (the first is the object that failed)."""
    from grasping.validation import GraspValidator
    plain, calls = GraspValidator.validate, []

    def first_unreachable(self, grasps, twin, target, **kw):
        results = plain(self, grasps, twin, target, **kw)
        if not calls:
            for r in results:
                r.checks.update(collision=True, reachable=False, physics=None)
                r.reason = "made unreachable by the test"
        calls.append(target)
        return results
    monkeypatch.setattr(GraspValidator, "validate", first_unreachable)
    return calls


def test_an_object_no_grasp_can_take_is_pushed_toward_the_middle_once_and_tried_again(tmp_path, monkeypatch):
    """No grasp valid on the first try (made so here: every candidate unreachable): the closed hand
    pushes the object toward the workspace's middle (down, along the table, up), the runner
    perceives it where it went and picks it; the push is an attempt of its own, recorded with its
    steps."""
    calls = _first_validation_unreachable(monkeypatch)
    out = tmp_path / "s"
    assert main(["run", "--n-objects", "1", "--seed", "0", "--out", str(out), "--quiet",
                 "--set", "run.push_min_offset=0.0", "--set", "run.physics_fallback=false"]) == 0
    rec = SessionReader(out)
    s = rec.summary()
    first = rec.object_json(calls[0], "outcome.json")
    assert "pushed" in first["reason"] and not first["placed"], first
    steps = [st["name"] for st in rec.object_json(calls[0], "trajectory.json")["steps"]]
    assert steps[:5] == ["close", "to_prepush", "push_down", "push_aside", "push_rise"] and steps[-1] == "home", steps
    later = [o for o in rec.object_ids() if o != calls[0]]
    assert s["truth_successes"] == 1 and s["attempts"] == 2 and len(later) == 1, s["failures"]
    before, after = (trimesh.load(out / "objects" / o / "mesh_world.obj", force="mesh").bounds.mean(axis=0)
                     for o in (calls[0], later[0]))
    from app.config import load_config
    w = load_config(None, []).world
    middle = np.array([np.mean(w.workspace_x), np.mean(w.workspace_y)])
    assert np.linalg.norm(middle - after[:2]) < np.linalg.norm(middle - before[:2]) - 0.03, (before, after)


def test_a_push_is_no_grasp_attempt_of_the_objects_allowance():
    """A push readies a grasp: three pushes had used up a far mustard's three attempts and it was
    never grasped where the last push left it. Pushes count in all attempts, grasps in both."""
    from app.orchestrator import RunConfig, Runner, Track
    r = object.__new__(Runner)
    r.rc, r.sequence = RunConfig(max_attempts_per_object=3, max_attempts_per_object_in_all=8), 0
    t = Track(0, np.zeros(2), object_id="obj_000", target=True)
    for _ in range(3):
        t.attempts += 1
        r._count_attempt(t, moved=True, pushed=True)
        r.sequence += 1
    assert r._has_attempts_left(t) and t.executed == 0
    for _ in range(3):
        t.attempts += 1
        r._count_attempt(t, moved=True)
    assert not r._has_attempts_left(t) and t.executed == 3


def test_where_the_hand_cannot_get_behind_an_object_it_drags_it_pressing_on_its_top(tmp_path, monkeypatch):
    """As above, with the push from behind out of reach (made so here: its start 2 m away): the
    closed hand comes down on the object's top, presses into it and drags it toward the middle;
    the runner perceives it there and picks it."""
    import app.pick
    calls = _first_validation_unreachable(monkeypatch)
    push_start = app.pick.push_start

    def out_of_reach(*a, **kw):
        p = push_start(*a, **kw)
        if p is not None:
            p.T_start[0, 3] += 2.0
        return p
    monkeypatch.setattr(app.pick, "push_start", out_of_reach)
    out = tmp_path / "s"
    assert main(["run", "--n-objects", "1", "--seed", "0", "--out", str(out), "--quiet",
                 "--set", "run.push_min_offset=0.0", "--set", "run.physics_fallback=false"]) == 0
    rec = SessionReader(out)
    first = rec.object_json(calls[0], "outcome.json")
    assert "dragged" in first["reason"] and not first["placed"], first
    later = [o for o in rec.object_ids() if o != calls[0]]
    assert rec.summary()["truth_successes"] == 1 and len(later) == 1, rec.summary()["failures"]
    before, after = (trimesh.load(out / "objects" / o / "mesh_world.obj", force="mesh").bounds.mean(axis=0)
                     for o in (calls[0], later[0]))
    from app.config import load_config
    w = load_config(None, []).world
    middle = np.array([np.mean(w.workspace_x), np.mean(w.workspace_y)])
    assert np.linalg.norm(middle - after[:2]) < np.linalg.norm(middle - before[:2]) - 0.03, (before, after)


def test_after_an_object_fell_from_the_hand_its_next_trials_weigh_it_heavier(tmp_path, monkeypatch):
    """The first attempt reports a drop during the lift (made so here, without moving): the runner
    raises the twin's mass guess for that object by run.drop_mass_factor, and the physics trial of
    its next grasps runs with the heavier body."""
    import app.orchestrator
    from app.pick import AttemptResult
    from grasping.validation import GraspValidator
    real, masses = app.orchestrator.attempt, []

    def first_drops(world, twin, oid, **kw):
        if not masses:
            masses.append(twin.client.getDynamicsInfo(twin.body_id(oid), -1)[0])
            return AttemptResult(picked=False, reason="dropped during the lift")  # as attempt() has it
        return real(world, twin, oid, **kw)
    monkeypatch.setattr(app.orchestrator, "attempt", first_drops)
    plain = GraspValidator._physics

    def weighed(self, r, twin, target):
        masses.append(twin.client.getDynamicsInfo(twin.body_id(target), -1)[0])
        return plain(self, r, twin, target)
    monkeypatch.setattr(GraspValidator, "_physics", weighed)
    out = tmp_path / "s"
    assert main(["run", "--n-objects", "1", "--seed", "0", "--out", str(out), "--quiet",
                 "--set", "run.drop_mass_factor=3"]) == 0
    assert len(masses) > 1 and masses[1] == pytest.approx(3 * masses[0], rel=0.2), masses  # a new body, as heavy
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    assert any(e["event"] == "heavier" and e["factor"] == 3 for e in events)
    assert SessionReader(out).summary()["truth_successes"] == 1


def test_bad_input_is_one_clear_error(tmp_path, capsys):
    assert main(["run", "--objects", str(tmp_path / "none"), "--out", str(tmp_path / "s")]) == 2
    assert "not a folder" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()
    assert main(["run", "--set", "camera.width=big", "--out", str(tmp_path / "s")]) == 2
    assert "camera.width" in capsys.readouterr().err
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("keep me")
    assert main(["run", "--out", str(tmp_path / "full"), "--quiet"]) == 2
    assert (tmp_path / "full" / "x").read_text() == "keep me"


def test_help_everywhere():
    for args in (["--help"], ["run", "--help"], ["bench", "pick", "--help"]):
        r = subprocess.run([sys.executable, "-m", "app.cli", *args], capture_output=True, text=True)
        assert r.returncode == 0 and "usage: twinpick" in r.stdout


def test_batches_are_placed_once_the_table_is_cleared(tmp_path):
    out = tmp_path / "s"
    assert main(["run", "--n-objects", "2", "--seed", "0", "--out", str(out), "--quiet",
                 "--set", "objects.batch=1"]) == 0
    rec = SessionReader(out)
    placed = [e for e in rec.events() if e["event"] == "placed"]
    assert [len(e["names"]) for e in placed] == [1, 1]
    first, second = rec.truth()["objects"]
    assert "000" in first["poses"] and "000" not in second["poses"]  # not on the table at the start
    s = rec.summary()
    assert s["objects_on_table"] == 2 and s["claimed_placed"] == s["truth_successes"]


def test_the_truth_judge_takes_the_object_the_gripper_closed_on():
    from types import SimpleNamespace

    from app.orchestrator import _TruthJudge
    from app.pick import AttemptResult
    from robot.steps import Step, StepOutcome
    world = SimpleNamespace(objects={"YcbBanana": SimpleNamespace(body=4), "YcbChipsCan": SimpleNamespace(body=7)})
    judge = _TruthJudge(world)
    res = AttemptResult()
    assert judge.held(res) is None  # nothing moved
    res.steps = [Step.gripper("close"), Step.gripper("open")]
    res.outcomes = [StepOutcome("close", "gripper", True, 0.1, True, "", {"holding_body": 7}),
                    StepOutcome("open", "gripper", True, 0.1, False, "", {"holding_body": None})]
    assert judge.held(res) == "YcbChipsCan"
    res.outcomes[0] = StepOutcome("close", "gripper", True, 0.1, False, "", {"holding_body": None})
    assert judge.held(res) is None  # a miss


def test_an_object_seen_in_the_bin_is_no_target():
    """An object the camera sees sticking out of the bin (its mesh centre in the calibrated bin,
    or held in the air across its wall) was placed already: not a target; one on the table, or
    one that failed perception, is."""
    import trimesh

    from app.config import Config
    from app.orchestrator import lying_in_bin
    from app.perceive import PerceivedObject
    from perception.types import Detection, RegisteredMesh
    from robot.scene import build_static_scene
    scene = build_static_scene(Config().world)

    def at(xyz, ok=True):
        mesh = trimesh.creation.box([0.05, 0.05, 0.1]).apply_translation(xyz)
        reg = RegisteredMesh(mesh, 1.0, np.eye(4), 1.0 if ok else 0.1, 0.001, success=ok)
        return PerceivedObject(Detection("red object", 0.9, np.zeros(4, int), np.ones((4, 4), bool)), registered=reg)
    bin_centre = scene.T_world_bin[:3, 3]
    objs = [at(bin_centre + [0.1, 0.05, 0.08]), at([0.45, -0.05, scene.table_height + 0.05]),
            at(bin_centre + [0.0, 0.0, 0.08], ok=False), at(bin_centre + [0.0, 0.0, 0.5])]
    assert lying_in_bin(objs, scene) == {0}
    # a handle over the front (-y) wall, held up in the air beside it by what lies in the bin
    front = float(scene.T_world_bin[1, 3] - scene.bin_inner_extents[1] / 2 - scene.bin_wall_thickness)
    handle = at([bin_centre[0], front - 0.02, scene.T_world_bin[2, 3] + 0.14])
    handle.points = np.asarray(handle.registered.mesh.vertices)
    on_table = at([bin_centre[0], front - 0.02, scene.table_height + 0.05])  # lower than the rim
    assert lying_in_bin([handle, on_table], scene) == {0}


def test_of_the_objects_clear_of_their_neighbours_the_biggest_is_taken_first():
    """Bin packing: among targets clear of every neighbour by run.big_first_gap the biggest
    (bounding box) goes first, to lie on the bin's floor; then the rest, most free-standing first."""
    from types import SimpleNamespace
    from app.orchestrator import RunConfig, Runner, Track
    sizes = {"small": (0.06, 0.06, 0.06), "big": (0.2, 0.16, 0.07), "mid": (0.1, 0.1, 0.1), "boxed": (0.3, 0.3, 0.3)}
    gaps = {"small": 0.2, "big": 0.05, "mid": 0.1, "boxed": 0.01}
    r = object.__new__(Runner)
    r.rc, r.sequence, r.attempted = RunConfig(), 0, set()
    r.tracks = [Track(i, np.zeros(2), object_id=n) for i, n in enumerate(sizes)]
    r.perceived = {n: SimpleNamespace(registered=SimpleNamespace(mesh=SimpleNamespace(extents=np.array(e))))
                   for n, e in sizes.items()}
    r._blocked, r._clearance = (lambda oid: False), (lambda oid: gaps[oid])
    r._footprint_length, r._bin_width = (lambda oid: 0.1), (lambda: 0.24)  # none longer than the bin is wide
    assert [t.object_id for t in r.candidates()] == ["big", "mid", "small", "boxed"]
    r.rc = RunConfig(big_first_gap=0.0)
    assert [t.object_id for t in r.candidates()] == ["small", "mid", "big", "boxed"]


def test_an_object_longer_than_the_bin_is_wide_is_taken_first():
    """A hammer (33 x 13 cm lying, turned 30 deg on the table) fits the 40 x 28 cm bin only along its
    length (24 cm across, less the wall gaps): clear of its neighbours, it goes before a bigger box
    and a free-standing can take up that length; with run.long_first off, after the box; among
    its neighbours, after both (taken from among them, a hammer knocked them over)."""
    from types import SimpleNamespace
    import trimesh
    from app.config import Config
    from app.orchestrator import RunConfig, Runner, Track
    from robot.scene import build_static_scene

    def mesh(extents, yaw=0.0):
        m = trimesh.creation.box(extents)
        m.apply_transform(trimesh.transformations.rotation_matrix(yaw, [0, 0, 1]))
        return m.apply_translation([0.4, 0.0, 0.8])
    meshes = {"hammer": mesh((0.334, 0.129, 0.034), np.deg2rad(30)), "box": mesh((0.22, 0.2, 0.12)),
              "can": mesh((0.1, 0.1, 0.14))}
    gaps = {"hammer": 0.04, "box": 0.05, "can": 0.2}
    r = object.__new__(Runner)
    r.rc, r.sequence, r.attempted = RunConfig(), 0, set()
    r.tracks = [Track(i, np.zeros(2), object_id=n) for i, n in enumerate(meshes)]
    r.perceived = {n: SimpleNamespace(registered=SimpleNamespace(mesh=m)) for n, m in meshes.items()}
    r.twin = SimpleNamespace(scene=build_static_scene(Config().world))
    r._blocked, r._clearance = (lambda oid: False), (lambda oid: gaps[oid])
    assert r._footprint_length("hammer") == pytest.approx(0.334, abs=1e-3)  # turned, not its box along x, y
    assert r._bin_width() == pytest.approx(0.28 - 2 * r.rc.place_wall_gap)
    assert [t.object_id for t in r.candidates()] == ["hammer", "box", "can"]
    r.rc = RunConfig(long_first=False)
    assert [t.object_id for t in r.candidates()] == ["box", "hammer", "can"]
    r.rc, gaps["hammer"] = RunConfig(), 0.01
    assert [t.object_id for t in r.candidates()] == ["box", "can", "hammer"]


def test_an_object_whose_push_waits_is_tried_after_the_others():
    """A push left undone for a neighbour in the way (app.pick.push_aside's ``wait``) puts the
    object after every other candidate, however big or free-standing it is."""
    from types import SimpleNamespace
    from app.orchestrator import RunConfig, Runner, Track
    r = object.__new__(Runner)
    r.rc, r.sequence, r.attempted = RunConfig(), 0, set()
    tracks = [Track(i, np.zeros(2), object_id=f"obj_{i:03d}", target=True) for i in range(3)]
    r.tracks = tracks
    size = {"obj_000": 0.3, "obj_001": 0.1, "obj_002": 0.2}
    r.perceived = {o: SimpleNamespace(registered=SimpleNamespace(mesh=SimpleNamespace(extents=[s, s, s])))
                   for o, s in size.items()}
    r._clearance = lambda oid: 1.0  # all free-standing: the biggest first
    r._blocked = lambda oid: False
    r.rc = RunConfig(long_first=False)
    assert [t.id for t in r.candidates()] == [0, 2, 1]
    tracks[0].waiting = True
    assert [t.id for t in r.candidates()] == [2, 1, 0]


def test_a_grasp_that_missed_is_remembered_and_handed_to_the_next_attempt(tmp_path, monkeypatch):
    """The runner keeps each grasp that missed an object (or lost it in the lift) with its track
    and hands them to its later attempts, which try grasps like them last (app.pick.like_failed)."""
    import app.orchestrator
    from app.pick import AttemptResult, grasp_in_object
    from grasping.grasp import Grasp
    from grasping.validation import GraspResult
    from robot.arm import top_down
    real, calls = app.orchestrator.attempt, []

    def first_misses(world, twin, target, **kw):
        calls.append((target, list(kw["failed_grasps"]), kw["mesh_world"]))
        if len(calls) == 1:
            c = kw["mesh_world"].bounds.mean(axis=0)
            g = Grasp(top_down(c, 0.4), 0.04, 1.0, np.zeros((2, 3)))
            return AttemptResult(reason="missed: the gripper closed without holding anything",
                                 grasp=GraspResult(g, checks={"collision": True, "reachable": True, "physics": True}))
        return real(world, twin, target, **kw)
    monkeypatch.setattr(app.orchestrator, "attempt", first_misses)
    out = tmp_path / "s"
    assert main(["run", "--n-objects", "1", "--seed", "0", "--out", str(out), "--quiet"]) == 0
    assert len(calls) >= 2 and calls[0][1] == []
    (off, a, c), = calls[1][1]
    want = grasp_in_object(top_down(calls[0][2].bounds.mean(axis=0), 0.4), calls[0][2])
    assert np.allclose(off, want[0]) and np.allclose(a, want[1]) and np.allclose(c, want[2])
    assert SessionReader(out).summary()["truth_successes"] == 1


def test_an_object_missed_by_the_first_perception_is_found_by_a_last_look(tmp_path, monkeypatch):
    """When no target is left, a scene the robot has changed since it was last perceived is looked
    at again: an object the first perception missed (made so here; in clutter a tennis ball taken
    for a fragment of a neighbour of its colour) is found once the others have gone, and picked."""
    import app.orchestrator
    from app.perceive import PerceptionResult
    real, calls = app.orchestrator.perceive, []

    def first_misses_one(frame, config, prompt="", **kw):
        res = real(frame, config, prompt, **kw)
        calls.append(len(res.objects))
        if len(calls) == 1 and len(res.objects) > 1:
            res = PerceptionResult(res.objects[:1], res.message, res.segmentation_ms)
        return res
    monkeypatch.setattr(app.orchestrator, "perceive", first_misses_one)
    out = tmp_path / "s"
    assert main(["run", "--n-objects", "2", "--seed", "0", "--out", str(out), "--quiet"]) == 0
    s = SessionReader(out).summary()
    assert calls[0] == 2 and len(calls) >= 2, calls
    assert s["truth_successes"] == 2 and s["percent_cleared"] == 100.0, s["failures"]


def test_an_objects_size_is_the_same_however_it_is_turned():
    """A hammer-like bar turned 10 deg and 45 deg about the vertical has different world-axis
    boxes (fallen out of the bin it went unrecognised so) but one size; another bar does not."""
    from scipy.spatial.transform import Rotation
    from app.orchestrator import same_size

    def bar(extents, yaw_deg):
        m = trimesh.creation.box(extents)
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix()
        return m.apply_transform(T)
    a, b = bar([0.33, 0.10, 0.035], 10), bar([0.33, 0.10, 0.035], 45)
    aabb = np.sort(a.extents), np.sort(b.extents)
    assert np.abs(aabb[0] - aabb[1]).max() > 0.3 * 0.15  # the world-axis boxes disagree
    assert same_size(a, b, 0.3) and same_size(b, a, 0.3)
    assert not same_size(bar([0.20, 0.10, 0.035], 10), a, 0.3)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # trimesh's mass properties of a flat mesh
def test_a_flat_mesh_still_has_a_size():
    """A degenerate mesh (all in one plane: no hull) is sized by its world-axis box, not an error."""
    from app.orchestrator import same_size
    flat = trimesh.Trimesh(vertices=[[0, 0, 0], [0.1, 0, 0], [0, 0.05, 0], [0.1, 0.05, 0]],
                           faces=[[0, 1, 2], [1, 3, 2]], process=False)
    assert same_size(flat, flat, 0.1)


def test_the_twins_bodies_in_the_bin_are_lowered_to_what_the_camera_over_it_sees():
    """A bin body standing higher than the camera over the bin sees under it (it settled lower
    than where it was let go and dropped straight down) goes down to that, never below the floor;
    one under something seen higher is not raised; one with nothing seen under it stays."""
    from types import SimpleNamespace

    import trimesh

    from app.config import Config
    from app.orchestrator import RunConfig, Runner
    from perception.transforms import transform_points
    from robot.scene import build_static_scene
    scene = build_static_scene(Config().world)
    T_bin = scene.T_world_bin
    poses = {}

    def at(name, x, y, z_centre):  # a 10 x 10 x 4 cm box centred at (x, y, z) in the bin frame
        poses[name] = T_bin @ np.array([[1, 0, 0, x], [0, 1, 0, y], [0, 0, 1, z_centre], [0, 0, 0, 1.0]])

    at("high", -0.1, 0.0, 0.15)  # believed 15 cm up, the camera sees its top at 5 cm
    at("covered", 0.1, 0.0, 0.04)  # something lies on it at 10 cm
    at("unseen", 0.0, 0.1, 0.2)
    g = np.stack(np.meshgrid(np.linspace(-0.04, 0.04, 9), np.linspace(-0.04, 0.04, 9)), -1).reshape(-1, 2)
    view = np.vstack([np.c_[g + [-0.1, 0.0], np.full(len(g), 0.05)], np.c_[g + [0.1, 0.0], np.full(len(g), 0.10)]])
    events = []
    r = object.__new__(Runner)
    r.rc, r.bin_contents, r.in_bin = RunConfig(), view, set(poses)
    r.rec = SimpleNamespace(event=lambda *a, **k: events.append((a, k)))
    r.twin = SimpleNamespace(scene=scene, body_pose=lambda n: poses[n].copy(),
                             collision_mesh=lambda n: trimesh.creation.box([0.1, 0.1, 0.04]),
                             set_body_pose=lambda n, T: poses.__setitem__(n, T))
    r._lower_bin_bodies()
    z = {n: transform_points(np.linalg.inv(T_bin), T[None, :3, 3])[0, 2] for n, T in poses.items()}
    assert z["high"] == pytest.approx(0.03, abs=1e-6)  # its top at what the camera sees
    assert z["covered"] == pytest.approx(0.04) and z["unseen"] == pytest.approx(0.2)
    assert [(a[1], k["object"]) for a, k in events] == [("lowered", "high")]
    at("sunk", -0.1, 0.0, 0.06)  # the floor bounds it: a box seen lower than it can go
    r.bin_contents = np.c_[g + [-0.1, 0.0], np.full(len(g), -0.05)]
    r.in_bin = {"sunk"}
    r._lower_bin_bodies()
    assert transform_points(np.linalg.inv(T_bin), poses["sunk"][None, :3, 3])[0, 2] == pytest.approx(0.02)
    at("high", -0.1, 0.0, 0.15)  # without that camera's view (run.follow_bin_view false: none is kept)
    r.in_bin, r.bin_contents = {"high"}, None
    r._lower_bin_bodies()
    assert transform_points(np.linalg.inv(T_bin), poses["high"][None, :3, 3])[0, 2] == pytest.approx(0.15)


def test_the_camera_over_the_bin_judges_an_arrival_by_where_its_middle_lies():
    """A red box come to lie on the bin's floor is in it; the same box on a pile whose top stands
    over the rim (its middle 6 cm over it) or lying across the far wall is not, and the reason
    says so."""
    from types import SimpleNamespace

    from app.config import Config
    from app.orchestrator import RunConfig, Runner
    from perception.change import colour_signature
    from perception.frame import Frame
    from robot.scene import build_static_scene
    scene = build_static_scene(Config().world)
    floor = float(scene.T_world_bin[2, 3])
    K = np.array([[615.0, 0, 320], [0, 615.0, 240], [0, 0, 1]])
    T_cam = np.array([[1.0, 0, 0, 0.22], [0, -1, 0, 0.42], [0, 0, -1, 1.65], [0, 0, 0, 1]])
    v, u = np.mgrid[0:480, 0:640] + 0.5

    def frame(boxes):  # boxes: (x0, x1, y0, y1, top over the floor, rgb) in the bin frame (no yaw)
        depth = np.full((480, 640), 1.65 - floor, np.float32)
        rgb = np.full((480, 640, 3), (60, 100, 70), np.uint8)  # the bin's green
        for x0, x1, y0, y1, top, colour in boxes:
            d = 1.65 - floor - top
            x, y = (u - 320) * d / 615, -(v - 240) * d / 615  # where that height meets each ray
            on = (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1) & (d < depth)
            depth[on], rgb[on] = d, colour
        return Frame(rgb=rgb, depth=depth, K=K, T_world_camera=T_cam)

    RED, BLUE = (200, 30, 30), (30, 30, 200)
    pile = (-0.1, 0.1, -0.1, 0.1, 0.16, BLUE)
    r = object.__new__(Runner)
    r.rc = RunConfig()
    r.world = SimpleNamespace(scene=scene)
    r.colours = {"obj": colour_signature(np.array([RED] * 10, np.uint8))}
    r.perceived = {"obj": SimpleNamespace(registered=SimpleNamespace(mesh=trimesh.creation.box([0.1, 0.1, 0.04])))}
    r.silhouettes = {}

    def seen(before, after):
        r.bin_frame = frame(after)
        return r._bin_seen("obj", frame(before))

    on_floor = seen([], [(-0.05, 0.05, -0.05, 0.05, 0.04, RED)])
    assert on_floor["in_bin"] and on_floor["centre_m"][2] == pytest.approx(0.02, abs=0.005)
    on_pile = seen([pile], [pile, (-0.05, 0.05, -0.05, 0.05, 0.20, RED)])  # its middle 6 cm over the rim
    assert on_pile["in_bin"] and on_pile["centre_m"][2] == pytest.approx(0.18, abs=0.005)
    high = (-0.1, 0.1, -0.1, 0.1, 0.2, BLUE)
    over = seen([high], [high, (-0.05, 0.05, -0.05, 0.05, 0.24, RED)])  # 10 cm over it
    assert not over["in_bin"] and over["centre_m"][2] == pytest.approx(0.22, abs=0.005)
    assert "over the rim, more than 0.08 m: on the pile" in r._seen_out(over)
    r.rc = RunConfig(bin_seen_above_rim=0.05)  # as the truth counts an origin
    assert not seen([pile], [pile, (-0.05, 0.05, -0.05, 0.05, 0.20, RED)])["in_bin"]
    r.rc = RunConfig()
    across = seen([], [(0.16, 0.28, -0.05, 0.05, 0.13, RED)])  # the far wall at x = 0.2
    assert not across["in_bin"] and across["pixels"] + across["across_wall"] >= across["needed"]
    assert across["centre_m"][0] > 0.21 and "beyond its wall" in r._seen_out(across)
    # leaning on the wall from inside: its middle over the wall's top (x 0.2-0.21), not beyond it
    leaning = seen([], [(0.15, 0.26, -0.05, 0.05, 0.13, RED)])
    assert 0.2 < leaning["centre_m"][0] < 0.21 and leaning["in_bin"]
    nothing = seen([], [])
    assert not nothing["in_bin"] and "fewer than" in r._seen_out(nothing)
    # what it asks: its smallest silhouette (here the box's 10 x 4 cm side) seen from the camera, x 0.4
    z = float(frame([]).T_world_camera[2, 3] - scene.table_height - scene.bin_inner_extents[2])
    assert nothing["needed"] == pytest.approx(0.4 * 0.1 * 0.04 * 615 ** 2 / z ** 2, rel=0.1)
