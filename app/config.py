"""config.yaml -> typed, validated sections.

Every setting lives in ``config.yaml`` at the project root, commented with its unit. It is read
once, merged with ``--config FILE`` (a partial file of the same shape) and ``--set
section.key=value`` overrides, and validated into frozen dataclasses. Stages get their section,
never the file.

An unknown key, a wrong type or an out-of-range value raises one :class:`ConfigError` naming the
key path (``camera.noise.hole_rate``) and what was expected.

Each field declares its unit and bounds in ``metadata``::

    height: float = field(default=0.75, metadata=spec("m", lo=0.3, hi=1.5))
"""
from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Mapping

import yaml

from app.orchestrator import RunConfig
from app.sandbox import SandboxConfig
from grasping.samplers import AntipodalConfig, CentroidConfig
from grasping.validation import ValidationConfig
from perception.depth import DepthConfig
from perception.generation.completion import CompletionConfig
from perception.generation.hull import HullConfig
from perception.generation.hunyuan3d import Hunyuan3DConfig
from perception.params import spec
from perception.registration import FpfhRansacIcpConfig, IcpConfig
from perception.segmentation import SegmentationConfig
from robot.bodies import BodyConfig
from robot.collision import CollisionConfig
from robot.execution import ExecutionConfig

ROOT_CONFIG = Path(__file__).resolve().parent.parent / "config.yaml"


class ConfigError(ValueError):
    """A config file or override that does not fit the schema; the message names the key path."""


# --------------------------------------------------------------------------- sections
@dataclass(frozen=True)
class BinConfig:
    position: tuple[float, float] = field(default=(0.22, 0.42), metadata=spec("m", lo=-2, hi=2, doc="x, y of the bin's centre on the table"))
    yaw: float = field(default=0.0, metadata=spec("rad", lo=-3.1416, hi=3.1416))
    inner_extents: tuple[float, float, float] = field(default=(0.40, 0.28, 0.12), metadata=spec("m", lo=0.02, hi=1.0))
    wall_thickness: float = field(default=0.01, metadata=spec("m", lo=0.002, hi=0.05))


@dataclass(frozen=True)
class WorldConfig:
    table_height: float = field(default=0.75, metadata=spec("m", lo=0.2, hi=1.5))
    table_size: tuple[float, float] = field(default=(1.0, 1.3), metadata=spec("m", lo=0.3, hi=3.0))
    table_center: tuple[float, float] = field(default=(0.35, 0.0), metadata=spec("m", lo=-2, hi=2))
    workspace_x: tuple[float, float] = field(default=(0.28, 0.58), metadata=spec("m", lo=-2, hi=2, doc="x range objects are placed in"))
    workspace_y: tuple[float, float] = field(default=(-0.24, 0.18), metadata=spec("m", lo=-2, hi=2))
    bin: BinConfig = BinConfig()
    time_step: float = field(default=1 / 240, metadata=spec("s", lo=1e-4, hi=0.05))
    gravity: float = field(default=-9.81, metadata=spec("m/s^2", lo=-20, hi=0))


@dataclass(frozen=True)
class RobotConfig:
    name: Literal["xarm6", "panda"] = field(default="xarm6", metadata=spec(doc="robot model, see urdf/robots.yaml"))
    base_position: tuple[float, float] = field(default=(0.0, 0.0), metadata=spec("m", lo=-2, hi=2, doc="x, y on the table top"))
    base_yaw: float = field(default=0.0, metadata=spec("rad", lo=-3.1416, hi=3.1416))
    pad_friction: float = field(default=1.0, metadata=spec("", lo=0, hi=5, doc="lateral friction of the finger pads (rubber; 0: the URDF's, PyBullet's 0.5)"))
    pad_spinning_friction: float = field(default=0.005, metadata=spec("m", lo=0, hi=0.1, doc="torsional friction of the pads about the contact normal (a ~7 mm contact patch; 0: point contacts)"))


@dataclass(frozen=True)
class NoiseConfig:
    enabled: bool = field(default=True, metadata=spec(doc="simulate a consumer depth camera's errors"))
    axial_base: float = field(default=0.0012, metadata=spec("m", lo=0, hi=0.05, doc="sigma_z = base + quad * (z - offset)^2"))
    axial_quadratic: float = field(default=0.0019, metadata=spec("1/m", lo=0, hi=0.1))
    axial_offset: float = field(default=0.4, metadata=spec("m", lo=0, hi=2))
    edge_threshold: float = field(default=0.02, metadata=spec("m", lo=0.001, hi=1, doc="depth jump that makes a pixel an edge"))
    edge_dropout: float = field(default=0.4, metadata=spec("probability", lo=0, hi=1))
    flying_pixels: float = field(default=0.2, metadata=spec("probability", lo=0, hi=1, doc="edge pixel given a depth between both sides"))
    hole_rate: float = field(default=0.0005, metadata=spec("holes per pixel", lo=0, hi=0.05, doc="seed density of missing-data blobs"))
    hole_radius: float = field(default=3.0, metadata=spec("px", lo=0, hi=50))
    quantization: float = field(default=0.0015, metadata=spec("m at 1 m", lo=0, hi=0.05, doc="disparity step: depth step = q * z^2"))
    max_range: float = field(default=3.0, metadata=spec("m", lo=0.1, hi=20, doc="no reading beyond"))


@dataclass(frozen=True)
class BinCameraConfig:
    enabled: bool = field(default=True, metadata=spec(doc="a second camera over the bin (the camera's intrinsics and noise): after each attempt it shows what the bin holds, for the runner's judgement of a placement or a drop"))
    height: float = field(default=0.9, metadata=spec("m", lo=0.2, hi=3.0, doc="over the table, straight above the bin's centre, looking down (image up: the bin's +y axis); it follows world.bin"))
    beside: float = field(default=0.2, metadata=spec("m", lo=0.0, hi=1.0, doc="it also shows the table this far beside the bin's walls (outside the workspace): objects fallen there are perceived and picked like those in the workspace (0: not looked for)"))


@dataclass(frozen=True)
class CameraConfig:
    width: int = field(default=640, metadata=spec("px", lo=16, hi=4096))
    height: int = field(default=480, metadata=spec("px", lo=16, hi=4096))
    fx: float = field(default=615.0, metadata=spec("px", lo=1, hi=20000, doc="RealSense-like colour intrinsics at 640x480"))
    fy: float = field(default=615.0, metadata=spec("px", lo=1, hi=20000))
    cx: float = field(default=320.0, metadata=spec("px", lo=0, hi=4096, doc="principal point; pixel centres at integer + 0.5"))
    cy: float = field(default=240.0, metadata=spec("px", lo=0, hi=4096))
    near: float = field(default=0.1, metadata=spec("m", lo=0.001, hi=10))
    far: float = field(default=3.0, metadata=spec("m", lo=0.1, hi=100))
    eye: tuple[float, float, float] = field(default=(0.05, -0.45, 1.40), metadata=spec("m", lo=-5, hi=5, doc="camera position, world"))
    target: tuple[float, float, float] = field(default=(0.43, -0.03, 0.75), metadata=spec("m", lo=-5, hi=5, doc="point looked at, world"))
    up: tuple[float, float, float] = field(default=(0.0, 0.0, 1.0), metadata=spec(lo=-1, hi=1, doc="world direction shown upward"))
    noise: NoiseConfig = NoiseConfig()
    bin_camera: BinCameraConfig = BinCameraConfig()


@dataclass(frozen=True)
class ObjectsConfig:
    n_objects: int = field(default=3, metadata=spec(lo=1, hi=50))
    batch: int = field(default=0, metadata=spec("", lo=0, hi=50, doc="objects on the table at a time: the next batch is placed once the runner has none left to try (0: all at once)"))
    upright_probability: float = field(default=0.6, metadata=spec("probability", lo=0, hi=1, doc="else lying on a side"))
    min_gap: float = field(default=0.01, metadata=spec("m", lo=0, hi=0.2, doc="clearance between placed objects"))
    max_placement_tries: int = field(default=500, metadata=spec(lo=1, hi=10000))
    settle_seconds: float = field(default=1.5, metadata=spec("s", lo=0.1, hi=20, doc="longest settling per placement"))
    settle_speed: float = field(default=0.005, metadata=spec("m/s", lo=1e-5, hi=1, doc="at rest below this speed"))


@dataclass(frozen=True)
class PlanningConfig:
    timeout_s: float = field(default=2.0, metadata=spec("s", lo=0.01, hi=600, doc="per query"))
    range_rad: float = field(default=0.6, metadata=spec("rad", lo=0.01, hi=10, doc="RRT-Connect extension length (joint-space L2)"))
    max_joint_step_deg: float = field(default=1.0, metadata=spec("deg", lo=0.01, hi=30, doc="edge checking: at most this per joint"))
    max_ee_step_m: float = field(default=0.005, metadata=spec("m", lo=0.0001, hi=0.1, doc="edge checking: at most this TCP motion"))
    recheck_joint_step_deg: float = field(default=0.25, metadata=spec("deg", lo=0.01, hi=30, doc="dense re-check of outputs"))
    recheck_ee_step_m: float = field(default=0.001, metadata=spec("m", lo=0.0001, hi=0.1))
    smooth_iterations: int = field(default=100, metadata=spec(lo=0, hi=100000, doc="shortcut attempts"))
    smooth_time_s: float = field(default=3.0, metadata=spec("s", lo=0, hi=60, doc="shortcut time cap, a safety only: smooth_iterations is the budget (a heavy path's 100 take ~0.12 s on 2 cores, twice that on a slowed host); a cap that cuts them makes the path, and the run, depend on the machine's speed and load (0.5 s did, on a host running 1.5-2x slower)"))
    collision_margin: float = field(default=0.005, metadata=spec("m", lo=0, hi=0.1, doc="clearance required to the environment"))
    velocity_scale: float = field(default=1.0, metadata=spec(lo=0.01, hi=1, doc="fraction of the robot's joint velocity limits"))
    acceleration_scale: float = field(default=1.0, metadata=spec(lo=0.01, hi=1, doc="fraction of the acceleration limits"))
    dt: float = field(default=0.01, metadata=spec("s", lo=0.001, hi=0.1, doc="trajectory sampling period"))


@dataclass(frozen=True)
class GenerationConfig:
    backend: Literal["completion", "hull", "hunyuan3d"] = field(default="completion", metadata=spec(
        doc="completion: single-view shape completion (default); hull: convex hull to the table (baseline); "
            "hunyuan3d: Hunyuan3D-2 + FlashVDM (the paper's; the models extra and weights)"))
    completion: CompletionConfig = CompletionConfig()
    hull: HullConfig = HullConfig()
    hunyuan3d: Hunyuan3DConfig = Hunyuan3DConfig()


@dataclass(frozen=True)
class RegistrationConfig:
    backend: Literal["fpfh_ransac_icp", "icp"] = field(default="fpfh_ransac_icp", metadata=spec(
        doc="fpfh_ransac_icp: initial scale, FPFH + RANSAC with scale, ICP (default, the paper's); icp: ICP only"))
    fpfh_ransac_icp: FpfhRansacIcpConfig = FpfhRansacIcpConfig()
    icp: IcpConfig = IcpConfig()
    fragment_distance: float = field(default=0.01, metadata=spec("m", lo=0.0, hi=0.1, doc=(
        "an object whose observed points lie this close to a larger registered object's mesh ...")))
    fragment_fraction: float = field(default=0.8, metadata=spec(lo=0.0, hi=1.0, doc=(
        "... at least this fraction of them, is a piece of it (a mask segmentation cut off): no twin body, "
        "no target (0: off)")))
    occluded_gap: float = field(default=0.1, metadata=spec("m", lo=0.0, hi=0.5, doc=(
        "two objects of one colour whose observed points come this close, the line between them hidden "
        "behind something nearer the camera, are taken for one object cut in two by it (a hammer's head and "
        "handle either side of a drill): one twin body, both meshes (0: off)")))


@dataclass(frozen=True)
class GraspingConfig:
    sampler: Literal["antipodal", "centroid"] = field(default="antipodal", metadata=spec(
        doc="antipodal: friction-cone pairs on the mesh (default); centroid: the paper's perturbations"))
    antipodal: AntipodalConfig = AntipodalConfig()
    centroid: CentroidConfig = CentroidConfig()
    validation: ValidationConfig = ValidationConfig()


@dataclass(frozen=True)
class SessionConfig:
    out_root: str = field(default="sessions", metadata=spec(doc="folder for timestamped sessions when --out is not given"))


@dataclass(frozen=True)
class Config:
    world: WorldConfig = WorldConfig()
    robot: RobotConfig = RobotConfig()
    camera: CameraConfig = CameraConfig()
    objects: ObjectsConfig = ObjectsConfig()
    segmentation: SegmentationConfig = SegmentationConfig()
    depth: DepthConfig = DepthConfig()
    generation: GenerationConfig = GenerationConfig()
    registration: RegistrationConfig = RegistrationConfig()
    grasping: GraspingConfig = GraspingConfig()
    bodies: BodyConfig = BodyConfig()
    collision: CollisionConfig = CollisionConfig()
    planning: PlanningConfig = PlanningConfig()
    execution: ExecutionConfig = ExecutionConfig()
    run: RunConfig = RunConfig()
    sandbox: SandboxConfig = SandboxConfig()
    session: SessionConfig = SessionConfig()

    def to_dict(self) -> dict:
        """The resolved config as plain data (tuples as lists), as written into session.json."""
        return _plain(dataclasses.asdict(self))

    def replace(self, overrides: Mapping[str, Any]) -> "Config":
        """A copy with ``{"section.key": value}`` overrides applied and validated."""
        data = self.to_dict()
        for path, value in overrides.items():
            _set_path(data, path, value)
        return _build(Config, data, "")


# --------------------------------------------------------------------------- loading
def load_config(path: Path | None = None, overrides: list[str] | None = None,
                base: Path | None = ROOT_CONFIG) -> Config:
    """Load config.yaml (``base``), then ``path`` on top, then ``section.key=value`` overrides.

    Raises
    ------
    ConfigError
        naming the file and key path of the first problem.
    """
    data: dict = {}
    for src in (base, path):
        if src is None:
            continue
        src = Path(src)
        if not src.exists():
            if src == base and path is not None:
                continue
            raise ConfigError(f"{src}: config file not found")
        try:
            loaded = yaml.safe_load(src.read_text()) or {}
        except yaml.YAMLError as e:
            raise ConfigError(f"{src}: not valid YAML: {e}") from None
        if not isinstance(loaded, dict):
            raise ConfigError(f"{src}: expected a mapping of sections at the top level, got {type(loaded).__name__}")
        try:
            _merge(data, loaded, "")
            _build(Config, data, "")  # validate each file as it is added, to name it in errors
        except ConfigError as e:
            raise ConfigError(f"{src}: {e}") from None
    for item in overrides or []:
        key, value = parse_override(item)
        try:
            _set_path(data, key, value)
        except ConfigError as e:
            raise ConfigError(f"--set {item!r}: {e}") from None
    return _build(Config, data, "")


def parse_override(item: str) -> tuple[str, Any]:
    """``"section.key=value"`` (the value YAML, else the plain string) -> (key path, value)."""
    key, sep, raw = item.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set {item!r}: expected section.key=value")
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError:
        value = raw
    return key.strip(), value


def apply_overrides(config: "Config", overrides: list[str] | None) -> "Config":
    """``config`` with ``--set`` style overrides applied and validated."""
    for item in overrides or []:
        key, value = parse_override(item)
        try:
            config = config.replace({key: value})
        except ConfigError as e:
            raise ConfigError(f"--set {item!r}: {e}") from None
    return config


def _merge(dst: dict, src: Mapping, prefix: str) -> None:
    for k, v in src.items():
        if isinstance(v, Mapping) and isinstance(dst.get(k), dict):
            _merge(dst[k], v, f"{prefix}{k}.")
        else:
            dst[k] = dict(v) if isinstance(v, Mapping) else v


def _set_path(data: dict, path: str, value: Any) -> None:
    parts = path.split(".")
    cls: Any = Config
    node = data
    for i, part in enumerate(parts):
        fields = {f.name: f for f in dataclasses.fields(cls)} if dataclasses.is_dataclass(cls) else {}
        where = ".".join(parts[: i + 1])
        if part not in fields:
            raise ConfigError(f"unknown key {where!r}; expected one of {sorted(fields)}")
        ftype = _hints(cls)[part]
        if i == len(parts) - 1:
            node[part] = value
            return
        if not dataclasses.is_dataclass(ftype):
            raise ConfigError(f"{where!r} is a setting, not a section")
        node = node.setdefault(part, {})
        cls = ftype


def _hints(cls) -> dict:
    return typing.get_type_hints(cls)


def _build(cls, data: Any, prefix: str):
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"{prefix.rstrip('.') or 'config'}: expected a section (mapping), got {data!r}")
    hints = _hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"unknown key {prefix + str(unknown[0])!r}; expected one of {sorted(names)}")
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        path = prefix + f.name
        ftype = hints[f.name]
        if dataclasses.is_dataclass(ftype):
            kwargs[f.name] = _build(ftype, data[f.name], path + ".")
        else:
            kwargs[f.name] = _coerce(data[f.name], ftype, f.metadata, path)
    return cls(**kwargs)


def _coerce(value: Any, ftype, meta: Mapping, path: str):
    unit = f" ({meta['unit']})" if meta.get("unit") else ""
    origin = typing.get_origin(ftype)
    if origin is Literal:
        choices = typing.get_args(ftype)
        if value not in choices:
            raise ConfigError(f"{path} = {value!r}: expected one of {list(choices)}")
        return value
    if origin is tuple:
        args = typing.get_args(ftype)
        if len(args) == 2 and args[1] is Ellipsis:  # tuple[T, ...]: any length
            if not isinstance(value, (list, tuple)):
                raise ConfigError(f"{path} = {value!r}: expected a list{unit}")
            return tuple(_coerce(v, args[0], meta, f"{path}[{i}]") for i, v in enumerate(value))
        if not isinstance(value, (list, tuple)) or len(value) != len(args):
            raise ConfigError(f"{path} = {value!r}: expected a list of {len(args)} numbers{unit}")
        return tuple(_coerce(v, a, meta, f"{path}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if origin in (types.UnionType, typing.Union):
        args = typing.get_args(ftype)
        if value is None and type(None) in args:
            return None
        ftype = next(a for a in args if a is not type(None))
    if ftype is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path} = {value!r}: expected true or false")
        return value
    if ftype is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path} = {value!r}: expected an integer{unit}")
    elif ftype is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path} = {value!r}: expected a number{unit}")
        value = float(value)
    elif ftype is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path} = {value!r}: expected a string")
        return value
    lo, hi = meta.get("lo"), meta.get("hi")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ConfigError(f"{path} = {value!r}: out of range, expected {lo} <= value <= {hi}{unit}")
    return value


def _plain(obj):
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    return obj


def field_docs(cls=Config, prefix: str = "") -> dict[str, dict]:
    """Every setting's key path -> its metadata (unit, bounds, note); used to check config.yaml."""
    out = {}
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            out.update(field_docs(hints[f.name], f"{prefix}{f.name}."))
        else:
            out[prefix + f.name] = dict(f.metadata)
    return out
