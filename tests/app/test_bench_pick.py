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
    ref = data["machine"]["reference_ms"]  # the host's speed before and after the rounds
    assert ref["start"] > 0 and ref["end"] > 0 and "host reference workload" in table


def test_bad_arguments_are_one_line(tmp_path, capsys):
    assert main(["bench", "pick", "--objects", str(tmp_path / "nope"), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert "nope" in capsys.readouterr().err
    with pytest.raises(ValueError, match="--rounds"):
        bench.run(Config(), None, rounds=0, n_objects=1, seed=0, out=tmp_path / "o")
