"""The table beside the bin, as the camera over the bin shows it: where objects that fell out of
the bin (or off the hand over its wall) come to lie, outside the workspace the main camera
perceives.

:func:`beside_bin_frame` keeps the depth of the pixels that show the table within
``camera.bin_camera.beside`` of the bin's outer walls: outside those walls (grown by
``WALL_GAP``: a wall's flying pixels are not an object), outside the main camera's workspace box
(:func:`app.perceive.workspace_bounds`: what lies there is perceived from the main camera) and
up to ``TOP`` over the table (the arm at home stands higher); every other pixel reads no depth.
:func:`perceive_beside_bin` perceives that frame as the main one is perceived
(:func:`app.perceive.perceive`, its own workspace box) when something stands on that table, and
leaves out what lies across the bin's wall (its part outside is no object on the table: points
over the rim within ``ACROSS_REACH`` of the walls), what overlaps an object perceived from the main
camera (the same object, seen by both) and what has no point there (the oracle backend's
simulator masks cover whatever that camera sees, the bin's contents too).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from app.perceive import PerceivedObject, PerceptionResult, perceive, same_colour, workspace_bounds
from perception.frame import Frame
from perception.transforms import transform_points

#: m over the table: the highest looked at (a standing chips can is 25 cm; the fingers at home are 29 cm up)
TOP = 0.26
#: m, the bin's outer walls are grown by this before the table beside them is looked at
WALL_GAP = 0.015
#: m beyond the outer walls (and less over the rim): an object with points there lies across the wall
ACROSS_REACH = 0.03
#: an object's points more than this under the rim are no sign of it lying across the wall
ACROSS_BELOW_RIM = 0.03
#: m over the table, and pixels: nothing is perceived unless this many pixels stand this high (a
#: tennis ball lying there shows ~1500; flying pixels at the walls and the hand at home ~250)
STANDING_HEIGHT, STANDING_PIXELS = 0.02, 600


def _outer_half(scene) -> np.ndarray:
    """(2,) half the bin's outer extents (its walls included), in its frame."""
    return np.asarray(scene.bin_inner_extents[:2], float) / 2 + scene.bin_wall_thickness


def beside_bin_bounds(config, scene) -> np.ndarray:
    """(2, 3) world box of the table beside the bin that :func:`beside_bin_frame` keeps."""
    reach = config.camera.bin_camera.beside
    hx, hy = _outer_half(scene) + reach
    corners = transform_points(scene.T_world_bin, np.array([[sx * hx, sy * hy, 0.0] for sx in (-1, 1) for sy in (-1, 1)]))
    h = scene.table_height
    return np.array([[*corners[:, :2].min(0), h - 0.01], [*corners[:, :2].max(0), h + TOP]])


def _bin_local(frame: Frame, scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World points of the frame's valid pixels, those points in the bin's frame, and the pixels."""
    pts, pix = frame.points_world()
    return pts, transform_points(np.linalg.inv(scene.T_world_bin), pts), pix


def beside_bin_frame(frame: Frame, config, scene) -> tuple[Frame, int]:
    """The frame with depth only where it shows the table beside the bin (module notes), and how
    many of those pixels stand ``STANDING_HEIGHT`` over the table."""
    reach = config.camera.bin_camera.beside
    half = _outer_half(scene)
    pts, local, pix = _bin_local(frame, scene)
    h = scene.table_height
    ws = workspace_bounds(config)
    a = np.abs(local[:, :2])
    keep = (np.all(a <= half + reach, axis=1) & ~np.all(a <= half + WALL_GAP, axis=1)
            & (pts[:, 2] >= h - 0.01) & (pts[:, 2] <= h + TOP)
            & ~np.all((pts[:, :2] >= ws[0, :2]) & (pts[:, :2] <= ws[1, :2]), axis=1))
    depth = np.zeros_like(frame.depth)
    v, u = pix[keep].T
    depth[v, u] = frame.depth[v, u]
    standing = int(np.count_nonzero(pts[keep, 2] > h + STANDING_HEIGHT))
    return Frame(frame.rgb, depth, frame.K, frame.T_world_camera, frame_id=frame.frame_id), standing


def across_wall(points: np.ndarray, scene) -> bool:
    """Whether an object's observed points reach over the bin's wall: some lie within
    ``ACROSS_REACH`` beyond its outer walls, above the rim less ``ACROSS_BELOW_RIM`` (an object lying
    on the table against the wall stays under the rim there)."""
    return _across(points, scene.T_world_bin, _outer_half(scene), float(scene.bin_inner_extents[2]))


def _across(points, T_world_bin: np.ndarray, outer_half: np.ndarray, rim: float) -> bool:
    if points is None or not len(points):
        return False
    local = transform_points(np.linalg.inv(T_world_bin), np.asarray(points, float))
    near = np.all(np.abs(local[:, :2]) <= outer_half + ACROSS_REACH, axis=1)
    return bool(np.any(near & (local[:, 2] >= rim - ACROSS_BELOW_RIM)))


def hangs_over_wall(p: PerceivedObject, scene) -> bool:
    """Whether a perceived object lies across the bin's wall from inside: its observed points
    reach over the wall (:func:`across_wall`'s test) and its lowest point (its registered mesh's,
    else its points') stands over half the wall's height above the bin's floor: nothing holds it
    up but the bin's wall or contents. A hammer lying on the pile with its handle over the wall
    toward the robot, perceived by the main camera as that handle in the air beside the wall, had
    been picked again, the truth counting it in the bin already."""
    bounds = object_bounds(p)
    if bounds is None:
        return False
    return bool(bounds[0, 2] >= scene.T_world_bin[2, 3] + scene.bin_inner_extents[2] / 2
                and across_wall(p.points, scene))


def object_bounds(p: PerceivedObject) -> np.ndarray | None:
    """(2, 3) world bounds of a perceived object: its registered mesh's, else its observed points'."""
    if p.registered is not None:
        return np.asarray(p.registered.mesh.bounds, float)
    if p.points is not None and len(p.points):
        return np.array([np.min(p.points, axis=0), np.max(p.points, axis=0)], float)
    return None


def _overlaps(bounds: np.ndarray, others: list[np.ndarray], grow: float = 0.01) -> bool:
    return any(np.all(np.minimum(bounds[1, :2], o[1, :2]) + grow > np.maximum(bounds[0, :2], o[0, :2]))
               for o in others)


@dataclass(frozen=True)
class _Screen:
    """:func:`app.perceive.perceive`'s screen beside the bin: an object whose refined points lie
    across the bin's wall, or whose points' box overlaps one perceived from the main camera, is left
    out before its mesh is generated (the same tests the result is put to after, on the points;
    a registered mesh's box only grows on its points'). Plain data: it travels to the workers."""

    T_world_bin: np.ndarray
    outer_half: np.ndarray
    rim: float
    avoid: tuple

    @classmethod
    def of(cls, config, scene, avoid) -> "_Screen":
        return cls(np.asarray(scene.T_world_bin, float), _outer_half(scene), float(scene.bin_inner_extents[2]),
                   tuple(avoid))

    def across(self, points) -> bool:
        """:func:`across_wall` of these points."""
        return _across(points, self.T_world_bin, self.outer_half, self.rim)

    def seen(self, bounds: np.ndarray) -> bool:
        """Whether (2, 3) bounds overlap an object perceived from the main camera."""
        return _overlaps(bounds, list(self.avoid))

    def __call__(self, points: np.ndarray) -> str | None:
        if self.across(points):
            return ACROSS_REASON
        if len(points) and self.seen(np.array([points.min(0), points.max(0)])):
            return SEEN_REASON
        return None


ACROSS_REASON, SEEN_REASON = "across the bin's wall", "seen by the main camera too"


def _piece_of_left_out(p: PerceivedObject, left_out: list[PerceivedObject], config) -> bool:
    """Whether ``p`` is a piece of an object left out (:func:`app.perceive.mark_fragments`'s test
    on that object's points, which have no mesh: at least ``registration.fragment_fraction`` of
    ``p``'s points within ``registration.fragment_distance`` of them, a larger mask, the same
    colour): it goes with it."""
    r = config.registration
    if r.fragment_fraction <= 0 or p.points is None or not len(p.points):
        return False
    for o in left_out:
        if (o.points is None or not len(o.points) or o.detection.mask.sum() <= p.detection.mask.sum()
                or not same_colour(p, o)):
            continue
        d = cKDTree(o.points).query(p.points, distance_upper_bound=r.fragment_distance)[0]
        if np.mean(d <= r.fragment_distance) >= r.fragment_fraction:
            return True
    return False


def perceive_beside_bin(frame: Frame, config, scene, *, prompt: str = "", seed: int = 0,
                        avoid: list[np.ndarray] = (), **kwargs) -> tuple[PerceptionResult | None, list[str]]:
    """Perceive the objects on the table beside the bin in a frame of the camera over the bin
    (module notes). ``avoid``: (2, 3) world bounds of objects perceived from the main camera; an
    object overlapping one of them (horizontally, within 1 cm) is left out. ``kwargs`` go to
    :func:`app.perceive.perceive`. Returns the result (None when nothing stands there: not
    perceived) and a note per object left out."""
    if config.camera.bin_camera.beside <= 0:
        return None, []
    masked, standing = beside_bin_frame(frame, config, scene)
    if standing < STANDING_PIXELS:
        return None, []
    screen = _Screen.of(config, scene, avoid)
    result = perceive(masked, config, prompt, seed=seed, workspace=beside_bin_bounds(config, scene),
                      screen=screen, **kwargs)
    notes, passed, unmeshed = [], set(), []
    for i, p in enumerate(result.objects):
        bounds = object_bounds(p)
        if not np.any(masked.depth[p.detection.mask] > 0):  # the oracle's masks reach into the bin, the depth does not
            notes.append(f"{p.detection.label}: nothing of it beside the bin")
        elif screen.across(p.points):
            notes.append(f"{p.detection.label}: {ACROSS_REASON}")
        elif bounds is not None and screen.seen(bounds):
            notes.append(f"{p.detection.label}: {SEEN_REASON}")
        else:
            passed.add(i)
            continue
        if p.registered is None:
            unmeshed.append(p)
    for i in sorted(passed):  # a piece of an object left out before its mesh (no host for mark_fragments)
        p = result.objects[i]
        if p.fragment_of is None and _piece_of_left_out(p, unmeshed, config):
            notes.append(f"{p.detection.label}: a piece of an object left out")
            passed.discard(i)
    # a fragment (pointing at its host, never itself a fragment, by index) goes with its host
    keep = [i for i in sorted(passed) if result.objects[i].fragment_of in passed | {None}]
    index = {old: new for new, old in enumerate(keep)}
    objects: list[PerceivedObject] = []
    for i in keep:
        p = result.objects[i]
        if p.fragment_of is not None:
            p.fragment_of = index[p.fragment_of]
        objects.append(p)
    message = f"beside the bin: {result.message}" + (f"; left out: {', '.join(notes)}" if notes else "")
    return PerceptionResult(objects, message, result.segmentation_ms), notes
