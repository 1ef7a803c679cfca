"""Tests of robot.execution: trajectories streamed to the arm's position controllers end at their
goal and track them closely; the gripper closes on nothing and on a box, judged as a robot would;
a top-down pick of a box lifts it, for the xArm and the Panda; contacts are reported."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from app.config import Config
from perception.transforms import pose_to_matrix
from robot.arm import top_down
from robot.execution import (ExecutionConfig, close_gripper, execute_trajectory, follow_path, gripper_state,
                             hand_load, hold, move_to, open_gripper)
from robot.objects import ObjectModel
from robot.planning import time_parameterize
from robot.twin import Twin
from robot.world import World

ROBOTS = ["xarm6", "panda"]
BOX = (0.05, 0.05, 0.08)  # m
BOX_XY = (0.40, 0.0)
BOX_URDF = """<?xml version="1.0"?>
<robot name="box">
  <link name="base">
    <inertial><origin xyz="0 0 0"/><mass value="0.2"/>
      <inertia ixx="{ixx:.3e}" ixy="0" ixz="0" iyy="{ixx:.3e}" iyz="0" izz="{izz:.3e}"/></inertial>
    <visual><geometry><box size="{x} {y} {z}"/></geometry></visual>
    <collision><geometry><box size="{x} {y} {z}"/></geometry></collision>
  </link>
</robot>
"""


def box_model(folder) -> ObjectModel:
    """A 0.05 x 0.05 x 0.08 m, 0.2 kg box with its base-link frame at its centre."""
    x, y, z = BOX
    path = folder / "box.urdf"
    path.write_text(BOX_URDF.format(x=x, y=y, z=z, ixx=0.2 * (y * y + z * z) / 12, izz=0.2 * (x * x + y * y) / 12))
    return ObjectModel("box", path.resolve())


def world_for(robot: str, **settings) -> World:
    world = World(Config().replace({"robot.name": robot, **settings}))
    world.arm.command(world.arm.spec.home)  # the arm holds home while anything else settles
    return world


def three_waypoints(arm) -> np.ndarray:
    """A joint path from home through two configurations above the table, within the limits."""
    h = arm.spec.home
    d1 = np.array([0.5, 0.3, -0.3, 0.4, -0.4, 0.5, 0.3])[: arm.dof]
    d2 = np.array([-0.4, 0.2, -0.1, -0.3, 0.3, -0.5, -0.3])[: arm.dof]
    path = np.array([h, h + d1, h + d2])
    assert all(arm.within_limits(q) for q in path)
    return path


@pytest.mark.parametrize("robot", ROBOTS)
def test_streamed_trajectory_tracks_and_ends_at_the_goal(robot):
    with world_for(robot) as world:
        arm = world.arm
        path = three_waypoints(arm)
        for q in path:  # above the table: every TCP at least 10 cm over it
            assert arm.fk(q)[2, 3] > world.scene.table_height + 0.10
        traj = time_parameterize(path, arm.spec.max_velocity, arm.spec.max_acceleration)
        r = execute_trajectory(world, traj, ExecutionConfig())
        print(f"\n{robot}: trajectory {traj.duration:.3f} s, executed {r.duration_s:.3f} s (settle {r.settle_s:.3f}), "
              f"max tracking error {r.max_tracking_error_rad:.5f} rad, final {r.final_error_rad:.5f} rad, "
              f"wall {r.wall_s:.3f} s")
        assert r.success, r.reason
        assert np.max(np.abs(arm.q() - path[-1])) <= 0.01
        assert r.final_error_rad <= ExecutionConfig().goal_tolerance_rad
        assert r.max_tracking_error_rad < 0.005
        dt = world.config.world.time_step
        assert r.duration_s - r.settle_s == pytest.approx(traj.duration, abs=dt)
        assert r.settle_s <= 0.1
        assert r.contacts == ()
        json.dumps(r.to_dict())


def test_trajectory_far_from_the_arm_is_refused_without_moving():
    with world_for("xarm6") as world:
        arm = world.arm
        path = three_waypoints(arm)[1:]
        traj = time_parameterize(path, arm.spec.max_velocity, arm.spec.max_acceleration)
        q0 = arm.q()
        r = execute_trajectory(world, traj)
        assert not r.success and "starts" in r.reason and r.duration_s == 0.0
        assert np.allclose(arm.q(), q0)
        with pytest.raises(ValueError, match="joints"):
            execute_trajectory(world, dataclasses.replace(traj, positions=traj.positions[:, :3]))


def test_runs_in_the_twin_too():
    with Twin(Config()) as twin:
        arm = twin.arm
        arm.command(arm.spec.home)
        r = move_to(twin, arm.spec.home + 0.2)
        assert r.success, r.reason
        assert np.max(np.abs(arm.q() - (arm.spec.home + 0.2))) <= 0.01


@pytest.mark.parametrize("robot", ROBOTS)
def test_closing_on_nothing_is_not_holding(robot):
    with world_for(robot) as world:
        hold(world, 0.1)
        closed = close_gripper(world)
        assert not closed.holding and closed.holding_body is None
        assert closed.fraction_closed > 0.97, closed
        assert 0.0 < closed.duration_s < ExecutionConfig().gripper_timeout_s
        opened = open_gripper(world)
        assert not opened.holding and opened.fraction_closed < 0.03, opened


def grasp_configurations(arm, x: float, y: float, z: float):
    """IK for the top-down grasp with the TCP at (x, y, z), the pre-grasp 10 cm above it, the lift
    10 cm above too (the same pose: a straight pull back up)."""
    q_grasp, pe, re = arm.ik(top_down([x, y, z]))
    assert q_grasp is not None, (pe, re)
    q_pre, pe, re = arm.ik(top_down([x, y, z + 0.10]), q_grasp)
    assert q_pre is not None, (pe, re)
    return q_pre, q_grasp, q_pre


@pytest.mark.parametrize("robot", ROBOTS)
def test_top_down_pick_of_a_box_lifts_it_and_releases_it(robot, tmp_path):
    with world_for(robot) as world:
        arm, h = world.arm, world.scene.table_height
        box = world.add_object(box_model(tmp_path), pose_to_matrix([*BOX_XY, h + BOX[2] / 2], [0, 0, 0, 1]))
        world.settle(0.5, 0.005)
        z0 = world.object_pose("box")[2, 3]
        q_pre, q_grasp, q_lift = grasp_configurations(arm, *BOX_XY, h + BOX[2] - 0.02)  # pads 2 cm down the box
        cfg = ExecutionConfig()
        moves = [move_to(world, q_pre, cfg), move_to(world, q_grasp, cfg, ignore_bodies=[box.body])]
        assert all(m.success and not m.contacts for m in moves), [m.reason or m.contacts for m in moves]
        grip = close_gripper(world, cfg)
        assert grip.holding and grip.holding_body == box.body, grip
        assert 0.2 < grip.fraction_closed < 0.8  # stopped on the 5 cm box
        lift = move_to(world, q_lift, cfg, ignore_bodies=[box.body])
        moves.append(lift)
        hold(world, 0.3)
        rose = world.object_pose("box")[2, 3] - z0
        held = gripper_state(world, cfg)
        print(f"\n{robot}: pick tracking errors {[round(m.max_tracking_error_rad, 5) for m in moves]} rad, "
              f"motion {sum(m.duration_s for m in moves):.2f} s, close {grip.duration_s:.2f} s "
              f"(fraction {grip.fraction_closed:.2f}), box rose {100 * rose:.1f} cm")
        assert lift.success and not lift.contacts, lift.reason or lift.contacts
        assert rose >= 0.08
        assert held.holding and held.holding_body == box.body
        released = open_gripper(world, cfg)
        hold(world, 1.0)
        assert not released.holding
        assert world.object_pose("box")[2, 3] < z0 + 0.03  # fell back to the table


def test_collision_is_reported_with_names_and_can_abort(tmp_path):
    with world_for("xarm6") as world:
        arm, h = world.arm, world.scene.table_height
        world.add_object(box_model(tmp_path), pose_to_matrix([*BOX_XY, h + BOX[2] / 2], [0, 0, 0, 1]))
        world.settle(0.5, 0.005)
        q_pre, _, _ = grasp_configurations(arm, *BOX_XY, h + BOX[2] - 0.02)
        q_into, _, _ = arm.ik(top_down([*BOX_XY, h + BOX[2] / 2]), q_pre)  # the palm into the box
        assert move_to(world, q_pre).success
        close_gripper(world)  # closed fingers meet the box top first
        r = move_to(world, q_into, abort_on_collision=True)
        assert not r.success and r.reason.startswith("collision")
        assert r.contacts and r.contacts[0].body == "box"
        assert r.contacts[0].robot_link in world.arm.link_index and r.contacts[0].max_force_n > 0
        assert np.max(np.abs(arm.q() - q_into)) > 0.01  # stopped short


def test_config_fields_document_units_and_bounds():
    for f in dataclasses.fields(ExecutionConfig):
        assert {"unit", "lo", "hi", "doc"} <= set(f.metadata), f.name
        lo, hi, v = f.metadata["lo"], f.metadata["hi"], f.default
        if not isinstance(v, bool):
            assert (lo is None or v >= lo) and (hi is None or v <= hi), f.name


def test_follow_path_runs_a_dense_path_to_its_end():
    with world_for("xarm6") as world:
        arm = world.arm
        path = arm.spec.home + np.linspace(0, 1, 12)[:, None] * np.array([0.1, 0.1, -0.1, 0.05, 0.05, 0.1])
        r = follow_path(world, path, ExecutionConfig())
        assert r.success, r.reason
        assert np.max(np.abs(arm.q() - path[-1])) <= ExecutionConfig().goal_tolerance_rad
        assert r.max_tracking_error_rad < 0.01
        back = follow_path(world, path[::-1], ExecutionConfig(path_blend_rad=0.0))  # resting at every state
        assert back.success and back.duration_s > r.duration_s
        with pytest.raises(ValueError, match="follow_path"):
            follow_path(world, path[:, :3])


@pytest.mark.parametrize("squeeze, lifts", [(ExecutionConfig().squeeze_fraction, True), (0.03, False)])
def test_the_squeeze_holds_a_heavy_box(tmp_path, squeeze, lifts):
    """The gear-coupled xArm gripper (2.5 N m on its drive) lifts a 0.4 kg box (friction 0.5 on
    the URDF's 0.5 pads, point contacts) when the squeeze leads the drive by the default fraction of
    the stroke (the drive pushes at its force limit); a 3 % lead presses too softly and the box
    slips out."""
    with world_for("xarm6", **{"robot.pad_friction": 0.0, "robot.pad_spinning_friction": 0.0}) as world:
        arm, h = world.arm, world.scene.table_height
        model = box_model(tmp_path)
        model.urdf.write_text(model.urdf.read_text().replace('<mass value="0.2"/>', '<mass value="0.4"/>').replace(
            "<inertial>", '<contact><lateral_friction value="0.5"/></contact><inertial>'))
        box = world.add_object(model, pose_to_matrix([*BOX_XY, h + BOX[2] / 2], [0, 0, 0, 1]))
        world.settle(0.5, 0.005)
        z0 = world.object_pose("box")[2, 3]
        q_pre, q_grasp, q_lift = grasp_configurations(arm, *BOX_XY, h + BOX[2] - 0.02)
        cfg = ExecutionConfig(squeeze_fraction=squeeze)
        move_to(world, q_pre, cfg)
        move_to(world, q_grasp, cfg, ignore_bodies=[box.body])
        grip = close_gripper(world, cfg)
        assert grip.holding, grip
        move_to(world, q_lift, cfg, ignore_bodies=[box.body])
        hold(world, 0.5)
        assert (world.object_pose("box")[2, 3] - z0 >= 0.08) == lifts


def test_a_guarded_lowering_stops_where_the_held_object_touches_down(tmp_path):
    """A box lifted 10 cm and lowered along a path that ends 3 cm inside the table: as an
    ``until="touchdown"`` step it stops where the box meets the table, successfully, the box
    whole on it; the contact test is False while the box hangs free."""
    from robot.execution import touching_down
    from robot.steps import Step, execute_step
    with world_for("xarm6") as world:
        arm, h = world.arm, world.scene.table_height
        box = world.add_object(box_model(tmp_path), pose_to_matrix([*BOX_XY, h + BOX[2] / 2], [0, 0, 0, 1]))
        world.settle(0.5, 0.005)
        z_grasp = h + BOX[2] - 0.02
        q_pre, q_grasp, q_lift = grasp_configurations(arm, *BOX_XY, z_grasp)
        cfg = ExecutionConfig()
        move_to(world, q_pre, cfg)
        move_to(world, q_grasp, cfg, ignore_bodies=[box.body])
        assert close_gripper(world, cfg).holding_body == box.body
        move_to(world, q_lift, cfg, ignore_bodies=[box.body])
        touched = touching_down(world, [box.body], cfg.touchdown_force)
        assert not touched()  # in the air
        q_deep, _, _ = arm.ik(top_down([*BOX_XY, z_grasp - 0.03]), q_grasp)
        traj = time_parameterize(np.array([arm.q(), q_deep]), 0.2 * arm.spec.max_velocity,
                                 0.2 * arm.spec.max_acceleration, blend=0.0)
        out = execute_step(world, Step.arm("lower", traj, carrying="box", until="touchdown"), cfg,
                           ignore_bodies=[box.body], held=[box.body])
        assert out.success and out.details["stopped_s"] is not None
        assert out.details["stopped_s"] < traj.duration
        assert touched()
        bottom = world.object_pose("box")[2, 3] - BOX[2] / 2
        assert abs(bottom - h) < 0.005  # put down on the table, not pressed into it


def test_a_carrying_motion_watching_the_grip_stops_where_the_object_slips_out(tmp_path):
    """Held, the box is carried to the end of its path; taken out of the hand mid-way (a slip), the
    motion stops ``GRIP_LOST_S`` after it, short of its end, successfully (``stopped_s``)."""
    from robot.execution import GRIP_LOST_S, losing_grip
    with world_for("xarm6") as world:
        arm, h = world.arm, world.scene.table_height
        box = world.add_object(box_model(tmp_path), pose_to_matrix([*BOX_XY, h + BOX[2] / 2], [0, 0, 0, 1]))
        world.settle(0.5, 0.005)
        q_pre, q_grasp, q_lift = grasp_configurations(arm, *BOX_XY, h + BOX[2] - 0.02)
        cfg = ExecutionConfig()
        move_to(world, q_pre, cfg)
        move_to(world, q_grasp, cfg, ignore_bodies=[box.body])
        assert close_gripper(world, cfg).holding_body == box.body
        move_to(world, q_lift, cfg, ignore_bodies=[box.body])
        dt = world.config.world.time_step

        def carry(dq):
            q = arm.q()
            return time_parameterize(np.array([q, q + dq]), 0.2 * arm.spec.max_velocity,
                                     0.2 * arm.spec.max_acceleration, blend=0.0)
        turn = np.zeros(len(q_lift))
        turn[0] = 0.3
        held = execute_trajectory(world, carry(turn), cfg, ignore_bodies=[box.body], stop_when=losing_grip(world, cfg))
        assert held.success and held.stopped_s is None and gripper_state(world, cfg).holding

        lost, calls = losing_grip(world, cfg), [0]

        def slipping():
            calls[0] += 1
            if calls[0] == 60:  # out of the hand, onto the table
                world.set_object_pose("box", pose_to_matrix([BOX_XY[0], BOX_XY[1] - 0.2, h + BOX[2] / 2], [0, 0, 0, 1]))
            return lost()
        traj = carry(-turn)
        slipped = execute_trajectory(world, traj, cfg, ignore_bodies=[box.body], stop_when=slipping)
        assert slipped.success and slipped.stopped_s is not None and slipped.stopped_s < traj.duration - 0.1
        assert abs(slipped.stopped_s - (59 * dt + GRIP_LOST_S)) < 3 * dt
        assert not gripper_state(world, cfg).holding


def test_the_hand_load_reads_what_presses_on_the_open_hand_and_nothing_else():
    """At home with the gripper open the hand reads no load; a body pressing on a finger (as a
    hammer hooked over one after a slip) reads as one, while the gripper, fully open, still reads
    as not holding: only the load tells."""
    with world_for("xarm6") as world:
        hold(world, 0.2)
        assert hand_load(world) == pytest.approx(0.0, abs=1e-6)
        arm, c = world.arm, world.client
        finger = arm.link_pose(arm.link_index["left_finger"])[:3, 3]
        shape = c.createCollisionShape(c.GEOM_BOX, halfExtents=[0.01, 0.01, 0.01])
        c.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape, basePosition=finger.tolist())  # static, in it
        hold(world, 0.2)
        assert hand_load(world) > 1.0
        assert not gripper_state(world).holding
