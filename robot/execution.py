"""Execution: running trajectories and the gripper in a PyBullet world, and observing the outcome
as the robot would.

The primitives work on anything with ``.client``, ``.arm``, ``.step`` and ``.config``: the
:class:`robot.world.World` (reality) and the :class:`robot.twin.Twin` (a trial in the robot's belief).

- :func:`execute_trajectory` streams a :class:`robot.planning.Trajectory` to the arm's joint
  position controllers, one set point per physics step: before the step from ``t`` to
  ``t + world.time_step`` each arm joint is commanded the trajectory's position *and* velocity at
  ``t`` (linear between the trajectory's samples; PyBullet's POSITION_CONTROL with
  ``targetVelocities``), the URDF's joint efforts times ``max_force_scale`` as force limits.
  PyBullet's position motor moves the joint onto the set point within the step and on at the set
  velocity (measured: with both gains 1 a joint ends a step exactly ``v dt`` past the set
  position), so the state after the step is compared with the reference at ``t + dt``: the
  tracking error. Then the final set point is held until every joint is within
  ``goal_tolerance_rad`` of it and slower than ``settle_velocity``, or ``settle_timeout_s`` passes.
  Contacts of the robot with other bodies are logged throughout and may abort the motion.
- :func:`move_to` is a straight joint-space move, time-parameterised at the robot's limits times
  ``move_speed_scale``, for short approach, grasp and lift motions (no collision checking);
  :func:`follow_path` follows a dense joint path (a validated grasp's IK approach or lift, straight
  in Cartesian space) the same way, its corners blended by ``path_blend_rad``.
- :func:`close_gripper` / :func:`open_gripper` move the gripper with a set point leading the
  measured drive (see :func:`_drive_gripper`) until the drive stops; :func:`hold` lets time pass.
  The arm keeps its last set point meanwhile (command it first, e.g. by a motion).

What the robot observes
-----------------------
Nothing here reads the world's truth. The signals are a real arm's: joint encoders (tracking and
final errors, the gripper drive position) and contact sensing, read with ``getContactPoints`` on
the robot's own links. For the fingers that stands for finger force sensors (or a gripper
reporting "object detected" from its motor current), for the arm for a collision detector.
:attr:`GripperState.holding` is the robot's judgement: the drive stopped short of
``holding_fraction`` of closed (something is between the fingers) and, with ``contact_sensing``,
both fingers push on the same body, whose id is ``holding_body`` (a grasp's target can be checked
against it). The body id is what a simulator can give; a real robot would only know "the object I
grasped at".

Timing
------
``ExecutionResult.duration_s`` and ``GripperState.duration_s`` are simulated seconds (what the
makespan counts: motions at the robot's real speed limits, settling, gripper travel);
``ExecutionResult.wall_s`` is the computer's time for simulating them.
"""
from __future__ import annotations

import time
from typing import Callable
from dataclasses import dataclass, field

import numpy as np
import pybullet

from perception.params import spec
from robot.planning import Trajectory, time_parameterize


#: s, how long the gripper must read as not holding before a carrying motion stops (a slip, not a
#: contact flickering for a step)
GRIP_LOST_S = 0.05


@dataclass(frozen=True)
class ExecutionConfig:
    """Controller, settling and grasp-detection parameters of :mod:`robot.execution`."""

    position_gain: float = field(default=0.3, metadata=spec("", 0.001, 1.0, "PyBullet motor positionGain (Kp) of the arm joints"))
    velocity_gain: float = field(default=1.0, metadata=spec("", 0.0, 1.0, "PyBullet motor velocityGain (Kd) of the arm joints"))
    max_force_scale: float = field(default=1.0, metadata=spec("", 0.1, 10.0, "motor force limit = URDF joint effort x this"))
    goal_tolerance_rad: float = field(default=0.005, metadata=spec("rad", 1e-5, 0.5, "every joint within this of the final set point ends a motion"))
    settle_velocity: float = field(default=0.05, metadata=spec("rad/s", 1e-4, 5.0, "and every joint slower than this"))
    settle_timeout_s: float = field(default=1.0, metadata=spec("s", 0.0, 30.0, "longest hold of the final set point after a trajectory"))
    start_tolerance_rad: float = field(default=0.05, metadata=spec("rad", 1e-4, 1.0, "a trajectory starting further than this from the arm is refused"))
    abort_tracking_error_rad: float = field(default=0.3, metadata=spec("rad", 0.01, 10.0, "following error that stops a motion (the controller's fault)"))
    move_speed_scale: float = field(default=1.0, metadata=spec("", 0.01, 1.0, "move_to, follow_path: fraction of the robot's velocity and acceleration limits"))
    path_blend_rad: float = field(default=0.05, metadata=spec("rad", 0.0, 1.0, "follow_path: corner blend of the dense path's time parameterisation (0: rest at every state)"))
    contact_force_min: float = field(default=0.5, metadata=spec("N", 0.0, 1000.0, "a contact counts from this normal force"))
    touchdown_force: float = field(default=1.0, metadata=spec("N", 0.0, 1000.0, "a guarded lowering stops once the held object and the hand press on something with this much more force than at its start"))
    gripper_force: float = field(default=0.0, metadata=spec("N", 0.0, 1000.0, "force (N m for revolute joints) limit per gripper joint (0: the robot's gripper.force, urdf/robots.yaml)"))
    gripper_lead_fraction: float = field(default=0.1, metadata=spec("", 0.001, 1.0, "the gripper set point leads the measured drive by this fraction of the stroke while it runs freely: the speed (1: straight to the target under the force limit)"))
    squeeze_fraction: float = field(default=0.5, metadata=spec("", 0.001, 1.0, "and by this once it is slowed by an object: the squeeze"))
    gripper_timeout_s: float = field(default=2.0, metadata=spec("s", 0.05, 10.0, "longest close or open"))
    gripper_stall_rate: float = field(default=0.1, metadata=spec("1/s", 1e-4, 10.0, "the drive counts as stopped below this speed, strokes per second"))
    gripper_stall_time_s: float = field(default=0.1, metadata=spec("s", 0.004, 2.0, "over this window"))
    holding_fraction: float = field(default=0.97, metadata=spec("", 0.1, 1.0, "a drive stopped short of this fraction of closed has something between the fingers"))
    contact_sensing: bool = field(default=True, metadata=spec(doc="holding also needs both fingers pushing on one body (finger force sensors); off: the drive alone"))


# --------------------------------------------------------------------------- results
@dataclass(frozen=True)
class Contact:
    """A contact of the robot with another body during a motion: link and body names, when it
    began (s from the motion's start) and its largest normal force (N)."""

    robot_link: str
    body: str
    link: str
    first_s: float
    max_force_n: float

    def to_dict(self) -> dict:
        return {"robot_link": self.robot_link, "body": self.body, "link": self.link,
                "first_s": self.first_s, "max_force_n": self.max_force_n}


@dataclass(frozen=True)
class ExecutionResult:
    """Outcome of :func:`execute_trajectory`.

    Attributes
    ----------
    success : the final set point was reached (within tolerance, at rest) and the motion not aborted
    duration_s : simulated seconds streamed plus settled
    settle_s : of which, seconds holding the final set point
    wall_s : computer time taken
    max_tracking_error_rad : largest |q - q_ref| of any joint at any step while streaming
    final_error_rad : largest |q - q_goal| at the end
    contacts : unexpected contacts of the robot with other bodies (see ``watch_bodies``)
    reason : "" on success, else why not
    """

    success: bool
    duration_s: float
    settle_s: float
    wall_s: float
    max_tracking_error_rad: float
    final_error_rad: float
    contacts: tuple[Contact, ...] = ()
    reason: str = ""
    stopped_s: float | None = None

    def to_dict(self) -> dict:
        return {"success": self.success, "duration_s": self.duration_s, "settle_s": self.settle_s,
                "wall_s": self.wall_s, "max_tracking_error_rad": self.max_tracking_error_rad,
                "final_error_rad": self.final_error_rad, "contacts": [c.to_dict() for c in self.contacts],
                "reason": self.reason, "stopped_s": self.stopped_s}


@dataclass(frozen=True)
class GripperState:
    """What the robot knows about its gripper after a close or open.

    Attributes
    ----------
    drive : drive value (rad or m, as urdf/robots.yaml's gripper open / closed): the mean over the
        coupled joints of position / multiplier
    fraction_closed : 0 at open, 1 at closed
    holding : the robot's judgement that an object is between its fingers (module notes)
    holding_body : PyBullet body id both fingers push on, or None
    duration_s : simulated seconds the close or open took
    """

    drive: float
    fraction_closed: float
    holding: bool
    holding_body: int | None
    duration_s: float

    def to_dict(self) -> dict:
        return {"drive": self.drive, "fraction_closed": self.fraction_closed, "holding": self.holding,
                "holding_body": self.holding_body, "duration_s": self.duration_s}


# --------------------------------------------------------------------------- arm
def _arm_efforts(arm) -> list[float]:
    return [float(arm.client.getJointInfo(arm.body, j)[10]) for j in arm.arm_indices]


def _command(arm, q: np.ndarray, qd: np.ndarray, forces: list[float], config: ExecutionConfig) -> None:
    """Position and velocity set point of the arm joints (PyBullet's POSITION_CONTROL with both)."""
    n = len(arm.arm_indices)
    arm.client.setJointMotorControlArray(
        arm.body, arm.arm_indices, pybullet.POSITION_CONTROL, targetPositions=[float(v) for v in q],
        targetVelocities=[float(v) for v in qd], forces=forces,
        positionGains=[config.position_gain] * n, velocityGains=[config.velocity_gain] * n)


def _joint_state(arm) -> tuple[np.ndarray, np.ndarray]:
    s = arm.client.getJointStates(arm.body, arm.arm_indices)
    return np.array([x[0] for x in s]), np.array([x[1] for x in s])


def _reference(traj: Trajectory, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(m, n) positions and velocities at times ``t`` (s), linear between samples, held after the end."""
    q = np.column_stack([np.interp(t, traj.times, traj.positions[:, j]) for j in range(traj.positions.shape[1])])
    qd = np.column_stack([np.interp(t, traj.times, traj.velocities[:, j], right=0.0)
                          for j in range(traj.velocities.shape[1])])
    return q, qd


def _body_names(world) -> dict[int, str]:
    """Body id -> name: the static scene, the world's objects or the twin's bodies."""
    names = {i: n for n, i in getattr(world, "static_ids", {}).items()}
    for n, obj in getattr(world, "objects", {}).items():
        names[obj.body] = n
    if hasattr(world, "body_id"):
        for n in world.names:
            names[world.body_id(n)] = n
    return names


def _link_name(client, body: int, link: int) -> str:
    if link < 0:
        return "base"
    return client.getJointInfo(body, link)[12].decode()


class _ContactLog:
    """Contacts of the robot with watched bodies, merged by (robot link, body, link)."""

    def __init__(self, world, watch: set[int], ignore: set[int], force_min: float):
        self.client, self.robot = world.client, world.arm.body
        self.watch, self.ignore, self.force_min = watch, ignore, force_min
        self.names = _body_names(world)
        self.found: dict[tuple[int, int, int], list] = {}

    def update(self, t: float) -> bool:
        """Read the contacts now; returns whether a new (robot link, body, link) appeared."""
        new = False
        for c in self.client.getContactPoints(bodyA=self.robot):
            body, link_a, link_b, force = c[2], c[3], c[4], c[9]
            if body == self.robot or body in self.ignore or (self.watch and body not in self.watch):
                continue
            if force < self.force_min:
                continue
            key = (link_a, body, link_b)
            if key in self.found:
                self.found[key][1] = max(self.found[key][1], force)
            else:
                self.found[key] = [t, force]
                new = True
        return new

    def contacts(self) -> tuple[Contact, ...]:
        out = []
        for (la, body, lb), (t, f) in sorted(self.found.items(), key=lambda kv: kv[1][0]):
            name = self.names.get(body) or self.client.getBodyInfo(body)[1].decode() or f"body {body}"
            out.append(Contact(_link_name(self.client, self.robot, la), name,
                               _link_name(self.client, body, lb), float(t), float(f)))
        return tuple(out)


def execute_trajectory(world, traj: Trajectory, config: ExecutionConfig = ExecutionConfig(), *,
                       abort_on_collision: bool = False, watch_bodies=(), ignore_bodies=(),
                       stop_when: Callable[[], bool] | None = None) -> ExecutionResult:
    """Stream ``traj`` to the arm's position controllers and hold its end (module notes).

    Parameters
    ----------
    world : World or Twin (``.client``, ``.arm``, ``.step``, ``.config.world.time_step``)
    traj : Trajectory of the arm joints (rad), starting near the arm's current configuration
    config : ExecutionConfig
    abort_on_collision : stop (hold where the arm is) at the first contact with a watched body
    watch_bodies : body ids whose contacts with the robot count; empty: every other body
    ignore_bodies : body ids whose contacts are expected (an object being grasped or held)
    stop_when : checked after every physics step; when it returns True the motion stops there,
        successfully (a guarded move: ``stopped_s`` says when), and the arm holds where it is

    Returns
    -------
    ExecutionResult
    """
    arm = world.arm
    n = len(arm.arm_indices)
    if traj.positions.ndim != 2 or traj.positions.shape[1] != n:
        raise ValueError(f"trajectory positions {traj.positions.shape} do not fit the arm's {n} joints")
    if not np.all(np.isfinite(traj.positions)):
        raise ValueError("trajectory has non-finite positions")
    t0 = time.perf_counter()
    dt = float(world.config.world.time_step)
    forces = [config.max_force_scale * f for f in _arm_efforts(arm)]
    log = _ContactLog(world, set(watch_bodies), set(ignore_bodies), config.contact_force_min)
    q_goal = traj.positions[-1]
    start_err = float(np.max(np.abs(_joint_state(arm)[0] - traj.positions[0])))
    if start_err > config.start_tolerance_rad:
        return ExecutionResult(False, 0.0, 0.0, time.perf_counter() - t0, 0.0,
                               float(np.max(np.abs(_joint_state(arm)[0] - q_goal))), (),
                               f"the trajectory starts {start_err:.4f} rad from the arm's configuration "
                               f"(> {config.start_tolerance_rad} rad)")
    steps = int(np.ceil(traj.duration / dt - 1e-9))
    q_ref, qd_ref = _reference(traj, dt * np.arange(steps + 1))
    max_err, reason, q_hold, streamed, stopped = 0.0, "", q_goal, steps * dt, None
    for k in range(steps):
        # PyBullet's position motor drives the joint to the set point within the step and then on
        # at the set velocity: the set point for t reaches the reference for t + dt after the step.
        _command(arm, q_ref[k], qd_ref[k], forces, config)
        world.step(1)
        t = (k + 1) * dt
        q, _ = _joint_state(arm)
        err = float(np.max(np.abs(q - q_ref[k + 1])))
        max_err = max(max_err, err)
        if log.update(t) and abort_on_collision:
            reason, q_hold, streamed = f"collision at t={t:.3f} s: {_describe(log.contacts()[-1])}", q, t
            break
        if err > config.abort_tracking_error_rad:
            reason, q_hold, streamed = (f"tracking error {err:.3f} rad > {config.abort_tracking_error_rad} rad "
                                        f"at t={t:.3f} s"), q, t
            break
        if stop_when is not None and stop_when():
            q_hold, streamed, stopped = q, t, t
            break
    settled, at_goal = _settle(world, q_hold, forces, config, log, dt, streamed)
    if stopped is not None:
        q_goal = q_hold
    final_err = float(np.max(np.abs(_joint_state(arm)[0] - q_goal)))
    if not reason and not at_goal:
        reason = (f"not at the goal after {config.settle_timeout_s} s: error {final_err:.4f} rad "
                  f"(tolerance {config.goal_tolerance_rad} rad)")
    return ExecutionResult(not reason, streamed + settled, settled, time.perf_counter() - t0, max_err,
                           final_err, log.contacts(), reason, stopped)


def losing_grip(world, config: ExecutionConfig = ExecutionConfig(), hold_s: float = GRIP_LOST_S) -> Callable[[], bool]:
    """A ``stop_when`` for carrying: True once the gripper has read as not holding
    (:func:`gripper_state`: the drive closed past ``holding_fraction`` or a finger without contact)
    for ``hold_s`` on end, so the arm stops where the object left the hand (a robot watching its
    gripper's width), not where the motion would have ended."""
    need = max(1, int(round(hold_s / float(world.config.world.time_step))))
    count = [0]

    def lost() -> bool:
        count[0] = 0 if gripper_state(world, config).holding else count[0] + 1
        return count[0] >= need
    return lost


def touching_down(world, bodies, force_min: float) -> Callable[[], bool]:
    """A ``stop_when`` for lowering a held object: True once ``bodies`` (world ids: the held
    object) and the hand together press on everything else with at least ``force_min`` N more
    than when it was made (at the start of the lowering: an object already leaning on a wall
    there does not stop it at once) -- the change a wrist force sensor feels as the load leaves
    the hand."""
    client, robot, held = world.client, world.arm.body, tuple(bodies)

    def pressing() -> float:
        return float(sum(c[9] for b in (*held, robot) for c in client.getContactPoints(bodyA=b)
                         if c[2] != robot and c[2] not in held))
    start = pressing()
    return lambda: pressing() >= start + force_min


def _describe(c: Contact) -> str:
    return f"robot {c.robot_link} touches {c.body} ({c.link})"


def _settle(world, q_goal, forces, config, log, dt, t_start) -> tuple[float, bool]:
    """Hold ``q_goal`` until within tolerance and at rest, or the timeout: (seconds, reached)."""
    arm = world.arm
    _command(arm, q_goal, np.zeros(len(q_goal)), forces, config)
    steps = int(np.ceil(config.settle_timeout_s / dt))
    for k in range(steps + 1):
        q, qd = _joint_state(arm)
        err = float(np.max(np.abs(q - q_goal)))
        if err <= config.goal_tolerance_rad and np.max(np.abs(qd)) <= config.settle_velocity:
            return k * dt, True
        if k < steps:
            world.step(1)
            log.update(t_start + (k + 1) * dt)
    return steps * dt, False


def move_to(world, q: np.ndarray, config: ExecutionConfig = ExecutionConfig(), **kwargs) -> ExecutionResult:
    """Straight joint-space move from the arm's configuration to ``q`` (rad) at the robot's limits
    times ``config.move_speed_scale``; keyword arguments go to :func:`execute_trajectory`."""
    arm = world.arm
    q = np.asarray(q, float)
    if q.shape != (arm.dof,) or not np.all(np.isfinite(q)):
        raise ValueError(f"move_to: q must be {arm.dof} finite joint values, got {q.tolist()}")
    if not arm.within_limits(q):
        raise ValueError(f"move_to: q {np.round(q, 4).tolist()} is outside the joint limits")
    traj = path_trajectory(arm.spec, np.array([arm.q(), q]), config.move_speed_scale)
    return execute_trajectory(world, traj, config, **kwargs)


def path_trajectory(spec, path: np.ndarray, speed_scale: float, blend: float = 0.0) -> Trajectory:
    """A joint path (k, n) rad timed at ``speed_scale`` of the robot's velocity and acceleration
    limits (``spec``: robot.arm.RobotSpec), its corners blended by at most ``blend`` rad off the
    path (0: it rests at every state)."""
    return time_parameterize(np.asarray(path, float), speed_scale * spec.max_velocity,
                             speed_scale * spec.max_acceleration, blend=blend)


def follow_path(world, path: np.ndarray, config: ExecutionConfig = ExecutionConfig(), **kwargs) -> ExecutionResult:
    """Follow a dense joint path (k, n) rad -- e.g. a validated grasp's IK approach or lift, whose
    states are ~1 cm of TCP apart -- time-parameterised at the robot's limits times
    ``config.move_speed_scale``, its corners blended by ``config.path_blend_rad`` (unchecked: the
    path is dense and near-straight, so a blend stays within a fraction of a millimetre of it);
    keyword arguments go to :func:`execute_trajectory`."""
    arm = world.arm
    path = np.asarray(path, float)
    if path.ndim != 2 or path.shape[1] != arm.dof or not np.all(np.isfinite(path)):
        raise ValueError(f"follow_path: path must be (k, {arm.dof}) finite joint values, got shape {path.shape}")
    if len(path) == 1:
        return move_to(world, path[0], config, **kwargs)
    traj = path_trajectory(arm.spec, path, config.move_speed_scale, config.path_blend_rad)
    return execute_trajectory(world, traj, config, **kwargs)


def hold(world, seconds: float) -> float:
    """Let ``seconds`` of simulated time pass with every motor holding its set point; returns the
    simulated time passed (whole steps)."""
    if not seconds >= 0:
        raise ValueError(f"hold: seconds must be >= 0, got {seconds!r}")
    dt = float(world.config.world.time_step)
    n = int(round(seconds / dt))
    world.step(n)
    return n * dt


# --------------------------------------------------------------------------- gripper
def _finger_sides(arm) -> tuple[set[int], set[int]]:
    """The links of the gripper's coupled joints split into its two fingers, by the side of the
    TCP they are on along the TCP axis (x or y) on which they spread most (y for both robots)."""
    T_tcp_world = np.linalg.inv(arm.link_pose(arm.ee_index) @ arm.T_ee_tcp)
    links = [arm.joint_index[name] for name in arm.spec.gripper.joints]
    p = np.array([(T_tcp_world @ arm.link_pose(j))[:3, 3] for j in links])
    axis = int(np.argmax(np.abs(p[:, :2]).max(axis=0)))
    return {j for j, v in zip(links, p[:, axis]) if v > 0}, {j for j, v in zip(links, p[:, axis]) if v < 0}


def _hand_links(arm) -> set[int]:
    """The end-effector link and every link below it in the tree (the gripper)."""
    parents = {j: arm.client.getJointInfo(arm.body, j)[16] for j in range(arm.client.getNumJoints(arm.body))}
    hand = {arm.ee_index}
    for j in sorted(parents):  # URDF links come after their parents
        if parents[j] in hand:
            hand.add(j)
    return hand


def hand_load(world) -> float:
    """Newtons other bodies press on the hand (the end-effector link and the gripper below it):
    what a wrist force sensor reads beyond the hand's own weight. At home, with the gripper open
    and read as empty, a load is an object hanging in the open fingers (a hammer's head over a
    finger after a slip)."""
    arm = world.arm
    hand = _hand_links(arm)
    return float(sum(c[9] for c in world.client.getContactPoints(bodyA=arm.body)
                     if c[2] != arm.body and c[3] in hand))


def _drive(arm) -> float:
    """The gripper drive value: the mean over the coupled joints of position / multiplier."""
    states = arm.client.getJointStates(arm.body, [j for j, _ in arm.gripper_indices])
    return float(np.mean([st[0] / m for st, (_, m) in zip(states, arm.gripper_indices)]))


def _drive_gripper(world, target: float, config: ExecutionConfig) -> float:
    """Move the gripper drive toward ``target`` and step until it stops (on an object or at the
    target) or the timeout; returns the simulated seconds taken.

    Each step the set point is the measured drive plus a lead toward ``target`` (never beyond it):
    the larger of ``gripper_lead_fraction`` and ``squeeze_fraction`` of the stroke while the drive
    runs freely, which sets the speed, and from the moment it slows to under half its peak speed
    (the fingers met something) ``squeeze_fraction``, which the fingers then press into the object
    with; when the drive stops the last set point stays. The squeeze sets the grip: with the xArm's gear-coupled gripper (2.5 N m on the drive) a lead
    of 3 % of the stroke pressed too softly (0.4-0.9 kg YCB objects slipped out: 0 of 6 cracker box
    and power drill grasps lifted), from ~25 % the drive pushes at its force limit and they lift
    (6 of 6); the default, 50 %, is well inside that.
    """
    arm = world.arm
    g = arm.spec.gripper
    force = config.gripper_force or g.force
    stroke = abs(g.closed - g.open)
    dt = float(world.config.world.time_step)
    drive = _drive(arm)
    sign = 1.0 if target >= drive else -1.0
    lead = sign * stroke * max(config.gripper_lead_fraction, config.squeeze_fraction)
    window = max(1, int(round(config.gripper_stall_time_s / dt)))
    history, peak = [drive], 0.0
    k = 0
    for k in range(1, int(np.ceil(config.gripper_timeout_s / dt)) + 1):
        set_point = min(drive + lead, target) if sign > 0 else max(drive + lead, target)
        arm.command_gripper(set_point, force)
        world.step(1)
        drive = _drive(arm)
        history.append(drive)
        speed = abs(history[-1] - history[-2]) / dt
        peak = max(peak, speed)
        if speed < 0.5 * peak:
            lead = sign * stroke * config.squeeze_fraction
        if k >= window and abs(history[-1] - history[-1 - window]) < stroke * config.gripper_stall_rate * window * dt:
            break
    return k * dt


def _fraction_closed(arm, drive: float) -> float:
    g = arm.spec.gripper
    return float((drive - g.open) / (g.closed - g.open))


def _finger_contact_body(world, config: ExecutionConfig) -> int | None:
    """A body both fingers push on with at least ``contact_force_min`` (the largest total force)."""
    arm = world.arm
    left, right = _finger_sides(arm)
    force: dict[int, list[float]] = {}
    for c in world.client.getContactPoints(bodyA=arm.body):
        body, link, f = c[2], c[3], c[9]
        if body == arm.body:
            continue
        side = 0 if link in left else 1 if link in right else None
        if side is not None:
            force.setdefault(body, [0.0, 0.0])[side] += f
    both = {b: f for b, f in force.items() if min(f) >= config.contact_force_min}
    return max(both, key=lambda b: sum(both[b])) if both else None


def gripper_state(world, config: ExecutionConfig = ExecutionConfig(), duration_s: float = 0.0) -> GripperState:
    """The robot's reading of its gripper now: holding when the drive stopped short of
    ``holding_fraction`` of closed and, with ``contact_sensing``, both fingers push on one body."""
    arm = world.arm
    drive = _drive(arm)
    frac = _fraction_closed(arm, drive)
    body = _finger_contact_body(world, config) if config.contact_sensing else None
    holding = frac < config.holding_fraction and (body is not None or not config.contact_sensing)
    return GripperState(drive, frac, bool(holding), body if holding else None, duration_s)


def close_gripper(world, config: ExecutionConfig = ExecutionConfig()) -> GripperState:
    """Close the gripper with force until the drive stops (on an object or at closed) or the timeout;
    the arm holds its set point meanwhile."""
    return gripper_state(world, config, _drive_gripper(world, world.arm.spec.gripper.closed, config))


def open_gripper(world, config: ExecutionConfig = ExecutionConfig()) -> GripperState:
    """Open the gripper until the drive stops at open or the timeout."""
    return gripper_state(world, config, _drive_gripper(world, world.arm.spec.gripper.open, config))
