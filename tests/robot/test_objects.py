import numpy as np
import pytest

from robot.objects import ObjectSetError, load_object_set


def test_dev_set_loads_with_origins_and_scales(ycb_dir):
    models = {m.name: m for m in load_object_set(ycb_dir)}
    assert len(models) == 8
    import trimesh
    can = models["YcbMasterChefCan"]
    raw = trimesh.load(ycb_dir / "YcbMasterChefCan" / "textured_simple_reoriented.obj", force="mesh")
    assert np.allclose(can.true_mesh().extents, 0.7 * raw.extents, rtol=1e-6)  # scale="0.7 0.7 0.7"
    chips = models["YcbChipsCan"]  # scale="0.95 0.95 1.0": per axis
    raw = trimesh.load(ycb_dir / "YcbChipsCan" / "visual.obj", force="mesh")
    assert np.allclose(chips.true_mesh().extents, raw.extents * [0.95, 0.95, 1.0], rtol=1e-6)
    mustard = models["YcbMustardBottle"]  # visual origin rpy="0 0 1.57": x and y extents swap
    raw = trimesh.load(ycb_dir / "YcbMustardBottle" / "textured_simple_reoriented.obj", force="mesh")
    ext = mustard.true_mesh().extents
    assert abs(ext[0] - raw.extents[1]) < 1e-3 and abs(ext[1] - raw.extents[0]) < 1e-3


def test_bad_sets_are_clear_errors(tmp_path):
    with pytest.raises(ObjectSetError, match="not a folder"):
        load_object_set(tmp_path / "nope")
    with pytest.raises(ObjectSetError, match="no subfolder holds a model.urdf"):
        load_object_set(tmp_path)
    (tmp_path / "thing").mkdir()
    (tmp_path / "thing" / "model.urdf").write_text("<robot><link name='a'>")
    with pytest.raises(ObjectSetError, match="thing/model.urdf: cannot parse"):
        load_object_set(tmp_path)
    (tmp_path / "thing" / "model.urdf").write_text(
        "<robot name='t'><link name='a'><visual><geometry><mesh filename='gone.obj'/></geometry></visual></link></robot>")
    with pytest.raises(ObjectSetError, match="gone.obj does not exist"):
        load_object_set(tmp_path)
