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
