"""perception/transforms.py: the quaternion and rotation-vector conversions written out by hand
agree with SciPy's."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from perception.transforms import matrix_to_pose, pose_to_matrix, rotation_vectors


def test_pose_to_matrix_is_scipys_rotation_and_normalises_the_quaternion():
    rng = np.random.default_rng(0)
    for q in rng.normal(size=(200, 4)):
        T = pose_to_matrix([0.1, -0.2, 0.3], q)
        assert np.allclose(T[:3, :3], Rotation.from_quat(q).as_matrix(), atol=1e-12)
        assert np.allclose(T[:3, 3], [0.1, -0.2, 0.3]) and np.allclose(T[3], [0, 0, 0, 1])
    p, q = matrix_to_pose(pose_to_matrix([1, 2, 3], [0, 0, np.sin(0.3), np.cos(0.3)]))
    assert np.allclose(p, [1, 2, 3]) and np.allclose(q, [0, 0, np.sin(0.3), np.cos(0.3)])


@pytest.mark.parametrize("q", [[0, 0, 0, 0], [np.nan, 0, 0, 1]])
def test_pose_to_matrix_refuses_what_is_no_rotation(q):
    with pytest.raises(ValueError, match="no rotation quaternion"):
        pose_to_matrix([0, 0, 0], q)


def test_rotation_vectors_are_scipys_at_every_angle():
    rng = np.random.default_rng(1)
    axes = rng.normal(size=(600, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(0, np.pi, 300), rng.uniform(0, 1e-7, 100),  # tiny: the series
                             np.pi - rng.uniform(0, 0.35, 100), np.pi - rng.uniform(0, 1e-9, 100)])  # near a half turn
    R = Rotation.from_rotvec(axes * angles[:, None]).as_matrix()
    got = rotation_vectors(R)
    want = Rotation.from_matrix(R).as_rotvec()
    assert np.abs(got - want).max() < 1e-12
    assert np.allclose(rotation_vectors(np.eye(3)[None]), 0.0)
    assert rotation_vectors(np.zeros((0, 3, 3))).shape == (0, 3)
