"""The arm: its model (urdf/robots.yaml), joints and limits, forward and inverse kinematics, and the
gripper's coupled joints.

An :class:`Arm` wraps one robot body in one BulletClient; the world and the twin each have their
own. ``q`` is always the vector of arm joints (rad) in the order of ``arm_joints``. The tool centre
point (TCP) sits between the fingertips, ``tcp_offset`` from ``ee_link``; poses of the TCP are
(4, 4) world transforms with z along the approach direction.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pybullet
import pybullet_data
import yaml
from scipy.spatial.transform import Rotation

from perception.transforms import invert, pose_to_matrix

ROBOTS_FILE = Path(__file__).resolve().parent.parent / "urdf" / "robots.yaml"


@dataclass(frozen=True)
class GripperSpec:
    joints: dict[str, float]  # joint name -> multiplier of the drive value; the first is the drive
    open: float
    closed: float
    force: float
    coupling: str = "motors"  # "motors": every joint position-controlled; "gear": gear constraints
    pads: tuple[str, ...] = ()  # links whose surfaces touch what is grasped (the finger pads)


@dataclass(frozen=True)
class RobotSpec:
    """One entry of urdf/robots.yaml."""

    name: str
    urdf: Path
    arm_joints: tuple[str, ...]
    ee_link: str
    tcp_offset: np.ndarray
    home: np.ndarray
    max_velocity: np.ndarray
    max_acceleration: np.ndarray
    gripper: GripperSpec
    mount_height: float = 0.0
    extra: dict = field(default_factory=dict)


def load_robot_spec(name: str, path: Path = ROBOTS_FILE) -> RobotSpec:
    """The named robot from ``path``; a clear error for an unknown name or a broken entry."""
    try:
        table = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as e:
        raise ValueError(f"{path}: cannot read robot models: {e}") from None
    if name not in table:
        raise ValueError(f"{path}: unknown robot {name!r}; known: {sorted(table)}")
    e = table[name]
    try:
        urdf = Path(e["urdf"])
        if not urdf.is_absolute():
            urdf = Path(pybullet_data.getDataPath()) / urdf
        g = e["gripper"]
        spec = RobotSpec(
            name=name, urdf=urdf, arm_joints=tuple(e["arm_joints"]), ee_link=e["ee_link"],
            tcp_offset=np.asarray(e["tcp_offset"], float), home=np.asarray(e["home"], float),
            max_velocity=np.asarray(e["max_velocity"], float), max_acceleration=np.asarray(e["max_acceleration"], float),
            gripper=GripperSpec({k: float(v) for k, v in g["joints"].items()}, float(g["open"]), float(g["closed"]),
                                float(g["force"]), str(g.get("coupling", "motors")), tuple(g.get("pads", ()))),
            mount_height=float(e.get("mount_height", 0.0)))
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{path}: robot {name!r} entry is malformed ({err!r})") from None
    if not (len(spec.home) == len(spec.max_velocity) == len(spec.max_acceleration) == len(spec.arm_joints)):
        raise ValueError(f"{path}: robot {name!r}: home, max_velocity and max_acceleration need one value per arm joint")
    if not spec.urdf.exists():
        raise ValueError(f"{path}: robot {name!r}: URDF {spec.urdf} does not exist")
    return spec


class Arm:
    """A robot loaded into a BulletClient.

    Parameters
    ----------
    client : BulletClient
    spec : RobotSpec
    T_world_base : (4, 4) float, the robot base's mount pose
    """

    def __init__(self, client, spec: RobotSpec, T_world_base: np.ndarray):
        self.client, self.spec = client, spec
        self.T_world_base = np.asarray(T_world_base, float)
        pos = self.T_world_base[:3, 3].tolist()
        quat = Rotation.from_matrix(self.T_world_base[:3, :3]).as_quat().tolist()
        self.body = client.loadURDF(str(spec.urdf), pos, quat, useFixedBase=True,
                                    flags=pybullet.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT)
        # (inertia from the collision shapes: the xArm URDF's link2 and link3 tensors are not physical)
        joints = {}
        links = {}
        for j in range(client.getNumJoints(self.body)):
            info = client.getJointInfo(self.body, j)
            joints[info[1].decode()] = (j, info)
            links[info[12].decode()] = j
        missing = [n for n in spec.arm_joints if n not in joints] + [n for n in spec.gripper.joints if n not in joints]
        if missing or spec.ee_link not in links:
            raise ValueError(f"{spec.urdf}: joints {missing} or link {spec.ee_link!r} not found")
        self.joint_index = {n: joints[n][0] for n in joints}
        self.link_index = links
        self.arm_indices = [joints[n][0] for n in spec.arm_joints]
        self.lower = np.array([joints[n][1][8] for n in spec.arm_joints])
        self.upper = np.array([joints[n][1][9] for n in spec.arm_joints])
        self.movable = sorted(j for j, info in joints.values() if info[2] != pybullet.JOINT_FIXED)
        self._arm_pos_in_movable = [self.movable.index(j) for j in self.arm_indices]
        self.ee_index = links[spec.ee_link]
        self.T_ee_tcp = pose_to_matrix(spec.tcp_offset, [0, 0, 0, 1])
        # PyBullet's IK misses the orientation of a link hung on fixed joints: solve for the nearest
        # ancestor moved by a joint of its own, with the fixed offset folded into the TCP.
        self.ik_index = self.ee_index
        while self.ik_index >= 0 and joints_by_index(client, self.body)[self.ik_index][2] == pybullet.JOINT_FIXED:
            self.ik_index = joints_by_index(client, self.body)[self.ik_index][16]
        self.gripper_indices = [(joints[n][0], m) for n, m in spec.gripper.joints.items()]
        #: the last (drive value, force) commanded to the gripper, None before any: a motor's set
        #: point is not part of PyBullet's saved state, so a replay from a saved state sets it again
        self.gripper_command: tuple[float, float] | None = None
        if spec.gripper.coupling == "gear":
            self._couple_gripper()
        self.reset(spec.home, spec.gripper.open)
        self.T_ik_tcp = invert(self.link_pose(self.ik_index)) @ self.link_pose(self.ee_index) @ self.T_ee_tcp

    # ------------------------------------------------------------------ state
    @property
    def dof(self) -> int:
        return len(self.arm_indices)

    def q(self) -> np.ndarray:
        """(n,) current arm joint positions (rad)."""
        return np.array([s[0] for s in self.client.getJointStates(self.body, self.arm_indices)])

    def reset(self, q: np.ndarray, gripper: float | None = None) -> None:
        """Teleport the arm (and optionally the gripper drive) to ``q``; no dynamics."""
        for j, v in zip(self.arm_indices, q):
            self.client.resetJointState(self.body, j, float(v))
        if gripper is not None:
            for j, m in self.gripper_indices:
                self.client.resetJointState(self.body, j, m * float(gripper))

    def within_limits(self, q: np.ndarray, tol: float = 1e-6) -> bool:
        return bool(np.all(q >= self.lower - tol) and np.all(q <= self.upper + tol))

    # ------------------------------------------------------------------ control
    def command(self, q: np.ndarray, max_velocity: np.ndarray | None = None) -> None:
        """Position-control the arm toward ``q`` (takes effect on the next steps)."""
        forces = [float(self.client.getJointInfo(self.body, j)[10]) for j in self.arm_indices]
        self.client.setJointMotorControlArray(self.body, self.arm_indices, pybullet.POSITION_CONTROL,
                                              targetPositions=list(map(float, q)), forces=forces)

    def _couple_gripper(self) -> None:
        """Tie every coupled gripper joint to the drive joint with a gear constraint (PyBullet ignores
        <mimic>, and six independently position-controlled joints leave the xArm's four-bar linkage
        open: the fingers tilt and pinch with their tips). Only the drive joint is then motorised."""
        drive, m0 = self.gripper_indices[0]
        for j, m in self.gripper_indices[1:]:
            c = self.client.createConstraint(self.body, drive, self.body, j, pybullet.JOINT_GEAR,
                                             [1, 0, 0], [0, 0, 0], [0, 0, 0])
            self.client.changeConstraint(c, gearRatio=-m / m0, maxForce=10000, erp=1)
            self.client.setJointMotorControl2(self.body, j, pybullet.VELOCITY_CONTROL, force=0)

    def command_gripper(self, value: float, force: float | None = None) -> None:
        """Drive the gripper toward ``value``: every coupled joint to ``value`` × its multiplier
        (PyBullet ignores <mimic>), or only the drive joint when gear constraints couple them."""
        f = self.spec.gripper.force if force is None else force
        self.gripper_command = (float(value), float(f))
        pairs = self.gripper_indices[:1] if self.spec.gripper.coupling == "gear" else self.gripper_indices
        self.client.setJointMotorControlArray(self.body, [j for j, _ in pairs], pybullet.POSITION_CONTROL,
                                              targetPositions=[m * value for _, m in pairs],
                                              forces=[f] * len(pairs))

    # ------------------------------------------------------------------ kinematics
    def link_pose(self, link: int) -> np.ndarray:
        """(4, 4) world pose of a link's URDF frame at the current state."""
        s = self.client.getLinkState(self.body, link, computeForwardKinematics=True)
        return pose_to_matrix(s[4], s[5])

    def fk(self, q: np.ndarray) -> np.ndarray:
        """(4, 4) world pose of the TCP at ``q`` (restores the current joint state)."""
        saved = self.q()
        self.reset(q)
        T = self.link_pose(self.ik_index) @ self.T_ik_tcp
        self.reset(saved)
        return T

    def ik(self, T_world_tcp: np.ndarray, q_seed: np.ndarray | None = None, *, iterations: int = 60,
           pos_tol: float = 0.005, rot_tol: float = np.deg2rad(2.0), restarts: int = 6,
           rng: np.random.Generator | None = None) -> tuple[np.ndarray | None, float, float]:
        """Joint values within limits that put the TCP at a pose: damped least squares on PyBullet's
        Jacobian, from the seed, the home configuration, then random restarts.

        Returns
        -------
        q : (n,) or None when no solution within ``pos_tol`` (m) and ``rot_tol`` (rad) was found
        pos_err : m, rot_err : rad — the FK residual of the best attempt
        """
        T_target = np.asarray(T_world_tcp, float)
        saved = self.q()
        rng = rng or np.random.default_rng(0)
        seeds = [saved if q_seed is None else np.asarray(q_seed, float), self.spec.home]
        lo, hi = np.maximum(self.lower, -np.pi), np.minimum(self.upper, np.pi)
        seeds += [rng.uniform(lo, hi) for _ in range(restarts)]
        best = (None, np.inf, np.inf)
        for seed in seeds:
            q, pe, re = self._dls(T_target, np.clip(seed, self.lower, self.upper), iterations, pos_tol * 0.2, rot_tol * 0.2)
            if pe + 0.1 * re < best[1] + 0.1 * best[2]:
                best = (q, pe, re)
            if pe <= pos_tol and re <= rot_tol:
                break
        self.reset(saved)
        q, pe, re = best
        ok = q is not None and pe <= pos_tol and re <= rot_tol
        return (q if ok else None), pe, re

    def _dls(self, T_target: np.ndarray, q: np.ndarray, iterations: int, pos_tol: float, rot_tol: float):
        """Damped least-squares iterations from ``q``, clamped to the joint limits."""
        local = self.T_ik_tcp[:3, 3].tolist()
        n_all = len(self.movable)
        zeros = [0.0] * n_all
        pe = re = np.inf
        for _ in range(iterations):
            self.reset(q)
            T = self.link_pose(self.ik_index) @ self.T_ik_tcp
            dp = T_target[:3, 3] - T[:3, 3]
            dr = Rotation.from_matrix(T_target[:3, :3] @ T[:3, :3].T).as_rotvec()
            pe, re = float(np.linalg.norm(dp)), float(np.linalg.norm(dr))
            if pe <= pos_tol and re <= rot_tol:
                break
            all_q = [s[0] for s in self.client.getJointStates(self.body, self.movable)]
            jl, ja = self.client.calculateJacobian(self.body, self.ik_index, local, all_q, zeros, zeros)
            J = np.vstack([np.asarray(jl)[:, self._arm_pos_in_movable], np.asarray(ja)[:, self._arm_pos_in_movable]])
            err = np.r_[dp, 0.3 * dr]
            Jw = J.copy()
            Jw[3:] *= 0.3
            lam = 1e-3 + 0.05 * min(1.0, pe + 0.3 * re)
            dq = Jw.T @ np.linalg.solve(Jw @ Jw.T + lam * np.eye(6), err)
            step = np.max(np.abs(dq))
            if step > 0.3:
                dq *= 0.3 / step
            q = np.clip(q + dq, self.lower, self.upper)
        return q, pe, re

def base_pose(config, spec: RobotSpec, table_height: float) -> np.ndarray:
    """(4, 4) world pose of the base of ``config.robot`` (``spec``) mounted on the table top."""
    rc = config.robot
    return pose_to_matrix([rc.base_position[0], rc.base_position[1], table_height + spec.mount_height],
                          Rotation.from_euler("z", rc.base_yaw).as_quat())


def mount_arm(client, config, table_height: float) -> Arm:
    """The robot of ``config.robot`` mounted on the table top, as the world and the twin mount it."""
    spec = load_robot_spec(config.robot.name)
    rc = config.robot
    arm = Arm(client, spec, base_pose(config, spec, table_height))
    set_pad_friction(arm, rc.pad_friction, rc.pad_spinning_friction)
    return arm


def set_pad_friction(arm: Arm, lateral: float, spinning: float) -> None:
    """Give the finger pads (``gripper.pads`` in urdf/robots.yaml) their friction: ``lateral``
    (Coulomb coefficient; 0 keeps the URDF's, PyBullet's default 0.5 when it has none) and
    ``spinning`` (m, torsional friction about the contact normal: a rubber pad's contact patch).
    PyBullet combines a pair's lateral friction as the product of both bodies' and its spinning
    friction as each body's spinning times the other's lateral, summed; with the URDF's point
    contacts and no spinning friction an object pivots freely about the closing axis."""
    if lateral < 0 or spinning < 0:
        raise ValueError(f"robot pad friction must be >= 0, got lateral {lateral}, spinning {spinning}")
    for name in arm.spec.gripper.pads:
        if name not in arm.link_index:
            raise ValueError(f"urdf/robots.yaml: robot {arm.spec.name!r} pad link {name!r} is not in {arm.spec.urdf}")
        kw = {"spinningFriction": spinning}
        if lateral > 0:
            kw["lateralFriction"] = lateral
        arm.client.changeDynamics(arm.body, arm.link_index[name], **kw)


def joints_by_index(client, body: int) -> list[tuple]:
    """getJointInfo of every joint of ``body``, indexed by joint (= child link) index."""
    return [client.getJointInfo(body, j) for j in range(client.getNumJoints(body))]


def top_down(position, yaw: float = 0.0) -> np.ndarray:
    """(4, 4) TCP pose at ``position`` with the approach (z) pointing straight down, rotated by yaw."""
    R = Rotation.from_euler("z", yaw).as_matrix() @ np.diag([1.0, -1.0, -1.0])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, np.asarray(position, float)
    return T
