"""app/place.py: the bin's height maps and the deepest-bottom-left ranking of hand poses."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from app.place import ROLLING_ROUNDNESS, TOPPLED_GAP, aligned_yaws, bin_map, footprint_roundness, place_poses, surface_points
from robot.scene import build_static_scene

YAWS = np.linspace(-np.pi, np.pi, 16, endpoint=False)
BOX = (0.072, 0.164, 0.213)  # the dev set's cracker box, standing
CAN = (0.0375, 0.25)  # the dev set's chips can: radius, height


@pytest.fixture
def scene(config):
    return build_static_scene(config.world)


def _held_box(scene, extents=BOX, depth=0.03):
    """A box standing on the table and the hand holding it from above, ``depth`` below its top."""
    box = trimesh.creation.box(extents)
    box.apply_translation([0.4, 0.0, scene.table_height + extents[2] / 2])
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # the approach (TCP z) pointing down
    T[:3, 3] = [0.4, 0.0, scene.table_height + extents[2] - depth]
    return box, T


def _held_can(scene):
    """Points on a chips can (``CAN``: radius, height) standing on the table and the hand holding
    it from above, 3 cm below its top."""
    r, h = CAN
    can = trimesh.creation.cylinder(radius=r, height=h, sections=48)
    can.apply_translation([0.4, 0.0, scene.table_height + h / 2])
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = [0.4, 0.0, scene.table_height + h - 0.03]
    return surface_points(can), T


def _to_bin(scene, T_world):
    return (np.linalg.inv(scene.T_world_bin) @ T_world)[:3]


def _footprint(scene, pose, T_grasp, box):
    """The carried box's corners in the bin frame with the hand at ``pose``."""
    v = (pose.T_world_tcp @ np.linalg.inv(T_grasp) @ np.c_[box.vertices, np.ones(8)].T).T[:, :3]
    return (np.linalg.inv(scene.T_world_bin) @ np.c_[v, np.ones(8)].T).T[:, :3]


def test_the_map_has_the_floor_the_walls_at_the_rim_and_what_lies_in_the_bin(scene):
    lying = trimesh.creation.box([0.1, 0.1, 0.05])
    lying.apply_transform(scene.T_world_bin)
    lying.apply_translation([0.0, 0.0, 0.025])  # on the floor, in the middle
    m = bin_map(scene, [lying], cell=0.01, gap=0.02)
    rim = scene.bin_inner_extents[2]
    i0, j0 = np.round(-m.origin / m.cell).astype(int)  # the cell at the bin's centre
    assert m.hand[i0, j0] == pytest.approx(0.05, abs=1e-6)
    assert m.hand[i0 + 10, j0 + 8] == pytest.approx(0.0)  # bare floor
    i_wall = i0 + int(round((scene.bin_inner_extents[0] / 2 + 0.005) / m.cell))
    assert m.hand[i_wall, j0] == pytest.approx(rim)
    assert m.hand[0, 0] < 0  # the table around the bin, below the bin's floor
    # the object may not go against the walls or outside
    assert np.isinf(m.obj[i_wall, j0]) and np.isinf(m.obj[i0 + 19, j0])
    assert m.obj[i0 + 17, j0] == pytest.approx(0.0)


def test_an_empty_bin_takes_a_standing_box_in_a_corner_square_to_the_walls(scene):
    box, T = _held_box(scene)
    hand = np.zeros((0, 3))
    poses, info = place_poses(scene, bin_map(scene, [], gap=0.02), T, surface_points(box), hand,
                                     yaws=YAWS, clearance=0.03)
    costs = [p.cost for p in poses]
    assert poses and costs == sorted(costs) and all(p.push is None for p in poses)
    assert info["centre_z"] == pytest.approx(BOX[2] / 2, abs=0.003)
    fp = _footprint(scene, poses[0], T, box)
    half = scene.bin_inner_extents[:2] / 2 - 0.02
    ext = fp.max(0) - fp.min(0)
    assert ext[0] * ext[1] == pytest.approx(BOX[0] * BOX[1], rel=0.02)  # not turned 45 deg
    assert np.all(fp[:, :2].min(0) >= -half - 0.006) and np.all(fp[:, :2].max(0) <= half + 0.006)
    gaps = np.minimum(fp[:, :2].min(0) + half, half - fp[:, :2].max(0))
    assert np.all(gaps < 0.011)  # against the two walls of a corner (within a cell)
    # released with its lowest point the clearance above the rim
    assert fp[:, 2].min() == pytest.approx(scene.bin_inner_extents[2] + 0.03, abs=1e-6)


def test_a_taken_corner_is_left_for_the_free_ones(scene):
    box, T = _held_box(scene)
    empty = place_poses(scene, bin_map(scene, []), T, surface_points(box), np.zeros((0, 3)), yaws=YAWS,
                        clearance=0.03)[0]
    corner = np.sign(_to_bin(scene, empty[0].T_world_tcp)[:2, 3])
    half = scene.bin_inner_extents[:2] / 2
    tall = trimesh.creation.box([0.12, 0.12, 0.2])
    tall.apply_transform(scene.T_world_bin)
    tall.apply_translation([*(corner * (half - 0.06)), 0.1])  # standing in that corner
    poses, info = place_poses(scene, bin_map(scene, [tall]), T, surface_points(box), np.zeros((0, 3)),
                                 yaws=YAWS, clearance=0.03)
    fp = _footprint(scene, poses[0], T, box)
    lo, hi = fp[:, :2].min(0), fp[:, :2].max(0)
    t_lo, t_hi = corner * (half - 0.06) - 0.06, corner * (half - 0.06) + 0.06
    assert not np.all((lo < t_hi) & (hi > t_lo)), "the box was put onto the standing one"
    assert info["centre_z"] == pytest.approx(BOX[2] / 2, abs=0.003)


def test_a_full_floor_stacks_on_the_lowest_and_the_release_clears_it(scene):
    box, T = _held_box(scene, (0.06, 0.06, 0.06), depth=0.02)
    layer = trimesh.creation.box([*scene.bin_inner_extents[:2], 0.08])  # the floor covered 8 cm high
    layer.apply_transform(scene.T_world_bin)
    layer.apply_translation([0.0, 0.0, 0.04])
    high = trimesh.creation.box([0.08, 0.08, 0.1])  # a block sticking out of the layer
    high.apply_transform(scene.T_world_bin)
    high.apply_translation([0.0, 0.0, 0.13])
    poses, info = place_poses(scene, bin_map(scene, [layer, high]), T, surface_points(box), np.zeros((0, 3)),
                                 yaws=YAWS, clearance=0.03)
    assert info["centre_z"] == pytest.approx(0.08 + 0.03, abs=0.003)
    fp = _footprint(scene, poses[0], T, box)
    assert fp[:, 2].min() == pytest.approx(scene.bin_inner_extents[2] + 0.03, abs=1e-6)
    poses, info = place_poses(scene, bin_map(scene, [layer.copy().apply_translation([0, 0, 0.1])]), T,
                                 surface_points(box), np.zeros((0, 3)), yaws=YAWS, clearance=0.03)
    fp = _footprint(scene, poses[0], T, box)
    assert fp[:, 2].min() == pytest.approx(0.18 + 0.03, abs=0.002)  # over the layer sticking out 6 cm


def test_on_a_pile_above_the_rim_the_object_goes_down_in_the_middle_not_against_a_wall(scene):
    """A full bin (its floor covered to 2 cm over the rim): the walls no longer hold what is put on
    top, so the footprint keeps away from all of them; below the rim it still goes into a corner."""
    box, T = _held_box(scene, (0.06, 0.06, 0.06), depth=0.02)
    half = scene.bin_inner_extents[:2] / 2
    for height, middle in ((0.14, True), (0.04, False)):
        layer = trimesh.creation.box([*scene.bin_inner_extents[:2], height])
        layer.apply_transform(scene.T_world_bin)
        layer.apply_translation([0.0, 0.0, height / 2])
        for robot_xy in (None, [0.0, 0.0]):
            poses, info = place_poses(scene, bin_map(scene, [layer]), T, surface_points(box), np.zeros((0, 3)),
                                      yaws=YAWS, clearance=0.03, robot_xy=robot_xy)
            fp = _footprint(scene, poses[0], T, box)
            gap = np.minimum(fp[:, :2].min(0) + half, half - fp[:, :2].max(0))  # to the nearer wall, per axis
            if middle:
                assert info["centre_z"] > scene.bin_inner_extents[2]
                assert np.all(gap > half - 0.06), (gap, robot_xy)  # the footprint (6 cm) about the middle
            else:
                assert info["centre_z"] < scene.bin_inner_extents[2]
                assert gap.min() < 0.03, (gap, robot_xy)  # against a wall, in a corner


def test_the_fingers_touch_down_first_where_they_reach_below_the_object(scene):
    box, T = _held_box(scene, (0.06, 0.06, 0.06), depth=0.05)
    fingers = np.array([[0.0, y, z] for y in (-0.04, 0.04) for z in (0.0, 0.055)])  # TCP frame, z: down
    poses, info = place_poses(scene, bin_map(scene, []), T, surface_points(box), fingers, yaws=YAWS,
                                 clearance=0.03)
    # the fingertips are 0.055 below the TCP, the box's bottom 0.01: the box stops 4.5 cm up
    assert info["centre_z"] == pytest.approx(0.045 + 0.03, abs=0.003)
    # let go there it comes down flat on the empty floor: nothing to tip off
    from app.place import TIPPING_COST
    assert poses[0].cost < TIPPING_COST


def test_an_object_wider_than_the_bin_has_no_pose(scene):
    box, T = _held_box(scene, (0.5, 0.5, 0.05))
    poses, info = place_poses(scene, bin_map(scene, []), T, surface_points(box), np.zeros((0, 3)), yaws=YAWS,
                                 clearance=0.03)
    assert poses == [] and info["fits"] == 0


def test_with_the_robot_given_the_bin_fills_from_its_back_wall(scene):
    box, T = _held_box(scene)
    half = scene.bin_inner_extents[:2] / 2 - 0.02
    for side in (-1.0, 1.0):  # the robot in front of the bin's -y wall, then of its +y wall
        robot = scene.T_world_bin[:2, 3] + [0.0, 0.5 * side]
        poses, _ = place_poses(scene, bin_map(scene, []), T, surface_points(box), np.zeros((0, 3)), yaws=YAWS,
                                  clearance=0.03, robot_xy=robot)
        fp = _footprint(scene, poses[0], T, box)
        back = half[1] - fp[:, 1].max() if side < 0 else fp[:, 1].min() + half[1]
        assert back < 0.011, side  # against the long wall away from the robot
        assert min(fp[:, 0].min() + half[0], half[0] - fp[:, 0].max()) < 0.011  # and an end wall


def test_a_tall_can_is_offered_pushed_over_and_lies_inside_the_bin(scene):
    r, h = CAN
    pts, T = _held_can(scene)
    standing = place_poses(scene, bin_map(scene, []), T, pts, np.zeros((0, 3)), yaws=YAWS, clearance=0.03)[0]
    assert all(p.push is None for p in standing)
    poses, info = place_poses(scene, bin_map(scene, []), T, pts, np.zeros((0, 3)), yaws=YAWS, clearance=0.03,
                              topple_above=0.03)
    best = poses[0]
    assert best.push is not None and info["pushed"] > 0
    assert info["centre_z"] == pytest.approx(r, abs=0.004)  # lying, not standing (h / 2)
    closing = best.T_world_tcp[:3, 1]
    assert abs(abs(best.push @ closing) - np.linalg.norm(best.push)) < 1e-9  # pushed along the closing axis
    assert np.linalg.norm(best.push) == pytest.approx(2 * r + 0.03, abs=0.004)
    # lowered onto the floor, let go and pushed: where it lies
    v = (best.T_world_tcp @ np.linalg.inv(T) @ np.c_[pts, np.ones(len(pts))].T).T[:, :3]
    floor = scene.T_world_bin[2, 3]
    drop = v[:, 2].min() - floor
    T_release = best.T_world_tcp.copy()
    T_release[2, 3] -= drop
    T_obj = np.eye(4)
    T_obj[2, 3] = -drop
    T_lying = best.toppled(T_obj, T_release)
    lying = (np.linalg.inv(scene.T_world_bin) @ T_lying @ np.c_[v, np.ones(len(v))].T).T[:, :3]
    assert lying[:, 2].min() == pytest.approx(0.0, abs=0.003) and lying[:, 2].max() == pytest.approx(2 * r, abs=0.004)
    half = scene.bin_inner_extents[:2] / 2
    assert np.all(np.abs(lying[:, :2]) <= half - TOPPLED_GAP + 0.003)
    assert max(np.ptp(lying[:, 0]), np.ptp(lying[:, 1])) == pytest.approx(h, abs=0.004)


def test_a_can_that_would_not_stand_steady_where_it_is_let_go_is_not_pushed_over_there(scene, monkeypatch):
    """Pushed over, the can is first let go standing: where it would not stand steady there (on a
    pile's edge, tipping its own way as the hand opens), its pushed-over poses cost as tipping,
    however well it would lie. Here no cell lets it stand steady (``_supported`` says so for its
    standing profile, the first of each yaw's two calls; the lying one is asked as before)."""
    import app.place
    pts, T = _held_can(scene)
    kw = dict(yaws=YAWS, clearance=0.03, topple_above=0.03)
    poses, _ = place_poses(scene, bin_map(scene, []), T, pts, np.zeros((0, 3)), **kw)
    assert poses[0].push is not None and poses[0].cost < app.place.TIPPING_COST
    real, calls = app.place._supported, []

    def standing_never_steady(*a, **k):
        calls.append(1)
        steady = real(*a, **k)
        return np.zeros_like(steady) if len(calls) % 2 == 1 else steady
    monkeypatch.setattr(app.place, "_supported", standing_never_steady)
    poses, info = place_poses(scene, bin_map(scene, []), T, pts, np.zeros((0, 3)), **kw)
    pushed = [p for p in poses if p.push is not None]
    assert pushed and info["pushed"] == len(pushed)
    assert min(p.cost for p in pushed) >= app.place.TIPPING_COST


def test_pushed_over_an_object_may_lie_nearer_the_walls_than_it_could_be_lowered(scene, monkeypatch):
    """A 25 x 5.5 cm slab standing 19 cm tall (a power drill's footprint) fits the bin only along
    its length; pushed over across it, standing and lying it spans 24.5 cm of the bin's 28 cm width:
    more than the width less the 2 cm kept to the walls for lowering it in standing, which lying
    (tipped over inside the bin, never lowered past the rim) it need not keep."""
    box, T = _held_box(scene, (0.25, 0.055, 0.19))
    pts, kw = surface_points(box), dict(yaws=YAWS, clearance=0.03, topple_above=0.03)
    poses, info = place_poses(scene, bin_map(scene, [], gap=0.02), T, pts, np.zeros((0, 3)), **kw)
    assert info["pushed"] > 0 and poses[0].push is not None
    assert info["centre_z"] == pytest.approx(0.055 / 2, abs=0.004)  # lying on its broad side
    best = poses[0]
    T_lying = best.toppled(best.T_world_tcp @ np.linalg.inv(T), best.T_world_tcp)
    lying = (np.linalg.inv(scene.T_world_bin) @ T_lying @ np.c_[box.vertices, np.ones(8)].T).T[:, :3]
    half = scene.bin_inner_extents[:2] / 2
    assert np.all(np.abs(lying[:, :2]) <= half - TOPPLED_GAP + 1e-6)
    assert np.max(np.abs(lying[:, 1])) > half[1] - 0.02  # nearer a long wall than the lowering gap
    monkeypatch.setattr("app.place.TOPPLED_GAP", 0.02)  # kept as far from the walls as a lowered one
    poses, info = place_poses(scene, bin_map(scene, [], gap=0.02), T, pts, np.zeros((0, 3)), **kw)
    assert info["pushed"] == 0 and poses[0].push is None


def _layer(scene, x, y, height):
    """A block on the bin's floor over bin-frame x, y ranges, ``height`` tall."""
    b = trimesh.creation.box([x[1] - x[0], y[1] - y[0], height])
    b.apply_transform(scene.T_world_bin)
    b.apply_translation(scene.T_world_bin[:3, :3] @ [(x[0] + x[1]) / 2, (y[0] + y[1]) / 2, height / 2])
    return b


def test_a_tall_can_lies_on_the_pile_rather_than_tower_over_it_from_a_pit_only_below_the_rim(scene):
    """The floor covered but for a corner pit. 9 cm high: standing in the pit, the chips can's
    centre rests lower (12.5 cm) than lying on the layer (12.75 cm), and its top would stand 13 cm
    over the rim, a tower for the next objects; but lying there its centre is over the rim, where a
    pushed-over can rolls off the pile (7 of 22 such pushes in the benches lost the can, none of 86
    lying lower), so it stands in the pit, its top weighed or not. 6 cm high, it lies on the layer
    below the rim: pushed over."""
    pts, T = _held_can(scene)
    hx, hy = scene.bin_inner_extents[:2] / 2
    kw = dict(yaws=YAWS, clearance=0.03, topple_above=0.03)
    for height, pushed in ((0.09, False), (0.06, True)):
        pile = [_layer(scene, (-hx, hx), (-hy, hy - 0.11), height),
                _layer(scene, (-hx + 0.11, hx), (hy - 0.11, hy), height)]
        bmap = bin_map(scene, pile)
        (best, *_), _ = place_poses(scene, bmap, T, pts, np.zeros((0, 3)), **kw)
        assert (best.push is not None) == pushed
        (best, *_), _ = place_poses(scene, bmap, T, pts, np.zeros((0, 3)), top_weight=1.0, **kw)
        assert (best.push is not None) == pushed
        if pushed:
            assert best.centre_z < scene.bin_inner_extents[2]


def test_a_box_is_pushed_over_onto_the_pile_above_the_rim_where_a_can_is_left_standing(scene):
    """The floor covered 9 cm high, 3 cm under the rim. The cracker box, held across its 7.2 cm
    thickness, is pushed over: lying on the pile its centre rests just over the rim (12.6 cm),
    standing it would at 19.7 cm. The chips can, whose round footprint rolls lying, is left
    standing. (In the benches, cracker boxes pushed over onto the pile above the rim stayed in
    29 of 32 times, standing there 44 of 54; two left standing on a full pile at 20-25 cm fell
    over the back wall.)"""
    hx, hy = scene.bin_inner_extents[:2] / 2
    kw = dict(yaws=YAWS, clearance=0.03, topple_above=0.03)
    bmap = bin_map(scene, [_layer(scene, (-hx, hx), (-hy, hy), 0.09)])
    rim = scene.bin_inner_extents[2]
    box, T = _held_box(scene, (BOX[1], BOX[0], BOX[2]))
    (best, *_), _ = place_poses(scene, bmap, T, surface_points(box), np.zeros((0, 3)), **kw)
    assert best.push is not None and rim < best.centre_z < rim + 0.01
    pts, T = _held_can(scene)
    (best, *_), _ = place_poses(scene, bmap, T, pts, np.zeros((0, 3)), **kw)
    assert best.push is None and best.centre_z > rim + 0.09


def test_footprint_roundness_tells_a_can_from_a_box_a_drill_and_a_bottle():
    can = trimesh.creation.cylinder(radius=0.0375, height=0.25, sections=48)
    assert footprint_roundness(surface_points(can)) >= ROLLING_ROUNDNESS
    square = trimesh.creation.box([0.075, 0.075, 0.25])
    assert footprint_roundness(square.vertices) == pytest.approx(np.pi / 4, abs=1e-3)
    for extents in (BOX, (0.25, 0.055, 0.19), (0.095, 0.06, 0.19)):  # cracker box, drill, mustard bottle
        assert footprint_roundness(trimesh.creation.box(extents).vertices) < ROLLING_ROUNDNESS
    assert footprint_roundness(np.zeros((2, 3))) == 0.0


def test_a_centre_over_the_limit_is_taken_only_where_nothing_else_fits(scene):
    """A full bin: its floor 2 cm over the rim but for a corner 0.5 cm over it. In the middle the
    box's centre would rest 5 cm over the rim, in the corner 3.5 cm, but on a pile the corner costs
    (the walls no longer hold what lies above them): the middle wins, over the 4 cm limit. With the
    limit the corner is taken; with the whole floor that high, the middle still (nothing else fits)."""
    box, T = _held_box(scene, (0.06, 0.06, 0.06), depth=0.02)
    hx, hy = scene.bin_inner_extents[:2] / 2
    rim = scene.bin_inner_extents[2]
    base = _layer(scene, (-hx, hx), (-hy, hy), rim + 0.005)
    raised = [_layer(scene, (-hx, hx), (-hy, hy - 0.10), rim + 0.02),
              _layer(scene, (-hx + 0.10, hx), (hy - 0.10, hy), rim + 0.02)]
    pts, kw = surface_points(box), dict(yaws=YAWS, clearance=0.03)
    for limit, in_corner in ((np.inf, False), (0.04, True)):
        poses, _ = place_poses(scene, bin_map(scene, [base, *raised]), T, pts, np.zeros((0, 3)), centre_limit=limit,
                               **kw)
        fp = _footprint(scene, poses[0], T, box)  # let go 3 cm over where it would rest (or the rim)
        assert fp[:, 2].min() == pytest.approx(rim + (0.035 if in_corner else 0.05), abs=0.002), limit
        assert (fp[:, 0].max() < -hx + 0.10 and fp[:, 1].min() > hy - 0.10) == in_corner, fp
    full = _layer(scene, (-hx, hx), (-hy, hy), rim + 0.02)
    poses, _ = place_poses(scene, bin_map(scene, [full]), T, pts, np.zeros((0, 3)), centre_limit=0.04, **kw)
    assert poses and _footprint(scene, poses[0], T, box)[:, 2].min() == pytest.approx(rim + 0.05, abs=0.002)


def test_where_the_camera_sees_into_the_bin_the_map_is_what_it_sees(scene):
    """A body the twin believes stands 10 cm tall in one half of the bin, where the camera sees
    the floor, and a 5 cm pile it saw in the other half that the twin has no body for: the map
    follows the view (the 90th percentile of a cell's points, noise and all); where it saw too
    few points, the bodies."""
    from app.place import bin_view
    hx, hy = scene.bin_inner_extents[:2] / 2
    believed = _layer(scene, (-hx, 0.0), (-hy, hy), 0.10)
    rng = np.random.default_rng(0)
    inner = (-hy + 0.01, hy - 0.01)
    floor = np.c_[rng.uniform(-hx + 0.01, -0.05, 4000), rng.uniform(*inner, 4000), rng.normal(0.0, 0.001, 4000)]
    pile = np.c_[rng.uniform(0.05, hx - 0.01, 4000), rng.uniform(*inner, 4000), rng.normal(0.05, 0.002, 4000)]
    wall = np.c_[np.full(50, hx + 0.005), rng.uniform(-hy, hy, 50), rng.uniform(0.0, 0.12, 50)]  # its inner face
    pts = np.vstack([floor, pile, wall])
    seen = bin_view(scene, (scene.T_world_bin @ np.c_[pts, np.ones(len(pts))].T).T[:, :3])
    assert len(seen) == len(floor) + len(pile)  # the wall's face is left out (1 cm in from it)
    plain, viewed = bin_map(scene, [believed], cell=0.015), bin_map(scene, [believed], cell=0.015, observed=seen)
    X = plain.origin[0] + plain.cell * np.arange(plain.obj.shape[0])
    Y = plain.origin[1] + plain.cell * np.arange(plain.obj.shape[1])
    at = lambda m, x, y: m.obj[np.argmin(np.abs(X - x)), np.argmin(np.abs(Y - y))]
    assert at(plain, -0.1, 0.0) == pytest.approx(0.10, abs=0.002) and at(viewed, -0.1, 0.0) == pytest.approx(0, abs=0.005)
    assert at(plain, 0.1, 0.0) < 0.01 and at(viewed, 0.1, 0.0) == pytest.approx(0.05, abs=0.005)
    assert at(viewed, -0.02, 0.0) == pytest.approx(0.10, abs=0.002)  # not seen there: the body


def test_an_object_does_not_rest_on_supports_to_one_side_of_its_centre(scene, monkeypatch):
    """A layer 3 cm tall covers the floor but for a 4 cm band along the walls (inside the 2 cm wall
    gap), too narrow for the 6 cm box: in a corner it would rest on the layer's edge, its centre
    over the band, and tip into it. Its centre goes over the layer; without the support check
    (``TIPPING_COST`` 0) it went into the corner, overhanging."""
    import app.place
    box, T = _held_box(scene, (0.06, 0.06, 0.06), depth=0.02)
    hx, hy = scene.bin_inner_extents[:2] / 2
    edge = 0.02 + 0.04
    bmap = bin_map(scene, [_layer(scene, (-hx + edge, hx - edge), (-hy + edge, hy - edge), 0.03)])

    def centre(pose):
        return _footprint(scene, pose, T, box)[:, :2].mean(0)
    (best, *_), _ = place_poses(scene, bmap, T, surface_points(box), np.zeros((0, 3)), yaws=YAWS, clearance=0.03)
    c = centre(best)
    assert abs(c[0]) <= hx - edge - 0.005 and abs(c[1]) <= hy - edge - 0.005, c
    monkeypatch.setattr(app.place, "TIPPING_COST", 0.0)
    (best, *_), _ = place_poses(scene, bmap, T, surface_points(box), np.zeros((0, 3)), yaws=YAWS, clearance=0.03)
    c = centre(best)
    assert abs(c[0]) > hx - edge + 0.005 or abs(c[1]) > hy - edge + 0.005, c


def _rest_by_cell(grid, cells, low, pad_value, window):
    """The rest heights and the support test written out cell by cell: the reference of the
    gathered versions (:func:`app.place._lifted`)."""
    pad = int(np.abs(cells).max())
    G = np.pad(grid, pad, constant_values=pad_value)
    wi, wj = window
    views = [G[pad + wi.start + di:pad + wi.stop + di, pad + wj.start + dj:pad + wj.stop + dj] for di, dj in cells]
    rest = np.full(grid.shape, -np.inf)
    rest[wi, wj] = np.max([v - b for v, b in zip(views, low)], axis=0)
    return rest, views


def test_the_gathered_rest_and_support_equal_the_cell_by_cell_ones():
    from app.place import SUPPORT_TOL, _lifted, _rest, _supported
    rng = np.random.default_rng(3)
    grid = rng.uniform(0.0, 0.1, (30, 24))
    grid[rng.random(grid.shape) < 0.1] = np.inf  # cells the object may not go
    cells = np.unique(rng.integers(-4, 5, (25, 2)), axis=0)
    low = rng.uniform(-0.2, -0.1, len(cells))
    window = (slice(3, 27), slice(2, 20))
    centre = np.array([0.3, -0.4])
    win, H = _lifted(grid, cells, low, np.inf, window)
    rest = _rest(grid.shape, win, H)
    ref_rest, views = _rest_by_cell(grid, cells, low, np.inf, window)
    np.testing.assert_array_equal(rest, ref_rest)
    steady = _supported(grid.shape, win, H, cells, rest, centre, margin=0.5)
    ref = np.ones(grid.shape, bool)
    r = rest[window]
    for i in range(r.shape[0]):
        for j in range(r.shape[1]):
            bears = [k for k, v in enumerate(views) if v[i, j] - low[k] >= r[i, j] - SUPPORT_TOL]
            d = cells[bears].astype(float)
            ref[window[0].start + i, window[1].start + j] = bool(len(bears)) and bool(
                np.all((d.min(0) + 0.5 <= centre) & (centre <= d.max(0) - 0.5)))
    np.testing.assert_array_equal(steady, ref)
    assert 0 < steady[window].sum() < steady[window].size  # both verdicts occur
    _, empty = _lifted(grid, np.zeros((0, 2), int), np.zeros(0), np.inf, window)
    assert np.all(_rest(grid.shape, win, empty) == -np.inf)


def test_a_long_object_fits_the_bin_only_turned_square_to_its_walls(scene):
    """A 36 x 12 cm slab (a hammer's length and head; the bin's 40 x 28 cm less the 2 cm wall gaps
    leave 36 x 24) held with its length 11.25 deg off the bin's: every turn of 16 evenly spaced
    leaves it 11.25 deg off, and it fits neither along nor across the diagonal; the turns of
    :func:`aligned_yaws` set it square, and it fits along the bin."""
    from scipy.spatial.transform import Rotation
    box, T = _held_box(scene, (0.36, 0.12, 0.03), depth=0.01)
    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_euler("z", np.deg2rad(11.25)).as_matrix()
    pivot = np.eye(4)
    pivot[:3, 3] = T[:3, 3]
    move = pivot @ turn @ np.linalg.inv(pivot)  # about the TCP's vertical
    box.apply_transform(move)
    T = move @ T
    pts, kw = surface_points(box), dict(clearance=0.03)
    bmap = bin_map(scene, [], gap=0.02)
    assert place_poses(scene, bmap, T, pts, np.zeros((0, 3)), yaws=YAWS, **kw)[0] == []
    aligned = aligned_yaws(pts, scene.T_world_bin)
    bin_yaw = np.arctan2(scene.T_world_bin[1, 0], scene.T_world_bin[0, 0])
    off = (aligned - bin_yaw + np.deg2rad(11.25)) % (np.pi / 2)
    assert np.all(np.minimum(off, np.pi / 2 - off) < 1e-3)  # each undoes the 11.25 deg, a quarter turn apart
    assert np.all((aligned >= -np.pi) & (aligned < np.pi)) and np.ptp(np.sort(aligned)) > np.pi
    poses, _ = place_poses(scene, bmap, T, pts, np.zeros((0, 3)), yaws=np.r_[YAWS, aligned], **kw)
    assert poses
    fp = _footprint(scene, poses[0], T, box)
    assert np.ptp(fp[:, 0]) == pytest.approx(0.36, abs=0.002)  # along the bin's length


def test_the_smallest_silhouette_is_a_boxs_smallest_face_and_less_for_a_ball():
    from app.place import smallest_silhouette
    box = trimesh.creation.box([0.06, 0.16, 0.21])
    assert smallest_silhouette(box) == pytest.approx(0.06 * 0.16, rel=0.08)
    # a ball fills pi / 4 of its box's face
    ball = trimesh.creation.icosphere(4, 0.03)
    face = np.prod(np.sort(ball.bounding_box_oriented.primitive.extents)[:2])
    assert smallest_silhouette(ball) == pytest.approx(np.pi * 0.03 ** 2, rel=0.08) and smallest_silhouette(ball) < 0.85 * face


def test_free_rectangles_are_the_maximal_ones_and_the_room_a_box_leaves_is_exact():
    from app.place import free_rectangles, room_left
    free = np.ones((4, 6), bool)
    free[0, 0] = free[3, 5] = False
    rects = free_rectangles(free)
    assert rects[0].tolist() == [1, 2, 0, 5] or rects[0].tolist() == [0, 3, 1, 4]  # 12 cells either way
    assert {tuple(r) for r in rects} == {(1, 2, 0, 5), (0, 3, 1, 4), (1, 3, 0, 4), (0, 2, 1, 5)}
    assert free_rectangles(np.zeros((3, 3), bool)).shape == (0, 4)
    rng = np.random.default_rng(0)
    for _ in range(50):  # against every rectangle of a random grid, with a random box taken
        grid = rng.random((6, 5)) < 0.8
        box = np.array([rng.integers(0, 6), 0, rng.integers(0, 5), 0])
        box[1], box[3] = box[0] + rng.integers(0, 3), box[2] + rng.integers(0, 3)
        taken = grid.copy()
        taken[box[0]:box[1] + 1, box[2]:box[3] + 1] = False
        best = max([(r1 - r0 + 1) * (c1 - c0 + 1) for r0 in range(6) for r1 in range(r0, 6) for c0 in range(5)
                    for c1 in range(c0, 5) if taken[r0:r1 + 1, c0:c1 + 1].all()], default=0)
        assert room_left(free_rectangles(grid), box[None])[0] == best


def test_a_box_takes_the_pocket_beside_what_lies_there_rather_than_cut_the_free_floor(scene):
    """A low block covers the front of the floor but for a pocket in one corner. A 10 x 10 cm box
    put in a back corner (as the corners alone have it) takes 10 cm off the free floor's length;
    in the pocket it takes nothing: with the room counted it goes there."""
    hx, hy = scene.bin_inner_extents[:2] / 2
    bmap = bin_map(scene, [_layer(scene, (-hx, hx - 0.14), (-hy, -hy + 0.14), 0.05)])
    box, T = _held_box(scene, (0.1, 0.1, 0.05), depth=0.02)
    kw = dict(yaws=YAWS, clearance=0.03, robot_xy=(0.0, 0.0))
    (corner, *_), _ = place_poses(scene, bmap, T, surface_points(box), np.zeros((0, 3)), **kw)
    (pocket, *_), _ = place_poses(scene, bmap, T, surface_points(box), np.zeros((0, 3)), room_weight=1.0, **kw)
    fp_corner, fp_pocket = _footprint(scene, corner, T, box), _footprint(scene, pocket, T, box)
    assert corner.centre_z == pytest.approx(0.025, abs=0.003) and pocket.centre_z == pytest.approx(0.025, abs=0.003)
    assert fp_corner[:, 1].min() > -hy + 0.14  # behind the block, at the back
    assert fp_pocket[:, 1].max() < -hy + 0.14 + 0.005 and fp_pocket[:, 0].min() > hx - 0.14 - 0.005  # in the pocket
