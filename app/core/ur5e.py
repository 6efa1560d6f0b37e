"""Facts about the UR5e and its controller that several layers need, each stated once.

Sources: Universal Robots' UR5e datasheet (reach 850 mm, TCP speed up to 1 m/s), the URScript manual
(movel's default tool acceleration, 1.2 m/s^2, our acceleration ceiling), the RTDE guide
("Data types and fields": robot_mode, safety_mode, runtime_state) and the Dashboard Server manual
(robotmode, safetymode). The adapter, the controller emulator, the workspace and the fakes read them here.
"""

from __future__ import annotations

import numpy as np

REACH_M = 0.85  # datasheet reach, measured from the shoulder axis
MAX_TCP_SPEED = 1.0  # m/s, the datasheet's tool speed limit
# m/s^2. The UR5e datasheet gives no tool acceleration limit (ur-rtde only refuses above 150 m/s^2, a bound of
# the client library, not of the arm), so this is a conservative ceiling of our own, chosen from a documented
# figure: URScript's movel default, a = 1.2 m/s^2 (URScript manual, "movel(pose, a=1.2, v=0.25, ...)"), which
# PolyScope's Move node uses too. A run's max_acceleration (default 1.0) may not exceed it.
MAX_TCP_ACCELERATION = 1.2
# rad/s and rad/s^2 of the leading joint in a joint move. The datasheet's joint speed is 180 deg/s for every
# UR5e joint; the acceleration ceiling is URScript's movej default (URScript manual, "movej(q, a=1.4, v=1.05)").
MAX_JOINT_SPEED = np.pi
MAX_JOINT_ACCELERATION = 1.4

# Where a UR5e rests out of the box: UR's home pose (PolyScope's "Home"), the tool on its side, outside the
# default workspace box. A run or `deri hw check --move` must start from it too.
UR_HOME_Q_DEG = (0.0, -90.0, 90.0, -90.0, -90.0, 0.0)
# The ready pose every run on the rig first reaches by a joint move: elbow up, the tool pointing at the floor,
# the 0.17 m gripper TCP at the retreat point (0, 0.5, 0.4) m (Settings.retreat_xyz), out of the camera's
# view. A rig config sets its own per arm (ready_joints_deg).
READY_Q_DEG = (-105.5, -90.2, 78.1, -77.9, -90.0, -15.5)

# The tool pointing at the floor: TCP x along base x, y and z flipped (z down).
TOOL_DOWN = np.diag([1.0, -1.0, -1.0])

RTDE_PORT, DASHBOARD_PORT, SCRIPT_PORT = 30004, 29999, 30003
ROBOTIQ_PORT = 63352  # the Robotiq URCap's ASCII socket on the controller

ROBOT_MODES = {-1: "NO_CONTROLLER", 0: "DISCONNECTED", 1: "CONFIRM_SAFETY", 2: "BOOTING", 3: "POWER_OFF",
               4: "POWER_ON", 5: "IDLE", 6: "BACKDRIVE", 7: "RUNNING", 8: "UPDATING_FIRMWARE"}
SAFETY_MODES = {1: "NORMAL", 2: "REDUCED", 3: "PROTECTIVE_STOP", 4: "RECOVERY", 5: "SAFEGUARD_STOP",
                6: "SYSTEM_EMERGENCY_STOP", 7: "ROBOT_EMERGENCY_STOP", 8: "VIOLATION", 9: "FAULT",
                10: "VALIDATE_JOINT_ID", 11: "UNDEFINED_SAFETY_MODE", 12: "AUTOMATIC_MODE_SAFEGUARD_STOP",
                13: "SYSTEM_THREE_POSITION_ENABLING_STOP"}
ROBOT_POWER_OFF, ROBOT_IDLE, ROBOT_RUNNING = 3, 5, 7
SAFETY_NORMAL, SAFETY_PROTECTIVE_STOP, SAFETY_ROBOT_EMERGENCY_STOP = 1, 3, 7
SAFE_TO_MOVE = (1, 2)  # NORMAL, REDUCED
RUNTIME_STOPPED, RUNTIME_PLAYING = 1, 2


def tool_down_pose(p) -> np.ndarray:
    """The 4x4 TCP pose at point p (base frame, metres) with the tool pointing at the floor."""
    T = np.eye(4)
    T[:3, :3] = TOOL_DOWN
    T[:3, 3] = p
    return T
