import dataclasses
import json

import numpy as np
import pytest
import trimesh

from app.config import Config
from perception.transforms import pose_to_matrix
from robot.arm import top_down
from robot.collision import EXCLUSION_FORMAT, CollisionScene, RobotCollisionModel
from robot.world import World

MARGIN = 0.005  # m, config planning.collision_margin


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("collision-cache")


@pytest.fixture(scope="module")
def xarm(cache):
    """The default world (xArm6, table, bin), an exact scene and a model checking against it."""
    world = World(Config())
    scene = CollisionScene.from_static_scene(world.scene)
    model = RobotCollisionModel(world.arm.spec, world.arm.T_world_base, scene, cache_dir=cache)
    yield world, model
    world.close()


@pytest.fixture
def margin_scene(xarm):
    """Swap in the scene grown by the planning margin for one test."""
    world, model = xarm
    exact = model.scene
    model.scene = CollisionScene.from_static_scene(world.scene, margin=MARGIN)
    yield model.scene
    model.scene = exact


def random_q(model, rng, n):
    lo, hi = np.maximum(model.lower, -np.pi), np.minimum(model.upper, np.pi)
    return rng.uniform(lo, hi, (n, len(lo)))


def grasp_grid(config):
    """Top-down TCP poses over the workspace at grasp (2 cm), pre-grasp and lift heights, and over the bin."""
    w = config.world
    for x in np.linspace(*w.workspace_x, 3):
        for y in np.linspace(*w.workspace_y, 3):
            for dz in (0.02, 0.12, 0.25):
                for yaw in (0.0, np.pi / 2):
                    yield dz, top_down([x, y, w.table_height + dz], yaw)
    b = w.bin
    for dx in (-0.08, 0.0, 0.08):
        yield 0.35, top_down([b.position[0] + dx, b.position[1], w.table_height + b.inner_extents[2] + 0.25])


def test_home_and_top_down_grasps_are_collision_free(xarm, margin_scene):
    world, model = xarm
    arm, g = world.arm, world.arm.spec.gripper
    exact = CollisionScene.from_static_scene(world.scene)
    assert model.is_valid(arm.spec.home)
    solved = 0
    for dz, T in grasp_grid(world.config):
        q, _, _ = arm.ik(T)
        if q is None:
            continue
        solved += 1
        for drive in (g.open, g.closed):
            model.scene = exact  # at the grasp itself the fingers come within the margin of the table
            assert not model.in_collision(q, gripper=drive), (T[:3, 3], drive, model.collisions(q))
            if dz >= 0.12:
                model.scene = margin_scene
                assert model.is_valid(q), (T[:3, 3], drive, model.collisions(q))
    model.set_gripper(g.open)
    assert solved >= 50


def test_a_link_pushed_into_the_table_collides(xarm):
    world, model = xarm
    q = world.arm.spec.home.copy()
    q[1], q[2] = 2.0, -1.0  # shoulder pitched forward, elbow bent down: the forearm dives through the table
    assert model.kinematics.link_transform(q, "link4")[2, 3] < world.scene.table_height
    assert model.in_collision(q) and not model.is_valid(q)
    assert any("table" in pair for pair in model.collisions(q))
    assert model.min_distance(q) == 0.0 and model.min_distance(world.arm.spec.home) > 0.01


def test_the_gripper_through_a_bin_wall_collides_but_inside_the_bin_is_free(xarm):
    world, model = xarm
    s = world.scene
    ix, iy, iz = s.bin_inner_extents
    wall = s.T_world_bin @ np.array([-(ix + 0.01) / 2, 0.0, iz - 0.03, 1.0])
    q, _, _ = world.arm.ik(top_down(wall[:3], 0.0))  # the fingers open across the wall, not astride it
    assert q is not None
    assert ("bin_wall_x-", "left_finger") in model.collisions(q) and not model.is_valid(q)
    inside = s.T_world_bin @ np.array([0.0, 0.0, 0.08, 1.0])
    q, _, _ = world.arm.ik(top_down(inside[:3]))
    assert q is not None and model.is_valid(q), model.collisions(q)


def test_an_attached_box_collides_with_the_table_when_lowered(xarm):
    world, model = xarm
    h = world.scene.table_height
    box = trimesh.creation.box((0.05, 0.05, 0.05))
    T_tcp_box = pose_to_matrix([0, 0, 0.06], [0, 0, 0, 1])  # 6 cm further along the approach (down)
    high, _, _ = world.arm.ik(top_down([0.42, -0.05, h + 0.20]))
    low, _, _ = world.arm.ik(top_down([0.42, -0.05, h + 0.07]))  # box bottom 1.5 cm into the table
    assert model.is_valid(high) and model.is_valid(low)
    model.attach("box", box, T_tcp_box)
    try:
        assert model.attached == "box"
        assert model.is_valid(high)
        assert not model.is_valid(low)
        assert ("box", "table") in model.collisions(low)
        model.detach()
        model.attach("box", box, T_tcp_box, allow=("table",))  # e.g. planning from the resting pose
        assert model.is_valid(low)
        model.detach()
        model.attach("box", box, T_tcp_box)
        T_released = model.tcp_pose(high) @ T_tcp_box
        model.detach(T_world_object=T_released)  # let go: the box stays where it was released
        assert np.allclose(model.scene.pose("box"), T_released)
        model.scene.remove("box")
    finally:
        model.detach()
    assert model.attached is None and model.is_valid(low)


def test_attach_takes_a_scene_body_along_and_detach_puts_it_back(xarm):
    world, model = xarm
    h = world.scene.table_height
    q, _, _ = world.arm.ik(top_down([0.45, 0.0, h + 0.06]))
    can = trimesh.creation.cylinder(0.05, 0.10)  # wider than the open gripper
    T_can = pose_to_matrix([0.45, 0.0, h + 0.053], [0, 0, 0, 1])  # 3 mm over the table: its IK pose is within 5 mm
    model.scene.add_mesh("can", can, T_can)
    try:
        assert not model.is_valid(q)  # the fingers are around (and in) the can
        assert {name for pair in model.collisions(q) for name in pair} & model.gripper_links
        T_tcp_can = np.linalg.inv(model.tcp_pose(q)) @ T_can
        model.attach("can", can, T_tcp_can)
        assert "can" not in model.scene and model.is_valid(q)  # never checked against the gripper
        model.detach()
        assert "can" in model.scene and np.allclose(model.scene.pose("can"), T_can)
    finally:
        model.detach()
        if "can" in model.scene:
            model.scene.remove("can")


def test_scene_bodies_move_and_allowed_pairs_are_ignored(xarm):
    world, model = xarm
    q = world.arm.spec.home
    T_tcp = model.tcp_pose(q)
    cube = trimesh.creation.box((0.12, 0.12, 0.12))
    scene = model.scene
    scene.add_mesh("cube", cube, T_tcp)
    try:
        hits = model.collisions(q)
        assert hits and all("cube" in pair for pair in hits)
        touching = {a if b == "cube" else b for a, b in hits}
        for link in touching:
            model.allow(link, "cube")
        assert model.is_valid(q)
        for link in touching:
            model.disallow(link, "cube")
        assert not model.is_valid(q)
        far = T_tcp.copy()
        far[:3, 3] += [0.0, 0.0, 0.5]
        scene.set_pose("cube", far)
        assert model.is_valid(q) and np.allclose(scene.pose("cube"), far)
        with pytest.raises(ValueError, match="already has a body 'cube'"):
            scene.add_mesh("cube", cube, far)
    finally:
        scene.remove("cube")
    with pytest.raises(KeyError, match="no body 'cube'"):
        scene.remove("cube")


def test_the_margin_keeps_clearance_to_the_scene(xarm):
    world, model = xarm
    q = world.arm.spec.home
    x, y, z_tcp = model.tcp_pose(q)[:3, 3]
    half = np.array([0.2, 0.2, 0.05])
    saved = model.scene
    try:
        def clear(margin, top):  # a slab under the gripper with its top face at height ``top``
            model.scene = CollisionScene(margin)
            model.scene.add_box("slab", pose_to_matrix([x, y, top - half[2]], [0, 0, 0, 1]), half)
            return model.is_valid(q)

        lo, hi = z_tcp - 0.3, z_tcp + 0.05  # clear at lo, touching at hi
        while hi - lo > 1e-4:
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if clear(0.0, mid) else (lo, mid)
        assert clear(0.0, lo - 0.003)
        assert not clear(MARGIN, lo - 0.003)  # 3 mm of clearance is less than the margin
        assert clear(MARGIN, lo - 0.007)
    finally:
        model.scene = saved


def test_fast_checks_agree_with_the_full_diagnostics(xarm, rng):
    world, model = xarm
    g = world.arm.spec.gripper
    for drive in (g.open, 0.5 * (g.open + g.closed)):
        model.set_gripper(drive)
        for q in random_q(model, rng, 150):
            assert model.in_collision(q) == bool(model.collisions(q))
            assert model.is_valid(q) == (not model.in_collision(q))
    model.set_gripper(g.open)
    assert not model.is_valid(model.upper + 0.1) and not model.is_valid(np.full(6, np.nan))
    assert not model.is_valid(np.zeros(3))
    with pytest.raises(ValueError, match="shape"):
        model.in_collision(np.zeros(3))


def pybullet_pairs(world, model, q, drive):
    """Colliding pairs by PyBullet's getClosestPoints (distance <= 0) on the same checks."""
    arm, c = world.arm, world.client
    arm.reset(q, drive)
    index = dict(arm.link_index)
    index[model.kinematics.links[0]] = -1
    hits = set()
    for link in model.geometry_links:
        if link in model._static_links:  # the base stands on the table: never checked against boxes
            continue
        for name, body in world.static_ids.items():
            if c.getClosestPoints(arm.body, body, 0.0, linkIndexA=index[link]):
                hits.add(tuple(sorted((link, name))))
    links = model.geometry_links
    for i, a in enumerate(links):
        for b in links[i + 1:]:
            if frozenset((a, b)) not in model.excluded and c.getClosestPoints(
                    arm.body, arm.body, 0.0, linkIndexA=index[a], linkIndexB=index[b]):
                hits.add(tuple(sorted((a, b))))
    return hits


def test_verdicts_agree_with_pybullet(xarm, rng):
    world, model = xarm
    g = world.arm.spec.gripper
    n, agree, fcl_only = 200, 0, []
    for q in random_q(model, rng, n):
        drive = rng.uniform(g.open, g.closed)
        mine = set(model.collisions(q, gripper=drive))
        theirs = pybullet_pairs(world, model, q, drive)
        agree += bool(mine) == bool(theirs)
        fcl_only += sorted(mine - theirs)
    model.set_gripper(g.open)
    # PyBullet collides convex hulls (of each STL, of each OBJ part) plus a ~1 mm margin: larger
    # than the meshes FCL collides, so the disagreements are contacts PyBullet alone reports
    assert agree / n >= 0.95, agree / n
    assert not fcl_only, fcl_only


def test_tcp_step_count_bounds_the_tcp_motion_per_step(xarm):
    world, model = xarm
    a = world.arm.spec.home
    b = a + np.array([0.8, -0.3, 0.2, 0.5, -0.4, 1.0])
    n = model.tcp_step_count(a, b, 0.005)
    s = np.linspace(0, 1, n + 1)[:, None]
    p = model.tcp_pose(a + s * (b - a))[:, :3, 3]
    assert np.linalg.norm(np.diff(p, axis=0), axis=1).max() <= 0.005 * 1.05
    assert n >= np.linalg.norm(p[-1] - p[0]) / 0.005
    spin = a.copy()
    spin[5] += 1.0  # the TCP lies on the last joint's axis
    assert model.tcp_step_count(a, spin, 0.005) <= 1
    with pytest.raises(ValueError, match="max_ee_step"):
        model.tcp_step_count(a, b, 0.0)


def test_exclusions_are_cached_and_keyed_on_the_urdf(xarm, cache, tmp_path):
    world, model = xarm
    reasons = set(model.exclusion_reasons.values())
    assert {"same anchor", "adjacent"} <= reasons
    assert frozenset(("left_finger", "right_finger")) in model.excluded
    assert frozenset(("link1", "link3")) not in model.excluded
    files = list(cache.glob("xarm6-self-collision-*.json"))
    assert len(files) == 1
    record = json.loads(files[0].read_text())
    assert record["format"] == EXCLUSION_FORMAT
    record["excluded"].setdefault("always in contact", []).append(["link1", "link3"])
    files[0].write_text(json.dumps(record))
    spec = world.arm.spec
    again = RobotCollisionModel(spec, world.arm.T_world_base, cache_dir=cache)
    assert again.exclusion_reasons[frozenset(("link1", "link3"))] == "always in contact"  # read, not recomputed
    # another URDF (here: the same robot, meshes named by absolute paths) gets its own entry
    urdf = tmp_path / "xarm.urdf"
    urdf.write_text(spec.urdf.read_text().replace("package://", str(spec.urdf.parent) + "/"))
    other = RobotCollisionModel(dataclasses.replace(spec, urdf=urdf), world.arm.T_world_base, cache_dir=cache)
    assert len(list(cache.glob("xarm6-self-collision-*.json"))) == 2
    assert frozenset(("link1", "link3")) not in other.excluded


def test_panda_home_is_free_and_agrees_with_pybullet(cache, rng):
    with World(Config().replace({"robot.name": "panda"})) as world:
        scene = CollisionScene.from_static_scene(world.scene)
        model = RobotCollisionModel(world.arm.spec, world.arm.T_world_base, scene, cache_dir=cache)
        assert model.is_valid(world.arm.spec.home)
        assert frozenset(("panda_leftfinger", "panda_rightfinger")) in model.excluded
        g = world.arm.spec.gripper
        agree = 0
        Q = random_q(model, rng, 60)
        for q in Q:
            mine = set(model.collisions(q, gripper=g.open))
            theirs = pybullet_pairs(world, model, q, g.open)
            agree += bool(mine) == bool(theirs)
            assert mine <= theirs
        assert agree / len(Q) >= 0.9


def test_a_mesh_bodys_bvh_is_built_once_per_margin_and_never_shared_in_one_scene(xarm):
    """The twin's scenes are rebuilt for every query from the same bodies: their BVHs are kept
    (per mesh content and margin), and a scene holding the same mesh twice gets two."""
    world, model = xarm
    q = world.arm.spec.home
    T_tcp = model.tcp_pose(q)
    cube = trimesh.creation.box((0.12, 0.12, 0.12))
    a, b, thin = CollisionScene(MARGIN), CollisionScene(MARGIN), CollisionScene(0.0)
    a.add_mesh("cube", cube, T_tcp)
    b.add_mesh("cube", trimesh.Trimesh(cube.vertices.copy(), cube.faces.copy()), T_tcp)  # same content
    thin.add_mesh("cube", cube, T_tcp)
    a.add_mesh("twin", cube, T_tcp)
    assert a._bodies["cube"].geom is b._bodies["cube"].geom
    assert thin._bodies["cube"].geom is not a._bodies["cube"].geom
    assert a._bodies["twin"].geom is not a._bodies["cube"].geom
    saved = model.scene
    try:
        for scene, names in ((a, {"cube", "twin"}), (b, {"cube"})):  # each hit named by its own body
            model.scene = scene
            assert not model.is_valid(q)
            assert {n for pair in model.collisions(q) for n in pair} & {"cube", "twin"} == names
    finally:
        model.scene = saved


def test_a_body_against_the_base_leaves_states_valid_and_still_blocks_the_moving_links():
    """An object fallen against the robot's base touches it whatever the joints do: it does not
    make every state invalid, but the arm may still not pass through it."""
    import trimesh

    from robot.arm import load_robot_spec
    spec = load_robot_spec("xarm6")
    T_base = np.eye(4)
    T_base[2, 3] = 0.75
    box = trimesh.creation.box((0.06, 0.12, 0.1))
    scene = CollisionScene(0.005)
    scene.add_mesh("fallen", box, np.array([[1, 0, 0, -0.02], [0, 1, 0, 0.11], [0, 0, 1, 0.8], [0, 0, 0, 1.0]]))
    model = RobotCollisionModel(spec, T_base, scene)
    assert model.collisions(spec.home) == [("fallen", "link_base")]  # reported, and the base only
    assert model.in_collision(spec.home) and model.is_valid(spec.home)
    # the moving links are checked against it: configurations that bring one into it are invalid
    rng = np.random.default_rng(0)
    lo, hi = np.maximum(model.lower, -np.pi), np.minimum(model.upper, np.pi)
    hits = [q for q in rng.uniform(lo, hi, (400, 6))
            if any("fallen" in p and "link_base" not in p for p in model.collisions(q))]
    assert hits and not any(model.is_valid(q) for q in hits)
