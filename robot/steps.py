"""Motion steps: what a pick sends to the robot, in order — arm trajectories and gripper actions —
as plain values that serialise into the session record and are executed by one function, for the
task runner and for replay alike.

A :class:`Step` is either an arm step (a :class:`robot.planning.Trajectory` of the arm joints) or
a gripper step (``"close"`` / ``"open"``, with force, until the drive stops: see
:mod:`robot.execution`). :func:`execute_step` runs one in a world (or the twin) and returns a
:class:`StepOutcome` with what the robot observed: the arm's tracking and final errors and
contacts, the gripper's drive and whether it holds something.

Record form (``objects/<id>/trajectory.json`` holds ``{"steps": [...]}``)::

    {"kind": "arm", "name": "approach", "carrying": null | "<object id>",
     "trajectory": {"times", "positions", "velocities", "accelerations", "method"},
     ["until": "touchdown" | "grip_lost",]  (a guarded move: stops where the held object touches
                                             down / where the gripper lost it)
     "outcome": {...}}
    {"kind": "gripper", "name": "close", "action": "close", "outcome": {...}}

``outcome`` is the :class:`StepOutcome` of the recorded execution (absent for a step that was
planned but not executed).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from robot.execution import (ExecutionConfig, close_gripper, execute_trajectory, losing_grip, open_gripper,
                              touching_down)
from robot.planning import Trajectory

KINDS = ("arm", "gripper")
GRIPPER_ACTIONS = ("close", "open")
UNTIL = (None, "touchdown", "grip_lost")


@dataclass
class Step:
    """One motion step.

    Attributes
    ----------
    kind : "arm" | "gripper"
    name : what the step is for ("to_pregrasp", "approach", "close", "lift", "transfer", ...)
    trajectory : Trajectory of the arm joints (rad), arm steps only
    action : "close" | "open", gripper steps only
    carrying : the object id attached to the hand while the step was planned, or None
    until : arm steps: None (the whole trajectory), ``"touchdown"``, a guarded move that stops
        where the held object first presses on something (:func:`robot.execution.touching_down`),
        or ``"grip_lost"``, one that stops where the gripper lets the object slip out
        (:func:`robot.execution.losing_grip`)
    """

    kind: str
    name: str
    trajectory: Trajectory | None = None
    action: str | None = None
    carrying: str | None = None
    until: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"step {self.name!r}: kind {self.kind!r} is not one of {KINDS}")
        if self.kind == "arm" and self.trajectory is None:
            raise ValueError(f"arm step {self.name!r} has no trajectory")
        if self.until not in UNTIL:
            raise ValueError(f"step {self.name!r}: until {self.until!r} is not one of {UNTIL}")
        if self.kind == "gripper" and self.action not in GRIPPER_ACTIONS:
            raise ValueError(f"gripper step {self.name!r}: action {self.action!r} is not one of {GRIPPER_ACTIONS}")

    @classmethod
    def arm(cls, name: str, trajectory: Trajectory, carrying: str | None = None, until: str | None = None) -> Step:
        return cls("arm", name, trajectory=trajectory, carrying=carrying, until=until)

    @classmethod
    def gripper(cls, action: str) -> Step:
        return cls("gripper", action, action=action)

    @property
    def duration_s(self) -> float:
        """Planned duration (s): the trajectory's; 0 for a gripper step (its time is measured)."""
        return self.trajectory.duration if self.trajectory is not None else 0.0

    def to_dict(self) -> dict:
        d = {"kind": self.kind, "name": self.name, "carrying": self.carrying}
        if self.kind == "arm":
            d["trajectory"] = self.trajectory.to_dict()
            if self.until is not None:
                d["until"] = self.until
        else:
            d["action"] = self.action
        return d

    @classmethod
    def from_dict(cls, d: dict, where: str = "step") -> Step:
        """Inverse of :meth:`to_dict`; a ValueError naming ``where`` and the key for a bad entry."""
        if not isinstance(d, dict):
            raise ValueError(f"{where}: expected an object, got {type(d).__name__}")
        for key in ("kind", "name"):
            if key not in d:
                raise ValueError(f"{where}: missing {key!r}")
        if d["kind"] == "arm":
            t = d.get("trajectory")
            try:
                traj = Trajectory.from_dict(t)
            except (KeyError, TypeError, ValueError) as e:
                raise ValueError(f"{where}: malformed 'trajectory' ({e})") from None
            if traj.positions.ndim != 2 or len(traj.times) != len(traj.positions) or len(traj.times) < 1:
                raise ValueError(f"{where}: 'trajectory' times {traj.times.shape} and positions "
                                 f"{traj.positions.shape} do not match")
            try:
                return cls("arm", str(d["name"]), trajectory=traj, carrying=d.get("carrying"), until=d.get("until"))
            except ValueError as e:
                raise ValueError(f"{where}: {e}") from None
        try:
            return cls(str(d["kind"]), str(d["name"]), action=d.get("action"), carrying=d.get("carrying"))
        except ValueError as e:
            raise ValueError(f"{where}: {e}") from None


@dataclass
class StepOutcome:
    """What executing a step did, as the robot observed it.

    success : arm: the goal reached, not aborted; gripper: the drive stopped (always True)
    duration_s : simulated seconds (the makespan's motion time)
    holding : after a gripper step, whether the gripper holds something (None after an arm step)
    reason : "" or why the step failed
    details : the execution's own record (ExecutionResult / GripperState ``to_dict``)
    """

    name: str
    kind: str
    success: bool
    duration_s: float
    holding: bool | None = None
    reason: str = ""
    details: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"name": self.name, "kind": self.kind, "success": self.success, "duration_s": self.duration_s,
                "holding": self.holding, "reason": self.reason, "details": self.details}


def execute_step(world, step: Step, config: ExecutionConfig = ExecutionConfig(), *,
                 ignore_bodies=(), held=()) -> StepOutcome:
    """Run ``step`` in ``world`` (a World or the Twin) with the execution primitives.

    Arm steps start from where the arm is (a trajectory starting further than
    ``config.start_tolerance_rad`` away is refused by :func:`robot.execution.execute_trajectory`);
    contacts with ``ignore_bodies`` (the object being grasped or carried) are expected. ``held``:
    the body ids in the hand (the close's ``holding_body``), whose touch-down ends an
    ``until="touchdown"`` step (with nothing held it runs to its end).
    """
    if step.kind == "arm":
        stop = (touching_down(world, held, config.touchdown_force) if step.until == "touchdown" and held
                else losing_grip(world, config) if step.until == "grip_lost" else None)
        res = execute_trajectory(world, step.trajectory, config, ignore_bodies=ignore_bodies, stop_when=stop)
        return StepOutcome(step.name, "arm", res.success, res.duration_s, None, res.reason, res.to_dict())
    state = close_gripper(world, config) if step.action == "close" else open_gripper(world, config)
    return StepOutcome(step.name, "gripper", True, state.duration_s, state.holding, "", state.to_dict())


def steps_to_record(steps: list[Step], outcomes: list[StepOutcome | None]) -> list[dict]:
    """trajectory.json's ``steps``: each step with the outcome of its execution (if executed)."""
    out = []
    for s, o in zip(steps, list(outcomes) + [None] * (len(steps) - len(outcomes))):
        d = s.to_dict()
        if o is not None:
            d["outcome"] = o.to_dict()
        out.append(d)
    return out


def steps_from_record(items, where: str = "trajectory.json") -> list[Step]:
    """The steps of trajectory.json's ``steps`` list (outcomes are not needed to execute them)."""
    if not isinstance(items, list):
        raise ValueError(f"{where}: 'steps' must be a list")
    return [Step.from_dict(d, f"{where} step {i}") for i, d in enumerate(items)]


def total_duration(outcomes: list[StepOutcome]) -> float:
    """Simulated seconds of executed steps."""
    return float(np.sum([o.duration_s for o in outcomes])) if outcomes else 0.0
