"""The twin: what the robot believes, in its own PyBullet client.

A :class:`Twin` holds the robot (same model and mount as the world), the known static scene
(table and bin, from config: calibration, not perception) and one body per registered mesh
(:class:`robot.bodies.TwinBody`). Grasps are tried and motions checked in it; the world is never
touched.

Poses of twin bodies are those of their URDF base-link frame (the body frame of
:mod:`robot.bodies`), not PyBullet's centre-of-mass frame, which PyBullet rotates onto the
inertia's principal axes; :meth:`Twin.body_pose` converts with the local inertial frame from
``getDynamicsInfo``.

FCL mirror
----------
The twin keeps, per body, its convex collision parts (read back from the body's collision OBJ, so
the mirror holds exactly what PyBullet loaded) in the body frame. Two ways to mirror it:

- :meth:`Twin.on_change` registers ``callback(event, name)``, called after ``"added"``,
  ``"removed"`` and ``"moved"`` (``set_body_pose``, the end of a ``saved()`` block, and
  :meth:`Twin.publish_poses`, which the caller invokes after stepping: simulation steps do not
  notify). A collision environment with ``add_mesh / remove / set_pose`` by name connects as::

      def mirror(event, name):
          if event == "added":
              env.add_mesh(name, twin.collision_mesh(name), twin.body_pose(name))
          elif event == "removed":
              env.remove(name)
          else:
              env.set_pose(name, twin.body_pose(name))
      twin.on_change(mirror)

- :meth:`Twin.fcl_objects` returns ready ``fcl.CollisionObject`` s (one ``fcl.Convex`` per part)
  at the bodies' current poses.

Transforms given to FCL are rotation matrices; a quaternion order conversion, where one is ever
needed, goes through :func:`perception.transforms.xyzw_to_wxyz`.
"""
from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Iterator

import fcl
import numpy as np
import pybullet
import trimesh

from robot.bodies import BodyConfig, BodyError, TwinBody, make_body, read_obj_parts, refined
from robot.collision import CollisionScene
from robot.world import Simulation

EVENTS = ("added", "removed", "moved")
#: m, Bullet's collision margin for twin bodies. Its default (1 mm) inflates every convex part, so
#: a body would float 1 mm above the table and grasps would meet it 1 mm early; at 0 Bullet's
#: ray tests pass through convex hulls.
BODY_COLLISION_MARGIN = 1e-4


@dataclass
class _Entry:
    """A body in the twin: its description, PyBullet id, convex parts (body frame), FCL cache."""

    body: TwinBody
    id: int
    parts: list[trimesh.Trimesh]
    fcl: list = field(default_factory=list)


class Twin(Simulation):
    """Robot, table, bin and twin bodies in one PyBullet client of their own.

    Parameters
    ----------
    config : app.config.Config (uses world, robot)
    gui : open the PyBullet window where a display exists
    """

    def __init__(self, config, gui: bool = False):
        super().__init__(config, gui)
        self._bodies: dict[str, _Entry] = {}
        self._observers: list[Callable[[str, str], None]] = []
        self._protected: set[str] = set()  # bodies a saved() block's state includes
        #: (N, 3) bin-frame points of the bin's contents as the camera last saw them (app.place.bin_view),
        #: or None: where it saw them, the bin's height map is theirs rather than the bodies'
        self.bin_view: np.ndarray | None = None

    # ------------------------------------------------------------------ bodies
    @property
    def names(self) -> list[str]:
        return list(self._bodies)

    def __contains__(self, name: str) -> bool:
        return name in self._bodies

    def body(self, name: str) -> TwinBody:
        """The :class:`TwinBody` a body was loaded from."""
        return self._get(name).body

    def body_id(self, name: str) -> int:
        """The PyBullet body id of a twin body."""
        return self._get(name).id

    def add_body(self, name: str, body: TwinBody, T_world_body: np.ndarray | None = None) -> int:
        """Load ``body`` as ``name`` with its base-link frame at ``T_world_body`` (default
        ``body.T_world_body``, where its mesh was registered); returns the PyBullet body id.

        Raises
        ------
        ValueError for a name already in the twin; BodyError when PyBullet cannot load the URDF.
        """
        if name in self._bodies:
            raise ValueError(f"the twin already has a body {name!r}; use update_body")
        try:
            body_id = self.client.loadURDF(str(body.urdf), flags=pybullet.URDF_USE_INERTIA_FROM_FILE)
        except pybullet.error as e:
            raise BodyError(f"body {name!r}: PyBullet cannot load {body.urdf} ({e})") from None
        self.client.changeDynamics(body_id, -1, collisionMargin=BODY_COLLISION_MARGIN)
        self._bodies[name] = _Entry(body, body_id, read_obj_parts(body.collision_obj))
        self._place(name, body.T_world_body if T_world_body is None else T_world_body)
        self._notify("added", name)
        return body_id

    def remove_body(self, name: str) -> None:
        """Remove a body; a clear error for an unknown one, or for one a ``saved()`` block holds."""
        self._get(name)
        if name in self._protected:
            raise RuntimeError(f"cannot remove body {name!r} inside Twin.saved(): the saved state includes it")
        self.client.removeBody(self._bodies.pop(name).id)
        self._notify("removed", name)

    def update_body(self, name: str, body: TwinBody, T_world_body: np.ndarray | None = None) -> int:
        """Replace a body by a regenerated one (remove, then add; its mesh files are new by
        content hash, so PyBullet's mesh cache cannot serve the old shape); returns the new id."""
        self.remove_body(name)
        return self.add_body(name, body, T_world_body)

    def decompose_finer(self, name: str, mesh_world: trimesh.Trimesh, folder: Path, config: BodyConfig) -> TwinBody | None:
        """Make body ``name`` again from ``mesh_world`` (the mesh it was made from, world frame)
        with the finer decomposition of :func:`robot.bodies.refined`, files into ``folder``, and
        put it in place of the old one at its pose, the old body's files in ``folder`` removed.
        For grasps the old body's convex parts hide
        (:meth:`grasping.validation.GraspValidator.hidden_by_decomposition`).

        Returns the new body, or None, the twin unchanged, when there is nothing finer to do: no
        finer config, the old body already a fallback (its backend timed out or failed: a finer
        CoACD would not do better), or a result that fell back itself or has no more parts.

        Raises
        ------
        KeyError for an unknown body; BodyError when the mesh cannot become a body.
        """
        old = self.body(name)
        finer = refined(config, old)
        if finer is None:
            return None
        new = make_body(mesh_world, folder, name, finer)
        if new.decomposition != "coacd" or new.n_convex <= old.n_convex:
            _delete_files(new, keep=old)
            return None
        self.update_body(name, new, self.body_pose(name))
        _delete_files(old, keep=new, folder=new.urdf.parent)  # not another object's, whose body it reused
        return new

    def body_pose(self, name: str) -> np.ndarray:
        """(4, 4) world pose of the body's base-link frame (not PyBullet's centre-of-mass frame)."""
        return self.link_frame_pose(self._get(name).id)

    def set_body_pose(self, name: str, T_world_body: np.ndarray) -> None:
        """Teleport a body's base-link frame to ``T_world_body`` (4, 4) and stop it."""
        self._place(name, T_world_body)
        self._notify("moved", name)

    def meets(self, name: str, T_world_body: np.ndarray, *, ignore: Iterable[str] = ("table",),
              margin: float = 0.0) -> list[str]:
        """What the body ``name``'s convex parts, moved to ``T_world_body`` (4, 4), would touch: the
        bin's pieces and the other bodies (grown by ``margin``, m), sorted, less ``ignore`` (by
        default the table it stands on). The body itself is not moved."""
        ignore = frozenset(ignore)
        scene = self.collision_scenes((margin,), exclude=(name, *ignore))[0]
        return self._touching(name, T_world_body, scene, skip=ignore)

    def _touching(self, name: str, T_world_body: np.ndarray, scene: CollisionScene, *, skip=frozenset(),
                  first: bool = False) -> list[str]:
        """The bodies of ``scene`` (but ``skip``) that ``name``'s convex parts at ``T_world_body``
        touch, sorted (with ``first``: the first found alone). The parts are put back at the body's
        pose after."""
        parts = self._fcl_at(name, T_world_body)
        request, hit = fcl.CollisionRequest(), []
        for other, _, obj in scene.bodies():
            if other in skip:
                continue
            if any(fcl.collide(p, obj, request, fcl.CollisionResult()) for p in parts):
                hit.append(other)
                if first:
                    break
        self._fcl_at(name, self.body_pose(name))
        return sorted(hit)

    def drop(self, name: str, *, onto: Iterable[str] = (), max_drop: float = 1.0, step: float = 0.02,
             tolerance: float = 0.002) -> float:
        """Lower a body straight down until it meets the table, the bin or a body in ``onto`` (its
        convex parts against theirs, no margin), leaving it within ``tolerance`` above that; returns
        how far it went (m; 0 when it touches already). Where an object let go in mid-air came to
        rest, as far as the twin can tell without its tumbling."""
        onto = set(onto) - {name}
        support = self.collision_scenes((0.0,), exclude=[n for n in self.names if n not in onto])[0]
        T0 = self.body_pose(name)

        def hits(dz: float) -> bool:
            T = T0.copy()
            T[2, 3] -= dz
            return bool(self._touching(name, T, support, first=True))

        lo, hi = 0.0, None  # free at lo, in contact at hi
        if hits(0.0):
            hi = 0.0
        while hi is None and lo < max_drop:
            z = min(lo + step, max_drop)
            if hits(z):
                hi = z
            else:
                lo = z
        while hi is not None and hi - lo > tolerance:
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if hits(mid) else (mid, hi)
        T = T0.copy()
        T[2, 3] -= lo
        self.set_body_pose(name, T)
        return lo

    def collision_parts(self, name: str) -> list[trimesh.Trimesh]:
        """The body's convex collision parts, body frame, metres (as loaded into PyBullet)."""
        return self._get(name).parts

    def collision_mesh(self, name: str) -> trimesh.Trimesh:
        """The convex parts as one mesh (body frame), for collision models taking one mesh."""
        parts = self._get(name).parts
        return trimesh.util.concatenate(parts) if len(parts) > 1 else parts[0].copy()

    def _get(self, name: str) -> _Entry:
        if name not in self._bodies:
            raise KeyError(f"the twin has no body {name!r}; it has {sorted(self._bodies)}")
        return self._bodies[name]

    def _place(self, name: str, T_world_body: np.ndarray) -> None:
        T = np.asarray(T_world_body, float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"body {name!r}: pose must be a finite (4, 4) transform, got {T.tolist()}")
        self.set_link_frame_pose(self._get(name).id, T)

    # ------------------------------------------------------------------ simulation
    def step(self, n: int = 1) -> None:
        """Advance the physics ``n`` steps of ``world.time_step`` (no observer is notified)."""
        for _ in range(n):
            self.client.stepSimulation()

    @contextmanager
    def saved(self) -> Iterator["Twin"]:
        """Put the twin back as it was after a trial.

        On exit: bodies added inside the block are removed, then PyBullet's saved state (every
        base and joint position and velocity, contacts) is restored, and the arm's and gripper's
        motors are set to hold the restored joint positions (PyBullet's state does not hold motor
        targets, and those commanded in the block would drive the robot on). Observers get
        ``"removed"`` for the added bodies and ``"moved"`` for the others.

        Bodies present when the block starts cannot be removed or updated inside it
        (RuntimeError): the saved state includes them. Dynamics parameters changed inside
        (``changeDynamics``: mass, friction) are not part of PyBullet's state: put them back
        yourself. Blocks nest.
        """
        before = set(self._bodies)
        protected = self._protected
        self._protected = protected | before
        movable = self.arm.movable
        q_all = [s[0] for s in self.client.getJointStates(self.arm.body, movable)]
        state = self.client.saveState()
        try:
            yield self
        finally:
            self._protected = protected
            for name in [n for n in self._bodies if n not in before]:
                self.remove_body(name)
            self.client.restoreState(stateId=state)
            self.client.removeState(state)
            self._hold(dict(zip(movable, q_all)))
            for name in self._bodies:
                self._notify("moved", name)

    def _hold(self, q_by_joint: dict[int, float]) -> None:
        """Position-control every arm and gripper joint at its value in ``q_by_joint``."""
        arm = self.arm
        arm.command(np.array([q_by_joint[j] for j in arm.arm_indices]))
        drive, m = arm.gripper_indices[0]
        arm.command_gripper(q_by_joint[drive] / m)

    # ------------------------------------------------------------------ FCL mirror
    def on_change(self, callback: Callable[[str, str], None]) -> Callable[[], None]:
        """Call ``callback(event, name)`` after each body change, ``event`` one of :data:`EVENTS`
        (see the module notes); returns a function that unregisters it."""
        self._observers.append(callback)
        return lambda: self._observers.remove(callback)

    def publish_poses(self) -> None:
        """Tell observers every body may have moved (call after stepping the physics)."""
        for name in self._bodies:
            self._notify("moved", name)

    def _notify(self, event: str, name: str) -> None:
        for cb in self._observers:
            cb(event, name)

    def collision_scenes(self, margins, exclude=()) -> list[CollisionScene]:
        """One :class:`robot.collision.CollisionScene` per margin (m): the table, the bin and every
        body but those named in ``exclude``, at their current poses (each body's mesh read once)."""
        scenes = [CollisionScene.from_static_scene(self.scene, margin=m) for m in margins]
        for name in self.names:
            if name in exclude:
                continue
            mesh, T = self.collision_mesh(name), self.body_pose(name)
            for sc in scenes:
                sc.add_mesh(name, mesh, T)
        return scenes

    def fcl_objects(self) -> dict[str, list[fcl.CollisionObject]]:
        """Per body, one ``fcl.CollisionObject`` per convex part at the body's current pose
        (geometry built once per body; the transforms are set on each call)."""
        return {name: self._fcl_at(name, self.body_pose(name)) for name in self._bodies}

    def _fcl_at(self, name: str, T_world_body: np.ndarray) -> list[fcl.CollisionObject]:
        """The body's convex parts as FCL objects (built once), set at ``T_world_body``."""
        e = self._get(name)
        if not e.fcl:
            e.fcl = [fcl.CollisionObject(_fcl_convex(p)) for p in e.parts]
        T = np.asarray(T_world_body, float)
        t = fcl.Transform(T[:3, :3], T[:3, 3])
        for obj in e.fcl:
            obj.setTransform(t)
        return e.fcl


def _fcl_convex(part: trimesh.Trimesh) -> fcl.Convex:
    faces = np.hstack([np.full((len(part.faces), 1), 3), part.faces]).astype(np.int64).ravel()
    return fcl.Convex(np.asarray(part.vertices, float), len(part.faces), faces)


def _delete_files(body: TwinBody, keep: TwinBody, folder: Path | None = None) -> None:
    """Delete ``body``'s files that ``keep`` does not use (only those in ``folder`` when given)."""
    kept = {keep.urdf, keep.visual_obj, keep.collision_obj}
    for f in (body.urdf, body.visual_obj, body.collision_obj):
        if f not in kept and (folder is None or f.parent == folder):
            f.unlink(missing_ok=True)
