"""The static scene: what counts as inside the bin, in the bin's frame and in the world."""
import numpy as np

from app.config import Config
from robot.scene import INSIDE_ABOVE_RIM, INSIDE_BELOW_FLOOR, build_static_scene


def test_inside_the_bin_runs_from_under_its_floor_to_over_its_rim_within_its_walls():
    scene = build_static_scene(Config().world)
    lo, hi = scene.bin_inner_box()
    half, rim = scene.bin_inner_extents[:2] / 2, scene.bin_inner_extents[2]
    assert np.allclose(lo, [-half[0], -half[1], -INSIDE_BELOW_FLOOR])
    assert np.allclose(hi, [half[0], half[1], rim + INSIDE_ABOVE_RIM])
    for local, inside in (([0, 0, 0.02], True), ([half[0] - 1e-3, 0, rim + INSIDE_ABOVE_RIM - 1e-3], True),
                          ([half[0] + 1e-3, 0, 0.02], False), ([0, -half[1] - 1e-3, 0.02], False),
                          ([0, 0, rim + INSIDE_ABOVE_RIM + 1e-3], False), ([0, 0, -INSIDE_BELOW_FLOOR - 1e-3], False)):
        world = (scene.T_world_bin @ np.r_[local, 1.0])[:3]
        assert scene.inside_bin_local(local) == inside and scene.inside_bin(world) == inside


def test_over_the_walls_the_box_reaches_their_outer_faces():
    scene = build_static_scene(Config().world)
    t, half = Config().world.bin.wall_thickness, scene.bin_inner_extents[:2] / 2
    assert scene.bin_wall_thickness == t
    lo, hi = scene.bin_inner_box(over_walls=True)
    assert np.allclose(hi[:2], half + t) and np.allclose(lo[:2], -half - t)
    assert np.allclose(lo[2], scene.bin_inner_box()[0][2]) and np.allclose(hi[2], scene.bin_inner_box()[1][2])
    on_wall = [half[0] + t / 2, 0, 0.05]
    assert scene.inside_bin_local(on_wall, over_walls=True) and not scene.inside_bin_local(on_wall)


def test_the_margin_is_the_distance_to_the_bins_volume_positive_inside_and_signs_as_inside_bin():
    scene = build_static_scene(Config().replace({"world.bin.yaw": 0.4}).world)  # turned: the bin frame counts
    half, rim = scene.bin_inner_extents[:2] / 2, scene.bin_inner_extents[2]
    top = rim + INSIDE_ABOVE_RIM
    for local, margin in (([0, 0, 0.02], min(half[1], 0.02 + INSIDE_BELOW_FLOOR)),
                          ([half[0] - 0.003, 0, 0.05], 0.003),       # 3 mm inside the +x wall
                          ([half[0] + 0.004, 0, 0.05], -0.004),      # 4 mm past it
                          ([0, 0, top + 0.002], -0.002),             # 2 mm over the 5 cm above the rim
                          ([0.0, 0.0, top - 0.01], 0.01),
                          ([half[0] + 0.003, half[1] + 0.004, 0.05], -0.005)):  # past a corner: 3-4-5
        world = (scene.T_world_bin @ np.r_[local, 1.0])[:3]
        assert np.isclose(scene.bin_margin(world), margin, atol=1e-9), (local, scene.bin_margin(world), margin)
        assert (scene.bin_margin(world) >= 0) == scene.inside_bin(world)
