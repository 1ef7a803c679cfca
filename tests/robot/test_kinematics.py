import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from app.config import Config
from perception.transforms import pose_to_matrix
from robot.arm import load_robot_spec
from robot.kinematics import RobotKinematics, UrdfError, parse_urdf, resolve_mesh
from robot.world import World


def random_q(kin, rng, n):
    lo, hi = np.maximum(kin.lower, -np.pi), np.minimum(kin.upper, np.pi)
    return rng.uniform(lo, hi, (n, kin.dof))


@pytest.mark.parametrize("robot", ["xarm6", "panda"])
def test_fk_agrees_with_pybullet(robot, rng):
    config = Config().replace({"robot.name": robot, "robot.base_position": [0.05, -0.02], "robot.base_yaw": 0.4})
    with World(config) as world:
        arm = world.arm
        kin = RobotKinematics.from_spec(arm.spec, arm.T_world_base)
        g = arm.spec.gripper
        for q in random_q(kin, rng, 25):
            drive = rng.uniform(min(g.open, g.closed), max(g.open, g.closed))
            arm.reset(q, drive)
            F = kin.fk(q, drive)
            for name, j in arm.link_index.items():
                s = world.client.getLinkState(arm.body, j, computeForwardKinematics=True)
                T = pose_to_matrix(s[4], s[5])
                mine = F[kin.link_index[name]]
                assert np.abs(mine[:3, 3] - T[:3, 3]).max() <= 1e-6, (robot, name)
                assert Rotation.from_matrix(T[:3, :3].T @ mine[:3, :3]).magnitude() <= 1e-6, (robot, name)
        assert np.allclose(kin.fk(np.zeros(kin.dof))[0], arm.T_world_base)


def test_fast_and_batched_fk_equal_the_joint_by_joint_tree(rng):
    spec = load_robot_spec("xarm6")
    T_base = pose_to_matrix([0.1, 0.2, 0.75], Rotation.from_euler("z", 0.3).as_quat())
    kin = RobotKinematics.from_spec(spec, T_base)
    Q = random_q(kin, rng, 20)
    batch = kin.fk(Q, 0.4)
    assert batch.shape == (20, len(kin.links), 4, 4)
    for q, B in zip(Q, batch):
        assert np.allclose(kin.fk(q, 0.4), kin.fk_tree(q, 0.4), atol=1e-12)
        assert np.allclose(B, kin.fk_tree(q, 0.4), atol=1e-12)
    ee = kin.link_index[spec.ee_link]
    assert np.allclose(kin.fk(Q[0], 0.4, links=[ee])[0], batch[0, ee])
    assert np.allclose(kin.link_transform(Q[0], spec.ee_link, 0.4), batch[0, ee])


URDF = """<?xml version="1.0"?>
<robot name="toy">
  <link name="base"><collision><geometry><box size="0.2 0.2 0.1"/></geometry></collision></link>
  <link name="arm">
    <collision><origin xyz="0 0 0.1"/><geometry><cylinder radius="0.02" length="0.2"/></geometry></collision>
  </link>
  <link name="slider"/>
  <link name="left"><collision><geometry><sphere radius="0.01"/></geometry></collision></link>
  <link name="right"/>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="arm"/><origin xyz="0 0 0.05" rpy="0 0 0.5"/><axis xyz="0 1 0"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
  <joint name="j2" type="prismatic">
    <parent link="arm"/><child link="slider"/><origin xyz="0 0 0.2"/><axis xyz="0 0 2"/>
    <limit lower="0" upper="0.1" effort="1" velocity="1"/>
  </joint>
  <joint name="drive" type="continuous">
    <parent link="slider"/><child link="left"/><axis xyz="1 0 0"/>
  </joint>
  <joint name="follower" type="revolute">
    <parent link="slider"/><child link="right"/><axis xyz="1 0 0"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/>
    <mimic joint="drive" multiplier="-2" offset="0.1"/>
  </joint>
</robot>
"""


def test_parses_joint_types_primitives_and_mimic_joints(tmp_path):
    path = tmp_path / "toy.urdf"
    path.write_text(URDF)
    model = parse_urdf(path)
    assert model.links[0] == "base" and set(model.links) == {"base", "arm", "slider", "left", "right"}
    kinds = {link: [e.kind for e in els] for link, els in model.collisions.items()}
    assert kinds == {"base": ["box"], "arm": ["cylinder"], "slider": [], "left": ["sphere"], "right": []}
    kin = RobotKinematics(model, ["j1", "j2"], {"drive": 1.0})
    assert np.allclose(kin.lower, [-1, 0]) and np.allclose(kin.upper, [1, 0.1])
    values = kin.joint_values(np.array([0.3, 0.05]), drive=0.2)
    assert values["follower"] == pytest.approx(-2 * 0.2 + 0.1)
    F = kin.fk(np.array([0.3, 0.05]), 0.2)
    assert np.allclose(F, kin.fk_tree(np.array([0.3, 0.05]), 0.2))
    # by hand: j1 turns about its (yawed) y axis, the prismatic joint moves along its unit axis
    R1 = Rotation.from_euler("z", 0.5).as_matrix() @ Rotation.from_rotvec([0, 0.3, 0]).as_matrix()
    slider = np.array([0, 0, 0.05]) + R1 @ np.array([0, 0, 0.25])
    assert np.allclose(F[kin.link_index["slider"], :3, 3], slider)
    right = F[kin.link_index["right"], :3, :3]
    assert np.allclose(right, R1 @ Rotation.from_rotvec([-0.3, 0, 0]).as_matrix())
    with pytest.raises(ValueError, match="shape"):
        kin.fk(np.zeros(3))
    with pytest.raises(ValueError, match="no joint 'nope'"):
        RobotKinematics(model, ["j1", "nope"])


def test_unsupported_or_broken_urdfs_raise_naming_the_problem(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text(URDF.replace('type="prismatic"', 'type="floating"'))
    with pytest.raises(UrdfError, match="floating"):
        parse_urdf(bad)
    bad.write_text(URDF.replace('<sphere radius="0.01"/>', '<mesh filename="package://nowhere/x.stl"/>'))
    with pytest.raises(UrdfError, match="nowhere/x.stl"):
        parse_urdf(bad)
    bad.write_text("<robot><link name='a'/><link name='b'/></robot>")
    with pytest.raises(UrdfError, match="one root"):
        parse_urdf(bad)


def test_mesh_names_resolve_like_pybullet():
    xarm = load_robot_spec("xarm6").urdf
    p = resolve_mesh("package://xarm_description/meshes/xarm6/collision/link1_vhacd.obj", xarm)
    assert p == (xarm.parent / "xarm_description/meshes/xarm6/collision/link1_vhacd.obj").resolve()
    panda = load_robot_spec("panda").urdf
    assert resolve_mesh("package://meshes/collision/link0.obj", panda).is_file()
    model = parse_urdf(xarm)
    assert all(e.mesh.is_file() for els in model.collisions.values() for e in els)
