import dataclasses

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from app.config import Config
from perception.transforms import dict_to_matrix, pose_to_matrix, transform_points
from robot.objects import ObjectModel, load_object_set
from robot.world import World

OFFSET_URDF = """<?xml version="1.0"?>
<robot name="offset">
  <link name="baseLink">
    <inertial><origin xyz="0.03 -0.02 0.05" rpy="0.3 0 0.5"/><mass value="0.3"/>
      <inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0 0 0.04" rpy="0 0 0"/><geometry><box size="0.12 0.06 0.08"/></geometry></visual>
    <collision><origin xyz="0 0 0.04" rpy="0 0 0"/><geometry><box size="0.12 0.06 0.08"/></geometry></collision>
  </link>
</robot>
"""


def noiseless():
    return Config().replace({"camera.noise.enabled": False})


def surface_distance(world, frame, render, name):
    """Distances of the observed points of one object to its true surface at the recorded pose."""
    obj = world.objects[name]
    pts, _ = frame.points_world(render.body == obj.body)
    mesh = obj.model.true_mesh()
    mesh.apply_transform(dict_to_matrix(obj.poses[frame.frame_id]))
    samples, _ = trimesh.sample.sample_surface(mesh, 40000, seed=0)
    return cKDTree(samples).query(pts)[0]


def test_recorded_pose_is_the_link_frame_not_the_centre_of_mass(tmp_path, rng):
    (tmp_path / "offset").mkdir()
    urdf = tmp_path / "offset" / "model.urdf"
    urdf.write_text(OFFSET_URDF)
    with World(noiseless()) as world:
        T = pose_to_matrix([0.45, -0.05, world.scene.table_height + 0.01], [0, 0, 0.38268, 0.92388])
        obj = world.add_object(ObjectModel("offset", urdf), T)
        assert np.allclose(world.object_pose(obj.name), T, atol=1e-6)
        com, _ = world.client.getBasePositionAndOrientation(obj.body)
        assert np.linalg.norm(np.array(com) - T[:3, 3]) > 0.04  # PyBullet's frame differs
        frame, render = world.capture(rng, "000")
        d = surface_distance(world, frame, render, obj.name)
        assert len(d) > 500 and np.median(d) < 0.001


def test_dev_set_truth_agrees_with_rendered_depth(ycb_dir):
    models = {m.name: m for m in load_object_set(ycb_dir)}
    with World(noiseless()) as world:
        rng = np.random.default_rng(1)
        names = world.place_objects([models["YcbMustardBottle"], models["YcbMasterChefCan"],
                                     models["YcbCrackerBox"]], 3, rng)
        frame, render = world.capture(rng, "000")
        for n in names:
            d = surface_distance(world, frame, render, n)
            assert len(d) > 200, n
            assert np.median(d) < 0.002, f"{n}: {np.median(d) * 1000:.2f} mm"


def test_placement_is_on_the_table_apart_and_seeded(ycb_dir):
    models = load_object_set(ycb_dir)
    finals = []
    for _ in range(2):
        with World(Config()) as world:
            names = world.place_objects(models, 5, np.random.default_rng(11))
            assert len(names) == len(set(names)) == 5
            for n in names:
                assert world.on_table(n), n
                assert world.object_speed(n) < 0.02, n
            bodies = [world.objects[n].body for n in names]
            for i, a in enumerate(bodies):
                for b in bodies[i + 1:]:
                    pts = world.client.getClosestPoints(a, b, 0.0)
                    assert all(p[8] > -0.005 for p in pts)  # no interpenetration
            finals.append(np.array([world.object_pose(n)[:3, 3] for n in names]))
    assert np.allclose(finals[0], finals[1], atol=1e-6)  # same seed, same scene


def test_no_object_is_left_leaning_on_the_bin(ycb_dir):
    """A hammer placed at the workspace's edge reaches the bin (seed 13 left it leaning on the wall,
    which a reloaded state does not hold still: it fell at the runner's first step); it is placed
    again, clear of the bin's floor and walls."""
    hammer = next(m for m in load_object_set(ycb_dir) if m.name == "YcbHammer")
    with World(Config()) as world:
        name = world.place_objects([hammer], 1, np.random.default_rng(13))[0]
        bin_bodies = [b for k, b in world.static_ids.items() if k != "table"]
        assert bin_bodies
        assert not any(world.client.getClosestPoints(world.objects[name].body, b, 0.0) for b in bin_bodies)
        assert world.on_table(name)


def test_more_objects_than_models_repeat_with_unique_names(ycb_dir):
    models = load_object_set(ycb_dir)[:2]
    with World(Config()) as world:
        names = world.place_objects(models, 3, np.random.default_rng(2))
        assert len(set(names)) == 3
        truth = world.truth()
        assert {o["name"] for o in truth["objects"]} == set(names)
        assert truth["table"]["height"] == world.scene.table_height
        assert len(truth["bin"]["inner_extents"]) == 3


def test_a_reloaded_world_continues_exactly_as_a_fresh_load_of_its_state(tmp_path):
    """World.reload (the runner, before each attempt) and World.load_state into a new world (replay)
    give the same simulation, bit for bit, through contacts: the basis of replay --verify."""
    from robot.objects import builtin_object_set

    config = Config().replace({"objects.n_objects": 3})
    models = builtin_object_set(tmp_path / "assets")
    rng = np.random.default_rng(4)

    def poke(world):  # contacts: the gripper closes, the arm sweeps, objects tumble
        world.arm.command_gripper(world.arm.spec.gripper.closed)
        q = world.arm.q()
        q[0] += 0.5
        world.arm.command(q)
        for obj in world.objects.values():
            world.client.resetBaseVelocity(obj.body, [0.3, 0.0, 0.5], [2.0, 1.0, 0.0])
        world.step(240)
        return {n: world.object_pose(n) for n in world.objects}, world.arm.q()

    with World(config) as world:
        world.place_objects(models, 3, rng)
        world.arm.command_gripper(world.arm.spec.gripper.open)
        world.step(50)
        state = world.save_state(tmp_path / "s.bullet")
        world.reload(state)
        a, qa = poke(world)
        placed = [(o.model, o.name) for o in world.objects.values()]
        command = (world.arm.spec.gripper.open, world.arm.spec.gripper.force)
    with World(config) as fresh:
        fresh.load_state(placed, state, command)
        b, qb = poke(fresh)
    assert all(np.array_equal(a[n], b[n]) for n in a) and np.array_equal(qa, qb)


def test_the_camera_over_the_bin_sees_all_of_the_bin_and_records_its_poses(rng):
    """Its frame sees the bin's whole floor, with no arm over it at home, and keeps the truth poses
    under its id; without it, asking for its frame is a clear error."""
    with World(noiseless()) as world:
        frame, render = world.capture_bin(rng, "000_bin")
        assert world.bin_camera.T_world_camera[2, 3] > world.scene.table_height + 0.5
        to_bin = np.linalg.inv(world.scene.T_world_bin)
        half = world.scene.bin_inner_extents[:2] / 2
        pts, _ = frame.points_world()
        local = transform_points(to_bin, pts)
        inner = (np.abs(local[:, 0]) < half[0] - 0.01) & (np.abs(local[:, 1]) < half[1] - 0.01)
        floor = local[inner & (np.abs(local[:, 2]) < 0.003)]
        cell = 0.02  # every 2 cm cell of the floor (1 cm inside the walls) is seen
        seen = {(int(np.floor(x / cell)), int(np.floor(y / cell))) for x, y in floor[:, :2]}
        assert len(seen) >= np.prod(np.floor((2 * half - 0.02) / cell))
        arm, _ = frame.points_world(render.body == world.arm.body)
        arm = transform_points(to_bin, arm)
        # at home the arm hangs over the bin's front corner by less than a centimetre
        assert not np.any((np.abs(arm[:, 0]) < half[0] - 0.01) & (np.abs(arm[:, 1]) < half[1] - 0.01))
        assert all("000_bin" in o.poses for o in world.objects.values())
    with World(noiseless().replace({"world.bin.position": [0.3, 0.45], "world.bin.yaw": 0.5})) as world:
        T = world.bin_camera.T_world_camera  # it follows the bin, turned with it
        assert np.allclose(T[:2, 3], [0.3, 0.45]) and np.isclose(T[2, 3], world.scene.table_height + 0.9)
        assert np.allclose(T[:3, 2], [0, 0, -1]) and np.allclose(-T[:3, 1], world.scene.T_world_bin[:3, 1])
    with World(noiseless().replace({"camera.bin_camera.enabled": False})) as world:
        assert world.bin_camera is None
        with pytest.raises(ValueError, match="camera.bin_camera.enabled"):
            world.capture_bin(rng, "000_bin")
