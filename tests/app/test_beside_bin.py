import numpy as np
import pytest

from app.beside_bin import across_wall, beside_bin_bounds, beside_bin_frame, hangs_over_wall, perceive_beside_bin
from app.config import Config
from perception.transforms import pose_to_matrix, transform_points
from robot.objects import builtin_object_set
from robot.world import World


@pytest.fixture(scope="module")
def shapes(tmp_path_factory):
    return {m.name: m for m in builtin_object_set(tmp_path_factory.mktemp("assets"))}


def _bin_point(world, x, y, z):
    """World point at (x, y, z) in the bin's frame (z from its inner floor)."""
    return transform_points(world.scene.T_world_bin, np.array([[x, y, z]]))[0]


def test_an_object_fallen_beside_the_bin_is_perceived_there_and_one_inside_is_not(shapes, rng):
    """Beside the bin's -x wall on the table: perceived where it lies, from the camera over the
    bin; one in the bin, the bin's walls, the arm at home and the table are not objects there."""
    config = Config()
    with World(config) as world:
        half = world.scene.bin_inner_extents[:2] / 2
        h = world.scene.table_height
        outside = world.add_object(shapes["soup_can"], pose_to_matrix(
            _bin_point(world, -half[0] - 0.01 - 0.08, 0.0, 0.01), [0, 0, 0, 1]))
        world.add_object(shapes["cracker_box"], pose_to_matrix(_bin_point(world, 0.05, 0.0, 0.01), [0, 0, 0, 1]))
        world.settle(1.5, 0.005)
        frame, _ = world.capture_bin(rng, "000_bin")
        result, notes = perceive_beside_bin(frame, config, world.scene, seed=0)
        assert result is not None and notes == []
        assert [p.ok for p in result.objects] == [True]
        centre = result.objects[0].registered.mesh.bounds.mean(0)
        truth = world.object_pose(outside.name)[:3, 3]
        assert np.linalg.norm(centre[:2] - truth[:2]) < 0.03
        assert result.objects[0].detection.attributes.get("colour") is not None
        # kept pixels: on the table beside the bin, none inside its walls or over the table's edge
        masked, standing = beside_bin_frame(frame, config, world.scene)
        pts, _ = masked.points_world()
        local = transform_points(np.linalg.inv(world.scene.T_world_bin), pts)
        assert not np.any(np.all(np.abs(local[:, :2]) <= half + 0.01, axis=1))
        box = beside_bin_bounds(config, world.scene)
        assert np.all(pts >= box[0] - 1e-6) and np.all(pts <= box[1] + 1e-6) and box[1, 2] - h < 0.3
        assert standing > 600
        # the same object seen by the main camera too is left out, with a note
        again, notes = perceive_beside_bin(frame, config, world.scene, seed=0,
                                           avoid=[result.objects[0].registered.mesh.bounds])
        assert again.objects == [] and notes == [f"{result.objects[0].detection.label}: seen by the main camera too"]


def test_the_oracle_sees_only_what_lies_beside_the_bin(shapes, rng):
    """The oracle segmentation (simulator masks of everything the camera over the bin sees) keeps
    only the object on the table beside the bin, not the one in it."""
    config = Config().replace({"segmentation.backend": "oracle"})
    with World(config) as world:
        half = world.scene.bin_inner_extents[:2] / 2
        outside = world.add_object(shapes["soup_can"], pose_to_matrix(
            _bin_point(world, -half[0] - 0.01 - 0.08, 0.0, 0.01), [0, 0, 0, 1]))
        world.add_object(shapes["cracker_box"], pose_to_matrix(_bin_point(world, 0.05, 0.0, 0.01), [0, 0, 0, 1]))
        world.settle(1.5, 0.005)
        frame, render = world.capture_bin(rng, "000_bin")
        result, notes = perceive_beside_bin(frame, config, world.scene, truth=render.body,
                                            exclude_ids=set(world.static_ids.values()) | {world.arm.body})
        assert [p.detection.attributes["body"] for p in result.objects] == [outside.body]
        assert any("nothing of it beside the bin" in n for n in notes)


def test_nothing_beside_the_bin_perceives_nothing(rng):
    config = Config()
    with World(config) as world:
        frame, _ = world.capture_bin(rng, "000_bin")
        assert perceive_beside_bin(frame, config, world.scene) == (None, [])
        assert beside_bin_frame(frame, config, world.scene)[1] < 600  # flying pixels at the walls and the hand
    off = Config().replace({"camera.bin_camera.beside": 0.0})
    assert perceive_beside_bin(frame, off, world.scene) == (None, [])


def test_points_over_the_wall_are_across_it_and_points_beside_it_are_not():
    config = Config()
    with World(config) as world:
        sc = world.scene
        half = sc.bin_inner_extents[:2] / 2 + config.world.bin.wall_thickness
        rim = sc.bin_inner_extents[2]
        over = _bin_point(world, -half[0] - 0.01, 0.0, rim + 0.01)  # a handle over the -x wall's top
        low = _bin_point(world, -half[0] - 0.01, 0.0, rim - 0.06)  # a can's side against the wall
        far = _bin_point(world, -half[0] - 0.06, 0.0, rim + 0.05)  # a bottle standing 5 cm away
        assert across_wall(np.array([over, low]), sc)
        assert not across_wall(np.array([low, far]), sc)
        assert not across_wall(np.zeros((0, 3)), sc) and not across_wall(None, sc)


def test_an_object_over_the_wall_held_up_by_the_bin_hangs_over_it_and_one_on_the_table_does_not():
    """A handle seen over the -y wall's top, nothing under it lower than halfway up the wall (held
    by the bin's contents), hangs over the wall from inside; the same points on an object that
    reaches down to the table (leaning on the wall from outside) do not, nor do points away from
    the wall or no points at all."""
    from types import SimpleNamespace

    import trimesh
    from robot.scene import build_static_scene
    sc = build_static_scene(Config().world)
    half = sc.bin_inner_extents[:2] / 2 + sc.bin_wall_thickness
    rim = float(sc.bin_inner_extents[2])

    def obj(points_local, low_local):  # points (bin frame) and the lowest point of its mesh over the floor
        pts = transform_points(sc.T_world_bin, np.asarray(points_local, float))
        top = pts[:, 2].max()
        box = trimesh.creation.box([0.03, 0.03, top - (sc.T_world_bin[2, 3] + low_local)])
        box.apply_translation([*pts[:, :2].mean(0), (top + sc.T_world_bin[2, 3] + low_local) / 2])
        return SimpleNamespace(registered=SimpleNamespace(mesh=box), points=pts)
    handle = [[0.05, -half[1] - 0.01, rim + 0.01], [0.05, -half[1] - 0.05, rim + 0.03]]
    assert hangs_over_wall(obj(handle, rim - 0.02), sc)
    assert not hangs_over_wall(obj(handle, 0.0 - sc.bin_wall_thickness), sc)  # down to the table
    away = [[0.05, -half[1] - 0.08, rim + 0.01]]
    assert not hangs_over_wall(obj(away, rim - 0.02), sc)
    assert not hangs_over_wall(SimpleNamespace(registered=None, points=None), sc)


def test_the_screen_leaves_out_before_generation_what_the_result_would_leave_out():
    """What lies across the wall, and what overlaps an object the main camera perceived, gets no
    mesh; the screen is plain data (it travels to the perception workers)."""
    import pickle

    from app.beside_bin import ACROSS_REASON, SEEN_REASON, _Screen
    config = Config()
    with World(config) as world:
        sc = world.scene
        half = sc.bin_inner_extents[:2] / 2 + config.world.bin.wall_thickness
        rim = sc.bin_inner_extents[2]
        over = _bin_point(world, -half[0] - 0.01, 0.0, rim + 0.01)
        far = _bin_point(world, -half[0] - 0.06, 0.0, rim + 0.05)
        main_box = np.array([far - 0.02, far + 0.02])
        screen = pickle.loads(pickle.dumps(_Screen.of(config, sc, [main_box])))
        assert screen(np.array([over, far])) == ACROSS_REASON
        assert screen(np.array([far, far + 0.01])) == SEEN_REASON
        assert screen(np.array([far - [0.1, 0, 0], far - [0.12, 0, 0]])) is None


def test_a_piece_of_an_object_left_out_goes_with_it():
    from app.beside_bin import _piece_of_left_out
    from app.perceive import PerceivedObject
    from perception.types import Detection

    def obj(points, pixels, colour="red"):
        mask = np.zeros((10, 20), bool)
        mask.flat[:pixels] = True
        return PerceivedObject(Detection(label=f"{colour} object", score=1.0, box=np.array([0, 0, 20, 10]), mask=mask,
                                         attributes={"colour": colour}), points=np.asarray(points, float))

    config = Config()
    rng = np.random.default_rng(0)
    drill = obj(rng.uniform([0, 0, 0], [0.1, 0.05, 0.2], (500, 3)), 150)
    piece = obj(drill.points[:40] + 0.002, 30)  # on it
    apart = obj(drill.points[:40] + [0.3, 0, 0], 30)  # 30 cm away
    blue = obj(drill.points[:40] + 0.002, 30, "blue")
    assert _piece_of_left_out(piece, [drill], config)
    assert not _piece_of_left_out(apart, [drill], config) and not _piece_of_left_out(blue, [drill], config)
    assert not _piece_of_left_out(drill, [piece], config)  # the larger mask is no piece of the smaller
