"""Videos of a PyBullet world: a viewer camera, a step hook that renders every k physics steps, and
encoders for MP4 and GIF chosen by the file's suffix.

The viewer camera is not the robot's camera: it looks at the scene from a configurable ``eye`` and
``target`` with a vertical field of view, and renders colour only with PyBullet's TinyRenderer (it
works in DIRECT mode, without a display). :class:`StepRecorder` renders one frame at its start and
one after every ``every`` physics steps of ``world.step``, so a clip played at
``ViewerConfig.fps`` runs at the simulation's own speed.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path

import cv2
import numpy as np
import pybullet

from perception.frame import intrinsic_matrix
from perception.params import spec
from perception.transforms import look_at
from robot.camera import gl_projection, gl_view

LIGHT_DIRECTION = (0.4, -0.6, 1.0)  # world, towards the light


class VideoError(ValueError):
    """A video that cannot be written: an unknown suffix, a bad size, an encoder failure."""


@dataclass(frozen=True)
class ViewerConfig:
    """The viewer camera and clip timing."""

    width: int = field(default=640, metadata=spec("px", 16, 4096, "image width"))
    height: int = field(default=480, metadata=spec("px", 16, 4096, "image height"))
    fov_deg: float = field(default=50.0, metadata=spec("deg", 5.0, 150.0, "vertical field of view"))
    eye: tuple[float, float, float] = field(default=(1.15, -0.95, 1.55), metadata=spec("m", -10, 10, "camera position, world"))
    target: tuple[float, float, float] = field(default=(0.32, 0.08, 0.80), metadata=spec("m", -10, 10, "point looked at, world"))
    fps: float = field(default=24.0, metadata=spec("1/s", 1.0, 120.0, "frames per simulated second, and the playback rate"))

    def __post_init__(self) -> None:
        for f in fields(self):
            lo, hi = f.metadata["lo"], f.metadata["hi"]
            for v in np.atleast_1d(getattr(self, f.name)):
                if not lo <= v <= hi:
                    raise VideoError(f"viewer {f.name} = {getattr(self, f.name)!r}: expected {lo} <= value <= {hi} "
                                     f"({f.metadata['unit']})")


def frame_interval(viewer: ViewerConfig, time_step: float) -> int:
    """Physics steps between two frames: ``round(1 / (fps * time_step))``, at least 1."""
    return max(1, int(round(1.0 / (viewer.fps * time_step))))


class ViewerCamera:
    """Renders (H, W, 3) uint8 RGB of a BulletClient from ``viewer.eye`` towards ``viewer.target``."""

    def __init__(self, viewer: ViewerConfig):
        self.viewer = viewer
        w, h = int(viewer.width), int(viewer.height)
        f = (h / 2) / np.tan(np.deg2rad(viewer.fov_deg) / 2)
        self.K = intrinsic_matrix(f, f, w / 2, h / 2)
        self.T_world_camera = look_at(viewer.eye, viewer.target, (0.0, 0.0, 1.0))
        self._view = gl_view(self.T_world_camera).T.reshape(-1).tolist()
        self._proj = gl_projection(self.K, w, h, 0.05, 10.0).T.reshape(-1).tolist()

    def render(self, client) -> np.ndarray:
        w, h = int(self.viewer.width), int(self.viewer.height)
        _, _, rgba, _, _ = client.getCameraImage(
            w, h, viewMatrix=self._view, projectionMatrix=self._proj, renderer=pybullet.ER_TINY_RENDERER,
            lightDirection=list(LIGHT_DIRECTION), shadow=0, flags=pybullet.ER_NO_SEGMENTATION_MASK)
        return np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[..., :3].copy()


# --------------------------------------------------------------------------- encoders
class Mp4Writer:
    """MP4 (MPEG-4 part 2, ``mp4v``) through OpenCV, frames streamed to the file."""

    def __init__(self, path: Path, fps: float, size: tuple[int, int]):
        self.path, self.size = Path(path), (int(size[0]), int(size[1]))
        self._writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), self.size)
        if not self._writer.isOpened():
            raise VideoError(f"{self.path}: OpenCV cannot open an mp4v video for writing")
        self.n_frames = 0

    def add(self, rgb: np.ndarray) -> None:
        self._writer.write(cv2.cvtColor(_checked(rgb, self.size, self.path), cv2.COLOR_RGB2BGR))
        self.n_frames += 1

    def close(self) -> None:
        self._writer.release()


class GifWriter:
    """Animated GIF through Pillow; each frame is quantised to a palette when added (1 byte per pixel
    kept in memory) and the file written on close. Pillow merges a frame identical to the previous
    one into it, adding its duration, so the clip's length is kept."""

    def __init__(self, path: Path, fps: float, size: tuple[int, int]):
        self.path, self.size = Path(path), (int(size[0]), int(size[1]))
        self.duration_ms = 1000.0 / float(fps)
        self._frames = []
        self.n_frames = 0

    def add(self, rgb: np.ndarray) -> None:
        from PIL import Image

        img = Image.fromarray(_checked(rgb, self.size, self.path), "RGB")
        self._frames.append(img.quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE))
        self.n_frames += 1

    def close(self) -> None:
        if not self._frames:
            raise VideoError(f"{self.path}: no frames to write")
        first, rest = self._frames[0], self._frames[1:]
        try:
            first.save(self.path, save_all=True, append_images=rest, duration=self.duration_ms, loop=0,
                       optimize=False)
        except OSError as e:
            raise VideoError(f"{self.path}: cannot write the GIF ({e})") from None
        self._frames = []


#: file suffix -> encoder
ENCODERS = {".mp4": Mp4Writer, ".gif": GifWriter}


def open_video(path: Path, fps: float, size: tuple[int, int]):
    """The encoder for ``path``'s suffix (``.mp4`` or ``.gif``), writing ``size`` = (width, height)."""
    path = Path(path)
    cls = ENCODERS.get(path.suffix.lower())
    if cls is None:
        raise VideoError(f"{path}: unknown video suffix {path.suffix!r}; use one of {sorted(ENCODERS)}")
    if not path.parent.is_dir():
        raise VideoError(f"{path}: folder {path.parent} does not exist")
    return cls(path, fps, size)


def _checked(rgb: np.ndarray, size: tuple[int, int], path: Path) -> np.ndarray:
    rgb = np.ascontiguousarray(rgb)
    if rgb.dtype != np.uint8 or rgb.shape != (size[1], size[0], 3):
        raise VideoError(f"{path}: frame must be ({size[1]}, {size[0]}, 3) uint8, got {rgb.shape} {rgb.dtype}")
    return rgb


# --------------------------------------------------------------------------- recording
class StepRecorder:
    """Render ``world`` into ``writer`` once at the start and after every ``every`` physics steps.

    A context manager: on entry it wraps ``world.step`` on this instance (the world's class is not
    touched) and renders the first frame; on exit it restores ``world.step``. It does not close
    ``writer``. ``n_frames`` counts what it rendered.
    """

    def __init__(self, world, camera: ViewerCamera, writer, every: int):
        if every < 1:
            raise VideoError(f"frame interval must be >= 1 physics step, got {every}")
        self.world, self.camera, self.writer, self.every = world, camera, writer, int(every)
        self.n_steps = 0
        self.n_frames = 0

    def capture(self) -> None:
        self.writer.add(self.camera.render(self.world.client))
        self.n_frames += 1

    def _step(self, n: int = 1) -> None:
        for _ in range(int(n)):
            self._inner(1)
            self.n_steps += 1
            if self.n_steps % self.every == 0:
                self.capture()

    def __enter__(self) -> StepRecorder:
        if "step" in vars(self.world):
            raise VideoError("world.step is already wrapped by another recorder")
        self._inner = self.world.step
        self.world.step = self._step
        self.capture()
        return self

    def __exit__(self, *exc) -> None:
        del self.world.step
