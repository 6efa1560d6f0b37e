import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from app.settings import Settings  # noqa: E402


@pytest.fixture
def settings() -> Settings:
    return Settings()


@pytest.fixture
def fake_rig(settings):
    from app.rig import RigRequest, open_episode

    rig = open_episode(RigRequest(fake=True, n_agents=2), settings, seed=3)
    yield rig
    rig.close()


def tool_down(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = [x, y, z]
    return T
