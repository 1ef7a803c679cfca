"""Tests of app.bench.grasp: one trial on a built-in object executes the best twin-validated grasp
in the world with robot.execution's primitives, the world is put back, and the summary counts it."""
from __future__ import annotations

import json

import numpy as np
import pytest

from app.bench import grasp as bench
from app.config import Config
from robot.objects import builtin_object_set


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench_grasp")
    models = builtin_object_set(out / "assets", ["tuna_can"])
    return bench.run(Config(), models, trials=1, seed=0, out=out, candidates=16), out


def test_one_trial_lifts_the_ball_and_is_recorded(result):
    res, out = result
    row = res["rows"][0]
    assert row["n_candidates"] >= 10 and row["n_valid"] >= 1
    best = row["executions"][0]
    assert best["role"] == "best" and best["twin_physics"]
    # executed with robot.execution: the robot's own judgement agrees with the truth
    assert best["lifted"] and best["rise"] >= bench.LIFT_SUCCESS_FRACTION * Config().grasping.validation.lift_height
    assert best["holding"] == [True, True] and best["approach"] == "" and best["lift"] == ""
    s = res["summary"]
    assert s["trials"] == 1 and s["lifted"] == 1 and s["lift_success_all_trials"] == 1.0
    assert json.loads((out / "grasp.json").read_text())["summary"]["lifted"] == 1
    table = bench.format_table(res)
    assert "tuna_can" in table and "lift ≥ 95 % of trials: 100 %" in table


def test_summary_counts_trials_without_a_valid_grasp_as_failures():
    rows = [{"lifted": True, "executions": [], "validation_ms": 1.0, "validation_physics_ms": 2.0, "n_valid": 3,
             "n_pass_collision_reach": 5},
            {"lifted": None, "executions": [], "validation_ms": 1.0, "validation_physics_ms": 2.0, "n_valid": 0,
             "n_pass_collision_reach": 0}]
    s = bench.summarise(rows)
    assert s["lift_success"] == 1.0 and s["lift_success_all_trials"] == 0.5
    assert np.isclose(s["n_valid"]["mean"], 1.5)
