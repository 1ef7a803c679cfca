"""app/pick.py: the choice of grasps where none passes the physics trial."""
from __future__ import annotations

import numpy as np

from app.pick import physics_fallback
from grasping.grasp import Grasp
from grasping.validation import GraspResult
from robot.arm import top_down


def _result(score: float, checks: dict, reason: str = "", info: dict | None = None) -> GraspResult:
    g = Grasp(top_down([0.4, 0.0, 0.8]), 0.05, score, np.zeros((2, 3)))
    r = GraspResult(g, checks={"collision": None, "reachable": None, "physics": None, **checks}, reason=reason)
    if info is not None:
        r.info["physics"] = info
    return r


def test_fallback_keeps_grasps_that_gripped_best_first():
    ok = {"collision": True, "reachable": True, "physics": False}
    lift_big = _result(0.9, ok, "slipped 60 mm during lift", {"lift_slip": 0.06})
    lift_small = _result(0.5, ok, "slipped 25 mm during lift", {"lift_slip": 0.025})
    shake = _result(0.3, ok, "slipped 30 mm during shake", {"lift_slip": 0.01, "shake_slip": 0.03})
    shake_dropped = _result(0.97, ok, "dropped during shake", {"lift_slip": 0.005, "shake_slip": 0.2})
    dropped = _result(0.95, ok, "dropped during lift", {"lift_slip": 0.2})
    no_grip = _result(0.99, ok, "nothing gripped after closing", {"touching": [False, False]})
    collides = _result(0.99, {"collision": False}, "gripper hits table at grasp")
    untried = _result(0.99, {"collision": True, "reachable": True}, "physics trial not run: limit")
    out = physics_fallback([lift_big, dropped, shake_dropped, collides, shake, no_grip, lift_small, untried])
    assert out == [shake, shake_dropped, lift_small, lift_big]


def test_fallback_is_empty_when_nothing_gripped():
    ok = {"collision": True, "reachable": True, "physics": False}
    assert physics_fallback([_result(0.9, ok, "nothing gripped after closing", {})]) == []
    assert physics_fallback([]) == []

