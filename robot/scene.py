"""The known static scene (table and bin) as boxes, from config: one description that both the
world and the twin build in PyBullet, and that the FCL collision model reads.

Frames: the world frame has z up with the floor at z = 0; the table top is at
``world.table_height``. The bin's frame (as recorded in truth.json) sits at the centre of its inner
floor, z up, so its inner volume spans ``±inner_extents[:2] / 2`` and ``0 .. inner_extents[2]``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from perception.transforms import pose_dict, pose_to_matrix
from scipy.spatial.transform import Rotation

TABLE_THICKNESS = 0.04  # m
TABLE_RGBA = (0.62, 0.52, 0.42, 1.0)
BIN_RGBA = (0.25, 0.45, 0.30, 1.0)
#: m, what lies up to this far above the bin's rim is in it (on the pile); higher, it is out of its volume
INSIDE_ABOVE_RIM = 0.05
#: m, an object's origin may sit this far below the bin's floor and be in it
INSIDE_BELOW_FLOOR = 0.05


@dataclass(frozen=True)
class Box:
    """A static box: name, (4, 4) pose of its centre in the world, (3,) half extents (m), rgba."""

    name: str
    T_world_box: np.ndarray
    half_extents: np.ndarray
    rgba: tuple


@dataclass(frozen=True)
class StaticScene:
    """Table top height (m), the bin frame (4, 4) and inner extents (3,), and all boxes."""

    table_height: float
    T_world_bin: np.ndarray
    bin_inner_extents: np.ndarray
    boxes: tuple[Box, ...]
    bin_wall_thickness: float = 0.0

    def bin_record(self) -> dict:
        """truth.json's "bin": {position, orientation_xyzw, inner_extents}."""
        return {**pose_dict(self.T_world_bin), "inner_extents": [float(v) for v in self.bin_inner_extents]}

    def bin_inner_box(self, above_rim: float = INSIDE_ABOVE_RIM, over_walls: bool = False) -> np.ndarray:
        """(2, 3) the volume counted as inside the bin, in the bin frame: its inner walls (with
        ``over_walls``, their outer faces: the walls' tops included), from
        :data:`INSIDE_BELOW_FLOOR` below its floor (where an object's origin may sit) to
        ``above_rim`` (m; the truth's :data:`INSIDE_ABOVE_RIM`) above its rim."""
        half = self.bin_inner_extents[:2] / 2 + (self.bin_wall_thickness if over_walls else 0.0)
        return np.array([[-half[0], -half[1], -INSIDE_BELOW_FLOOR],
                         [half[0], half[1], self.bin_inner_extents[2] + above_rim]])

    def inside_bin_local(self, local, above_rim: float = INSIDE_ABOVE_RIM, over_walls: bool = False) -> bool:
        """Whether a point in the bin frame lies in :meth:`bin_inner_box` (``above_rim``, ``over_walls``)."""
        lo, hi = self.bin_inner_box(above_rim, over_walls)
        local = np.asarray(local, float)[:3]
        return bool(np.all(lo <= local) and np.all(local <= hi))

    def bin_local(self, position) -> np.ndarray:
        """(3,) a world point in the bin frame."""
        return (np.linalg.inv(self.T_world_bin) @ np.r_[np.asarray(position, float)[:3], 1.0])[:3]

    def inside_bin(self, position) -> bool:
        """Whether a world point lies inside the bin's inner volume (:meth:`bin_inner_box`)."""
        return self.inside_bin_local(self.bin_local(position))

    def bin_margin(self, position, above_rim: float = INSIDE_ABOVE_RIM) -> float:
        """How far (m) a world point lies inside the bin's inner volume (:meth:`bin_inner_box`, as
        :meth:`inside_bin` counts it): its distance to the nearest face, positive inside, negative
        outside (then the distance to the volume): how near the truth's verdict stands to turning."""
        lo, hi = self.bin_inner_box(above_rim)
        local = self.bin_local(position)
        out = np.maximum(np.maximum(lo - local, local - hi), 0.0)
        if np.any(out > 0):
            return -float(np.linalg.norm(out))
        return float(min((local - lo).min(), (hi - local).min()))


def build_static_scene(world_config) -> StaticScene:
    """Table and bin boxes from an app.config.WorldConfig."""
    h = world_config.table_height
    sx, sy = world_config.table_size
    cx, cy = world_config.table_center
    table = Box("table", pose_to_matrix([cx, cy, h - TABLE_THICKNESS / 2], [0, 0, 0, 1]),
                np.array([sx / 2, sy / 2, TABLE_THICKNESS / 2]), TABLE_RGBA)
    b = world_config.bin
    ix, iy, iz = b.inner_extents
    t = b.wall_thickness
    q = Rotation.from_euler("z", b.yaw).as_quat()
    T_bin = pose_to_matrix([b.position[0], b.position[1], h + t], q)
    # pieces in the bin frame: floor below z = 0, four walls around the inner volume
    pieces = [
        ("bin_floor", [0, 0, -t / 2], [ix / 2 + t, iy / 2 + t, t / 2]),
        ("bin_wall_x-", [-(ix + t) / 2, 0, iz / 2], [t / 2, iy / 2 + t, iz / 2]),
        ("bin_wall_x+", [(ix + t) / 2, 0, iz / 2], [t / 2, iy / 2 + t, iz / 2]),
        ("bin_wall_y-", [0, -(iy + t) / 2, iz / 2], [ix / 2, t / 2, iz / 2]),
        ("bin_wall_y+", [0, (iy + t) / 2, iz / 2], [ix / 2, t / 2, iz / 2]),
    ]
    boxes = [table]
    for name, centre, half in pieces:
        T_local = pose_to_matrix(centre, [0, 0, 0, 1])
        boxes.append(Box(name, T_bin @ T_local, np.asarray(half, float), BIN_RGBA))
    return StaticScene(table_height=h, T_world_bin=T_bin, bin_inner_extents=np.array([ix, iy, iz], float),
                       boxes=tuple(boxes), bin_wall_thickness=float(t))


def load_static_scene(client, scene: StaticScene) -> dict[str, int]:
    """Create the scene's boxes as static bodies in a BulletClient; returns name -> body id."""
    ids = {}
    for box in scene.boxes:
        col = client.createCollisionShape(client.GEOM_BOX, halfExtents=box.half_extents.tolist())
        vis = client.createVisualShape(client.GEOM_BOX, halfExtents=box.half_extents.tolist(), rgbaColor=list(box.rgba))
        pos = box.T_world_box[:3, 3].tolist()
        quat = Rotation.from_matrix(box.T_world_box[:3, :3]).as_quat().tolist()
        ids[box.name] = client.createMultiBody(0, col, vis, pos, quat)
        client.changeDynamics(ids[box.name], -1, lateralFriction=0.8)
    return ids
