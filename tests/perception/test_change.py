"""Scene change between two depth frames: moved objects are found, noise and ignored masks are not."""
import numpy as np

from perception.change import changed_region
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
