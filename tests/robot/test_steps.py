"""Motion steps: record round trip, clear errors for malformed records, execution in a world."""
import json

import numpy as np
import pytest

from robot.planning import time_parameterize
from robot.steps import Step, execute_step, steps_from_record, steps_to_record, total_duration
from robot.world import World


def _traj(a, b, spec):
    return time_parameterize(np.array([a, b]), spec.max_velocity, spec.max_acceleration, blend=0.0)


def test_round_trip_through_json(config):
    with World(config) as world:
        spec = world.arm.spec
        q1 = spec.home + 0.1
        steps = [Step.arm("out", _traj(spec.home, q1, spec)), Step.gripper("close"), Step.arm("back", _traj(q1, spec.home, spec), carrying="obj_000")]
    data = json.loads(json.dumps(steps_to_record(steps, [])))
    back = steps_from_record(data)
    assert [s.name for s in back] == ["out", "close", "back"] and back[2].carrying == "obj_000"
    assert np.allclose(back[0].trajectory.positions, steps[0].trajectory.positions)
    assert back[1].action == "close" and back[1].trajectory is None


@pytest.mark.parametrize("bad, words", [
    ({"name": "x"}, "missing 'kind'"),
    ({"kind": "arm", "name": "x", "trajectory": {"times": [0, 1]}}, "malformed 'trajectory'"),
    ({"kind": "gripper", "name": "x", "action": "squeeze"}, "action 'squeeze'"),
    ({"kind": "teleport", "name": "x"}, "kind 'teleport'"),
])
def test_malformed_steps_name_the_problem(bad, words):
    with pytest.raises(ValueError, match="trajectory.json step 0") as e:
        steps_from_record([bad])
    assert words in str(e.value)


def test_execute_steps_in_a_world(config):
    with World(config) as world:
        arm, spec = world.arm, world.arm.spec
        q1 = spec.home.copy()
        q1[0] += 0.4
        outcomes = [execute_step(world, Step.arm("turn", _traj(arm.q(), q1, spec))),
                    execute_step(world, Step.gripper("close")),
                    execute_step(world, Step.gripper("open"))]
        assert outcomes[0].success and np.abs(arm.q() - q1).max() < 0.01
        assert outcomes[1].holding is False  # nothing between the fingers
        assert total_duration(outcomes) >= outcomes[0].duration_s > 0.3
        far = Step.arm("far", _traj(spec.home, spec.home + 0.5, spec))  # does not start where the arm is
        assert not execute_step(world, far).success


def test_a_guarded_step_keeps_its_stop_condition(config):
    with World(config) as world:
        spec = world.arm.spec
        step = Step.arm("lower_into_bin", _traj(spec.home, spec.home + 0.1, spec), carrying="obj_000", until="touchdown")
    (d,) = json.loads(json.dumps(steps_to_record([step], [])))
    assert d["until"] == "touchdown" and steps_from_record([d])[0].until == "touchdown"
    assert "until" not in steps_to_record([Step.arm("x", step.trajectory)], [])[0]  # older records: none
    d["until"] = "forever"
    with pytest.raises(ValueError, match="trajectory.json step 0.*until 'forever'"):
        steps_from_record([d])
