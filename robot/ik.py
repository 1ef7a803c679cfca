"""Batched inverse kinematics on numpy forward kinematics: many TCP targets solved at once, and
joint paths that track TCP pose sequences (straight approaches, lifts, descents) state by state.

:class:`BatchIK` is damped least squares on :class:`robot.kinematics.RobotKinematics` (no
simulator), clamped to the joint limits. :meth:`BatchIK.track` follows sequences of TCP poses
(one per line), every state seeded by the one before, all lines together; a line stops at the
first pose it cannot reach within the tolerances, or where the joints would jump, and says which
(:class:`TrackFailure`). Grasp validation's approach and lift (:mod:`grasping.validation`) and the
runner's straight rises and descents (:mod:`app.pick`) are both such lines.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from perception.transforms import rotation_vectors

__all__ = ["BatchIK", "TrackFailure", "ROT_WEIGHT", "MAX_STEP", "STALL_WINDOW", "STALL_TOL"]

ROT_WEIGHT = 0.3  # m per rad: how rotation errors weigh against position errors in the IK
MAX_STEP = 0.3  # rad, largest joint change per IK iteration
#: A row stops once its residual (position + ROT_WEIGHT x rotation, m) has not fallen by STALL_TOL
#: in STALL_WINDOW iterations: a target out of reach (or behind a joint limit) settles at its
#: closest configuration within ~20 iterations and would otherwise spend all of them there.
STALL_WINDOW = 10
STALL_TOL = 1e-4  # m


@dataclass(frozen=True)
class TrackFailure:
    """Where and why a tracked line stopped: ``step`` (index of the pose not reached), ``kind``
    ("ik": not within the tolerances; "jump": reached with a joint change over ``max_jump``),
    the residuals there (m, rad) and the largest joint change (rad)."""

    step: int
    kind: str
    position_error: float
    rotation_error: float
    jump: float


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross products over the last axis (np.cross's result, without its per-call overhead)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


class BatchIK:
    """Damped-least-squares IK for many TCP targets at once, on numpy forward kinematics.

    Parameters
    ----------
    kinematics : robot.kinematics.RobotKinematics (mounted at the robot's base)
    spec : robot.arm.RobotSpec (arm joints, ee_link, tcp_offset)
    """

    def __init__(self, kinematics, spec):
        self.kin = kin = kinematics
        joints = {j.name: j for j in kin.model.joints}
        arm = [joints[n] for n in spec.arm_joints]
        self._links = np.array([kin.link_index[j.child] for j in arm] + [kin.link_index[spec.ee_link]])
        self._axis = np.array([j.axis for j in arm])
        self._revolute = np.array([j.type in ("revolute", "continuous") for j in arm])
        self.T_ee_tcp = np.eye(4)
        self.T_ee_tcp[:3, 3] = spec.tcp_offset
        self.lower, self.upper = kin.lower.copy(), kin.upper.copy()

    def tcp(self, Q: np.ndarray) -> np.ndarray:
        """(m, 4, 4) TCP poses at (m, n) configurations."""
        return self.kin.fk(np.asarray(Q, float), 0.0, self._links[-1:])[:, 0] @ self.T_ee_tcp

    def _jacobian(self, F: np.ndarray, T: np.ndarray, rot_weight: float = 1.0) -> np.ndarray:
        """(a, 6, n) Jacobian (linear rows, then angular rows times ``rot_weight``) from the joint
        frames ``F[:, :-1]`` (a, n, 4, 4) and the TCP poses ``T`` (a, 4, 4)."""
        axes = np.einsum("akij,kj->aki", F[:, :-1, :3, :3], self._axis)  # (a, n, 3) world axes
        lever = T[:, None, :3, 3] - F[:, :-1, :3, 3]
        J = np.zeros((len(T), 6, len(self._axis)))
        rev = self._revolute
        J[:, :3, rev] = np.transpose(_cross(axes[:, rev], lever[:, rev]), (0, 2, 1))
        J[:, 3:, rev] = rot_weight * np.transpose(axes[:, rev], (0, 2, 1))
        J[:, :3, ~rev] = np.transpose(axes[:, ~rev], (0, 2, 1))
        return J

    def jacobian(self, Q: np.ndarray) -> np.ndarray:
        """(m, 6, n) geometric Jacobian of the TCP (linear m/rad, angular rad/rad; world frame)
        at (m, n) configurations."""
        F = self.kin.fk(np.asarray(Q, float), 0.0, self._links)
        return self._jacobian(F, F[:, -1] @ self.T_ee_tcp)

    def errors(self, Q: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(m,) position (m) and rotation (rad) residuals of (m, n) configurations to (m, 4, 4) targets."""
        T = self.tcp(Q)
        pe = np.linalg.norm(targets[:, :3, 3] - T[:, :3, 3], axis=1)
        re = np.linalg.norm(rotation_vectors(targets[:, :3, :3] @ np.transpose(T[:, :3, :3], (0, 2, 1))), axis=1)
        return pe, re

    def solve(self, targets: np.ndarray, seeds: np.ndarray, iterations: int, pos_tol: float = 5e-4,
              rot_tol: float = math.radians(0.25), stall_window: int = STALL_WINDOW
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Iterate from ``seeds`` (m, n) toward ``targets`` (m, 4, 4), each row until within
        ``pos_tol`` (m) and ``rot_tol`` (rad), clamped to the joint limits, or until its residual
        has not fallen by :data:`STALL_TOL` in ``stall_window`` iterations (0: never).

        Returns (m, n) configurations and their (m,) position and rotation residuals."""
        targets = np.asarray(targets, float)
        Q = np.clip(np.array(seeds, float), self.lower, self.upper)
        m, n = Q.shape
        active = np.ones(m, bool)
        pe = np.full(m, np.inf)
        re = np.full(m, np.inf)
        best = np.full(m, np.inf)  # the lowest residual so far, and the iterations since it fell
        since = np.zeros(m, np.intp)
        eye = np.eye(6)
        for _ in range(int(iterations) + 1):
            idx = np.flatnonzero(active)
            if not len(idx):
                break
            F = self.kin.fk(Q[idx], 0.0, self._links)  # (a, n + 1, 4, 4): joint frames and the ee
            T = F[:, -1] @ self.T_ee_tcp
            tgt = targets[idx]
            dp = tgt[:, :3, 3] - T[:, :3, 3]
            dr = rotation_vectors(tgt[:, :3, :3] @ np.transpose(T[:, :3, :3], (0, 2, 1)))
            pe[idx], re[idx] = np.linalg.norm(dp, axis=1), np.linalg.norm(dr, axis=1)
            done = (pe[idx] <= pos_tol) & (re[idx] <= rot_tol)
            if stall_window > 0:
                score = pe[idx] + ROT_WEIGHT * re[idx]
                fell = score < best[idx] - STALL_TOL
                best[idx[fell]] = score[fell]
                since[idx] = np.where(fell, 0, since[idx] + 1)
                done |= since[idx] >= stall_window
            active[idx[done]] = False
            keep = ~done
            if not keep.any() or _ == iterations:
                break
            idx, F, T, dp, dr = idx[keep], F[keep], T[keep], dp[keep], dr[keep]
            J = self._jacobian(F, T, ROT_WEIGHT)
            err = np.concatenate([dp, ROT_WEIGHT * dr], axis=1)
            lam = 1e-4 + 0.05 * np.minimum(1.0, pe[idx] + ROT_WEIGHT * re[idx])
            A = J @ np.transpose(J, (0, 2, 1)) + lam[:, None, None] * eye
            dq = np.einsum("aji,aj->ai", J, np.linalg.solve(A, err[..., None])[..., 0])
            step = np.abs(dq).max(axis=1, keepdims=True)
            dq *= np.minimum(1.0, MAX_STEP / np.maximum(step, 1e-12))
            Q[idx] = np.clip(Q[idx] + dq, self.lower, self.upper)
        return Q, pe, re

    def track(self, lines: Sequence[np.ndarray], seeds: np.ndarray, iterations: int, pos_tol: float,
              rot_tol: float, max_jump: float) -> tuple[list[np.ndarray | None], list[TrackFailure | None]]:
        """Joint paths along TCP pose sequences: ``lines[i]`` (k_i, 4, 4), whose first pose the
        configuration ``seeds[i]`` (n,) is at (it is not solved), every later pose solved from the
        state before (``iterations`` each), all lines together. A line fails at its first pose not
        reached within ``pos_tol`` (m) and ``rot_tol`` (rad) or reached with a joint change over
        ``max_jump`` (rad). Returns, per line, the (k_i, n) joint path or None, and None or its
        :class:`TrackFailure`."""
        m = len(lines)
        paths = [[np.asarray(seeds[i], float)] for i in range(m)]
        fails: list[TrackFailure | None] = [None] * m
        alive = list(range(m))
        step = 1
        while True:
            rows = [i for i in alive if step < len(lines[i])]
            if not rows:
                break
            q, pe, re = self.solve(np.array([lines[i][step] for i in rows]), np.array([paths[i][-1] for i in rows]),
                                   iterations)
            for j, i in enumerate(rows):
                jump = float(np.abs(q[j] - paths[i][-1]).max())
                if pe[j] > pos_tol or re[j] > rot_tol:
                    fails[i] = TrackFailure(step, "ik", float(pe[j]), float(re[j]), jump)
                elif jump > max_jump:
                    fails[i] = TrackFailure(step, "jump", float(pe[j]), float(re[j]), jump)
                else:
                    paths[i].append(q[j])
                    continue
                alive.remove(i)
            step += 1
        return [np.array(p) if f is None else None for p, f in zip(paths, fails)], fails
