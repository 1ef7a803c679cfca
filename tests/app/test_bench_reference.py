"""app/bench/reference.py: the fixed workload that says how fast the host runs, beside a benchmark's figures."""
import numpy as np
import pytest

from app.bench import reference
from app.config import Config
from robot.collision import RobotCollisionModel


def test_the_workload_checks_colliding_and_free_states_and_solves_ik(monkeypatch):
    verdicts = []
    is_valid = RobotCollisionModel.is_valid
    monkeypatch.setattr(RobotCollisionModel, "is_valid", lambda self, q: verdicts.append(is_valid(self, q)) or verdicts[-1])
    ms = reference.reference_ms(Config(), repeats=2)
    assert np.isfinite(ms) and ms > 0
    assert len(verdicts) == 2 * reference.CHECKS
    assert 0 < sum(verdicts) < len(verdicts)  # random configurations: some collide, some do not
    assert verdicts[:reference.CHECKS] == verdicts[reference.CHECKS:]  # the same states every repeat


def test_repeats_must_be_positive():
    with pytest.raises(ValueError, match="repeats"):
        reference.reference_ms(Config(), repeats=0)
