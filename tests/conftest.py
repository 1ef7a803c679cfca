"""Shared fixtures: seeded generators, the config, and the development object set beside the repo
(../shared/assets/ycb), which a user's clone does not have: tests that need it skip cleanly."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
YCB = REPO.parent / "shared" / "assets" / "ycb"


@pytest.fixture
def rng():
    return np.random.default_rng(0)


@pytest.fixture
def config():
    from app.config import load_config
    return load_config()


@pytest.fixture
def ycb_dir() -> Path:
    if not (YCB / "YcbMasterChefCan" / "model.urdf").exists():
        pytest.skip("the development object set ../shared/assets/ycb is not here")
    return YCB


@pytest.fixture
def client():
    import pybullet
    from pybullet_utils import bullet_client
    c = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
    yield c
    c.disconnect()


@pytest.fixture
def dumbbell():
    """``dumbbell(x, y, z0)``: two 4 x 10 cm blocks joined by a 4 x 6 cm bar (x along it), 5 cm
    tall, its bottom at ``z0``: a convex hull fills its waist."""
    import trimesh

    def make(x: float = 0.0, y: float = 0.0, z0: float = 0.0):
        v = np.array([(-0.06, -0.05), (-0.02, -0.05), (-0.02, -0.03), (0.02, -0.03), (0.02, -0.05),
                      (0.06, -0.05), (0.06, 0.05), (0.02, 0.05), (0.02, 0.03), (-0.02, 0.03),
                      (-0.02, 0.05), (-0.06, 0.05)])
        f = np.array([(0, 1, 2), (0, 2, 9), (0, 9, 10), (0, 10, 11), (2, 3, 8), (2, 8, 9),
                      (5, 6, 7), (5, 7, 8), (5, 8, 3), (5, 3, 4)])
        return trimesh.creation.extrude_triangulation(v, f, 0.05).apply_translation([x, y, z0])
    return make
