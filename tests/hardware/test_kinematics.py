import numpy as np
import pytest

from app.hardware.ur5e import kinematics as ur5e


def test_zero_pose_matches_published_flange_position():
    # With all joints at zero the UR5e lies stretched along -x: flange at (a2 + a3, -(d4 + d6), d1 - d5).
    T = ur5e.forward(np.zeros(6))
    np.testing.assert_allclose(T[:3, 3], [-0.8172, -0.2329, 0.0628], atol=1e-9)
    # ... and the tool axis (flange z) points along -y: the alphas add up to Rx(pi/2).
    np.testing.assert_allclose(T[:3, :3], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-9)


def test_upright_pose_is_at_full_height():
    # Shoulder and wrist 1 at -pi/2 stand the arm straight up: flange at (0, -(d4 + d6), d1 - a2 - a3 + d5).
    q = np.array([0.0, -np.pi / 2, 0.0, -np.pi / 2, 0.0, 0.0])
    T = ur5e.forward(q)
    np.testing.assert_allclose(T[:3, 3], [0.0, -0.2329, 0.1625 + 0.8172 + 0.0997], atol=1e-9)


def test_base_joint_rotates_the_pose_about_z():
    q = np.array([0.3, -1.2, 1.1, -1.4, -1.57, 0.2])
    turned = q.copy()
    turned[0] += 0.5
    c, s = np.cos(0.5), np.sin(0.5)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    np.testing.assert_allclose(ur5e.forward(turned)[:3, 3], Rz @ ur5e.forward(q)[:3, 3], atol=1e-9)


@pytest.mark.parametrize("seed", range(10))
def test_inverse_kinematics_round_trip(seed):
    rng = np.random.default_rng(seed)
    q_true = np.array([rng.uniform(-np.pi, np.pi), rng.uniform(-2.5, -0.5), rng.uniform(0.5, 2.5),
                       rng.uniform(-2.5, -0.5), rng.uniform(-2.5, -0.5), rng.uniform(-np.pi, np.pi)])
    tool = np.eye(4)
    tool[2, 3] = 0.17
    T_goal = ur5e.forward(q_true, tool)
    q = ur5e.inverse(T_goal, q_true + rng.normal(0, 0.2, 6), tool)
    assert q is not None
    np.testing.assert_allclose(ur5e.forward(q, tool), T_goal, atol=1e-4)


def test_inverse_kinematics_reports_unreachable_pose():
    T = np.eye(4)
    T[:3, 3] = [1.5, 0.0, 0.2]
    assert ur5e.inverse(T, np.array([0, -1.5, 1.5, -1.5, -1.57, 0])) is None


def rotation(axis, angle):
    """Rodrigues' formula, written out here."""
    k = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def pose(R=None, p=(0.0, 0.0, 0.0)):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = np.eye(3) if R is None else R, p
    return T


@pytest.mark.parametrize(("axis", "angle"), [((1, 0, 0), 0.5), ((0, 1, 0), 2.0), ((0.3, -0.5, 0.8), 1.2),
                                             ((0, 0, 1), 1e-10), ((1, 1, 0), 3.0)])
def test_the_pose_error_is_the_position_difference_and_the_rotation_vector(axis, angle):
    # The solver's error: goal minus current position, then the rotation taking the current orientation
    # to the goal's as axis times angle (radians), in the base frame.
    now = pose(rotation((0.2, 0.9, -0.1), 0.7), (0.1, -0.2, 0.3))
    goal = pose(rotation(axis, angle) @ now[:3, :3], (0.4, 0.1, 0.25))
    err = ur5e._pose_error(now, goal)
    np.testing.assert_allclose(err[:3], [0.3, 0.3, -0.05], atol=1e-12)
    np.testing.assert_allclose(err[3:], angle * np.asarray(axis) / np.linalg.norm(axis), atol=1e-9)


def test_the_pose_error_of_a_pose_with_itself_is_zero():
    T = pose(rotation((0.2, 0.9, -0.1), 0.7), (0.1, -0.2, 0.3))
    np.testing.assert_allclose(ur5e._pose_error(T, T), np.zeros(6), atol=1e-12)


@pytest.mark.parametrize("tool", [None, pose(rotation((1, 0, 0), 0.4), (0.02, -0.03, 0.17))], ids=["flange", "tcp"])
def test_the_jacobian_is_the_derivative_of_the_forward_kinematics(tool):
    # Column j: the TCP's linear velocity and the angular velocity for a unit speed of joint j, against
    # central differences of forward().
    q = np.array([0.3, -1.2, 1.1, -1.4, -1.57, 0.2])
    J = ur5e._jacobian(q, tool)
    h = 1e-6
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = h
        plus, minus = ur5e.forward(q + dq, tool), ur5e.forward(q - dq, tool)
        np.testing.assert_allclose(J[:3, j], (plus[:3, 3] - minus[:3, 3]) / (2 * h), atol=1e-6)
        W = (plus[:3, :3] - minus[:3, :3]) / (2 * h) @ ur5e.forward(q, tool)[:3, :3].T  # skew(omega)
        np.testing.assert_allclose(J[3:, j], [W[2, 1], W[0, 2], W[1, 0]], atol=1e-6)


@pytest.mark.parametrize("direction", [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0.6, 0.0, -0.8)])
def test_within_reach_is_a_sphere_about_the_shoulder(direction):
    shoulder = np.array([0.0, 0.0, 0.1625])  # d1 of UR's table
    d = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    assert ur5e.within_reach(shoulder + 0.849 * d, reach=0.85)
    assert not ur5e.within_reach(shoulder + 0.851 * d, reach=0.85)
    assert ur5e.within_reach(shoulder + 0.85 * d * (1 - 1e-12), reach=0.85)


def test_a_seed_that_stalls_retries_from_elbow_up_wrist_down_seeds_facing_the_goal():
    # Damped least squares from this seed stalls (checked below); the retries start elbow up, wrist down
    # and facing the goal, so the pose found has the base turned towards the goal and the wrist down.
    tool = pose(p=(0.0, 0.0, 0.17))
    goal = pose(np.diag([1.0, -1.0, -1.0]), (0.45, 0.2, 0.15))  # tool pointing down, in front of the base
    seed = np.array([-1.26, -0.49, -2.96, -2.36, 1.07, 0.92])
    assert ur5e._solve(goal, seed, tool, 1e-5) is None
    q = ur5e.inverse(goal, seed, tool)
    assert q is not None
    np.testing.assert_allclose(ur5e.forward(q, tool), goal, atol=1e-4)

    def off(a, b):
        return abs(np.arctan2(np.sin(a - b), np.cos(a - b)))

    # UR's zero pose stretches the arm along -x: the base faces a goal at q1 = atan2(y, x) + pi.
    assert off(q[0], np.arctan2(0.2, 0.45) + np.pi) < 0.5 and off(q[4], -np.pi / 2) < 0.5
    assert q[1] < 0 < q[2]  # shoulder raised, elbow bent up
