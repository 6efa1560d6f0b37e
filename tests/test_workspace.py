import numpy as np
import pytest

from app.igp import route
from app.settings import Settings
from app.workspace import Workspace

WS = Workspace()


@pytest.mark.parametrize("seed", range(5))
def test_projection_lands_inside(seed):
    rng = np.random.default_rng(seed)
    for p in rng.uniform(-2, 2, size=(200, 3)):
        assert WS.contains(WS.project(p)), p


def test_projection_keeps_admissible_points():
    p = np.array([0.5, 0.2, 0.1])
    np.testing.assert_allclose(WS.project(p), p)


def test_clip_segment_stops_before_the_base():
    a, b = np.array([0.6, 0.0, 0.16]), np.array([-0.6, 0.0, 0.16])
    end = WS.clip_segment(a, b)
    assert WS.segment_violation(a, end) is None
    assert 0.25 <= end[0] <= 0.27


def test_route_goes_around_the_base():
    settings = Settings()
    a, b = np.array([0.5, -0.3, 0.35]), np.array([-0.3, 0.45, 0.35])
    assert settings.workspace.segment_violation(a, b) is not None
    waypoints = route(settings, a, b)
    np.testing.assert_allclose(waypoints[-1], b)
    for start, end in zip([a] + waypoints[:-1], waypoints):
        assert settings.workspace.segment_violation(start, end) is None
