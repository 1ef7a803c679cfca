"""``twinpick replay``: re-execute, re-perceive, render and export a session record.

- **verify** rebuilds the world from the record — the robot and config of ``session.json``, each
  true object of ``truth.json`` at its frame ``"000"`` pose, the arm at the first attempt's
  ``q_start`` — and executes every attempt's recorded steps (``objects/<id>/trajectory.json``,
  in ``sequence`` order) with :func:`robot.steps.execute_step`, the one function the run executed
  them with; before each attempt the run's physics state when that attempt began
  (``objects/<id>/world.bullet``, written by the runner) is restored, so each attempt replays from
  exactly where it started and no drift carries over. Then each object's final pose is compared with truth.json's ``"final"``: position
  error (m) and rotation error (deg). Objects that were placed (outcome.json ``placed``, or a
  recorded final pose inside the bin) must land within :data:`VERIFY_TOLERANCE_M`.
- **video** renders the same re-execution from a viewer camera (:mod:`app.video`).
- **rerun-perception** runs perception again on the recorded frames with other settings
  (``--set generation.backend=hull``) and measures the recorded and the new meshes against the
  true surfaces side by side, as ``bench perception`` does.
- **rerun** exports the record to a Rerun recording (:mod:`app.rerun_export`).

Replay reads the record with :class:`app.record.SessionReader` and never writes into it: every
output path inside the session folder is refused. Outputs: ``OUT/verify.json``,
``OUT/rerun_perception.json``, the video and the ``.rrd`` where asked.
"""
from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Callable

import numpy as np
import pybullet
from scipy.spatial.transform import Rotation

from app.config import Config, ConfigError, apply_overrides
from app.record import WORLD_STATE, RecordError, SessionReader, main_frame_id, write_json_atomic
from app.sandbox import execution_config
from perception.transforms import dict_to_matrix
from robot.objects import ObjectModel
from robot.steps import Step, execute_step, steps_from_record
from robot.world import World

#: m, a placed object's final pose must be reproduced this closely (issue #6).
VERIFY_TOLERANCE_M = 0.01
#: m, a perceived mesh further than this from every true object matches none.
MATCH_DISTANCE_M = 0.10


class ReplayError(RecordError):
    """A replay that cannot be done as asked (an output inside the session, nothing to do, ...)."""


# --------------------------------------------------------------------------- reading
@dataclass
class Attempt:
    """One pick attempt of the record: ``objects/<object_id>/trajectory.json`` and outcome.json."""

    object_id: str
    sequence: int
    q_start: np.ndarray
    gripper_start: float
    steps: list[Step]
    recorded: list[dict | None]
    outcome: dict | None
    gripper_command: tuple[float, float] | None = None  # (drive, force) set point when it began
    raw: dict | None = None  # trajectory.json as read


@dataclass
class Record:
    """A session record as replay needs it: the reader, the rebuilt config, truth and attempts."""

    reader: SessionReader
    config: Config
    truth: dict
    attempts: list[Attempt] = field(default_factory=list)

    @property
    def root(self) -> Path:
        return self.reader.root


def record_config(meta: dict, path: Path, overrides: list[str] | None = None) -> Config:
    """The resolved config of ``session.json`` as a :class:`Config`, with ``--set`` overrides
    (``section.key=value``, YAML values) on top."""
    cfg = meta.get("config")
    if not isinstance(cfg, dict):
        raise RecordError(f"{path}: 'config' must be the resolved config (a mapping)")
    robot = cfg.get("robot")
    if isinstance(robot, dict) and "pad_friction" not in robot:  # recorded before the pads had friction
        cfg = {**cfg, "robot": {**robot, "pad_friction": 0.0, "pad_spinning_friction": 0.0}}
    try:
        config = Config().replace(cfg)
    except ConfigError as e:
        raise RecordError(f"{path}: config: {e}") from None
    return apply_overrides(config, overrides)


def _pose(d, where: str) -> np.ndarray:
    try:
        T = dict_to_matrix(d)
    except (KeyError, TypeError, ValueError) as e:
        raise RecordError(f"{where}: malformed pose ({e!r})") from None
    if not np.all(np.isfinite(T)):
        raise RecordError(f"{where}: pose has non-finite values")
    return T


def _check_truth(truth: dict, path: Path) -> None:
    objs = truth.get("objects")
    if not isinstance(objs, list):
        raise RecordError(f"{path}: 'objects' must be a list")
    for i, o in enumerate(objs):
        if not isinstance(o, dict) or any(k not in o for k in ("name", "urdf", "global_scaling", "poses")):
            raise RecordError(f"{path}: objects[{i}] needs name, urdf, global_scaling and poses")
        if "final" not in o["poses"]:
            raise RecordError(f"{path}: objects[{i}] ({o['name']}) has no 'final' pose")
        if len(o["poses"]) < 2:
            raise RecordError(f"{path}: objects[{i}] ({o['name']}) has no frame pose (placed when?)")
        for fid, pose in o["poses"].items():
            _pose(pose, f"{path}: objects[{i}].poses.{fid}")


def _attempt(reader: SessionReader, oid: str, data: dict, dof: int, arm_joints: list[str]) -> Attempt:
    path = reader.root / "objects" / oid / "trajectory.json"
    for key in ("sequence", "q_start", "steps"):
        if key not in data:
            raise RecordError(f"{path}: missing {key!r}")
    seq = data["sequence"]
    if isinstance(seq, bool) or not isinstance(seq, int) or seq < 0:
        raise RecordError(f"{path}: 'sequence' must be a non-negative integer, got {seq!r}")
    names = data.get("joint_names")
    if names is not None and list(names) != list(arm_joints):
        raise RecordError(f"{path}: joint_names {names} are not the robot's arm joints {arm_joints}")
    try:
        q = np.asarray(data["q_start"], float)
        gripper = float(data.get("gripper_start", np.nan))
    except (TypeError, ValueError) as e:
        raise RecordError(f"{path}: malformed q_start or gripper_start ({e})") from None
    if q.shape != (dof,) or not np.all(np.isfinite(q)):
        raise RecordError(f"{path}: 'q_start' must be {dof} finite joint values, got {data['q_start']!r}")
    try:
        steps = steps_from_record(data["steps"], str(path))
    except ValueError as e:
        raise RecordError(str(e)) from None
    for i, s in enumerate(steps):
        if s.trajectory is not None and s.trajectory.positions.shape[1] != dof:
            raise RecordError(f"{path}: step {i} ({s.name}): trajectory has {s.trajectory.positions.shape[1]} "
                              f"joints, the robot {dof}")
    recorded = [d.get("outcome") if isinstance(d, dict) else None for d in data["steps"]]
    cmd = data.get("gripper_command")
    if cmd is not None:
        try:
            cmd = (float(cmd[0]), float(cmd[1]))
        except (TypeError, ValueError, IndexError):
            raise RecordError(f"{path}: 'gripper_command' must be [drive, force], got {cmd!r}") from None
    return Attempt(oid, seq, q, gripper, steps, recorded, reader.object_json(oid, "outcome.json"), cmd, data)


def open_record(session: Path, overrides: list[str] | None = None) -> Record:
    """Read and check a record: session.json (format, config), truth.json and every attempt.

    Raises
    ------
    RecordError
        naming the file of a missing, malformed or newer record.
    """
    reader = SessionReader(session)
    config = record_config(reader.meta, reader.root / "session.json", overrides)
    truth_path = reader.root / "truth.json"
    truth = reader.truth()
    _check_truth(truth, truth_path)
    from robot.arm import load_robot_spec
    try:
        spec = load_robot_spec(config.robot.name)
    except ValueError as e:
        raise RecordError(f"{reader.root / 'session.json'}: {e}") from None
    rec = Record(reader, config, truth)
    for oid in reader.object_ids():
        data = reader.object_json(oid, "trajectory.json")
        if data is not None:
            rec.attempts.append(_attempt(reader, oid, data, len(spec.arm_joints), list(spec.arm_joints)))
    rec.attempts.sort(key=lambda a: a.sequence)
    seqs = [a.sequence for a in rec.attempts]
    if len(set(seqs)) != len(seqs):
        dup = sorted({s for s in seqs if seqs.count(s) > 1})
        raise RecordError(f"{reader.root / 'objects'}: trajectory.json 'sequence' {dup} used by more than one object")
    return rec


def truth_urdf(root: Path, urdf: str) -> Path:
    """A truth.json URDF path: absolute, or relative to the session folder (built-in shapes)."""
    p = Path(urdf)
    return p if p.is_absolute() else Path(root) / p


def true_mesh(root: Path, obj: dict, frame: str):
    """The true surface of a truth.json object at its pose of ``frame`` (world, m)."""
    urdf = truth_urdf(root, obj["urdf"])
    mesh = ObjectModel(urdf.parent.name, urdf, float(obj["global_scaling"])).true_mesh()
    mesh.apply_transform(dict_to_matrix(obj["poses"][frame]))
    return mesh


# --------------------------------------------------------------------------- re-execution
def first_frame(obj: dict) -> str:
    """The frame at which a truth object was first on the table (objects come in batches)."""
    return min(k for k in obj["poses"] if k != "final")


def start_frame(rec: Record, attempt: Attempt) -> str:
    """The frame whose perception the attempt used (its object's perception.json ``frame``)."""
    p = rec.reader.object_json(attempt.object_id, "perception.json") or {}
    return str(p.get("frame", "000"))


def rebuild_world(rec: Record, frame: str = "000") -> tuple[World, str]:
    """The world of the record when its first attempt began, and how it was set.

    Every true object is loaded at its frame ``"000"`` pose (sleeping off, as
    :meth:`robot.world.World.place_objects` leaves them), in truth.json's order, so that body ids
    are the run's. Then, when the record holds :data:`WORLD_STATE` (PyBullet's ``saveBullet`` of the
    run's world before the first step), that state is restored — positions, velocities and the
    contact points the solver warm-starts from — and the replay is exact; otherwise (``"poses"``)
    objects start from their recorded poses at rest and the arm at the first attempt's ``q_start``,
    which contact-rich steps can amplify. Motor set points are left as a fresh world has them, as
    the run's were before its first step.
    """
    world = World(rec.config)
    try:
        bin_rec = rec.truth.get("bin")
        if bin_rec is not None:
            T_rec = _pose(bin_rec, f"{rec.root / 'truth.json'}: bin")
            if np.abs(T_rec - world.scene.T_world_bin).max() > 1e-6:
                raise RecordError(f"{rec.root / 'truth.json'}: the bin at {T_rec[:3, 3].round(4).tolist()} is not where "
                                  f"the record's config puts it ({world.scene.T_world_bin[:3, 3].round(4).tolist()})")
        truth = {o["name"]: o for o in rec.truth["objects"]}
        for model, name in _models_by_frame(rec, frame):  # those on the table by ``frame``, in the run's order
            o = truth[name]
            obj = world.add_object(model, dict_to_matrix(o["poses"][first_frame(o)]), name=name)
            world.client.changeDynamics(obj.body, -1, activationState=pybullet.ACTIVATION_STATE_DISABLE_SLEEPING)
        state = rec.root / WORLD_STATE
        if state.is_file():
            try:
                world.client.restoreState(fileName=str(state.resolve()))
            except pybullet.error as e:
                raise RecordError(f"{state}: PyBullet cannot restore it ({e}); does it belong to this record?") from None
            how = "state"
        else:
            how = "poses"
            if rec.attempts:
                first = rec.attempts[0]
                g = world.arm.spec.gripper
                world.arm.reset(first.q_start, first.gripper_start if np.isfinite(first.gripper_start) else g.open)
    except BaseException:
        world.close()
        raise
    return world, how


def _models_by_frame(rec: Record, frame: str) -> list[tuple[ObjectModel, str]]:
    out = []
    for o in rec.truth["objects"]:  # the run's creation order
        if first_frame(o) <= frame:
            urdf = truth_urdf(rec.root, o["urdf"])
            out.append((ObjectModel(urdf.parent.name, urdf, float(o["global_scaling"])), o["name"]))
    return out


def attempt_world(rec: Record, attempt: Attempt) -> World:
    """A fresh world as the run had it when ``attempt`` began: the objects on the table by then,
    the saved state (``objects/<id>/world.bullet``) and the gripper's set point, loaded by
    :meth:`robot.world.World.load_state` as the runner reloaded its own world."""
    state = rec.root / "objects" / attempt.object_id / WORLD_STATE
    world = World(rec.config)
    try:
        world.load_state(_models_by_frame(rec, start_frame(rec, attempt)), state.resolve(), attempt.gripper_command)
    except pybullet.error as e:
        world.close()
        raise RecordError(f"{state}: PyBullet cannot restore it ({e}); does it belong to this record?") from None
    except BaseException:
        world.close()
        raise
    return world


def _rotation_deg(A: np.ndarray, B: np.ndarray) -> float:
    return float(np.rad2deg(Rotation.from_matrix(A[:3, :3].T @ B[:3, :3]).magnitude()))


def execute_attempts(rec: Record, world: World, progress: Callable[[str], None] = lambda m: None,
                     attempts: list[Attempt] | None = None, restore: bool = True) -> list[dict]:
    """Execute every attempt's steps (or those of ``attempts``) in ``world`` in sequence order,
    each from its saved state when the record holds it (``restore``; False: ``world`` is set
    already); per attempt, how the replayed steps compare with the recorded outcomes."""
    exec_cfg = execution_config(rec.config)
    ignore = tuple(o.body for o in world.objects.values())
    targets = attempted_truth(rec)
    out = []
    for a in (rec.attempts if attempts is None else attempts):
        # the run's physics state when this attempt began, where the record holds it: a replay
        # from it is exact, and earlier attempts' drift does not carry over
        state = rec.root / "objects" / a.object_id / WORLD_STATE
        restored = state.is_file()
        if restored and restore:
            try:
                world.restore_state(state.resolve())
            except pybullet.error as e:
                raise RecordError(f"{state}: PyBullet cannot restore it ({e}); does it belong to this record?") from None
            if a.gripper_command is not None:  # motor set points are not in the saved state
                world.arm.command_gripper(*a.gripper_command)
        start_gap = float(np.max(np.abs(world.arm.q() - a.q_start)))
        rows, held = [], ()
        for step, recorded in zip(a.steps, a.recorded):
            res = execute_step(world, step, exec_cfg, ignore_bodies=ignore, held=held)
            if step.kind == "gripper":  # what the hand holds, for a guarded lowering
                body = res.details.get("holding_body") if step.action == "close" else None
                held = (int(body),) if body is not None else ()
            row = {"name": step.name, "kind": step.kind, "success": res.success, "holding": res.holding,
                   "reason": res.reason, "duration_s": res.duration_s}
            if recorded:
                row["recorded"] = {k: recorded.get(k) for k in ("success", "holding", "reason", "duration_s")}
                row["agrees"] = bool(recorded.get("success") == res.success and recorded.get("holding") == res.holding)
            rows.append(row)
        n_disagree = sum(1 for r in rows if r.get("agrees") is False)
        # where the attempt's own object lands, against the truth of the frame taken right after it
        name = targets.get(a.object_id)
        frame_after = (a.raw or {}).get("frame_after")
        target_err = None
        if name in world.objects and frame_after:
            pose = next((o["poses"].get(frame_after) for o in rec.truth["objects"] if o["name"] == name), None)
            if pose is not None:
                target_err = float(np.linalg.norm(world.object_pose(name)[:3, 3] - dict_to_matrix(pose)[:3, 3]))
        out.append({"object_id": a.object_id, "sequence": a.sequence, "start_gap_rad": start_gap,
                    "restored_state": restored, "steps": rows, "steps_disagreeing": n_disagree,
                    "target": name, "frame_after": frame_after, "target_error_m": target_err,
                    "placed": bool((a.outcome or {}).get("placed"))})
        progress(f"attempt {a.sequence} ({a.object_id}): {len(rows)} steps, "
                 f"{n_disagree} disagree with the record, start {start_gap:.2e} rad from q_start")
    return out


def attempted_truth(rec: Record) -> dict[str, str]:
    """Object id of each attempt -> the true object it was: outcome.json's ``truth.object`` when
    the run recorded it, else the true object whose surface centre lies nearest the perceived
    mesh's at the perception frame (within :data:`MATCH_DISTANCE_M`)."""
    names = {o["name"] for o in rec.truth["objects"]}
    out = {}
    for a in rec.attempts:
        named = ((a.outcome or {}).get("truth") or {}).get("object")
        if isinstance(named, str) and named in names:
            out[a.object_id] = named
            continue
        p = rec.reader.object_json(a.object_id, "perception.json") or {}
        mesh = _load_mesh(rec.root / "objects" / a.object_id / "mesh_world.obj")
        frame = str(p.get("frame", "000"))
        objs = [o for o in rec.truth["objects"] if frame in o["poses"]]
        if mesh is None or not objs:
            continue
        match = _match([_mesh_centre(mesh)], [_mesh_centre(true_mesh(rec.root, o, frame)) for o in objs])
        if 0 in match:
            out[a.object_id] = objs[match[0]]["name"]
    return out


def _load_mesh(path: Path):
    import trimesh

    if not path.is_file():
        return None
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as e:  # trimesh raises many types for broken files
        raise RecordError(f"{path}: cannot load mesh ({e})") from None
    return mesh if len(mesh.faces) else None


def verify(session: Path, out: Path | None, progress: Callable[[str], None] = lambda m: None, *,
           video: Path | None = None, viewer=None, tolerance_m: float = VERIFY_TOLERANCE_M) -> dict:
    """Rebuild the world, execute every recorded attempt and compare final poses (module notes).

    Parameters
    ----------
    session : the record's folder (read only)
    out : folder for ``verify.json`` (None: nothing written)
    video : optional .mp4 / .gif rendered during the re-execution; ``viewer`` its ViewerConfig
    tolerance_m : a placed object further than this from its recorded final position fails

    Returns
    -------
    dict: ``objects`` (per true object: position_error_m, rotation_error_deg, placed, in_bin
    recorded / replayed, attempted_by, ok), ``attempts`` (step comparisons), ``max_placed_error_m``,
    ``passed``, ``n_placed``, ``seconds``, ``sim_seconds``.
    """
    t0 = time.perf_counter()
    rec = open_record(session)
    _check_outputs(rec.root, out, video)
    progress(f"replaying {len(rec.attempts)} attempts of {rec.root} with {len(rec.truth['objects'])} objects")
    per_attempt = bool(rec.attempts) and all((rec.root / "objects" / a.object_id / WORLD_STATE).is_file()
                                             for a in rec.attempts)
    # with each attempt's saved state: a fresh world per attempt holding the objects on the table
    # then (a restore into a world with another contact history would not replay exactly);
    # without: one world from the recorded poses, every attempt in it
    groups = [[a] for a in rec.attempts] if per_attempt else [list(rec.attempts)]
    frames = [start_frame(rec, g[0]) for g in groups] if per_attempt else ["000"]
    initial_state = "attempts" if per_attempt else None
    writer = camera = every = None
    n_frames = 0
    if video is not None:
        from app.video import StepRecorder, ViewerCamera, ViewerConfig, frame_interval, open_video

        viewer = viewer or ViewerConfig()
        writer = open_video(video, viewer.fps, (viewer.width, viewer.height))
        camera, every = ViewerCamera(viewer), frame_interval(viewer, rec.config.world.time_step)
    attempts, final = [], {}
    try:
        for group, frame in zip(groups, frames):
            if per_attempt:
                world, how = attempt_world(rec, group[0]), "attempts"
            else:
                world, how = rebuild_world(rec, frame)
            if initial_state is None:
                initial_state = how
                if how == "poses":
                    progress(f"no {WORLD_STATE} in the record: objects start at rest at their recorded poses "
                             "(not exact)")
            try:
                if writer is not None:
                    recorder = StepRecorder(world, camera, writer, every)
                    with recorder:
                        attempts += execute_attempts(rec, world, progress, group, restore=not per_attempt)
                    n_frames += recorder.n_frames
                else:
                    attempts += execute_attempts(rec, world, progress, group, restore=not per_attempt)
                final.update({name: world.object_pose(name) for name in world.objects})
                scene = world.scene
            finally:
                world.close()
    finally:
        if writer is not None:
            writer.close()
    if writer is not None:
        progress(f"video: {n_frames} frames -> {video}")
    sim_s = sum(r["duration_s"] for a in attempts for r in a["steps"])
    by_truth: dict[str, list[str]] = {}
    for oid, name in attempted_truth(rec).items():
        by_truth.setdefault(name, []).append(oid)
    outcomes = {a.object_id: a.outcome or {} for a in rec.attempts}
    rows = []
    for o in rec.truth["objects"]:
        # an object placed after the last attempt was never touched: it lies where it was put
        T_rec = dict_to_matrix(o["poses"]["final"])
        T_rep = final.get(o["name"], T_rec)
        oids = by_truth.get(o["name"], [])
        placed_flag = any(bool(outcomes[k].get("placed")) for k in oids)
        c_rec = true_mesh(rec.root, o, "final").centroid
        c_rep = (T_rep @ np.linalg.inv(T_rec) @ np.r_[c_rec, 1.0])[:3]
        in_bin_rec, in_bin_rep = scene.inside_bin(c_rec), scene.inside_bin(c_rep)
        placed = placed_flag or in_bin_rec
        err = float(np.linalg.norm(T_rep[:3, 3] - T_rec[:3, 3]))
        rows.append({"name": o["name"], "attempted_by": oids, "placed": placed, "outcome_placed": placed_flag,
                     "in_bin_recorded": in_bin_rec, "in_bin_replayed": in_bin_rep,
                     "position_error_m": err, "rotation_error_deg": _rotation_deg(T_rec, T_rep),
                     "ok": (err <= tolerance_m) if placed else None,
                     "final_recorded": o["poses"]["final"],
                     "final_replayed": {"position": T_rep[:3, 3].tolist(),
                                        "orientation_xyzw": Rotation.from_matrix(T_rep[:3, :3]).as_quat().tolist()}})
    placed_err = [r["position_error_m"] for r in rows if r["placed"]]
    at_attempt = [a["target_error_m"] for a in attempts if a["placed"] and a["target_error_m"] is not None]
    result = {"session": str(rec.root), "initial_state": initial_state, "tolerance_m": tolerance_m,
              "objects": rows, "attempts": attempts,
              "n_attempts": len(attempts), "n_placed": len(placed_err),
              "max_placed_error_m": max(placed_err) if placed_err else None,
              "max_error_m": max((r["position_error_m"] for r in rows), default=None),
              "max_placed_error_at_attempt_m": max(at_attempt) if at_attempt else None,
              "placed_within_tolerance_at_attempt": sum(e <= tolerance_m for e in at_attempt),
              "passed": all(r["ok"] for r in rows if r["placed"]),
              "video": None if video is None else {"path": str(video), "frames": n_frames},
              "sim_seconds": sim_s, "seconds": time.perf_counter() - t0}
    if out is not None:
        Path(out).mkdir(parents=True, exist_ok=True)
        write_json_atomic(Path(out) / "verify.json", result)
    return result


def format_verify(result: dict) -> str:
    lines = [f"{'object':24s}{'attempt':>10s}{'placed':>8s}{'bin rec/rep':>13s}{'pos err mm':>12s}"
             f"{'rot err deg':>13s}  verdict"]
    for r in result["objects"]:
        verdict = "-" if r["ok"] is None else ("ok" if r["ok"] else f"FAIL > {1000 * result['tolerance_m']:.0f} mm")
        lines.append(f"{r['name']:24s}{(','.join(r['attempted_by']) or '-'):>10s}{('yes' if r['placed'] else 'no'):>8s}"
                     f"{('in' if r['in_bin_recorded'] else 'out') + '/' + ('in' if r['in_bin_replayed'] else 'out'):>13s}"
                     f"{1000 * r['position_error_m']:12.3f}{r['rotation_error_deg']:13.3f}  {verdict}")
    dis = sum(a["steps_disagreeing"] for a in result["attempts"])
    worst = result["max_placed_error_m"]
    start = {"state": f"the run's physics state ({WORLD_STATE})",
             "attempts": f"each attempt's own physics state (objects/<id>/{WORLD_STATE})",
             "poses": f"recorded poses at rest (no {WORLD_STATE} in the record: not exact)"}[result["initial_state"]]
    lines.append(f"started from {start}")
    placed = [a for a in result["attempts"] if a["placed"] and a.get("target_error_m") is not None]
    if placed:
        lines.append("each placed object at the end of its own attempt (frame after it): " + ", ".join(
            f"{a['target']} {1000 * a['target_error_m']:.1f} mm" for a in placed)
            + f" — {result['placed_within_tolerance_at_attempt']} of {len(placed)} within "
              f"{1000 * result['tolerance_m']:.0f} mm")
    lines.append(f"{result['n_attempts']} attempts, {dis} steps whose outcome differs from the record; "
                 f"{result['n_placed']} placed, worst {('%.3f mm' % (1000 * worst)) if worst is not None else '-'}: "
                 f"{'PASSED' if result['passed'] else 'FAILED'}")
    return "\n".join(lines)


# --------------------------------------------------------------------------- re-perception
def _match(centroids: list[np.ndarray], truth_centroids: list[np.ndarray]) -> dict[int, int]:
    """Greedy one-to-one matching by centroid distance (<= MATCH_DISTANCE_M): perceived -> truth index."""
    pairs = sorted((float(np.linalg.norm(c - t)), i, j) for i, c in enumerate(centroids)
                   for j, t in enumerate(truth_centroids))
    used_i, used_j, out = set(), set(), {}
    for d, i, j in pairs:
        if d <= MATCH_DISTANCE_M and i not in used_i and j not in used_j:
            out[i] = j
            used_i.add(i)
            used_j.add(j)
    return out


def _mesh_centre(mesh) -> np.ndarray:
    """Centre of a mesh's bounds; infinitely far for a missing mesh (it matches nothing)."""
    return np.full(3, np.inf) if mesh is None else np.asarray(mesh.bounds.mean(axis=0))


def _figures(mesh, true) -> dict:
    from perception.metrics import surface_metrics

    if mesh is None:
        return {"chamfer_mm": None, "f_2cm": 0.0, "f_5mm": 0.0}
    m = surface_metrics(mesh, true)
    return {k: m[k] for k in ("chamfer_mm", "f_2cm", "f_5mm")}


def _backends(config) -> dict:
    return {s: getattr(config, s).backend for s in ("segmentation", "depth", "generation", "registration")}


def rerun_perception(session: Path, overrides: list[str], out: Path | None,
                     progress: Callable[[str], None] = lambda m: None, *, prompt: str | None = None) -> dict:
    """Perceive every recorded frame that has perceived objects again with the record's config plus
    ``overrides``; per true object, Chamfer / F@2cm / F@5mm (as ``bench perception``) and per-stage
    times of the recorded and the new result. Writes ``OUT/rerun_perception.json``."""
    from app.beside_bin import object_bounds, perceive_beside_bin
    from app.perceive import STAGES, PerceptionResult, perceive
    from perception.frame import Frame
    from robot.scene import build_static_scene

    t0 = time.perf_counter()
    rec = open_record(session)
    _check_outputs(rec.root, out, None)
    new_config = record_config(rec.reader.meta, rec.root / "session.json", overrides)
    if new_config.segmentation.backend == "oracle":
        raise ReplayError("--set segmentation.backend=oracle needs the simulator's segmentation buffer, "
                          "which a record does not hold")
    if prompt is None:
        prompt = next((e["prompt"] for e in rec.reader.events() if isinstance(e.get("prompt"), str)), "")
    seed = int(rec.reader.meta.get("seed") or 0)
    by_frame: dict[str, list[str]] = {}
    for oid in rec.reader.object_ids():
        p = rec.reader.object_json(oid, "perception.json")
        if p is not None:
            by_frame.setdefault(str(p.get("frame", "000")), []).append(oid)
    rows = []
    perceived_bounds: dict[str, list] = {}  # frame id -> bounds of what was perceived again in it
    scene = build_static_scene(new_config.world)  # where the bin is, for frames of the camera over it
    for fid in sorted(by_frame):
        f = rec.reader.frame(fid)
        objs = [o for o in rec.truth["objects"] if fid in o["poses"]]
        if not objs:
            raise RecordError(f"{rec.root / 'truth.json'}: no object has a pose for frame {fid!r}")
        trues = [true_mesh(rec.root, o, fid) for o in objs]
        tc = [m.bounds.mean(axis=0) for m in trues]
        recorded = []
        for oid in by_frame[fid]:
            p = rec.reader.object_json(oid, "perception.json")
            recorded.append((oid, p, _load_mesh(rec.root / "objects" / oid / "mesh_world.obj")))
        frame = Frame(f["rgb"], f["depth"], f["K"], f["T_world_camera"], frame_id=fid)
        seeds = [p.get("seed") for _, p, _ in recorded if isinstance(p.get("seed"), int)]
        t = time.perf_counter()
        if f["camera"] == "bin":  # the runner perceived only the table beside the bin in it
            result, _ = perceive_beside_bin(frame, new_config, scene, prompt=prompt, seed=seeds[0] if seeds else seed,
                                            avoid=perceived_bounds.get(main_frame_id(fid), []))
            result = result or PerceptionResult([], "beside the bin: nothing stands there", 0.0)
        else:
            result = perceive(frame, new_config, prompt, seed=seeds[0] if seeds else seed)
        perceived_bounds[fid] = [b for b in map(object_bounds, result.objects) if b is not None]
        wall_ms = 1000 * (time.perf_counter() - t)
        new = [(k, p, p.registered.mesh if p.registered is not None else None) for k, p in enumerate(result.objects)]
        m_rec = _match([_mesh_centre(m) for _, _, m in recorded], tc)
        m_new = _match([_mesh_centre(m) for _, _, m in new], tc)
        inv_rec = {j: i for i, j in m_rec.items()}
        inv_new = {j: i for i, j in m_new.items()}
        for j, o in enumerate(objs):
            row = {"frame": fid, "object": o["name"]}
            if j in inv_rec:
                oid, p, mesh = recorded[inv_rec[j]]
                row["recorded"] = {"object_id": oid, "ok": p.get("ok"), "timings_ms": p.get("timings_ms", {}),
                                   **_figures(mesh, trues[j])}
            else:
                row["recorded"] = {"object_id": None, "ok": False, "timings_ms": {}, **_figures(None, None)}
            if j in inv_new:
                k, p, mesh = new[inv_new[j]]
                row["rerun"] = {"index": k, "ok": p.ok, "reason": p.reason, "timings_ms": p.timings_ms,
                                **_figures(mesh, trues[j])}
            else:
                row["rerun"] = {"index": None, "ok": False, "reason": "not detected", "timings_ms": {},
                                **_figures(None, None)}
            rows.append(row)
        progress(f"frame {fid}: {len(recorded)} recorded objects, {len(new)} perceived again in {wall_ms:.0f} ms")

    def side(key: str) -> dict:
        s = {}
        for metric in ("chamfer_mm", "f_2cm", "f_5mm"):
            v = [r[key][metric] for r in rows if r[key][metric] is not None]
            s[metric] = float(np.mean(v)) if v else None
        for stage in (*STAGES, "total"):
            v = [r[key]["timings_ms"][stage] for r in rows if stage in r[key]["timings_ms"]]
            s[f"{stage}_ms"] = float(np.mean(v)) if v else None
        s["detected"] = sum(1 for r in rows if r[key].get("object_id", r[key].get("index")) is not None)
        return s

    result = {"session": str(rec.root), "overrides": list(overrides), "prompt": prompt,
              "backends": {"recorded": _backends(rec.config), "rerun": _backends(new_config)},
              "objects": rows, "mean": {"recorded": side("recorded"), "rerun": side("rerun")},
              "n": len(rows), "seconds": time.perf_counter() - t0}
    if out is not None:
        Path(out).mkdir(parents=True, exist_ok=True)
        write_json_atomic(Path(out) / "rerun_perception.json", result)
    return result


def _cell(v, fmt: str) -> str:
    return "—" if v is None else format(v, fmt)


def format_perception(result: dict) -> str:
    from app.perceive import STAGES

    b = result["backends"]
    desc = {k: ", ".join(f"{s}={v}" for s, v in b[k].items()) for k in b}
    lines = [f"recorded: {desc['recorded']}", f"rerun:    {desc['rerun']}",
             f"{'frame':6s}{'object':22s}{'Chamfer mm':>22s}{'F@2cm %':>18s}{'F@5mm %':>18s}{'total ms':>18s}",
             f"{'':28s}{'recorded / rerun':>22s}"]
    rows = [(r["frame"], r["object"], r["recorded"], r["rerun"]) for r in result["objects"]]
    rows.append(("", "MEAN", {**result["mean"]["recorded"], "timings_ms": {"total": result["mean"]["recorded"]["total_ms"]}},
                 {**result["mean"]["rerun"], "timings_ms": {"total": result["mean"]["rerun"]["total_ms"]}}))
    for fid, name, a, c in rows:
        cells = [f"{_cell(a['chamfer_mm'], '.1f')} / {_cell(c['chamfer_mm'], '.1f')}",
                 f"{_cell(a['f_2cm'], '.1f')} / {_cell(c['f_2cm'], '.1f')}",
                 f"{_cell(a['f_5mm'], '.1f')} / {_cell(c['f_5mm'], '.1f')}",
                 f"{_cell(a['timings_ms'].get('total'), '.0f')} / {_cell(c['timings_ms'].get('total'), '.0f')}"]
        lines.append(f"{fid:6s}{name:22s}{cells[0]:>22s}{cells[1]:>18s}{cells[2]:>18s}{cells[3]:>18s}")
    lines.append("per-stage mean ms (recorded / rerun): " + ", ".join(
        f"{s} {_cell(result['mean']['recorded'][f'{s}_ms'], '.0f')} / {_cell(result['mean']['rerun'][f'{s}_ms'], '.0f')}"
        for s in STAGES))
    return "\n".join(lines)


# --------------------------------------------------------------------------- command line
def _inside(path: Path, root: Path) -> bool:
    p, r = Path(path).resolve(), Path(root).resolve()
    return p == r or r in p.parents


def _check_outputs(root: Path, out: Path | None, *files: Path | None) -> None:
    """Refuse any output inside the session (replay never writes into the record it reads)."""
    if out is not None:
        if _inside(out, root):
            raise ReplayError(f"--out {out}: inside the session {root}; replay never writes into the record it reads")
        if (Path(out) / "session.json").exists():
            raise ReplayError(f"--out {out}: holds a session record; choose another folder")
    for f in files:
        if f is not None and _inside(f, root):
            raise ReplayError(f"{f}: inside the session {root}; replay never writes into the record it reads")


def _triple(text: str):
    try:
        v = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected x,y,z in metres") from None
    if len(v) != 3:
        raise argparse.ArgumentTypeError(f"{text!r}: expected three numbers x,y,z")
    return v


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``twinpick replay`` to the CLI's subparsers."""
    p = subparsers.add_parser(
        "replay", help="verify, re-perceive, render or export a session record",
        description="Replay a twinpick-session/1 record without writing into it. --verify rebuilds the world "
                    "and re-executes the recorded trajectories, comparing final poses (OUT/verify.json); "
                    "--rerun-perception perceives the recorded frames again with --set overrides "
                    "(OUT/rerun_perception.json); --video renders the re-execution to MP4 or GIF; --rerun "
                    "exports frames, masks, meshes, grasps and trajectories to a Rerun .rrd file. "
                    "Without any of them, a summary of the record is printed.")
    p.add_argument("session", type=Path, metavar="SESSION", help="the session folder")
    p.add_argument("--verify", action="store_true", help="re-execute and compare each object's final pose")
    p.add_argument("--video", type=Path, metavar="FILE", help="render the re-execution to FILE (.mp4 or .gif)")
    p.add_argument("--rerun-perception", action="store_true",
                   help="perceive the recorded frames again with the record's config and --set overrides")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="with --rerun-perception: override a setting, e.g. --set generation.backend=hull")
    p.add_argument("--rerun", type=Path, metavar="FILE.rrd", help="export to a Rerun recording (needs twinpick[rerun])")
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="output folder (default: <session.out_root>/<session name>-replay-<timestamp>)")
    from app.video import ViewerConfig
    d = ViewerConfig()
    p.add_argument("--view-eye", type=_triple, default=d.eye, metavar="X,Y,Z", help=f"video camera position (default {d.eye})")
    p.add_argument("--view-target", type=_triple, default=d.target, metavar="X,Y,Z",
                   help=f"point the video camera looks at (default {d.target})")
    p.add_argument("--view-size", type=int, nargs=2, default=(d.width, d.height), metavar=("W", "H"),
                   help=f"video size in px (default {d.width} {d.height})")
    p.add_argument("--fps", type=float, default=d.fps, help=f"video frames per simulated second (default {d.fps:g})")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=_cmd)
    return p


def _cmd(args) -> int:
    from app.cli import Progress
    return main(args, Progress(args.quiet))


def summary(session: Path) -> str:
    rec = open_record(session)
    m = rec.reader.meta
    lines = [f"{rec.root}: {m.get('format')}, {m.get('status')}, seed {m.get('seed')}, robot {rec.config.robot.name}",
             f"frames {rec.reader.frame_ids()}, {len(rec.truth['objects'])} true objects, "
             f"{len(rec.reader.object_ids())} perceived, {len(rec.attempts)} attempts"]
    for a in rec.attempts:
        o = a.outcome or {}
        lines.append(f"  {a.sequence}: {a.object_id} {len(a.steps)} steps, picked {o.get('picked')}, "
                     f"placed {o.get('placed')} {o.get('reason') or ''}".rstrip())
    return "\n".join(lines)


def main(args, progress: Callable[[str], None]) -> int:
    """Run ``twinpick replay`` from parsed arguments; errors are raised (RecordError, ConfigError)
    for the CLI to print with exit status 2. Returns 0, or 1 when --verify finds a placed object
    off its recorded final pose."""
    from app.video import VideoError, ViewerConfig

    session = Path(args.session)
    if args.set and not args.rerun_perception:
        raise ReplayError("--set applies to --rerun-perception only (replay uses the record's config)")
    if not (args.verify or args.video or args.rerun_perception or args.rerun):
        print(summary(session))
        return 0
    reader = SessionReader(session)  # checks the folder and format before anything is written
    out = args.out
    if out is None and (args.verify or args.rerun_perception):
        root = record_config(reader.meta, reader.root / "session.json").session.out_root
        out = Path(root) / f"{reader.root.resolve().name}-replay-{datetime.now().strftime('%Y%m%d-%H%M%S')}"
    _check_outputs(reader.root, out, args.video, args.rerun)
    status = 0
    try:
        viewer = ViewerConfig(width=args.view_size[0], height=args.view_size[1], eye=tuple(args.view_eye),
                              target=tuple(args.view_target), fps=args.fps)
        if args.video is not None:
            Path(args.video).parent.mkdir(parents=True, exist_ok=True)
        if args.verify or args.video:
            res = verify(session, out if args.verify else None, progress, video=args.video, viewer=viewer)
            if args.verify:
                print(format_verify(res))
                print(f"\nwritten {Path(out) / 'verify.json'}")
                status = 0 if res["passed"] else 1
            if args.video:
                print(f"written {args.video} ({res['video']['frames']} frames)")
        if args.rerun_perception:
            res = rerun_perception(session, args.set, out, progress)
            print(format_perception(res))
            print(f"\nwritten {Path(out) / 'rerun_perception.json'}")
        if args.rerun:
            from app.rerun_export import ExportError, export

            Path(args.rerun).parent.mkdir(parents=True, exist_ok=True)
            try:
                info = export(open_record(session), args.rerun, progress)
            except ExportError as e:
                raise ReplayError(str(e)) from None
            print(f"written {args.rerun} ({info['entities']} entities)")
    except VideoError as e:
        raise ReplayError(str(e)) from None
    return status
