"""The world: the PyBullet simulation that stands in for reality.

A :class:`World` owns its own BulletClient (no global client) holding the table, the bin, the robot
and the true objects. Only the world knows the truth; it records each object's pose of its URDF
base-link frame (PyBullet reports the centre-of-mass frame; :meth:`World.object_pose` converts).
"""
from __future__ import annotations

import os
import sys
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pybullet
import pybullet_data
from pybullet_utils import bullet_client
from scipy.spatial.transform import Rotation

from perception.transforms import invert, look_at, pose_dict, pose_to_matrix
from robot.arm import mount_arm
from robot.camera import Camera
from robot.objects import ObjectModel, ObjectSetError
from robot.scene import build_static_scene, load_static_scene


class PlacementError(RuntimeError):
    """Objects that do not fit the workspace (``objects.*``, ``world.workspace_*``)."""


@contextmanager
def _quiet_stdout():
    """Silence the process's C-level standard output (file descriptor 1) for a moment."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # captured or replaced stdout: nothing to silence
        yield
        return
    sys.stdout.flush()
    saved = os.dup(fd)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
        yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)


def connect(gui: bool = False):
    """A new BulletClient: GUI when asked and a display exists, otherwise DIRECT."""
    if gui and not (os.environ.get("DISPLAY") or sys.platform == "darwin"):
        warnings.warn("--gui: no display found, running headless (DIRECT)")
        gui = False
    with _quiet_stdout():  # PyBullet's C code prints "argv[0]=" on every connect
        client = bullet_client.BulletClient(connection_mode=pybullet.GUI if gui else pybullet.DIRECT)
    client.setAdditionalSearchPath(pybullet_data.getDataPath())
    return client


class Simulation:
    """What the world and the twin share: their own client with gravity and time step from
    ``config.world``, the table and bin (``scene``, ``static_ids``) and the robot (``arm``)."""

    def __init__(self, config, gui: bool = False):
        self.config = config
        self.client = connect(gui)
        self.client.setGravity(0, 0, config.world.gravity)
        self.client.setTimeStep(config.world.time_step)
        # the same contacts in the same order from the same state: a saved world replays exactly
        self.client.setPhysicsEngineParameter(deterministicOverlappingPairs=1)
        self.scene = build_static_scene(config.world)
        self.static_ids = load_static_scene(self.client, self.scene)
        self.arm = mount_arm(self.client, config, self.scene.table_height)

    def close(self) -> None:
        if self.client is not None:
            self.client.disconnect()
            self.client = None

    def save_state(self, path: Path) -> Path:
        """Write the whole physics state (poses, velocities, contacts) to ``path`` (PyBullet's
        ``saveBullet``, via a temporary name); :meth:`restore_state` in a simulation holding the
        same bodies, created in the same order, puts it back."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        self.client.saveBullet(str(tmp))
        os.replace(tmp, path)
        return path

    def restore_state(self, path: Path) -> None:
        """Restore a state written by :meth:`save_state`."""
        if not Path(path).is_file():
            raise FileNotFoundError(f"{path}: no saved world state")
        self.client.restoreState(fileName=str(path))

    def link_frame_pose(self, body: int) -> np.ndarray:
        """(4, 4) world pose of a body's URDF base-link frame: PyBullet reports the centre-of-mass
        frame, converted here with the inertial frame from getDynamicsInfo."""
        pos, quat = self.client.getBasePositionAndOrientation(body)
        return pose_to_matrix(pos, quat) @ invert(self._T_link_com(body))

    def set_link_frame_pose(self, body: int, T_world_link: np.ndarray) -> None:
        """Teleport a body's base-link frame to ``T_world_link`` (4, 4) and stop it."""
        T_com = np.asarray(T_world_link, float) @ self._T_link_com(body)
        self.client.resetBasePositionAndOrientation(body, T_com[:3, 3].tolist(),
                                                    Rotation.from_matrix(T_com[:3, :3]).as_quat().tolist())
        self.client.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0])

    def _T_link_com(self, body: int) -> np.ndarray:
        info = self.client.getDynamicsInfo(body, -1)
        return pose_to_matrix(info[3], info[4])

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


@dataclass
class PlacedObject:
    """A true object in the world: unique name, its model, body id and the recorded poses."""

    name: str
    model: ObjectModel
    body: int
    poses: dict[str, dict] = field(default_factory=dict)


def bin_camera_pose(scene, height: float) -> np.ndarray:
    """(4, 4) camera-to-world pose of the camera over the bin: ``height`` over the table, straight
    above the bin's centre, looking down, the bin's +y axis up in its image."""
    T = scene.T_world_bin
    centre = np.array([T[0, 3], T[1, 3], scene.table_height])
    return look_at(centre + [0.0, 0.0, height], centre, T[:3, 1])


class World(Simulation):
    """Table, bin, robot, camera and true objects in one PyBullet client.

    Parameters
    ----------
    config : app.config.Config (uses world, robot, camera, objects)
    gui : open the PyBullet window where a display exists
    """

    def __init__(self, config, gui: bool = False):
        super().__init__(config, gui)
        self.gui = gui
        self.camera = Camera(config.camera)
        #: the camera over the bin (the same sensor, looking down into it), or None
        self.bin_camera = (Camera(config.camera, bin_camera_pose(self.scene, config.camera.bin_camera.height))
                           if config.camera.bin_camera.enabled else None)
        self.objects: dict[str, PlacedObject] = {}

    def reload(self, state: Path) -> None:
        """Start afresh from a state written by :meth:`save_state`: a new client with the same
        bodies created in the same order, the state restored, the gripper's set point commanded
        again (motor set points are not in a saved state).

        A simulation that goes on in its old client carries contact history the saved state lacks;
        one reloaded like this continues exactly as a replay that reloads the same file (``replay
        --verify``). In GUI mode the window is kept and the state is only restored.
        """
        if self.gui:
            self.restore_state(state)
            return
        command = self.arm.gripper_command
        placed = list(self.objects.values())
        self.close()
        Simulation.__init__(self, self.config, False)
        self.objects = {}
        self.load_state([(obj.model, obj.name) for obj in placed], state, command)
        for obj in placed:
            self.objects[obj.name].poses = obj.poses

    def load_state(self, objects: list[tuple[ObjectModel, str]], state: Path,
                   gripper_command: tuple[float, float] | None) -> None:
        """Into a fresh world: load ``objects`` (model, name) in the order the saving world created
        them (sleeping off, as placed), restore ``state`` and command the gripper's set point.
        :meth:`reload` and ``replay --verify`` both start an attempt so."""
        for model, name in objects:
            obj = self.add_object(model, np.eye(4), name)
            self.client.changeDynamics(obj.body, -1, activationState=pybullet.ACTIVATION_STATE_DISABLE_SLEEPING)
        self.restore_state(state)
        if gripper_command is not None:
            self.arm.command_gripper(*gripper_command)

    # ------------------------------------------------------------------ objects
    def add_object(self, model: ObjectModel, T_world_link: np.ndarray, name: str | None = None) -> PlacedObject:
        """Load ``model`` with its base-link frame at ``T_world_link``; returns the placed object."""
        name = name or self._unique_name(model.name)
        try:
            body = self.client.loadURDF(str(model.urdf), globalScaling=model.global_scaling,
                                        flags=pybullet.URDF_USE_INERTIA_FROM_FILE)
        except pybullet.error as e:
            raise ObjectSetError(f"{model.urdf}: PyBullet cannot load it ({e})") from None
        obj = PlacedObject(name, model, body)
        self.objects[name] = obj
        self.set_object_pose(name, T_world_link)
        return obj

    def remove_object(self, name: str) -> None:
        self.client.removeBody(self.objects.pop(name).body)

    def _unique_name(self, base: str) -> str:
        if base not in self.objects:
            return base
        k = 1
        while f"{base}_{k}" in self.objects:
            k += 1
        return f"{base}_{k}"

    def object_pose(self, name: str) -> np.ndarray:
        """(4, 4) world pose of the object's URDF base-link frame (not the centre of mass)."""
        return self.link_frame_pose(self.objects[name].body)

    def set_object_pose(self, name: str, T_world_link: np.ndarray) -> None:
        """Teleport an object's base-link frame to ``T_world_link`` and stop it."""
        self.set_link_frame_pose(self.objects[name].body, T_world_link)

    def object_speed(self, name: str) -> float:
        """Linear speed (m/s) plus angular speed times 5 cm (a point on the object's rim)."""
        lin, ang = self.client.getBaseVelocity(self.objects[name].body)
        return float(np.linalg.norm(lin) + 0.05 * np.linalg.norm(ang))

    # ------------------------------------------------------------------ simulation
    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.client.stepSimulation()

    def settle(self, max_seconds: float, speed: float, names: list[str] | None = None) -> bool:
        """Step until every named object (all by default) moves slower than ``speed`` for 0.1 s, or
        ``max_seconds`` of simulated time pass; returns whether they came to rest."""
        names = list(self.objects) if names is None else names
        dt = self.config.world.time_step
        calm_needed = max(1, int(round(0.1 / dt)))
        calm = 0
        for _ in range(int(np.ceil(max_seconds / dt))):
            self.client.stepSimulation()
            if all(self.object_speed(n) < speed for n in names):
                calm += 1
                if calm >= calm_needed:
                    return True
            else:
                calm = 0
        return False

    def on_table(self, name: str, margin: float = 0.05) -> bool:
        """Whether the object rests on the table top, inside the workspace grown by ``margin``."""
        p = self.object_pose(name)[:3, 3]
        w = self.config.world
        lo_z = self.scene.table_height - 0.02
        return bool(w.workspace_x[0] - margin <= p[0] <= w.workspace_x[1] + margin
                    and w.workspace_y[0] - margin <= p[1] <= w.workspace_y[1] + margin and p[2] > lo_z)

    def place_objects(self, models: list[ObjectModel], n: int, rng: np.random.Generator,
                      progress: Callable[[str], None] | None = None) -> list[str]:
        """Place ``n`` objects drawn from ``models`` (each once before any repeats) at random,
        collision-free, upright or lying, in the workspace, settling each; one that falls off the
        table or keeps moving is placed again. Returns the names placed.

        Raises
        ------
        PlacementError when an object cannot be placed in ``objects.max_placement_tries`` tries.
        """
        oc = self.config.objects
        order = []
        while len(order) < n:
            order += list(rng.permutation(len(models)))
        names = []
        for i, k in enumerate(order[:n]):
            model = models[k]
            obj = self.add_object(model, np.eye(4))
            self.client.changeDynamics(obj.body, -1, activationState=pybullet.ACTIVATION_STATE_DISABLE_SLEEPING)
            for attempt in range(oc.max_placement_tries):
                if self._try_place(obj, rng):
                    break
            else:
                self.remove_object(obj.name)
                raise PlacementError(f"could not place {model.name} ({model.urdf}) in {oc.max_placement_tries} tries: "
                                   f"the workspace may be too small for {n} objects")
            names.append(obj.name)
            if progress:
                progress(f"placed {obj.name} ({i + 1}/{n}) after {attempt + 1} tries")
        self.settle(oc.settle_seconds, oc.settle_speed)
        return names

    def _try_place(self, obj: PlacedObject, rng: np.random.Generator) -> bool:
        oc, w = self.config.objects, self.config.world
        R = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi))
        if rng.random() >= oc.upright_probability:
            R = R * Rotation.from_euler("x" if rng.random() < 0.5 else "y", np.pi / 2 * rng.choice([-1, 1]))
        verts = R.apply(obj.model.true_mesh().vertices)
        centre_xy = (verts[:, :2].min(0) + verts[:, :2].max(0)) / 2
        xy = np.array([rng.uniform(*w.workspace_x), rng.uniform(*w.workspace_y)]) - centre_xy
        T = np.eye(4)
        T[:3, :3] = R.as_matrix()
        T[:3, 3] = [xy[0], xy[1], self.scene.table_height + 0.003 - verts[:, 2].min()]
        self.set_object_pose(obj.name, T)
        self._clear_of_bin(obj, oc.min_gap)
        for other in self.objects.values():
            if other is not obj and self.client.getClosestPoints(obj.body, other.body, oc.min_gap):
                return False
        if self.client.getClosestPoints(obj.body, self.static_ids["table"], -0.002) or self._near_bin(obj, oc.min_gap):
            return False
        rested = self.settle(oc.settle_seconds, oc.settle_speed, [obj.name])
        # an object left leaning on the bin's outside rests on contacts that a reloaded state does not
        # hold still (it falls at the next step): the scene would move under the robot's first frame
        return rested and self.on_table(obj.name) and not self._near_bin(obj, 0.0)

    def _clear_of_bin(self, obj: PlacedObject, gap: float) -> None:
        """Move the object (a long one near the workspace's edge reaches the bin) horizontally away
        from the bin's outside until it is ``gap`` (m) clear of it; untouched when it is already."""
        for _ in range(3):
            pts = [p for body in self._bin_bodies() for p in self.client.getClosestPoints(obj.body, body, gap)]
            if not pts:
                return
            p = min(pts, key=lambda p: p[8])
            away = np.array(p[7], float)  # the normal on the bin, toward the object
            away[2] = 0.0
            if np.linalg.norm(away) < 1e-6:  # over the floor's edge: away from the bin's middle
                away = self.object_pose(obj.name)[:3, 3] - self.scene.T_world_bin[:3, 3]
                away[2] = 0.0
            T = self.object_pose(obj.name)
            T[:3, 3] += away / np.linalg.norm(away) * (gap - p[8] + 1e-3)
            self.set_object_pose(obj.name, T)

    def _bin_bodies(self) -> list[int]:
        """The bin's floor and walls (every static body but the table)."""
        return [body for name, body in self.static_ids.items() if name != "table"]

    def _near_bin(self, obj: PlacedObject, distance: float) -> bool:
        """Whether the object comes within ``distance`` (m) of the bin's floor or walls."""
        return any(self.client.getClosestPoints(obj.body, body, distance) for body in self._bin_bodies())

    # ------------------------------------------------------------------ truth
    def record_poses(self, frame_id: str) -> None:
        """Store every object's current base-link pose under ``frame_id`` (e.g. "000" or "final")."""
        for obj in self.objects.values():
            obj.poses[frame_id] = pose_dict(self.object_pose(obj.name))

    def truth(self, relative_to: Path | None = None) -> dict:
        """truth.json's content; URDF paths inside ``relative_to`` (the session) become relative."""
        objs = []
        for obj in self.objects.values():
            urdf = obj.model.urdf
            if relative_to is not None:
                try:
                    urdf = urdf.relative_to(Path(relative_to).resolve())
                except ValueError:
                    pass
            objs.append({"name": obj.name, "urdf": str(urdf), "global_scaling": obj.model.global_scaling,
                         "poses": dict(obj.poses)})
        return {"objects": objs, "bin": self.scene.bin_record(), "table": {"height": self.scene.table_height}}

    def capture(self, rng: np.random.Generator, frame_id: str):
        """Render a frame with the camera (noise per config) and record the truth poses for it."""
        frame, render = self.camera.capture(self.client, rng, frame_id)
        self.record_poses(frame_id)
        return frame, render

    def capture_bin(self, rng: np.random.Generator, frame_id: str):
        """Render a frame with the camera over the bin and record the truth poses for it."""
        if self.bin_camera is None:
            raise ValueError("camera.bin_camera.enabled is false: this world has no camera over the bin")
        frame, render = self.bin_camera.capture(self.client, rng, frame_id)
        self.record_poses(frame_id)
        return frame, render
