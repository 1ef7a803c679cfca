"""Scene change between two depth frames: moved objects are found, noise and ignored masks are not."""
import numpy as np

from perception.change import arrived, changed_region, colour_match, colour_signature, resting_centre
from perception.transforms import look_at

H, W = 120, 160
K = np.array([[150.0, 0, 80], [0, 150.0, 60], [0, 0, 1]])


def table_scene(rng, boxes, noise=0.002):
    """Depth of a camera 1 m above a table (z = 0) looking straight down, with boxes
    (u0, v0, u1, v1, height) standing on it; axial noise of ``noise`` m."""
    depth = np.full((H, W), 1.0)
    for u0, v0, u1, v1, h in boxes:
        depth[v0:v1, u0:u1] = 1.0 - h
    return (depth + rng.normal(0, noise, depth.shape)).astype(np.float32)


T = look_at(eye=[0.0, 0.0, 1.0], target=[0.0, 0.0, 0.0], up=[0.0, 1.0, 0.0])
WORKSPACE = np.array([[-1.0, -1.0, 0.01], [1.0, 1.0, 0.5]])


def test_a_moved_object_is_a_change_and_noise_is_not():
    rng = np.random.default_rng(0)
    a = table_scene(rng, [(20, 20, 50, 50, 0.1), (100, 60, 130, 90, 0.08)])
    same = table_scene(rng, [(20, 20, 50, 50, 0.1), (100, 60, 130, 90, 0.08)])
    moved = table_scene(rng, [(20, 20, 50, 50, 0.1), (90, 60, 120, 90, 0.08)])
    quiet = changed_region(a, same, K, T, WORKSPACE)
    assert quiet.largest_blob == 0
    change = changed_region(a, moved, K, T, WORKSPACE)
    assert change.largest_blob >= 200
    assert not change.changed[20:50, 20:50].any()  # the box that stayed


def test_the_ignored_mask_hides_the_picked_object():
    rng = np.random.default_rng(1)
    a = table_scene(rng, [(20, 20, 50, 50, 0.1), (100, 60, 130, 90, 0.08)])
    picked = table_scene(rng, [(100, 60, 130, 90, 0.08)])  # the first box left
    mask = np.zeros((H, W), bool)
    mask[20:50, 20:50] = True
    assert changed_region(a, picked, K, T, WORKSPACE).largest_blob >= 500
    assert changed_region(a, picked, K, T, WORKSPACE, ignore=mask).largest_blob == 0


def test_changes_outside_the_workspace_do_not_count():
    rng = np.random.default_rng(2)
    a = table_scene(rng, [(20, 20, 50, 50, 0.1)])
    b = table_scene(rng, [(20, 20, 50, 50, 0.1), (100, 60, 130, 90, 0.08)])
    # a workspace covering only the left part of the table (x < -0.1 m in the world)
    left = np.array([[-1.0, -1.0, 0.01], [-0.1, 1.0, 0.5]])
    assert changed_region(a, b, K, T, WORKSPACE).largest_blob > 0
    assert changed_region(a, b, K, T, left).largest_blob == 0


def test_after_only_counts_what_came_to_lie_in_the_workspace_not_what_hides_it():
    """Something passing in front (nearer than the workspace's top) hides what the before frame
    saw in it: a change where either frame sees the workspace, none where only the after frame
    must; an object that came to lie inside counts either way."""
    rng = np.random.default_rng(3)
    a = table_scene(rng, [(20, 20, 50, 50, 0.1), (90, 40, 120, 80, 0.05)])  # a low box inside
    hidden = table_scene(rng, [(20, 20, 50, 50, 0.1), (90, 40, 120, 80, 0.7)])  # something 0.7 m up over it
    arrived = table_scene(rng, [(20, 20, 50, 50, 0.1), (90, 40, 120, 80, 0.2)])
    assert changed_region(a, hidden, K, T, WORKSPACE).largest_blob >= 1000
    assert changed_region(a, hidden, K, T, WORKSPACE, after_only=True).largest_blob == 0
    assert changed_region(a, arrived, K, T, WORKSPACE, after_only=True).largest_blob >= 1000


# ---- arrived: what of an object's colour came to lie in a container
INNER = np.array([[-0.2, -0.15, 0.005], [0.2, 0.15, 0.5]])  # a bin's inner volume, world frame here


RED, BLUE = (200, 30, 30), (30, 30, 200)


def signature(*colours):
    return colour_signature(np.array(colours, np.uint8))


def painted(boxes, colour=RED):
    """RGB of the table scene: grey, with the boxes (as for :func:`table_scene`) in ``colour``."""
    rgb = np.full((H, W, 3), 120, np.uint8)
    for u0, v0, u1, v1, _ in boxes:
        rgb[v0:v1, u0:u1] = colour
    return rgb


def test_an_object_of_its_colour_inside_the_walls_has_arrived():
    rng = np.random.default_rng(4)
    block = (60, 45, 90, 70, 0.1)  # ~0.17 x 0.15 m in the middle of the bin
    before, after = table_scene(rng, []), table_scene(rng, [block])
    grey = painted([])
    got = arrived(before, after, grey, painted([block]), K, T, INNER, signature(RED))
    assert got.pixels >= 0.9 * 30 * 25 and got.across == 0
    # where it lies: its top, in the middle of the bin
    assert len(got.points) >= got.pixels and np.all(np.abs(got.points[:, :2].mean(0)) < 0.05)
    assert np.allclose(np.percentile(got.points[:, 2], 95), 0.1, atol=0.01)
    # shaded (darker), it is the same colour; another colour's object is not the one asked about
    assert arrived(before, after, grey, painted([block], (100, 15, 15)), K, T, INNER, signature(RED)).pixels >= 600
    assert arrived(before, after, grey, painted([block], BLUE), K, T, INNER, signature(RED)).pixels == 0
    assert arrived(before, after, grey, painted([block], BLUE), K, T, INNER, signature(RED, BLUE)).pixels >= 600
    # the same red where there was red (a box already there): no change, nothing arrived
    assert arrived(after, after, painted([block]), painted([block]), K, T, INNER, signature(RED)).pixels == 0


def test_a_hollow_object_counts_by_its_colour_where_its_depth_hardly_changed():
    """A mug standing in the bin, seen from above: its inside lies a few millimetres over the floor
    (no depth change), but it is the mug's colour where the floor's was."""
    rng = np.random.default_rng(6)
    rim, inside = (60, 45, 90, 70, 0.1), (64, 49, 86, 66, 0.01)
    before, after = table_scene(rng, []), table_scene(rng, [rim, inside])
    got = arrived(before, after, painted([]), painted([rim], BLUE), K, T, INNER, signature(BLUE))
    assert got.pixels >= 0.9 * 30 * 25 > 1.5 * got.changed  # the changed depth alone: the rim


def test_an_object_across_the_wall_or_beside_the_bin_has_not_arrived():
    rng = np.random.default_rng(5)
    across = (100, 45, 140, 70, 0.1)  # from x ~ 0.12 m (inside) to ~ 0.36 m (outside the 0.2 m wall)
    beside = (130, 45, 150, 70, 0.1)
    before, grey = table_scene(rng, []), painted([])
    got = arrived(before, table_scene(rng, [across]), grey, painted([across]), K, T, INNER, signature(RED))
    assert got.pixels == 0 and got.across > 0
    # its points reach over the wall: their middle lies outside it
    assert got.points[:, 0].max() > 0.3 and got.points[:, 0].min() < 0.15 and got.points[:, 0].mean() > 0.2
    got = arrived(before, table_scene(rng, [beside]), grey, painted([beside]), K, T, INNER, signature(RED))
    assert got.pixels == 0 and got.across == 0 and len(got.points) == 0
    assert arrived(before, table_scene(rng, []), grey, grey, K, T, INNER, signature(RED)).changed == 0


def test_the_resting_centre_lies_halfway_between_the_top_seen_and_what_it_came_to_lie_on():
    rng = np.random.default_rng(7)
    grey = painted([])
    standing = (60, 45, 75, 60, 0.2)  # a tall box on the floor: its centre 0.1 m up
    got = arrived(table_scene(rng, []), table_scene(rng, [standing]), grey, painted([standing]), K, T, INNER,
                  signature(RED))
    centre = resting_centre(got, thickness=0.05)
    assert np.allclose(centre[2], 0.1, atol=0.01) and np.all(np.abs(centre[:2]) < 0.1)
    # a 4 cm thin one come to lie on a 15 cm pile (blue, there before): its centre 17 cm up
    pile, thin = (50, 40, 110, 80, 0.15), (60, 45, 90, 70, 0.19)
    got = arrived(table_scene(rng, [pile]), table_scene(rng, [pile, thin]), painted([pile], BLUE),
                  painted([thin]), K, T, INNER, signature(RED))
    assert np.allclose(resting_centre(got, thickness=0.04)[2], 0.17, atol=0.01)
    # nothing under it seen before: no lower than its thickness under its top
    gone = type(got)(got.pixels, got.across, got.changed, got.points, np.full_like(got.under, np.nan))
    assert np.allclose(resting_centre(gone, thickness=0.04)[2], 0.17, atol=0.01)
    # across the wall: its middle is over it
    across = (100, 45, 140, 70, 0.1)
    got = arrived(table_scene(rng, []), table_scene(rng, [across]), grey, painted([across]), K, T, INNER,
                  signature(RED))
    assert resting_centre(got, thickness=0.05)[0] > 0.2
    assert resting_centre(arrived(table_scene(rng, []), table_scene(rng, []), grey, grey, K, T, INNER,
                                  signature(RED)), thickness=0.05) is None


def test_a_colour_signature_keeps_an_objects_hues_whatever_the_shading_and_its_greys():
    yellow, green_tip, grey, wood = (220, 190, 30), (90, 160, 40), (128, 128, 128), (150, 100, 50)
    banana = signature(*[yellow] * 80, *[green_tip] * 20)
    assert colour_match(np.array([yellow, (110, 95, 15), green_tip], np.uint8), banana).all()
    # nor red, blue, grey, the bin's green or a hammer's wood (hue 30 degrees against the banana's 50)
    assert not colour_match(np.array([RED, BLUE, grey, (60, 100, 70), wood], np.uint8), banana).any()
    hammer = signature(*[wood] * 60, *[grey] * 40)
    assert colour_match(np.array([grey, (40, 40, 40), wood, (75, 50, 25)], np.uint8), hammer).all()
    assert not colour_match(np.array([grey], np.uint8), signature(RED)).any()
    assert not signature().any()
