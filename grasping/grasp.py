"""The grasp value type and the parallel-jaw numbers that samplers reason with.

TCP frame convention
--------------------
A grasp is the world pose ``T_world_tcp`` (4, 4) of the gripper's tool centre point (TCP), the
same frame :meth:`robot.arm.Arm.fk` / :meth:`~robot.arm.Arm.ik` use:

- **origin**: midway between the two fingertip pads, at the pads' centre; the contacts lie on
  the pads, one each side of the origin, on the TCP's y axis or at most ``finger_depth / 2``
  ahead of it (a sampler may back the TCP off to keep the fingertips off the table);
- **z**: the approach direction, pointing from the gripper into the object (a top-down grasp has
  ``z = (0, 0, -1)``); the fingertips are at ``z = +finger_depth / 2``, the palm at
  ``z = -palm_clearance``;
- **y**: the closing axis, the line between the two fingers (both the xArm's and the Panda's
  fingers move along their hand's y);
- **x** = y × z, so that ``[x y z]`` is a proper rotation (det +1).

:func:`robot.arm.top_down` ``(position, yaw)`` builds ``R = Rz(yaw) @ diag(1, -1, -1)``: z down,
y = (sin yaw, -cos yaw, 0), x = (cos yaw, sin yaw, 0). Samplers choose the sign of y (a parallel
jaw is symmetric under y -> -y, x -> -x) so that y has a non-positive world-y component, i.e. a
top-down grasp has ``|yaw| <= pi / 2``. ``contacts[0]`` is on the -y finger's side,
``contacts[1]`` on the +y finger's side.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from perception.transforms import dict_to_matrix, pose_dict
from perception.params import spec as _spec

__all__ = ["Grasp", "GripperParams", "GRIPPERS", "DEFAULT_APPROACH_OFFSET"]

#: Default pre-grasp standoff (m) along -approach.
DEFAULT_APPROACH_OFFSET = 0.10
_ROTATION_TOL = 1e-6


@dataclass(frozen=True)
class GripperParams:
    """The few numbers of a parallel-jaw gripper that grasp samplers need (metres).

    The gripper's full collision geometry (FCL) belongs to validation; these are the dimensions in
    the TCP frame (see the module docstring) that sampling reasons with.
    """

    max_width: float = field(default=0.084, metadata=_spec("m", 0.005, 0.5, "opening between the pads, fully open"))
    min_width: float = field(default=0.002, metadata=_spec("m", 0.0, 0.5, "narrowest object the pads hold"))
    finger_depth: float = field(default=0.03, metadata=_spec("m", 0.002, 0.2, "pad length along the approach (z), centred on the TCP: fingertips at z = +finger_depth / 2"))
    finger_width: float = field(default=0.02, metadata=_spec("m", 0.002, 0.2, "pad size across (along x)"))
    palm_clearance: float = field(default=0.05, metadata=_spec("m", 0.0, 0.3, "free depth between the fingers from the TCP back to the palm (the palm face is at z = -palm_clearance)"))
    tip_advance: tuple = field(default=(), metadata=_spec("m", doc="(width, advance) pairs, widths increasing: how far (m) the fingertips move forward along the approach when the gripper closes from fully open to that width (m), linear between pairs; empty: not at all (parallel prismatic fingers)"))

    def __post_init__(self) -> None:
        adv = np.asarray(self.tip_advance, float).reshape(-1, 2) if len(self.tip_advance) else np.zeros((0, 2))
        if not np.all(np.isfinite(adv)) or np.any(np.diff(adv[:, 0]) <= 0):
            raise ValueError(f"gripper: tip_advance must be finite (width, advance) pairs with increasing widths, "
                             f"got {self.tip_advance!r}")
        if not 0.0 <= self.min_width < self.max_width:
            raise ValueError(f"gripper: need 0 <= min_width ({self.min_width}) < max_width ({self.max_width})")
        for name in ("finger_depth", "finger_width"):
            if getattr(self, name) <= 0:
                raise ValueError(f"gripper: {name} must be positive, got {getattr(self, name)}")
        if self.palm_clearance < self.finger_depth / 2:
            raise ValueError(f"gripper: palm_clearance ({self.palm_clearance}) must be at least "
                             f"finger_depth / 2 ({self.finger_depth / 2}): the pads sit in front of the palm")

    def advance(self, width) -> np.ndarray:
        """Forward travel (m) of the fingertips along the approach when closed to ``width`` (m; any
        shape) from fully open (:attr:`tip_advance`, held at the ends; 0 when it is empty)."""
        width = np.asarray(width, float)
        if not len(self.tip_advance):
            return np.zeros_like(width)
        adv = np.asarray(self.tip_advance, float).reshape(-1, 2)
        return np.interp(width, adv[:, 0], adv[:, 1])


#: Gripper numbers by robot name (urdf/robots.yaml): xArm gripper (85 mm stroke), Franka hand (80 mm).
GRIPPERS: dict[str, GripperParams] = {
    "xarm6": GripperParams(max_width=0.084, min_width=0.002, finger_depth=0.03, finger_width=0.02, palm_clearance=0.05),
    "panda": GripperParams(max_width=0.08, min_width=0.002, finger_depth=0.02, finger_width=0.02, palm_clearance=0.045),
}


def _plain(value):
    """numpy scalars / arrays inside ``info`` -> JSON-ready Python values."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    return value


@dataclass
class Grasp:
    """One parallel-jaw grasp candidate.

    Attributes
    ----------
    T_world_tcp : (4, 4) float
        TCP pose in the world frame (convention in the module docstring).
    width : float
        The object's width between the two contact points (m): the gripper closes to it.
    score : float
        Sampler's quality, higher is better (comparable only within one sampler).
    contacts : (2, 3) float
        Contact points in the world frame (m): ``[0]`` on the -y side, ``[1]`` on the +y side.
    approach_offset : float
        Pre-grasp standoff (m): the gripper approaches from ``approach_offset`` back along -z.
    sampler : str
        Name of the sampler that produced it (``"antipodal"``, ``"centroid"``).
    info : dict
        Diagnostics (score terms, angles); JSON-serialisable after :meth:`to_dict`.
    """

    T_world_tcp: np.ndarray
    width: float
    score: float
    contacts: np.ndarray
    approach_offset: float = DEFAULT_APPROACH_OFFSET
    sampler: str = ""
    info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        T = np.asarray(self.T_world_tcp, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"Grasp: T_world_tcp must be a finite (4, 4) transform, got shape {T.shape}")
        R = T[:3, :3]
        if np.abs(R.T @ R - np.eye(3)).max() > _ROTATION_TOL or abs(np.linalg.det(R) - 1.0) > _ROTATION_TOL:
            raise ValueError("Grasp: T_world_tcp's rotation is not proper (orthonormal, det +1)")
        if np.abs(T[3] - [0, 0, 0, 1]).max() > _ROTATION_TOL:
            raise ValueError(f"Grasp: T_world_tcp's last row must be [0, 0, 0, 1], got {T[3].tolist()}")
        C = np.asarray(self.contacts, dtype=float)
        if C.shape != (2, 3):
            raise ValueError(f"Grasp: contacts must be (2, 3), got shape {C.shape}")
        if not self.width >= 0:
            raise ValueError(f"Grasp: width must be non-negative, got {self.width}")
        if not self.approach_offset >= 0:
            raise ValueError(f"Grasp: approach_offset must be non-negative, got {self.approach_offset}")
        self.T_world_tcp, self.contacts = T, C
        self.width, self.score, self.approach_offset = float(self.width), float(self.score), float(self.approach_offset)

    @property
    def position(self) -> np.ndarray:
        """(3,) TCP position in the world (m)."""
        return self.T_world_tcp[:3, 3].copy()

    @property
    def approach(self) -> np.ndarray:
        """(3,) unit approach direction (the TCP's z) in the world."""
        return self.T_world_tcp[:3, 2].copy()

    @property
    def closing_axis(self) -> np.ndarray:
        """(3,) unit closing axis (the TCP's y) in the world."""
        return self.T_world_tcp[:3, 1].copy()

    def pregrasp(self, standoff: float | None = None) -> np.ndarray:
        """(4, 4) TCP pose backed off ``standoff`` m (default ``approach_offset``) along -z."""
        d = self.approach_offset if standoff is None else float(standoff)
        T = self.T_world_tcp.copy()
        T[:3, 3] -= d * T[:3, 2]
        return T

    def lift(self, height: float) -> np.ndarray:
        """(4, 4) TCP pose raised ``height`` m straight up (world +z), same orientation."""
        T = self.T_world_tcp.copy()
        T[2, 3] += float(height)
        return T

    def to_dict(self) -> dict:
        """JSON-ready record: ``{"pose": {"position", "orientation_xyzw"}, "width", "score",
        "contacts", "approach_offset", "sampler", "info"}``."""
        return {"pose": pose_dict(self.T_world_tcp), "width": self.width, "score": self.score,
                "contacts": self.contacts.tolist(), "approach_offset": self.approach_offset,
                "sampler": self.sampler, "info": _plain(self.info)}

    @classmethod
    def from_dict(cls, d: dict) -> "Grasp":
        """Inverse of :meth:`to_dict`; keys it does not know (validation's ``valid``, ``checks``,
        ``reason``) are ignored."""
        for key in ("pose", "width", "score", "contacts"):
            if key not in d:
                raise ValueError(f"Grasp.from_dict: missing key {key!r} (has {sorted(d)})")
        extra = {k: d[k] for k in ("approach_offset", "sampler", "info") if k in d}
        return cls(T_world_tcp=dict_to_matrix(d["pose"]), width=d["width"], score=d["score"],
                   contacts=np.asarray(d["contacts"], float), **extra)
