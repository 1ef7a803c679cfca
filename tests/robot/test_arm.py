import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from app.config import Config
from robot.arm import Arm, load_robot_spec, top_down
from robot.world import World


def grid(config):
    w = config.world
    h = w.table_height
    for x in np.linspace(*w.workspace_x, 4):
        for y in np.linspace(*w.workspace_y, 4):
            for dz in (0.02, 0.12, 0.25):  # grasp, pre-grasp and lift heights above the table
                for yaw in (0.0, np.pi / 2):
                    yield top_down([x, y, h + dz], yaw)
    b = w.bin
    ix, iy, _ = b.inner_extents
    for dx in (-ix / 2 + 0.03, 0.0, ix / 2 - 0.03):
        for dy in (-iy / 2 + 0.03, 0.0, iy / 2 - 0.03):
            # the middle 25 cm above the rim, the sides and corners 15 cm (the far corner of the
            # 40 x 28 cm bin is out of the xArm's reach higher up; the place search goes lower there)
            up = 0.25 if dx == dy == 0.0 else 0.15
            yield top_down([b.position[0] + dx, b.position[1] + dy, h + b.inner_extents[2] + up])


@pytest.mark.parametrize("robot", ["xarm6", "panda"])
def test_reaches_the_whole_workspace_and_the_bin(robot):
    config = Config().replace({"robot.name": robot})
    with World(config) as world:
        arm = world.arm
        misses = []
        for T in grid(config):
            q, pe, re = arm.ik(T)
            if q is None:
                misses.append((T[:3, 3].round(3).tolist(), round(pe * 1000, 1), round(np.degrees(re), 1)))
                continue
            assert arm.within_limits(q)
            Tq = arm.fk(q)
            assert np.linalg.norm(Tq[:3, 3] - T[:3, 3]) <= 0.005
            assert Rotation.from_matrix(Tq[:3, :3].T @ T[:3, :3]).magnitude() <= np.deg2rad(2)
        assert not misses, f"{robot} misses {len(misses)} poses: {misses[:5]}"


def test_fk_restores_state_and_matches_link_pose():
    with World(Config()) as world:
        arm = world.arm
        q0 = arm.q()
        q = arm.spec.home + 0.2
        T = arm.fk(q)
        assert np.allclose(arm.q(), q0)
        arm.reset(q)
        T_link = arm.link_pose(arm.ee_index) @ arm.T_ee_tcp
        assert np.allclose(T, T_link, atol=1e-9)


def test_gripper_joints_move_together():
    with World(Config()) as world:
        arm = world.arm
        g = arm.spec.gripper
        arm.command_gripper(g.closed)
        world.step(240)
        states = [world.client.getJointState(arm.body, j)[0] / m for j, m in arm.gripper_indices]
        assert np.ptp(states) < 0.05 and abs(np.mean(states) - g.closed) < 0.1


def test_home_keeps_the_arm_out_of_the_camera_view():
    with World(Config()) as world:
        r = world.camera.render(world.client)
        arm_pixels = (r.body == world.arm.body) & (r.link > 1)  # links above the base
        assert arm_pixels.mean() < 0.002


def test_unknown_robot_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown robot 'ur5'"):
        load_robot_spec("ur5")


def test_pads_get_the_configured_friction_and_zero_keeps_the_urdfs():
    from robot.arm import set_pad_friction
    config = Config().replace({"robot.pad_friction": 1.2, "robot.pad_spinning_friction": 0.004})
    with World(config) as world:
        arm, c = world.arm, world.client
        pads = [arm.link_index[p] for p in arm.spec.gripper.pads]
        assert len(pads) == 2
        for link in pads:
            info = c.getDynamicsInfo(arm.body, link)
            assert np.isclose(info[1], 1.2) and np.isclose(info[7], 0.004)
        other = arm.link_index[arm.spec.ee_link]
        assert np.isclose(c.getDynamicsInfo(arm.body, other)[1], 0.5)  # the rest keep PyBullet's default
        set_pad_friction(arm, 0.0, 0.0)
        assert np.isclose(c.getDynamicsInfo(arm.body, pads[0])[1], 1.2)  # 0: lateral left as it is
        assert np.isclose(c.getDynamicsInfo(arm.body, pads[0])[7], 0.0)
        with pytest.raises(ValueError, match="must be >= 0"):
            set_pad_friction(arm, -1.0, 0.0)


def test_every_robot_names_its_pads():
    for name in ("xarm6", "panda"):
        spec = load_robot_spec(name)
        assert len(spec.gripper.pads) == 2
