"""Session records in the ``twinpick-session/1`` format.

A session is a folder, written as the run goes so that a crash loses at most
the item being written: ``events.jsonl`` is appended and fsynced line by line,
every other file is written to a temporary name in the same folder and renamed
into place (``os.replace``). Units are metres, radians and seconds; poses are
``position`` ``[x, y, z]`` and ``orientation_xyzw`` ``[x, y, z, w]`` in the
world frame; cameras follow the OpenCV convention (``K`` the 3x3 intrinsics,
``T_world_camera`` the 4x4 camera-to-world transform)::

    session.json    format, status ("running" | "complete" | "aborted"), seed,
                    config (resolved), versions, started / finished (ISO 8601),
                    robot, camera {width, height, K, near, far}
    events.jsonl    one object per line: {"t", "stage", "object", "event", ...}
    truth.json      ground truth, for evaluation only: {"objects": [...],
                    "bin": {...}, "table": {"height"}}
    frames/<frame id>/rgb.png, depth.npy (float32 z-depth, 0 = no reading),
                    camera.json {K, T_world_camera}
    objects/<object id>/perception.json, mask.png, mesh_world.obj, body/,
                    grasp.json, trajectory.json, outcome.json
    summary.json    attempts, successes, success_rate, ... per-stage timings

:class:`SessionWriter` writes a record, :class:`SessionReader` reads one and
never writes into it. Every problem is a :class:`RecordError` naming the file.
"""
from __future__ import annotations

import datetime as _dt
import importlib.metadata
import importlib.util
import io
import json
import math
import os
import platform
import re
import tempfile
import time
import warnings
from pathlib import Path, PurePath

import cv2
import numpy as np

FORMAT = "twinpick-session/1"
CAMERA_KEYS = ("width", "height", "K", "near", "far")
EVENT_KEYS = ("t", "stage", "object", "event")
_ID_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")
_FORMAT_RE = re.compile(r"^twinpick-session/(\d+)$")


class RecordError(Exception):
    """A session record could not be written or read; the message names the file."""


#: A world's physics state (PyBullet ``saveBullet``): ``objects/<id>/world.bullet`` when the attempt
#: on that object began (written by the runner), or ``world.bullet`` in the session folder.
WORLD_STATE = "world.bullet"


def frame_id(i: int) -> str:
    """Return the id of frame ``i``: ``"000"``, ``"001"``, ..."""
    return f"{int(i):03d}"


def bin_frame_id(main: str) -> str:
    """Return the id of the bin camera's frame taken with main frame ``main``: ``"003_bin"``."""
    return f"{main}_bin"


def main_frame_id(frame_id: str) -> str:
    """Return the id of the main camera's frame that ``frame_id`` was taken with: ``"003"`` for
    ``"003_bin"`` (:func:`bin_frame_id`), itself for a main frame."""
    return str(frame_id).removesuffix("_bin")


def object_id(i: int) -> str:
    """Return the id of object ``i``: ``"obj_000"``, ``"obj_001"``, ..."""
    return f"obj_{int(i):03d}"


def _plain(x):
    """Convert numpy values, tuples and paths to JSON types; NaN/inf become None."""
    if isinstance(x, dict):
        return {(k.item() if isinstance(k, np.generic) else k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, np.generic):
        return _plain(x.item())
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, PurePath):
        return str(x)
    if x is None or isinstance(x, (str, int, bool)):
        return x
    raise TypeError(f"{type(x).__name__} is not JSON serialisable")


def _dumps(data, path: Path, indent: int | None) -> str:
    try:
        return json.dumps(_plain(data), indent=indent, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise RecordError(f"{path}: cannot serialise: {e}") from e


def _write_bytes_atomic(path: Path, payload: bytes) -> None:
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            os.fchmod(fh.fileno(), 0o644)  # mkstemp makes 0600; records are shared
            fh.write(payload)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(e, OSError):
            raise RecordError(f"{path}: cannot write: {e}") from e
        raise


def write_json_atomic(path: Path, data) -> None:
    """Write ``data`` as JSON to ``path`` via a fsynced temporary file and ``os.replace``.

    Numpy arrays and scalars become lists and numbers, NaN/inf become null. On
    any failure the previous content of ``path`` is intact and no temporary
    file is left.

    Raises
    ------
    RecordError
        If ``data`` is not serialisable or the file cannot be written.
    """
    path = Path(path)
    _write_bytes_atomic(path, (_dumps(data, path, indent=1) + "\n").encode("utf-8"))


def _check_id(kind: str, value: str) -> str:
    if not isinstance(value, str) or not _ID_RE.match(value):
        raise RecordError(f"invalid {kind} {value!r}: use letters, digits, '_', '.', '-'")
    return value


def _version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def _default_versions() -> dict:
    versions = {"python": platform.python_version(), "numpy": np.__version__}
    if importlib.util.find_spec("pybullet") is not None:
        versions["pybullet"] = _version("pybullet")
    return {**versions, "twinpick": _version("twinpick")}


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="milliseconds")


def _write_png(path: Path, image: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise RecordError(f"{path}: PNG encoding failed")
    _write_bytes_atomic(path, buf.tobytes())


class SessionWriter:
    """Write a session record into a new folder ``root``.

    Parameters
    ----------
    root : Path
        Folder of the record; created. It must not exist or must be empty.
    seed, config, robot
        Random seed, resolved configuration and robot (name or dict) of the run.
    camera : dict
        ``{width, height, K, near, far}``.
    versions : dict, optional
        Software versions; defaults to python, numpy, pybullet and twinpick.

    Use as a context manager: leaving the block normally finishes the record
    as ``"complete"``, an escaping exception (KeyboardInterrupt included) as
    ``"aborted"``; the exception is not swallowed.
    """

    def __init__(self, root: Path, *, seed: int, config: dict, robot: dict | str,
                 camera: dict, versions: dict | None = None):
        self.root = Path(root)
        if self.root.exists() and (not self.root.is_dir() or any(self.root.iterdir())):
            raise RecordError(f"{self.root}: exists and is not an empty folder; "
                              "refusing to overwrite a record")
        meta_path = self.root / "session.json"
        missing = [k for k in CAMERA_KEYS if k not in camera]
        if missing:
            raise RecordError(f"{meta_path}: camera lacks {missing}")
        self._t0 = time.monotonic()
        meta = {"format": FORMAT, "status": "running", "seed": seed, "config": config,
                "versions": _default_versions() if versions is None else versions,
                "started": _now(), "finished": None, "robot": robot, "camera": camera}
        # a plain copy, checked before anything is created; later changes to the
        # caller's dicts do not leak into the record
        self._meta = json.loads(_dumps(meta, meta_path, indent=None))
        self.root.mkdir(parents=True, exist_ok=True)
        write_json_atomic(self.root / "session.json", self._meta)
        self._events_path = self.root / "events.jsonl"
        self._events = open(self._events_path, "a", encoding="utf-8")
        os.fsync(self._events.fileno())

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        self.finish("aborted" if exc_type is not None else "complete")
        return False

    def event(self, stage: str, event: str, object: str | None = None, **fields) -> None:
        """Append one event; ``t`` is seconds since the writer was created."""
        if "t" in fields:
            raise RecordError(f"{self._events_path}: 't' is set by the writer")
        line = {"t": time.monotonic() - self._t0, "stage": stage, "object": object,
                "event": event, **fields}
        text = _dumps(line, self._events_path, indent=None) + "\n"
        if self._events is None or self._events.closed:
            self._events = open(self._events_path, "a", encoding="utf-8")
        self._events.write(text)
        self._events.flush()
        os.fsync(self._events.fileno())

    def write_frame(self, frame_id: str, rgb: np.ndarray, depth: np.ndarray,
                    K: np.ndarray, T_world_camera: np.ndarray, camera: str | None = None) -> Path:
        """Write ``frames/<frame_id>/`` (rgb.png, depth.npy, camera.json); return the folder.

        ``rgb`` is (H, W, 3) uint8 RGB, ``depth`` (H, W) z-depth in metres
        (stored as float32, 0 = no reading). ``camera`` names a camera other than the main one
        (``"bin"``: the camera over the bin), kept in camera.json beside K and T_world_camera.
        """
        d = self.root / "frames" / _check_id("frame id", frame_id)
        rgb, depth = np.asarray(rgb), np.asarray(depth)
        K, T = np.asarray(K, dtype=float), np.asarray(T_world_camera, dtype=float)
        if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
            raise RecordError(f"{d / 'rgb.png'}: rgb must be (H, W, 3) uint8, "
                              f"got {rgb.shape} {rgb.dtype}")
        if depth.shape != rgb.shape[:2]:
            raise RecordError(f"{d / 'depth.npy'}: depth shape {depth.shape} != {rgb.shape[:2]}")
        if K.shape != (3, 3) or T.shape != (4, 4):
            raise RecordError(f"{d / 'camera.json'}: K must be 3x3 and T_world_camera 4x4")
        d.mkdir(parents=True, exist_ok=True)
        _write_png(d / "rgb.png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        buf = io.BytesIO()
        np.save(buf, depth.astype(np.float32), allow_pickle=False)
        _write_bytes_atomic(d / "depth.npy", buf.getvalue())
        write_json_atomic(d / "camera.json", {"K": K, "T_world_camera": T, **({"camera": camera} if camera else {})})
        return d

    def object_dir(self, object_id: str) -> Path:
        """Create and return ``objects/<object_id>/``."""
        d = self.root / "objects" / _check_id("object id", object_id)
        d.mkdir(parents=True, exist_ok=True)
        return d

    def write_object_json(self, object_id: str, name: str, data: dict) -> Path:
        """Write ``objects/<object_id>/<name>`` (e.g. ``"perception.json"``) atomically."""
        if not _check_id("file name", name).endswith(".json"):
            raise RecordError(f"{name!r}: object files written here must end in .json")
        path = self.object_dir(object_id) / name
        write_json_atomic(path, data)
        return path

    def write_mask(self, object_id: str, mask: np.ndarray) -> Path:
        """Write the (H, W) boolean ``mask`` as ``objects/<object_id>/mask.png`` (0/255)."""
        path = self.object_dir(object_id) / "mask.png"
        mask = np.asarray(mask)
        if mask.ndim != 2:
            raise RecordError(f"{path}: mask must be (H, W), got {mask.shape}")
        _write_png(path, np.where(mask.astype(bool), 255, 0).astype(np.uint8))
        return path

    def write_truth(self, truth: dict) -> None:
        """Rewrite ``truth.json`` atomically."""
        write_json_atomic(self.root / "truth.json", truth)

    def write_summary(self, summary: dict) -> None:
        """Rewrite ``summary.json`` atomically."""
        write_json_atomic(self.root / "summary.json", summary)

    def finish(self, status: str = "complete") -> None:
        """Set ``status`` (``"complete"`` or ``"aborted"``) and ``finished``; close events.

        May be called again; the later call updates status and time.
        """
        if status not in ("complete", "aborted"):
            raise RecordError(f"{self.root / 'session.json'}: bad final status {status!r}")
        if self._events is not None and not self._events.closed:
            self._events.close()
        self._meta.update(status=status, finished=_now())
        write_json_atomic(self.root / "session.json", self._meta)


def _read_json(path: Path, required: bool = True):
    if not path.is_file():
        if required:
            raise RecordError(f"{path}: missing")
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise RecordError(f"{path}: malformed: {e}") from e
    if not isinstance(data, dict):
        raise RecordError(f"{path}: malformed: expected a JSON object")
    return data


def _subdirs(path: Path) -> list[str]:
    if not path.is_dir():
        return []
    return sorted(p.name for p in path.iterdir()
                  if p.is_dir() and _ID_RE.match(p.name) and not p.name.endswith(".tmp"))


class SessionReader:
    """Read a ``twinpick-session/1`` record; never writes into it.

    Raises
    ------
    RecordError
        If ``root`` or ``session.json`` is missing or malformed, or the format
        is newer than or unknown to this reader.
    """

    def __init__(self, root: Path):
        self.root = Path(root)
        if not self.root.is_dir():
            raise RecordError(f"{self.root}: no such session folder")
        path = self.root / "session.json"
        self.meta = _read_json(path)
        fmt = self.meta.get("format")
        if fmt != FORMAT:
            m = _FORMAT_RE.match(fmt) if isinstance(fmt, str) else None
            if m and int(m.group(1)) > 1:
                raise RecordError(f"{path}: format {fmt!r} is newer than this reader "
                                  f"supports ({FORMAT})")
            raise RecordError(f"{path}: unknown format {fmt!r} (expected {FORMAT})")

    def events(self) -> list[dict]:
        """Return the events; a truncated last line (crash mid-write) is skipped with a warning."""
        path = self.root / "events.jsonl"
        try:
            raw = path.read_bytes()
        except OSError as e:
            raise RecordError(f"{path}: cannot read: {e}") from e
        lines = raw.split(b"\n")
        out = []
        for n, line in enumerate(lines, start=1):
            if not line.strip():
                continue
            try:
                ev = json.loads(line.decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError) as e:
                if n == len(lines):  # no trailing newline: interrupted while writing
                    warnings.warn(f"{path}: ignoring truncated last line {n}", stacklevel=2)
                    break
                raise RecordError(f"{path}: line {n}: malformed JSON: {e}") from e
            if not isinstance(ev, dict) or any(k not in ev for k in EVENT_KEYS):
                raise RecordError(f"{path}: line {n}: expected an object with {list(EVENT_KEYS)}")
            out.append(ev)
        return out

    def truth(self) -> dict:
        """Return ``truth.json``."""
        return _read_json(self.root / "truth.json")

    def frame_ids(self) -> list[str]:
        """Return the ids of the folders under ``frames/``, sorted."""
        return _subdirs(self.root / "frames")

    def frame(self, frame_id: str) -> dict:
        """Return ``{"rgb", "depth", "K", "T_world_camera", "camera"}`` of one frame (``camera``:
        ``"main"``, or the name camera.json gives another one, ``"bin"``)."""
        d = self.root / "frames" / _check_id("frame id", frame_id)
        rgb_path, depth_path = d / "rgb.png", d / "depth.npy"
        bgr = cv2.imread(str(rgb_path), cv2.IMREAD_COLOR) if rgb_path.is_file() else None
        if bgr is None:
            raise RecordError(f"{rgb_path}: missing or not a readable PNG")
        try:
            depth = np.load(depth_path, allow_pickle=False)
        except (OSError, ValueError, EOFError) as e:
            raise RecordError(f"{depth_path}: missing or malformed: {e}") from e
        if depth.dtype != np.float32 or depth.shape != bgr.shape[:2]:
            raise RecordError(f"{depth_path}: expected float32 {bgr.shape[:2]}, "
                              f"got {depth.dtype} {depth.shape}")
        cam_path = d / "camera.json"
        cam = _read_json(cam_path)
        try:
            K = np.asarray(cam["K"], dtype=float)
            T = np.asarray(cam["T_world_camera"], dtype=float)
        except (KeyError, TypeError, ValueError) as e:
            raise RecordError(f"{cam_path}: malformed: {e!r}") from e
        if K.shape != (3, 3) or T.shape != (4, 4):
            raise RecordError(f"{cam_path}: K must be 3x3 and T_world_camera 4x4")
        camera = cam.get("camera", "main")
        if not isinstance(camera, str):
            raise RecordError(f"{cam_path}: camera must be a name, got {camera!r}")
        return {"rgb": cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), "depth": depth, "K": K,
                "T_world_camera": T, "camera": camera}

    def object_ids(self) -> list[str]:
        """Return the ids of the folders under ``objects/``, sorted."""
        return _subdirs(self.root / "objects")

    def object_json(self, object_id: str, name: str) -> dict | None:
        """Return ``objects/<object_id>/<name>``, or None if it does not exist."""
        d = self.root / "objects" / _check_id("object id", object_id)
        return _read_json(d / _check_id("file name", name), required=False)

    def mask(self, object_id: str) -> np.ndarray | None:
        """Return the boolean mask of an object, or None if it has none."""
        path = self.root / "objects" / _check_id("object id", object_id) / "mask.png"
        if not path.exists():
            return None
        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise RecordError(f"{path}: not a readable PNG")
        return img > 127

    def summary(self) -> dict | None:
        """Return ``summary.json``, or None if the run wrote none."""
        return _read_json(self.root / "summary.json", required=False)
