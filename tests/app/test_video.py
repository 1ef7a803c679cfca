"""app/video.py: the viewer camera renders the world, the step hook renders every k physics steps,
and the MP4 and GIF encoders write the frames they were given."""
import cv2
import numpy as np
import pytest
from PIL import Image

from app.config import load_config
from app.video import StepRecorder, VideoError, ViewerCamera, ViewerConfig, frame_interval, open_video
from robot.execution import move_to
from robot.world import World

VIEW = ViewerConfig(width=128, height=96, fps=20)  # 240 Hz physics: a frame every 12 steps


@pytest.fixture(scope="module")
def world():
    with World(load_config()) as w:
        yield w


def _clip(world, path, q_offset):
    """Record a joint move of the arm; returns (frames rendered, physics steps)."""
    q0 = world.arm.q()
    every = frame_interval(VIEW, world.config.world.time_step)
    writer = open_video(path, VIEW.fps, (VIEW.width, VIEW.height))
    with StepRecorder(world, ViewerCamera(VIEW), writer, every) as rec:
        res = move_to(world, q0 + q_offset)
    writer.close()
    assert res.success and "step" not in vars(world)  # the hook is gone after the block
    return rec.n_frames, rec.n_steps, every


def test_frame_interval():
    assert frame_interval(VIEW, 1 / 240) == 12
    assert frame_interval(ViewerConfig(fps=120), 1 / 30) == 1


def test_viewer_camera_sees_the_robot_move(world):
    cam = ViewerCamera(VIEW)
    a = cam.render(world.client)
    q = world.arm.q()
    world.arm.reset(q + np.r_[0.8, np.zeros(len(q) - 1)])
    b = cam.render(world.client)
    world.arm.reset(q)
    assert a.shape == (96, 128, 3) and a.dtype == np.uint8
    assert a.std() > 10  # not a blank image
    assert np.mean(np.any(a != b, axis=2)) > 0.005  # the arm turned: pixels changed


def test_mp4_has_one_frame_per_interval(world, tmp_path):
    path = tmp_path / "clip.mp4"
    n_frames, n_steps, every = _clip(world, path, np.r_[0.5, 0.3, np.zeros(world.arm.dof - 2)])
    assert n_frames == 1 + n_steps // every and n_frames > 10
    cap = cv2.VideoCapture(str(path))
    count, shape = 0, None
    while True:
        ok, img = cap.read()
        if not ok:
            break
        count, shape = count + 1, img.shape
    cap.release()
    assert count == n_frames and shape == (96, 128, 3)
    assert cv2.VideoCapture(str(path)).get(cv2.CAP_PROP_FPS) == pytest.approx(VIEW.fps)


def test_gif_keeps_the_clip_length(world, tmp_path):
    path = tmp_path / "clip.gif"
    n_frames, _, _ = _clip(world, path, np.r_[-0.5, -0.3, np.zeros(world.arm.dof - 2)])
    with Image.open(path) as im:
        durations, sizes = [], set()
        for k in range(im.n_frames):
            im.seek(k)
            durations.append(im.info["duration"])
            sizes.add(im.size)
    # Pillow merges a frame identical to the previous one, adding its duration: the length is kept
    assert sum(durations) == pytest.approx(n_frames * 1000 / VIEW.fps)
    assert sizes == {(128, 96)} and len(durations) > n_frames // 2


def test_bad_videos_are_clear_errors(world, tmp_path):
    with pytest.raises(VideoError, match="unknown video suffix '.avi'"):
        open_video(tmp_path / "clip.avi", 20, (64, 48))
    with pytest.raises(VideoError, match="does not exist"):
        open_video(tmp_path / "no" / "clip.mp4", 20, (64, 48))
    with pytest.raises(VideoError, match="viewer width"):
        ViewerConfig(width=4)
    w = open_video(tmp_path / "clip.mp4", 20, (64, 48))
    with pytest.raises(VideoError, match="frame must be"):
        w.add(np.zeros((10, 10, 3), np.uint8))
    w.close()
    with pytest.raises(VideoError, match="no frames"):
        open_video(tmp_path / "empty.gif", 20, (64, 48)).close()
