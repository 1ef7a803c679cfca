"""Perception of one frame: segmentation -> depth refinement -> mesh generation -> registration,
in that order, each stage chosen by its section of the config; and writing the result into the
session record (objects/<id>/perception.json, mask.png, mesh_world.obj).
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np
import trimesh

from perception.depth import DEPTH
from perception.frame import Frame, project
from perception.generation import GENERATORS, Observation
from perception.generation.completion import surface_distance
from perception.registration import REGISTRATION
from perception.segmentation import SEGMENTERS
from perception.transforms import invert, transform_points
from perception.types import Detection, GeneratedMesh, RegisteredMesh

STAGES = ("segmentation", "depth", "generation", "registration")


@dataclass
class PerceivedObject:
    """One object through perception; ``registered`` is None when a stage failed (see ``reason``)."""

    detection: Detection
    generated: GeneratedMesh | None = None
    registered: RegisteredMesh | None = None
    timings_ms: dict = field(default_factory=dict)
    reason: str = ""
    stage_info: dict = field(default_factory=dict)  # stage -> {"timings_ms": {sub-stage: ms}, "gpu_peak_mb": {...}}
    points: np.ndarray | None = field(default=None, repr=False)  # (N, 3) observed world points of its mask
    fragment_of: int | None = None  # index (in its frame's objects) of the object it is a piece of

    @property
    def gpu_peak_mb(self) -> float:
        """Largest CUDA peak allocation of any stage (MiB; 0 on the CPU or for CPU backends)."""
        return max((float(v) for info in self.stage_info.values() for v in info.get("gpu_peak_mb", {}).values()),
                   default=0.0)

    @property
    def ok(self) -> bool:
        return self.registered is not None and self.registered.success and self.fragment_of is None


@dataclass
class PerceptionResult:
    objects: list[PerceivedObject]
    message: str
    segmentation_ms: float


def workspace_bounds(config) -> np.ndarray:
    """(2, 3) world bounds where objects may stand: the calibrated workspace, grown by 5 cm, from
    the table top up to 40 cm above it."""
    w = config.world
    h = w.table_height
    return np.array([[w.workspace_x[0] - 0.05, w.workspace_y[0] - 0.05, h - 0.01],
                     [w.workspace_x[1] + 0.05, w.workspace_y[1] + 0.05, h + 0.40]])


def _backend(section):
    """The chosen backend's name and its own parameter section (the stage's section for a backend
    without parameters of its own, such as the raw sensor depth)."""
    return section.backend, getattr(section, section.backend, section)


def perceive(frame: Frame, config, prompt: str = "", *, seed: int = 0, truth: np.ndarray | None = None,
             exclude_ids: set[int] | None = None, workspace: np.ndarray | None = None,
             workers=None, screen=None) -> PerceptionResult:
    """Run every perception stage on ``frame`` for the objects the prompt selects.

    ``workspace``: (2, 3) world box where objects may stand (None: :func:`workspace_bounds`).
    ``truth`` (the simulator's segmentation buffer) and ``exclude_ids`` are used only by the oracle
    segmentation, a debugging backend. ``workers`` (:class:`app.workers.Workers`): the objects'
    depth, generation and registration run side by side in its processes where the backends allow
    (:func:`parallel_backends`); the results are the same as in this process. ``screen``: a
    picklable callable given each object's refined (N, 3) world points after its depth stage; the
    reason it returns (None: none) leaves that object out of generation and registration (kept,
    not ``ok``, with the reason): what the caller would throw away costs no mesh.
    """
    name, params = _backend(config.segmentation)
    t0 = time.perf_counter()
    workspace = workspace_bounds(config) if workspace is None else workspace
    seg = SEGMENTERS[name](frame, prompt, params, workspace=workspace, truth=truth,
                           exclude_ids=exclude_ids or set())
    seg_ms = 1000 * (time.perf_counter() - t0)
    seg_info = {"timings_ms": dict(seg.timings_ms), "gpu_peak_mb": dict(getattr(seg, "gpu_peak_mb", {}) or {})}
    load_ms = float(seg.timings_ms.get("load", 0.0))
    tasks = [(frame, d, config, seed, seg.table_plane, seg_ms - load_ms, seg_info, screen) for d in seg.detections]
    if workers is not None and parallel_backends(config):
        objects = workers.map(_perceive_task, tasks)
    else:
        objects = [_perceive_task(t) for t in tasks]
    mark_fragments(objects, config.registration.fragment_distance, config.registration.fragment_fraction)
    join_occluded_pieces(objects, frame, config.registration.occluded_gap)
    return PerceptionResult(objects, seg.message, seg_ms)


#: depth and generation backends that run in worker processes: CPU numpy/Open3D work. A model
#: backend would load its weights (and take GPU memory) once per worker; it runs in this process
PARALLEL_DEPTH = ("sensor", "filtered")
PARALLEL_GENERATION = ("completion", "hull")


def parallel_backends(config) -> bool:
    """Whether ``config``'s per-object backends may run in worker processes (:data:`PARALLEL_DEPTH`,
    :data:`PARALLEL_GENERATION`)."""
    return config.depth.backend in PARALLEL_DEPTH and config.generation.backend in PARALLEL_GENERATION


def _perceive_task(task: tuple) -> "PerceivedObject":
    """:func:`perceive_detection` on one picklable tuple: what a worker process is given."""
    frame, detection, config, seed, table_plane, seg_ms, seg_info, screen = task
    return perceive_detection(frame, detection, config, seed=seed, table_plane=table_plane,
                              segmentation_ms=seg_ms, segmentation_info=seg_info, screen=screen)


#: samples along the line between two pieces, and the share of them that must lie hidden
OCCLUDED_SAMPLES, OCCLUDED_SHARE = 20, 0.8
#: m, a sample lies hidden where the frame saw something at least this much nearer the camera
OCCLUDED_MARGIN = 0.01


def join_occluded_pieces(objects: list[PerceivedObject], frame: Frame, gap: float, *,
                         max_points: int = 400) -> list[tuple[int, int]]:
    """Join the objects that one nearer object cuts in two: two registered objects of one colour
    (segmentation names both) whose observed points come within ``gap`` (m) of each other, the
    straight line between those closest points lying hidden from the camera (at least
    ``OCCLUDED_SHARE`` of its inner samples behind something seen ``OCCLUDED_MARGIN`` nearer) -- seen
    free space between them would make them two. The smaller becomes a fragment of the larger (no
    twin body), whose registered mesh becomes one of both meshes and the hidden part between them
    (the hull of their ends, :func:`_bridge`: grasps across the gap had closed on the hidden handle)
    and whose points both (what the hand lifts
    by one lifts the other: a hammer's handle left in the twin as an obstacle on the table was swept
    into a cracker box by the carried head). Returns the (fragment, host) pairs; ``gap`` 0: off."""
    if gap <= 0:
        return []
    ok = [i for i, o in enumerate(objects) if o.ok and o.points is not None and len(o.points)
          and o.detection.attributes.get("colour") is not None]
    pixels = {i: int(objects[i].detection.mask.sum()) for i in ok}
    T_cam_world = invert(frame.T_world_camera)
    h, w = frame.depth.shape
    joined: list[tuple[int, int]] = []
    for i in sorted(ok, key=lambda k: pixels[k]):  # the smaller first, onto the larger
        a = objects[i]
        for j in sorted(ok, key=lambda k: -pixels[k]):
            b = objects[j]
            if j == i or pixels[j] < pixels[i] or b.fragment_of is not None or a.fragment_of is not None:
                continue
            if a.detection.attributes["colour"] != b.detection.attributes["colour"]:
                continue
            pa, pb = a.points[::max(1, len(a.points) // max_points)], b.points[::max(1, len(b.points) // max_points)]
            d = np.linalg.norm(pa[:, None, :] - pb[None, :, :], axis=2)
            k = np.unravel_index(int(np.argmin(d)), d.shape)
            if d[k] > gap or d[k] < 1e-6:
                continue
            step = pb[k[1]] - pa[k[0]]
            if not _points_along(a.points, b.points, step):  # a handle pointing at its head, not two lying side by side
                continue
            t = np.linspace(0.0, 1.0, OCCLUDED_SAMPLES + 2)[1:-1]
            line = transform_points(T_cam_world, pa[k[0]] + np.outer(t, step))
            if np.any(line[:, 2] <= 0):
                continue
            u, v = np.floor(project(line, frame.K)).astype(int).T
            inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
            seen = np.where(inside, frame.depth[np.clip(v, 0, h - 1), np.clip(u, 0, w - 1)], 0.0)
            hidden = inside & (seen > 0) & (seen < line[:, 2] - OCCLUDED_MARGIN)
            if hidden.mean() < OCCLUDED_SHARE:
                continue
            bridge = _bridge(a.points, b.points, pa[k[0]], pb[k[1]])
            b.registered = dataclasses.replace(b.registered, mesh=_joined_mesh(
                [b.registered.mesh, a.registered.mesh] + ([bridge] if bridge is not None else [])))
            b.points = np.vstack([b.points, a.points])
            a.fragment_of = j
            a.reason = (f"a fragment of the frame's object {j}: of one colour, {1000 * d[k]:.0f} mm from it, "
                        f"the line between them hidden behind something nearer")
            joined.append((i, j))
            break
    return joined


def _bridge(pa: np.ndarray, pb: np.ndarray, ca: np.ndarray, cb: np.ndarray, radius: float = 0.025):
    """What joins two pieces behind their occluder: the convex hull of each one's observed points
    within ``radius`` of its closest point to the other, down to the lower piece's lowest point
    (the hidden part rests where they do). None where the hull is flat."""
    near = np.vstack([pa[np.linalg.norm(pa - ca, axis=1) <= radius], pb[np.linalg.norm(pb - cb, axis=1) <= radius]])
    floor = min(pa[:, 2].min(), pb[:, 2].min())
    pts = np.vstack([near, np.c_[near[:, :2], np.full(len(near), floor)]])
    try:
        hull = trimesh.convex.convex_hull(pts)
    except Exception:  # qhull: too few or coplanar points
        return None
    return hull if hull.volume > 1e-9 else None


def _joined_mesh(meshes: list, pitch: float = 0.004) -> trimesh.Trimesh:
    """One closed mesh of the union of closed ``meshes`` (voxels of ``pitch`` m, marching cubes):
    the pieces of an object and what joins them, without the inner faces that a concatenation
    keeps (grasps would be sampled on them)."""
    from skimage.measure import marching_cubes
    from scipy import ndimage
    pts = np.vstack([m.voxelized(pitch).fill().points for m in meshes])
    lo = pts.min(axis=0) - 2 * pitch
    ijk = np.round((pts - lo) / pitch).astype(int)
    grid = np.zeros(ijk.max(axis=0) + 3, bool)
    grid[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
    grid = ndimage.binary_fill_holes(ndimage.binary_closing(grid, iterations=1))
    verts, faces, _, _ = marching_cubes(grid.astype(np.float32), 0.5, spacing=(pitch,) * 3)
    mesh = trimesh.Trimesh(verts + lo, faces, process=True)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def _points_along(pa: np.ndarray, pb: np.ndarray, step: np.ndarray, elongation: float = 2.0,
                  max_angle_deg: float = 30.0) -> bool:
    """Whether the more elongated of two point sets (its horizontal extents' ratio at least
    ``elongation``) points along ``step`` (within ``max_angle_deg``, horizontally)."""
    best = None
    for p in (pa, pb):
        q = p[:, :2] - p[:, :2].mean(axis=0)
        w, U = np.linalg.eigh(q.T @ q / max(len(q), 1))
        ratio = np.sqrt(max(w[1], 0.0) / max(w[0], 1e-12))
        if best is None or ratio > best[0]:
            best = (ratio, U[:, 1])
    s = np.asarray(step, float)[:2]
    if best[0] < elongation or np.linalg.norm(s) < 1e-9:
        return False
    return abs(float(best[1] @ s)) / float(np.linalg.norm(s)) >= np.cos(np.deg2rad(max_angle_deg))


def mark_fragments(objects: list[PerceivedObject], distance: float, fraction: float) -> list[int]:
    """Mark the objects that are pieces of another: a mask that segmentation cut off a larger
    object (a box's face seen on both sides of a drill standing in front of it) has its observed
    points on that object's registered mesh. An object is a fragment of a larger one (more mask
    pixels, registered, the same colour where segmentation names one) when at least ``fraction`` of
    its points lie within ``distance`` (m) of that object's surface: it gets ``fragment_of`` and a reason, and is no longer ``ok`` (no twin
    body, no target). Only the surface counts, not the inside: a neighbour that a bloated completion
    swallows is not a piece of it. Returns the indices marked; ``fraction`` 0 turns it off."""
    if fraction <= 0:
        return []
    hosts = [j for j, o in enumerate(objects) if o.ok]
    marked = []
    pixels = [int(o.detection.mask.sum()) for o in objects]
    for i, o in sorted(enumerate(objects), key=lambda io: pixels[io[0]]):
        pts = o.points
        if pts is None or not len(pts):
            continue
        best, best_frac = None, fraction
        for j in hosts:
            host = objects[j]
            if j == i or j in marked or pixels[j] <= pixels[i] or not same_colour(o, host):
                continue
            lo, hi = host.registered.mesh.bounds
            near_box = np.all((pts >= lo - distance) & (pts <= hi + distance), axis=1)
            if near_box.mean() < best_frac:  # cheap bound: points away from its box are away from it
                continue
            frac = float((surface_distance(host.registered.mesh, pts) <= distance).mean())
            if frac >= best_frac:
                best, best_frac = j, frac
        if best is not None:
            o.fragment_of = best
            o.reason = (f"{best_frac:.0%} of its points lie within {1000 * distance:.0f} mm of that object's mesh")
            marked.append(i)
    for i in marked:  # a piece of a piece (smallest first) is a piece of what that is a piece of
        o = objects[i]
        while objects[o.fragment_of].fragment_of is not None:
            o.fragment_of = objects[o.fragment_of].fragment_of
        o.reason = f"a fragment of the frame's object {o.fragment_of}: {o.reason}"
    return sorted(marked)


def same_colour(a: PerceivedObject, b: PerceivedObject) -> bool:
    """Whether two detections may be one object by colour: the same colour name where segmentation
    measured one for both (a box's face cut in two is one colour; a ball in a hammer's bloated
    completion is not), else True."""
    ca, cb = a.detection.attributes.get("colour"), b.detection.attributes.get("colour")
    return ca is None or cb is None or ca == cb


def perceive_detection(frame: Frame, detection: Detection, config, *, seed: int = 0, table_plane=None,
                       segmentation_ms: float = 0.0, segmentation_info: dict | None = None,
                       screen=None) -> PerceivedObject:
    """Depth, generation and registration for one detection; failures are kept with their reason.
    ``screen`` (see :func:`perceive`) may stop it after the depth stage.

    A model backend's one-off weight loading (its ``info["timings_ms"]["load"]``) is taken out of
    its stage's time and kept in ``stage_info``, so that Table I times the inference."""
    out = PerceivedObject(detection, timings_ms={"segmentation": segmentation_ms})
    if segmentation_info:
        out.stage_info["segmentation"] = segmentation_info

    def timed(stage, fn, *args, **kw):
        t = time.perf_counter()
        result = None
        try:
            result = fn(*args, **kw)
            return result
        finally:
            ms = 1000 * (time.perf_counter() - t)
            info = getattr(result, "info", None)
            if isinstance(info, dict) and isinstance(info.get("timings_ms"), dict):
                out.stage_info[stage] = {"timings_ms": dict(info["timings_ms"]),
                                         "gpu_peak_mb": dict(info.get("gpu_peak_mb") or info.get("peak_gpu_mb") or {})}
                ms -= float(info["timings_ms"].get("load", 0.0))
            out.timings_ms[stage] = ms

    try:
        # the whole depth section: a backend takes its own subsection and the shared alignment
        refined = timed("depth", DEPTH[config.depth.backend], frame, detection.mask, config.depth)
        # the object's refined depth inside its mask, the sensor's outside: generation tests its
        # candidates against the free space the camera saw around the object too
        depth = np.where(detection.mask, refined, frame.depth).astype(np.float32)
        points, _ = Frame(frame.rgb, refined, frame.K, frame.T_world_camera).points_world(detection.mask)
        out.points = points
        reason = screen(points) if screen is not None else None
        if reason:
            out.reason = reason
            out.timings_ms["total"] = sum(v for k, v in out.timings_ms.items() if k in STAGES)
            return out
        obs = Observation(points=points, T_world_camera=frame.T_world_camera, K=frame.K, mask=detection.mask,
                          depth=depth, table_height=config.world.table_height, table_plane=table_plane, rgb=frame.rgb)
        gname, gparams = _backend(config.generation)
        out.generated = timed("generation", GENERATORS[gname], obs, gparams)
        rname, rparams = _backend(config.registration)
        out.registered = timed("registration", REGISTRATION[rname], out.generated, points, rparams, seed=seed,
                               T_world_camera=frame.T_world_camera)
        first, t_fallback = out.registered, time.perf_counter()
        for alt in out.generated.alternatives if not first.success else ():
            # the generator's runner-up, where its choice does not register (a primitive fitted to
            # part of the points, say): the next best that does is used, and the record says so
            reg = REGISTRATION[rname](alt, points, rparams, seed=seed, T_world_camera=frame.T_world_camera)
            if reg.success:
                out.stage_info["registration_fallback"] = {
                    "from": out.generated.method, "to": alt.method, "reason": first.reason}
                out.generated, out.registered = alt, reg
                break
        if not first.success:  # the fallback's registrations are registration time too
            out.timings_ms["registration"] += 1000 * (time.perf_counter() - t_fallback)
        if not out.registered.success:
            out.reason = f"registration failed: {out.registered.reason}"
    except ValueError as e:  # stages raise ValueError for input they cannot use (too few points, ...)
        out.reason = str(e)
    out.timings_ms["total"] = sum(v for k, v in out.timings_ms.items() if k in STAGES)
    return out


def record_perceived(rec, object_id: str, frame_id: str, p: PerceivedObject, **extra) -> None:
    """Write perception.json, mask.png and (when registered) mesh_world.obj for one object;
    ``extra`` keys (e.g. the runner's ``track``) join perception.json."""
    d = p.detection
    data = {"frame": frame_id, "label": d.label, "score": float(d.score), "timings_ms": p.timings_ms,
            "detection": d.to_dict(), "oracle": d.source == "oracle",
            "generation": None if p.generated is None else {"method": p.generated.method, "frame": p.generated.frame},
            "registration": None if p.registered is None else p.registered.to_dict(),
            "ok": p.ok, "reason": p.reason, "stage_info": p.stage_info, "gpu_peak_mb": p.gpu_peak_mb, **extra}
    rec.write_mask(object_id, d.mask)
    if p.registered is not None:
        path = rec.object_dir(object_id) / "mesh_world.obj"
        tmp = path.with_suffix(".obj.tmp")
        p.registered.mesh.export(tmp, file_type="obj")
        tmp.replace(path)
    rec.write_object_json(object_id, "perception.json", data)
