import dataclasses

import pytest
import yaml

from app.config import ROOT_CONFIG, Config, ConfigError, field_docs, load_config


def test_config_yaml_holds_every_setting_with_its_defaults():
    data = yaml.safe_load(ROOT_CONFIG.read_text())
    flat = {}

    def walk(d, prefix=""):
        for k, v in d.items():
            if isinstance(v, dict):
                walk(v, prefix + k + ".")
            else:
                flat[prefix + k] = v
    walk(data)
    assert set(flat) == set(field_docs())
    defaults = Config().to_dict()
    for path, value in flat.items():
        node = defaults
        for part in path.split("."):
            node = node[part]
        assert node == pytest.approx(value), path


def test_every_line_of_config_yaml_names_a_unit_or_choice():
    for line in ROOT_CONFIG.read_text().splitlines():
        if ":" in line and not line.strip().startswith("#") and not line.rstrip().endswith(":"):
            assert "#" in line, f"config.yaml line without a comment: {line!r}"


def test_overrides_and_file(tmp_path):
    f = tmp_path / "mine.yaml"
    f.write_text("camera:\n  width: 320\n  noise:\n    enabled: false\n")
    cfg = load_config(f, ["world.table_height=0.8", "camera.eye=[0.1, -0.5, 1.3]"])
    assert cfg.camera.width == 320 and cfg.camera.noise.enabled is False
    assert cfg.camera.height == 480  # untouched keys keep config.yaml's value
    assert cfg.world.table_height == 0.8 and cfg.camera.eye == (0.1, -0.5, 1.3)
    assert cfg.to_dict()["camera"]["eye"] == [0.1, -0.5, 1.3]
    assert dataclasses.is_dataclass(cfg.world.bin)


@pytest.mark.parametrize("override,expected", [
    ("camera.noise.hole_rat=0.1", "camera.noise.hole_rat"),
    ("camera.width=wide", "camera.width"),
    ("camera.width=64.5", "camera.width"),
    ("camera.noise.enabled=3", "camera.noise.enabled"),
    ("world.table_height=7", "world.table_height"),
    ("world.bin.inner_extents=[0.1, 0.2]", "world.bin.inner_extents"),
    ("robot.name=ur5", "robot.name"),
    ("nosection.key=1", "nosection"),
    ("camera=3", "camera"),
    ("camera.width", "camera.width"),
])
def test_errors_name_the_key(override, expected):
    with pytest.raises(ConfigError) as e:
        load_config(None, [override])
    assert expected in str(e.value)


def test_file_errors_name_the_file_and_key(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("objects:\n  n_objects: -2\n")
    with pytest.raises(ConfigError, match=r"bad.yaml.*objects.n_objects.*out of range"):
        load_config(f)
    f.write_text("world: [1, 2\n")
    with pytest.raises(ConfigError, match="bad.yaml: not valid YAML"):
        load_config(f)
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.yaml")


def test_replace_validates():
    cfg = Config().replace({"objects.n_objects": 5})
    assert cfg.objects.n_objects == 5
    with pytest.raises(ConfigError, match="objects.n_objects"):
        Config().replace({"objects.n_objects": 0})
