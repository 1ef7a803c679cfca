import dataclasses

import numpy as np
import pytest
import trimesh

from app.config import Config
from perception.transforms import pose_to_matrix
from robot.arm import top_down
from robot.collision import CollisionScene, RobotCollisionModel
from robot.motion import (MAX_COARSENING, dense_check, dense_states, margin_coarsening, plan_motion, problem_for,
                          using_scene)
from robot.planning import check_trajectory, edge_valid, interpolate, time_parameterize
from robot.world import World

CAN = trimesh.creation.box((0.07, 0.07, 0.12))  # object frame at its centre
WALL = trimesh.creation.box((0.4, 0.04, 0.5))  # across the way from y = -0.05 to y = 0.30


def wall_pose(h):
    return pose_to_matrix([0.50, 0.12, h + 0.25], [0, 0, 0, 1])


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    """The default world, a can-sized box on the table, planning (margin) and exact scenes, and a
    model planning against the former."""
    config = Config()
    world = World(config)
    h = world.scene.table_height
    T_can = pose_to_matrix([0.45, -0.05, h + 0.06], [0, 0, 0, 1])
    planning = CollisionScene.from_static_scene(world.scene, margin=config.planning.collision_margin)
    exact = CollisionScene.from_static_scene(world.scene)
    for scene in (planning, exact):
        scene.add_mesh("can", CAN, T_can)
    model = RobotCollisionModel(world.arm.spec, world.arm.T_world_base, planning,
                                cache_dir=tmp_path_factory.mktemp("collision-cache"))
    yield config, world, model, exact, T_can
    world.close()


def limits(model, config):
    pc = config.planning
    return model.spec.max_velocity * pc.velocity_scale, model.spec.max_acceleration * pc.acceleration_scale


def ik(world, T):
    q, _, _ = world.arm.ik(T, q_seed=world.arm.spec.home, rng=np.random.default_rng(0))
    assert q is not None, T[:3, 3]
    return q


def plan(setup, start, goal, config=None, check_scene=None, seed=0):
    cfg, world, model, exact, _ = setup
    spec = model.spec
    return plan_motion(model, start, goal, (config or cfg).planning, rng=np.random.default_rng(seed),
                       vel_limits=spec.max_velocity, acc_limits=spec.max_acceleration,
                       check_scene=exact if check_scene is None else check_scene)


def test_problem_resolutions(setup):
    config, _, model, _, _ = setup
    pc = config.planning
    a, b = model.spec.home, model.spec.home + 0.3
    coarse, dense = problem_for(model, pc), problem_for(model, pc, dense=True)
    assert np.allclose(coarse.max_step, np.deg2rad(pc.max_joint_step_deg))
    assert np.allclose(dense.max_step, np.deg2rad(pc.recheck_joint_step_deg))
    assert coarse.edge_extra(a, b) == model.tcp_step_count(a, b, pc.max_ee_step_m)
    assert dense.edge_extra(a, b) == model.tcp_step_count(a, b, pc.recheck_ee_step_m)
    assert np.allclose(problem_for(model, pc, refine=4).max_step, coarse.max_step / 4)
    assert coarse.is_valid(model.spec.home)
    with pytest.raises(ValueError, match="refine"):
        problem_for(model, pc, refine=0)


def test_a_wide_margin_coarsens_the_planning_resolution_but_not_the_dense_one(setup):
    config, _, model, _, _ = setup
    pc = config.planning
    a, b = model.spec.home, model.spec.home + 0.6
    assert margin_coarsening(pc, pc.max_ee_step_m / 2) == 1.0  # never finer than configured
    assert margin_coarsening(pc, 1.0) == MAX_COARSENING
    with using_scene(model, CollisionScene(0.02)):  # 2 cm: 4x the 5 mm step, within the cap
        k = margin_coarsening(pc, 0.02)
        assert k == pytest.approx(min(0.02 / pc.max_ee_step_m, MAX_COARSENING))
        coarse, dense = problem_for(model, pc), problem_for(model, pc, dense=True)
        assert np.allclose(coarse.max_step, k * np.deg2rad(pc.max_joint_step_deg))
        assert coarse.edge_extra(a, b) == model.tcp_step_count(a, b, k * pc.max_ee_step_m)
        assert np.allclose(dense.max_step, np.deg2rad(pc.recheck_joint_step_deg))
        assert dense.edge_extra(a, b) == model.tcp_step_count(a, b, pc.recheck_ee_step_m)


def test_dense_states_are_those_of_interpolate(setup):
    config, _, model, _, _ = setup
    home = model.spec.home
    # short edges (trajectory samples) and a long one (over 0.2 rad: tcp_step_count's own path)
    pts = np.vstack([home, home + 0.01, home + [0.02, 0.0, 0.01, 0.0, 0.03, 0.0], home + 0.5])
    states, owner = dense_states(model, pts, np.deg2rad(0.25), 0.001)
    dense = problem_for(model, config.planning, dense=True)
    ref = [pts[:1]] + [interpolate(a, b, dense)[1:] for a, b in zip(pts[:-1], pts[1:])]
    assert states.shape == np.vstack(ref).shape
    assert np.allclose(states, np.vstack(ref), atol=1e-12)
    assert owner[0] == 0 and np.all(np.diff(owner) >= 0) and owner[-1] == len(pts) - 2


def test_home_to_pregrasp_is_planned_and_passes_the_dense_exact_check(setup):
    config, world, model, exact, T_can = setup
    goal = ik(world, top_down(T_can[:3, 3] + [0, 0, 0.06 + 0.12]))
    start = model.spec.home
    result, traj = plan(setup, start, goal)
    assert result.success, result.reason
    assert result.planning_time_s > 0 and result.n_checks > 0
    assert np.allclose(traj.positions[0], start) and np.allclose(traj.positions[-1], goal)
    vel, acc = limits(model, config)
    with using_scene(model, exact):  # the trajectory: limits, rest, and 0.25 deg / 1 mm, exact scene
        assert check_trajectory(traj, problem_for(model, config.planning, dense=True), vel, acc) == []
    assert np.all(np.abs(traj.velocities) <= vel * (1 + 1e-3))
    assert np.all(np.abs(traj.accelerations) <= acc * (1 + 1e-3))
    # with the margin: every sample keeps the clearance too
    assert all(model.is_valid(q) for q in traj.positions)


def test_a_path_around_an_obstacle_is_found_and_checked(setup):
    config, world, model, exact, T_can = setup
    h = world.scene.table_height
    wall, T_wall = WALL, wall_pose(h)
    start = ik(world, top_down([0.40, -0.05, h + 0.30]))
    goal = ik(world, top_down([0.40, 0.30, h + 0.30]))
    model.scene.add_mesh("wall", wall, T_wall)
    exact.add_mesh("wall", wall, T_wall)
    try:
        assert not edge_valid(start, goal, problem_for(model, config.planning))
        result, traj = plan(setup, start, goal, seed=1)
        assert result.success, result.reason
        assert len(result.path) > 2
        assert dense_check(model, traj, config.planning, exact, *limits(model, config)) == []
    finally:
        model.scene.remove("wall")
        exact.remove("wall")


def test_a_goal_inside_the_table_fails_with_a_reason(setup):
    _, world, model, _, _ = setup
    low = ik(world, top_down([0.35, 0.10, world.scene.table_height - 0.03]))
    assert not model.is_valid(low)
    result, traj = plan(setup, model.spec.home, low)
    assert traj is None and not result.success
    assert "goal state is invalid" in result.reason


def test_a_timeout_gives_a_clear_reason(setup):
    config, world, model, exact, _ = setup
    h = world.scene.table_height
    model.scene.add_mesh("wall", WALL, wall_pose(h))
    try:
        start = ik(world, top_down([0.40, -0.05, h + 0.30]))
        goal = ik(world, top_down([0.40, 0.30, h + 0.30]))
        # below the config's bound: no time at all once the direct edge is found blocked
        tiny = dataclasses.replace(config, planning=dataclasses.replace(config.planning, timeout_s=1e-4))
        result, traj = plan(setup, start, goal, config=tiny)
        assert traj is None and not result.success
        assert result.reason.startswith("timeout after")
    finally:
        model.scene.remove("wall")


def test_dense_check_finds_a_trajectory_through_the_table(setup):
    config, world, model, exact, _ = setup
    h = world.scene.table_height
    a = ik(world, top_down([0.30, 0.10, h + 0.10]))
    b = ik(world, top_down([0.30, 0.10, h - 0.05]))
    vel, acc = limits(model, config)
    traj = time_parameterize(np.vstack([a, b, a]), vel, acc, dt=config.planning.dt)
    issues = dense_check(model, traj, config.planning, exact, vel, acc)
    assert any("invalid state" in s and "table" in s for s in issues), issues


def test_carrying_an_object_keeps_it_off_the_table_and_obstacles(setup):
    config, world, model, exact, _ = setup
    h = world.scene.table_height
    box = trimesh.creation.box((0.05, 0.05, 0.16))
    T_tcp_box = pose_to_matrix([0, 0, 0.05], [0, 0, 0, 1])  # hangs 13 cm below the TCP (z is down)
    block = trimesh.creation.box((0.12, 0.12, 0.12))
    T_block = pose_to_matrix([0.42, 0.10, h + 0.06], [0, 0, 0, 1])
    start = ik(world, top_down([0.42, -0.20, h + 0.22]))
    goal = ik(world, top_down([0.42, 0.22, h + 0.22]))  # beside the block, short of the bin's wall
    model.scene.add_mesh("block", block, T_block)
    exact.add_mesh("block", block, T_block)
    try:
        free, _ = plan(setup, start, goal)
        assert free.success and len(free.path) == 2  # without the object the straight edge is clear
        model.attach("box", box, T_tcp_box)
        try:
            assert not edge_valid(start, goal, problem_for(model, config.planning))
            result, traj = plan(setup, start, goal, seed=2)
            assert result.success, result.reason
            assert len(result.path) > 2
            assert dense_check(model, traj, config.planning, exact, *limits(model, config)) == []
            lowered = ik(world, top_down([0.30, -0.10, h + 0.10]))  # the box would be in the table
            assert not model.is_valid(lowered)
            failed, none = plan(setup, start, lowered)
            assert none is None and "goal state is invalid" in failed.reason
        finally:
            model.detach()
    finally:
        model.scene.remove("block")
        exact.remove("block")


def test_the_carried_object_must_not_be_in_the_check_scene(setup):
    config, world, model, exact, T_can = setup
    model.attach("can", CAN, np.eye(4))
    try:
        traj = time_parameterize(np.vstack([model.spec.home, model.spec.home + 0.01]), *limits(model, config))
        with pytest.raises(ValueError, match="carries"):
            dense_check(model, traj, config.planning, exact, *limits(model, config))
    finally:
        model.detach()
    assert "can" in model.scene


def test_a_trajectory_failing_the_dense_check_is_never_returned(setup):
    config, world, model, exact, T_can = setup
    h = world.scene.table_height
    start = ik(world, top_down([0.40, -0.20, h + 0.30]))
    goal = ik(world, top_down([0.40, 0.25, h + 0.30]))
    hidden = CollisionScene.from_static_scene(world.scene)  # an obstacle the planner does not know of
    hidden.add_mesh("wall", WALL, wall_pose(h))
    timings = {}
    result, traj = plan_motion(model, start, goal, config.planning, rng=np.random.default_rng(0),
                               vel_limits=model.spec.max_velocity, acc_limits=model.spec.max_acceleration,
                               check_scene=hidden, timings=timings)
    assert traj is None and not result.success
    assert result.reason.startswith("dense re-check failed") and "wall" in result.reason
    assert "attempt 3" in result.reason
    assert set(timings) == {"search", "smooth", "time_parameterize", "recheck"}
    assert timings["recheck"] > 0 and sum(timings.values()) <= result.planning_time_s + 1e-6
