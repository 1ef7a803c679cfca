"""``twinpick sandbox``: one object in the twin, its grasps sampled, validated, ranked and drawn.

The object comes from one of three places, and becomes a twin body (:func:`robot.bodies.make_body`
into ``OUT/body/``) at its world pose:

- ``object_dir`` (``--object DIR``): the true visual mesh of ``DIR/model.urdf``
  (:meth:`robot.objects.ObjectModel.true_mesh`), upright (its URDF frame's z up) at a random,
  seeded yaw and position in the workspace, resting on the table;
- ``mesh`` (``--mesh FILE``): any mesh trimesh reads (metres), upright as stored, placed the same
  way;
- ``session`` + ``object_id`` (``--session S --object-id K``): ``objects/<K>/mesh_world.obj`` of a
  session record, as registered (world frame, not moved).

Then the grasps are sampled on that mesh (the sampler of ``config.grasping``, with the gripper's
dimensions measured from the URDF, :meth:`grasping.gripper.GripperModel.params`) and validated in
the twin (:mod:`grasping.validation`); where none is valid and some were refused only by the
body's convex parts, not by its mesh, the body is decomposed again finer
(:meth:`robot.twin.Twin.decompose_finer`) and the same candidates validated again. Outputs, in ``out``:

- ``grasps.json``: ``{"grasps": [{"pose", "width", "score", "valid", "checks": {"collision",
  "reachable", "physics"}, "reason"}], "seconds"}``, every candidate, ranked (valid ones first,
  each group by score); ``seconds`` is the wall time of sampling plus validation;
- ``grasps.png``: the twin rendered by a virtual camera looking at the object from the configured
  camera's side, with the best valid grasps drawn as gripper outlines (green, numbered by rank)
  and the best-scoring rejected ones (red, thin).

Config sections read: ``config.grasping`` (sampler name, its config and ``validation``:
:class:`~grasping.validation.ValidationConfig`), ``config.bodies`` (:class:`~robot.bodies.BodyConfig`),
``config.sandbox`` (:class:`SandboxConfig`).
"""
from __future__ import annotations

import os
import re
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from app.record import RecordError, SessionReader, write_json_atomic
from grasping.gripper import GripperModel
from perception.params import spec as _spec
from grasping.samplers import SAMPLER_CONFIGS, SAMPLERS
from grasping.validation import GraspResult, GraspValidator, ValidationConfig
from perception.frame import project
from perception.transforms import invert, look_at, transform_points
from robot.bodies import BodyConfig, make_body
from robot.camera import Camera
from robot.execution import ExecutionConfig
from robot.objects import ObjectModel, ObjectSetError
from robot.twin import Twin

__all__ = ["SandboxConfig", "SandboxError", "run_sandbox", "format_table", "resting_pose", "draw_grasps",
           "sampler_of", "validation_config", "body_config", "execution_config"]

_GREEN = (60, 200, 60)  # BGR
_RED = (60, 60, 230)
_NAME = re.compile(r"[^A-Za-z0-9_.-]+")
_OUTLINE_PIECES = 12  # pieces per outline segment, each drawn faded where the scene hides it
_OCCLUSION_TOL = 0.004  # m
_OBJECT_SIZE = (0.005, 1.5)  # m, the largest extent a mesh given to the sandbox may have


class SandboxError(ValueError):
    """Bad sandbox input (a missing file, an unknown object id); the message names it."""


@dataclass(frozen=True)
class SandboxConfig:
    """The sandbox's picture."""

    image_width: int = field(default=800, metadata=_spec("px", 64, 4096, "grasps.png width"))
    image_height: int = field(default=600, metadata=_spec("px", 64, 4096, "grasps.png height"))
    fov_deg: float = field(default=40.0, metadata=_spec("deg", 5.0, 120.0, "vertical field of view of the virtual camera"))
    view_margin: float = field(default=0.01, metadata=_spec("m", 0.0, 1.0, "space kept around the bounding sphere of the object and the drawn grasps"))
    draw_valid: int = field(default=5, metadata=_spec("", 0, 64, "best valid grasps drawn (green, numbered)"))
    draw_invalid: int = field(default=4, metadata=_spec("", 0, 64, "best-scoring rejected grasps (a check failed) drawn (red, thin)"))


# --------------------------------------------------------------------------- config sections
def validation_config(config) -> ValidationConfig:
    return config.grasping.validation


def body_config(config) -> BodyConfig:
    return config.bodies


def execution_config(config) -> ExecutionConfig:
    """``config.execution`` when the config has that section, else :class:`ExecutionConfig`'s defaults."""
    return getattr(config, "execution", None) or ExecutionConfig()


def sampler_of(config) -> tuple[str, Callable, object]:
    """(name, sampler function, its config) of ``config.grasping``."""
    name = config.grasping.sampler
    return name, SAMPLERS[name], getattr(config.grasping, name)


# --------------------------------------------------------------------------- inputs
def resting_pose(mesh: trimesh.Trimesh, rng: np.random.Generator, world_config, table_height: float,
                 clearance: float = 0.0) -> np.ndarray:
    """(4, 4) pose putting ``mesh`` (its own frame) upright at a uniform random yaw, its bounding
    box centred at a uniform random point of the workspace, its lowest point ``clearance`` (m)
    above the table top."""
    R = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi)).as_matrix()
    v = np.asarray(mesh.vertices) @ R.T
    centre = (v[:, :2].min(0) + v[:, :2].max(0)) / 2
    xy = np.array([rng.uniform(*world_config.workspace_x), rng.uniform(*world_config.workspace_y)])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = [*(xy - centre), table_height + clearance - v[:, 2].min()]
    return T


def _load_mesh(path: Path, what: str) -> trimesh.Trimesh:
    path = Path(path)
    if not path.is_file():
        raise SandboxError(f"{what} {path}: no such file")
    try:
        mesh = trimesh.load(str(path), force="mesh")
    except Exception as e:  # trimesh raises many types for unreadable files
        raise SandboxError(f"{what} {path}: cannot read it as a mesh ({e})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise SandboxError(f"{what} {path}: no triangles in the file")
    size = float(np.max(mesh.extents))
    if not _OBJECT_SIZE[0] <= size <= _OBJECT_SIZE[1]:
        raise SandboxError(f"{what} {path}: {size:.4g} units across; expected an object of "
                           f"{_OBJECT_SIZE[0]}-{_OBJECT_SIZE[1]} m (is it in metres?)")
    return mesh


def _resolve_object(config, rng, table_height: float, object_dir, mesh, session, object_id):
    """(name, world-frame mesh, source description)."""
    given = [x is not None for x in (object_dir, mesh, session)]
    if sum(given) != 1:
        raise SandboxError("sandbox: give exactly one of --object DIR, --mesh FILE or --session S --object-id K")
    if (session is None) != (object_id is None):
        raise SandboxError("sandbox: --session and --object-id go together")
    if object_dir is not None:
        folder = Path(object_dir)
        urdf = folder / "model.urdf"
        if not urdf.is_file():
            raise ObjectSetError(f"--object {folder}: no model.urdf in it")
        model = ObjectModel(folder.resolve().name, urdf.resolve())
        local = model.true_mesh()
        world_mesh = local.copy().apply_transform(resting_pose(local, rng, config.world, table_height))
        return model.name, world_mesh, {"object_dir": str(folder)}
    if mesh is not None:
        local = _load_mesh(mesh, "--mesh")
        world_mesh = local.copy().apply_transform(resting_pose(local, rng, config.world, table_height))
        return Path(mesh).stem, world_mesh, {"mesh": str(mesh)}
    reader = SessionReader(Path(session))
    ids = reader.object_ids()
    if object_id not in ids:
        raise SandboxError(f"--session {session}: no object {object_id!r} (it has {ids})")
    path = Path(session) / "objects" / object_id / "mesh_world.obj"
    if not path.is_file():
        raise SandboxError(f"--session {session} --object-id {object_id}: {path} is missing "
                           "(the object was not registered)")
    return object_id, _load_mesh(path, "session mesh"), {"session": str(session), "object_id": object_id}


# --------------------------------------------------------------------------- the command
def run_sandbox(config, *, object_dir: Path | None = None, mesh: Path | None = None, session: Path | None = None,
                object_id: str | None = None, candidates: int = 64, seed: int = 0, out: Path,
                progress: Callable[[str], None] = lambda msg: None) -> dict:
    """Put one object into the twin, sample ``candidates`` grasps, validate them, write
    ``out/grasps.json`` and ``out/grasps.png`` (see the module notes).

    Returns
    -------
    dict : {"object", "source", "n_candidates", "n_valid", "grasps" (ranked records, as in
    grasps.json), "seconds", "timings_ms", "body", "gripper", "json", "png"}

    Raises
    ------
    SandboxError (or ObjectSetError / RecordError) naming the bad input.
    """
    if not (isinstance(candidates, int) and candidates >= 1):
        raise SandboxError(f"--candidates {candidates!r}: expected a positive integer")
    out = Path(out)
    rng = np.random.default_rng(seed)
    t_start = time.perf_counter()
    name, world_mesh, source = _resolve_object(config, rng, config.world.table_height, object_dir, mesh,
                                               session, object_id)
    name = _NAME.sub("_", name) or "object"
    with Twin(config) as twin:
        out.mkdir(parents=True, exist_ok=True)
        progress(f"{name}: {len(world_mesh.faces)} faces, extents {np.round(world_mesh.extents, 3).tolist()} m")
        t = time.perf_counter()
        body = make_body(world_mesh, out / "body", name, body_config(config))
        twin.add_body(name, body)
        t_body = time.perf_counter() - t
        progress(f"twin body: {body.n_convex} convex parts ({body.decomposition}), {body.mass:.3f} kg, {t_body:.2f} s")

        gripper = GripperModel.for_robot(twin.arm.spec.name)
        vcfg = validation_config(config)
        t = time.perf_counter()
        validator = GraspValidator(twin.arm.spec, twin.arm.T_world_base, vcfg, gripper, execution_config(config))
        t_setup = time.perf_counter() - t
        sampler_name, sampler, scfg = sampler_of(config)
        t = time.perf_counter()
        grasps = sampler(world_mesh, scfg, gripper.params(), rng=rng, table_height=twin.scene.table_height,
                         n=candidates)
        t_sample = time.perf_counter() - t
        progress(f"{len(grasps)} {sampler_name} candidates in {t_sample * 1000:.0f} ms")
        results = validator.validate(grasps, twin, name, physics=True, progress=None)
        seconds = t_sample + results.seconds
        hidden = [] if results.valid else validator.hidden_by_decomposition(results, world_mesh, name)
        coarse = body
        if hidden and (finer := twin.decompose_finer(name, world_mesh, out / "body", body_config(config))):
            body = finer
            progress(f"{len(hidden)} grasps met only the body's {coarse.n_convex} convex parts, not its mesh: "
                     f"decomposed again into {body.n_convex} parts ({body.timings_ms.get('decompose', 0):.0f} ms)")
            results = validator.validate(grasps, twin, name, physics=True, progress=None)
            seconds += results.seconds
        ranked = rank(results)
        progress(f"validated in {results.seconds:.2f} s ({results.physics_trials} physics trials): "
                 f"{len(results.valid)} of {len(results)} valid")
        records = [r.record() for r in ranked]
        json_path = out / "grasps.json"
        write_json_atomic(json_path, {"grasps": records, "seconds": seconds})
        png_path = out / "grasps.png"
        image = draw_grasps(twin, name, ranked, gripper, config.sandbox,
                            config.camera)
        _write_png(png_path, image)
    progress(f"wrote {json_path} and {png_path} ({time.perf_counter() - t_start:.1f} s in all)")
    return {"object": name, "source": source, "sampler": sampler_name, "n_candidates": len(records),
            "n_valid": sum(r["valid"] for r in records), "grasps": records, "seconds": seconds,
            "timings_ms": {"body": t_body * 1000, "validator_setup": t_setup * 1000, "sampling": t_sample * 1000,
                           **{f"validation_{k}": v for k, v in results.timings_ms.items()},
                           "validation": results.seconds * 1000},
            "physics_trials": results.physics_trials, "body": body.to_dict(out), "gripper": gripper.summary(),
            "json": str(json_path), "png": str(png_path)}


def rank(results: list[GraspResult]) -> list[GraspResult]:
    """Valid results first, each group by score (best first; stable for equal scores)."""
    return sorted(results, key=lambda r: (not r.valid, -r.grasp.score))


def format_table(result: dict, rows: int = 15) -> str:
    """The ranked table of a :func:`run_sandbox` result (the first ``rows`` candidates)."""
    g = result["grasps"]
    mark = {True: "yes", False: "no", None: "-"}
    lines = [f"{result['object']}: {result['n_valid']} of {result['n_candidates']} candidates valid "
             f"({result['sampler']}, {result['seconds']:.2f} s to sample and validate, "
             f"{result['physics_trials']} physics trials)",
             f"{'rank':>4}  {'score':>6}  {'width mm':>8}  {'collision':>9}  {'reachable':>9}  {'physics':>7}  "
             f"{'valid':>5}  reason"]
    for i, r in enumerate(g[:rows], start=1):
        c = r["checks"]
        lines.append(f"{i:>4}  {r['score']:6.3f}  {r['width'] * 1000:8.1f}  {mark[c['collision']]:>9}  "
                     f"{mark[c['reachable']]:>9}  {mark[c['physics']]:>7}  {mark[r['valid']]:>5}  {r['reason']}")
    if len(g) > rows:
        lines.append(f"... {len(g) - rows} more in {result['json']}")
    return "\n".join(lines)


# --------------------------------------------------------------------------- the picture
def _view_camera(points: np.ndarray, cfg: SandboxConfig, camera_config) -> Camera:
    """A camera looking from the configured camera's side at the bounding sphere of ``points``
    (N, 3) world, m, which fills the view."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre = (lo + hi) / 2
    radius = float(np.linalg.norm(hi - lo)) / 2 + cfg.view_margin
    eye0, target0 = np.asarray(camera_config.eye, float), np.asarray(camera_config.target, float)
    direction = (eye0 - target0) / np.linalg.norm(eye0 - target0)
    f = cfg.image_height / 2 / np.tan(np.radians(cfg.fov_deg) / 2)
    half_fov = np.arctan(min(cfg.image_width, cfg.image_height) / 2 / f)
    distance = radius / np.sin(half_fov)
    cam_cfg = replace(camera_config, width=cfg.image_width, height=cfg.image_height, fx=f, fy=f,
                      cx=cfg.image_width / 2, cy=cfg.image_height / 2, near=0.02, far=max(3.0, 4 * distance))
    return Camera(cam_cfg, look_at(centre + distance * direction, centre, camera_config.up))


def gripper_outline(gripper: GripperModel, width: float) -> list[np.ndarray]:
    """Polylines (each (k, 3), TCP frame, m) of a gripper at opening ``width``: the two fingers
    (fingertip to palm), the palm bar and a stem back along the approach."""
    y = width / 2 + 0.004
    tip, palm = gripper.tip_z, gripper.palm_z
    return [np.array([[0, -y, tip], [0, -y, palm]]), np.array([[0, y, tip], [0, y, palm]]),
            np.array([[0, -y, palm], [0, y, palm]]), np.array([[0, 0, palm], [0, 0, palm - 0.05]])]


def draw_grasps(twin, name: str, ranked: list[GraspResult], gripper: GripperModel, cfg: SandboxConfig,
                camera_config) -> np.ndarray:
    """(H, W, 3) uint8 BGR picture: the twin around body ``name`` with the best valid grasps in
    green (numbered by rank) and the best-scoring rejected ones in red, and a legend."""
    valid = [r for r in ranked if r.valid][:cfg.draw_valid]
    rejected = [r for r in ranked if False in r.checks.values()]  # untried ones are not drawn as rejected
    invalid = sorted(rejected, key=lambda r: -r.grasp.score)[:cfg.draw_invalid]
    mesh = twin.collision_mesh(name).apply_transform(twin.body_pose(name))
    outline = [transform_points(r.grasp.T_world_tcp, line) for r in valid + invalid
               for line in gripper_outline(gripper, r.grasp.width)]
    camera = _view_camera(np.vstack([mesh.vertices, *outline]), cfg, camera_config)
    render = camera.render(twin.client)
    image = cv2.cvtColor(render.rgb, cv2.COLOR_RGB2BGR)
    T_camera_world = invert(camera.T_world_camera)
    H, W = render.depth.shape

    def pixels(points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """(k, 2) sub-pixel coordinates (4 fractional bits) and (k,) camera depths, or None."""
        pc = transform_points(T_camera_world, points_world)
        if np.any(pc[:, 2] <= camera.near):
            return None
        return np.round((project(pc, camera.K) - 0.5) * 16).astype(np.int32), pc[:, 2]

    def hidden(px: np.ndarray, z: np.ndarray) -> np.ndarray:
        """(k,) whether each point lies behind the rendered surface (the object, the table)."""
        u, v = px[:, 0] // 16, px[:, 1] // 16
        inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
        d = np.zeros(len(z))
        d[inside] = render.depth[v[inside], u[inside]]
        return inside & (d > 0) & (d < z - _OCCLUSION_TOL)

    def draw(r: GraspResult, colour, thickness: int, label: str | None) -> None:
        faded = tuple(int(0.45 * c + 0.55 * 128) for c in colour)
        for line in gripper_outline(gripper, r.grasp.width):
            s_ = np.linspace(0, 1, _OUTLINE_PIECES + 1)[:, None]
            pts = transform_points(r.grasp.T_world_tcp, line[0] + s_ * (line[-1] - line[0]))
            got = pixels(pts)
            if got is None:
                continue
            px, z = got
            mid = pixels((pts[1:] + pts[:-1]) / 2)
            behind = hidden(mid[0], mid[1]) if mid is not None else np.zeros(len(pts) - 1, bool)
            for k in range(len(pts) - 1):  # hidden pieces thinner and faded
                cv2.line(image, tuple(px[k]), tuple(px[k + 1]), faded if behind[k] else colour,
                         1 if behind[k] else thickness, cv2.LINE_AA, shift=4)
        if label:  # beside the +y finger's palm end: grasps at other yaws do not share it
            at = np.array([[0, r.grasp.width / 2 + 0.004, gripper.palm_z]])
            end = pixels(transform_points(r.grasp.T_world_tcp, at))
            if end is not None:
                u, v = (end[0][0] / 16).astype(int)
                cv2.putText(image, label, (int(u) + 3, int(v) - 3), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 3,
                            cv2.LINE_AA)
                cv2.putText(image, label, (int(u) + 3, int(v) - 3), cv2.FONT_HERSHEY_SIMPLEX, 0.55, colour, 1,
                            cv2.LINE_AA)

    for r in invalid:
        draw(r, _RED, 1, None)
    for i, r in reversed(list(enumerate(valid, start=1))):
        draw(r, _GREEN, 2, str(i))
    n_valid = sum(r.valid for r in ranked)
    legend = [(f"{name}: {n_valid} of {len(ranked)} grasps valid", (255, 255, 255)),
              (f"green: best {len(valid)} valid, by rank", _GREEN)]
    if invalid:
        legend.append((f"red: best-scoring rejected, e.g. {invalid[0].reason[:48]}", _RED))
    h = 22 * len(legend) + 10
    w = max(cv2.getTextSize(t, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)[0][0] for t, _ in legend) + 20
    overlay = image.copy()
    cv2.rectangle(overlay, (0, 0), (w, h), (30, 30, 30), -1)
    image = cv2.addWeighted(overlay, 0.65, image, 0.35, 0)
    for k, (text, colour) in enumerate(legend):
        cv2.putText(image, text, (10, 22 + 22 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)
    return image


def _write_png(path: Path, image: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise RecordError(f"{path}: PNG encoding failed")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(buf.tobytes())
    os.replace(tmp, path)
