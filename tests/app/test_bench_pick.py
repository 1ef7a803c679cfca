"""`twinpick bench pick`: rounds of the task runner, summarised as Table III."""
import json

import pytest

from app.bench import pick as bench
from app.cli import main
from app.config import Config


def test_one_round_is_summarised_from_its_record(tmp_path):
    out = tmp_path / "b"
    result = bench.run(Config(), None, rounds=1, n_objects=1, seed=3, out=out)
    data = json.loads((out / "pick.json").read_text())
    s = data["summary"]
    assert data["rounds"][0]["session"].endswith("round_00") and (out / "sessions" / "round_00" / "summary.json").exists()
    assert s["objects"] == 1 and s["attempts"] == len(data["attempts"]) >= 1
    # the figures come from the record's outcomes: in-bin count equals the truth-placed attempts
    assert s["in_bin"] == sum(a["truth_placed"] for a in data["attempts"])
    assert s["agreement"] == pytest.approx(1 - s["disagreements"] / s["attempts"])
    table = bench.format_table(result)
    assert "in bin" in table and "makespan/10" in table and "targets:" in table
    for a in data["attempts"]:  # where the truth object's origin lay against the truth's bin volume
        assert a["truth_margin_m"] is not None and (a["truth_margin_m"] >= 0 or not a["truth_placed"])
    ref = data["machine"]["reference_ms"]  # the host's speed before and after the rounds
    assert ref["start"] > 0 and ref["end"] > 0 and "host reference workload" in table


def test_bad_arguments_are_one_line(tmp_path, capsys):
    assert main(["bench", "pick", "--objects", str(tmp_path / "nope"), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert "nope" in capsys.readouterr().err
    with pytest.raises(ValueError, match="--rounds"):
        bench.run(Config(), None, rounds=0, n_objects=1, seed=0, out=tmp_path / "o")


def test_disagreements_say_how_near_the_truths_borders_they_lay():
    def attempt(placed, truth, margin):
        return {"placed": placed, "truth_placed": truth, "truth_margin_m": margin, "collided": False,
                "reason": "", "compute_ms": 1000.0, "twin_ms": 0.0, "motion_s": 5.0, "timings_ms": {}}
    attempts = [attempt(True, True, 0.05), attempt(True, False, -0.002), attempt(False, True, 0.03),
                attempt(True, False, None)]  # a record from before the margin was kept
    rounds = [{"round": 0, "objects": 3, "in_bin": 2, "makespan_s": 60.0, "disagreements": [
        {"object": "obj_001", "placed": True, "truth_placed": False, "reason": "", "truth_margin_m": -0.002},
        {"object": "obj_002", "placed": False, "truth_placed": True, "reason": "not in the bin: ...",
         "truth_margin_m": 0.03}]}]
    s = bench.summarise(rounds, attempts)
    assert s["disagreements"] == 3 and s["disagreements_at_border"] == 1
    table = bench.format_table({"label": "x", "rounds": rounds, "summary": s, "n_objects": 3})
    assert "its origin 2 mm outside the volume the truth counts" in table
    assert "its origin 30 mm inside" in table
    assert "3 disagreements (1 within 1 cm of the truth's borders)" in table
