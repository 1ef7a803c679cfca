"""Perception of one frame: segmentation -> depth refinement -> mesh generation -> registration,
in that order, each stage chosen by its section of the config; and writing the result into the
session record (objects/<id>/perception.json, mask.png, mesh_world.obj).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from perception.depth import DEPTH
from perception.frame import Frame
from perception.generation import GENERATORS, Observation
from perception.generation.completion import surface_distance
from perception.registration import REGISTRATION
from perception.segmentation import SEGMENTERS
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
             exclude_ids: set[int] | None = None) -> PerceptionResult:
    """Run every perception stage on ``frame`` for the objects the prompt selects.

    ``truth`` (the simulator's segmentation buffer) and ``exclude_ids`` are used only by the oracle
    segmentation, a debugging backend.
    """
    name, params = _backend(config.segmentation)
    t0 = time.perf_counter()
    seg = SEGMENTERS[name](frame, prompt, params, workspace=workspace_bounds(config), truth=truth,
                           exclude_ids=exclude_ids or set())
    seg_ms = 1000 * (time.perf_counter() - t0)
    seg_info = {"timings_ms": dict(seg.timings_ms), "gpu_peak_mb": dict(getattr(seg, "gpu_peak_mb", {}) or {})}
    load_ms = float(seg.timings_ms.get("load", 0.0))
    objects = [perceive_detection(frame, d, config, seed=seed, table_plane=seg.table_plane,
                                  segmentation_ms=seg_ms - load_ms, segmentation_info=seg_info)
               for d in seg.detections]
    mark_fragments(objects, config.registration.fragment_distance, config.registration.fragment_fraction)
    return PerceptionResult(objects, seg.message, seg_ms)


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
                       segmentation_ms: float = 0.0, segmentation_info: dict | None = None) -> PerceivedObject:
    """Depth, generation and registration for one detection; failures are kept with their reason.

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
