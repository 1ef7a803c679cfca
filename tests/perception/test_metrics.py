import numpy as np
import pytest
import trimesh

from perception.metrics import surface_metrics


def box(shift=(0.0, 0.0, 0.0)):
    mesh = trimesh.creation.box((0.1, 0.1, 0.1))
    mesh.apply_translation(shift)
    return mesh


def test_identical_meshes_are_perfect():
    m = surface_metrics(box(), box())
    assert m["chamfer_mm"] == pytest.approx(0.0, abs=1e-9)
    assert m["f_2cm"] == pytest.approx(100.0)
    assert m["f_5mm"] == pytest.approx(100.0)


def test_a_centimetre_shift_of_a_box():
    m = surface_metrics(box((0.01, 0.0, 0.0)), box())
    # a third of the surface (the two faces across the shift) moves 10 mm, the rest slides in plane
    assert 2.5 < m["chamfer_mm"] < 5.5
    assert m["f_5mm"] < 80.0
    assert m["f_2cm"] > 98.0


def test_symmetric_in_its_arguments():
    a, b = box((0.004, -0.003, 0.002)), trimesh.creation.icosphere(3, 0.06)
    ab, ba = surface_metrics(a, b), surface_metrics(b, a)
    for key in ("chamfer_mm", "f_2cm", "f_5mm"):
        assert ab[key] == pytest.approx(ba[key])
    assert ab["precision_5mm"] == pytest.approx(ba["recall_5mm"])


def test_seeded():
    a, b = box((0.003, 0.0, 0.0)), box()
    assert surface_metrics(a, b, seed=3) == surface_metrics(a, b, seed=3)


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="n_samples"):
        surface_metrics(box(), box(), n_samples=0)
    empty = trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), int))
    with pytest.raises(ValueError, match="pred mesh has no surface"):
        surface_metrics(empty, box())
