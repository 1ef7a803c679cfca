"""Export a session record to a Rerun recording (``.rrd``) for interactive viewing.

rerun-sdk is an optional extra (``pip install 'twinpick[rerun]'``), imported only here and only when
an export is asked for. What is logged (world frame z up, metres):

- ``world/scene``: the table and bin boxes (static);
- ``world/camera``: per recorded frame (timeline ``frame``) the camera pose ``T_world_camera`` and
  its pinhole ``K`` (OpenCV axes, RDF), the RGB image, the depth image (metres) and the objects'
  masks as one segmentation image (class id = the object's number + 1, labelled with its id);
  ``world/bin_camera``: the same for the camera over the bin's frames (``003_bin`` at frame 3), masks
  only of the objects it perceived beside the bin;
- ``world/objects/<id>/mesh``: each registered mesh (``mesh_world.obj``) from its perception frame
  on, cleared when a later frame is perceived again; ``world/truth/<name>``: the true surfaces at
  each frame's true pose;
- ``world/objects/<id>/grasp``: the chosen grasp as the gripper's outline (fingers and palm at the
  grasp's width) and its approach arrow;
- ``world/objects/<id>/trajectory/<k>_<step>``: the TCP path of each executed arm step (forward
  kinematics of the recorded joint trajectory), on the timelines ``frame`` (the perception
  frame) and ``attempt`` (the attempt's sequence number).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from app.record import main_frame_id
from app.replay import true_mesh
from perception.transforms import dict_to_matrix, transform_points

INSTALL_HINT = "pip install 'twinpick[rerun]'"
FREE_RGB = (60, 130, 230)
CARRY_RGB = (240, 140, 30)
GRASP_RGB = (40, 200, 90)
TRUTH_RGBA = (200, 200, 200, 90)


class ExportError(ValueError):
    """An export that cannot be done: rerun-sdk missing, an output that cannot be written."""


def _rerun():
    try:
        import rerun as rr
    except ImportError:
        raise ExportError(f"--rerun needs rerun-sdk, an optional extra: {INSTALL_HINT}") from None
    return rr


def _frame_time(fid: str) -> int:
    """The ``frame`` timeline's value of a frame id: a bin camera's frame "003_bin" goes with frame 3."""
    return int(main_frame_id(fid))


def gripper_outline(T_world_tcp: np.ndarray, width: float, tip_z: float, palm_z: float) -> list[np.ndarray]:
    """Line strips (world, m) of a parallel gripper at a TCP pose: the two fingers at ``±width / 2``
    along the closing axis (y) from the palm (``palm_z`` along the approach z) to the tips
    (``tip_z``), the palm across, and a stem 4 cm back from it."""
    h = width / 2
    u = [[0, -h, tip_z], [0, -h, palm_z], [0, h, palm_z], [0, h, tip_z]]
    stem = [[0, 0, palm_z], [0, 0, palm_z - 0.04]]
    return [transform_points(T_world_tcp, np.array(u, float)), transform_points(T_world_tcp, np.array(stem, float))]


def _tcp_path(kin, ee_link: str, T_ee_tcp: np.ndarray, positions: np.ndarray) -> np.ndarray:
    T = kin.link_transform(np.asarray(positions, float), ee_link)
    return (T @ T_ee_tcp)[:, :3, 3]


def export(rec, path: Path, progress: Callable[[str], None] = lambda m: None) -> dict:
    """Write the record ``rec`` (an :class:`app.replay.Record`) to the Rerun file ``path``.

    Written to a temporary name beside ``path`` and renamed when complete. Returns
    ``{"path", "entities", "frames", "objects", "attempts"}``.
    """
    rr = _rerun()
    import trimesh

    from grasping.gripper import GripperModel
    from robot.arm import load_robot_spec
    from robot.kinematics import RobotKinematics
    from robot.scene import build_static_scene

    path = Path(path)
    reader, config = rec.reader, rec.config
    tmp = path.with_name(f".{path.name}.tmp")
    stream = rr.RecordingStream("twinpick", recording_id=str(rec.root.resolve()))
    stream.save(str(tmp))
    entities: set[str] = set()

    def log(entity: str, *values, static: bool = False, **times) -> None:
        stream.reset_time()
        for timeline, seq in times.items():
            stream.set_time(timeline, sequence=int(seq))
        stream.log(entity, *values, static=static)
        entities.add(entity)

    try:
        log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        scene = build_static_scene(config.world)
        log("world/scene", rr.Boxes3D(centers=[b.T_world_box[:3, 3] for b in scene.boxes],
                                      half_sizes=[b.half_extents for b in scene.boxes],
                                      quaternions=[Rotation.from_matrix(b.T_world_box[:3, :3]).as_quat() for b in scene.boxes],
                                      colors=[np.round(255 * np.asarray(b.rgba)).astype(np.uint8) for b in scene.boxes],
                                      labels=[b.name for b in scene.boxes], fill_mode="solid"), static=True)

        # ---- objects by frame
        oids = reader.object_ids()
        perception = {oid: reader.object_json(oid, "perception.json") for oid in oids}
        frame_of = {oid: str(p.get("frame", "000")) for oid, p in perception.items() if p is not None}
        class_id = {oid: k + 1 for k, oid in enumerate(oids)}
        for cam in ("world/camera", "world/bin_camera"):
            log(f"{cam}/masks", rr.AnnotationContext([rr.AnnotationInfo(id=class_id[o], label=o) for o in oids]),
                static=True)
        perceived_frames = sorted({_frame_time(f) for f in frame_of.values()})

        fids = reader.frame_ids()
        for fid in fids:
            f = reader.frame(fid)
            t = _frame_time(fid)
            T = f["T_world_camera"]
            h, w = f["depth"].shape
            cam = "world/camera" if f["camera"] == "main" else f"world/{f['camera']}_camera"
            log(cam, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]),
                rr.Pinhole(image_from_camera=f["K"], resolution=[w, h], camera_xyz=rr.ViewCoordinates.RDF), frame=t)
            log(f"{cam}/rgb", rr.Image(f["rgb"]), frame=t)
            log(f"{cam}/depth", rr.DepthImage(f["depth"], meter=1.0), frame=t)
            seg = np.zeros((h, w), np.uint16)
            for oid in (o for o in oids if frame_of.get(o) == fid):
                m = reader.mask(oid)
                if m is not None and m.shape == seg.shape:
                    seg[m] = class_id[oid]
            if f["camera"] != "main":  # the camera over the bin: masks of what it perceived beside the bin
                if seg.any():
                    log(f"{cam}/masks", rr.SegmentationImage(seg), frame=t)
                continue
            log("world/camera/masks", rr.SegmentationImage(seg), frame=t)
            for o in rec.truth["objects"]:
                if fid in o["poses"]:
                    mesh = true_mesh(rec.root, o, fid)
                    log(f"world/truth/{o['name']}", rr.Mesh3D(vertex_positions=mesh.vertices, triangle_indices=mesh.faces,
                                                              albedo_factor=TRUTH_RGBA), frame=t)
        progress(f"rerun: {len(fids)} frames")

        for oid in oids:
            if oid not in frame_of:
                continue
            t = _frame_time(frame_of[oid])
            mesh_path = rec.root / "objects" / oid / "mesh_world.obj"
            if mesh_path.is_file():
                mesh = trimesh.load(mesh_path, force="mesh", process=False)
                if len(mesh.faces):
                    log(f"world/objects/{oid}/mesh", rr.Mesh3D(vertex_positions=mesh.vertices, triangle_indices=mesh.faces,
                                                               vertex_normals=mesh.vertex_normals), frame=t)

        # ---- grasps and trajectories
        spec = load_robot_spec(config.robot.name)
        T_base = np.asarray(reader.meta.get("robot", {}).get("T_world_base", np.eye(4)), float)
        kin = RobotKinematics.from_spec(spec, T_base)
        T_ee_tcp = np.eye(4)
        T_ee_tcp[:3, 3] = spec.tcp_offset
        gripper = None
        for oid in oids:
            g = (reader.object_json(oid, "grasp.json") or {}).get("grasp")
            if not g:
                continue
            gripper = gripper or GripperModel.for_robot(spec.name)
            T = dict_to_matrix(g["pose"])
            strips = gripper_outline(T, float(g.get("width", gripper.max_opening)), gripper.tip_z, gripper.palm_z)
            seq = next((a.sequence for a in rec.attempts if a.object_id == oid), None)
            times = {"frame": _frame_time(frame_of.get(oid, "0"))}
            if seq is not None:
                times["attempt"] = seq
            log(f"world/objects/{oid}/grasp", rr.LineStrips3D(strips, colors=[GRASP_RGB] * len(strips), radii=0.002),
                rr.Arrows3D(origins=[T[:3, 3] - 0.08 * T[:3, 2]], vectors=[0.06 * T[:3, 2]], colors=[GRASP_RGB]),
                **times)
        for a in rec.attempts:
            times = {"frame": _frame_time(frame_of.get(a.object_id, "0")), "attempt": a.sequence}
            for k, step in enumerate(a.steps):
                if step.trajectory is None:
                    continue
                pts = _tcp_path(kin, spec.ee_link, T_ee_tcp, step.trajectory.positions)
                log(f"world/objects/{a.object_id}/trajectory/{k:02d}_{step.name}",
                    rr.LineStrips3D([pts], colors=[CARRY_RGB if step.carrying else FREE_RGB], radii=0.003,
                                    labels=[step.name]), **times)
        # each object's entities are cleared when a later frame is perceived again (one flat clear
        # per entity: rerun-sdk deprecates recursive ones)
        for oid in oids:
            later = [g for g in perceived_frames if oid in frame_of and g > _frame_time(frame_of[oid])]
            if later:
                for entity in sorted(e for e in entities if e.startswith(f"world/objects/{oid}/")):
                    log(entity, rr.Clear(recursive=False), frame=later[0])
        progress(f"rerun: {len(oids)} objects, {len(rec.attempts)} attempts")
        stream.flush()
        stream.disconnect()
        os.replace(tmp, path)
    except BaseException:
        try:
            stream.disconnect()
        finally:
            Path(tmp).unlink(missing_ok=True)
        raise
    return {"path": str(path), "entities": len(entities), "frames": len(fids), "objects": len(oids),
            "attempts": len(rec.attempts)}
