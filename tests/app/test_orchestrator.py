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
    for o in truth["objects"]:
        assert set(o["poses"]) == {"000", "final"}
    assert [e["event"] for e in rec.events()][-1] == "end"


def test_run_builtin_shapes(tmp_path):
    out = tmp_path / "s"
    assert main(["run", "--n-objects", "4", "--seed", "3", "--out", str(out), "--quiet"]) == 0
    check_complete(out, 4)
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
    for args in (["--help"], ["run", "--help"]):
        r = subprocess.run([sys.executable, "-m", "app.cli", *args], capture_output=True, text=True)
        assert r.returncode == 0 and "usage: twinpick" in r.stdout
