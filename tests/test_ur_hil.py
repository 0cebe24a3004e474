"""Hardware-in-the-loop: the driver against a real UR (CELLCTL_HIL_ROBOT=ur://IP).

Skipped unless the variable is set.  Moves are small (+-5 mm in z at 20 mm/s
from wherever the robot stands): clear the cell before running.
"""

from __future__ import annotations

import numpy as np
import pytest

from calib.geometry import Pose
from controller.devices.base import RobotState
from controller.devices.registry import create_device
from tests.conftest import hil_env

URL = hil_env("CELLCTL_HIL_ROBOT")
pytestmark = [pytest.mark.hil,
              pytest.mark.skipif(URL is None, reason="set CELLCTL_HIL_ROBOT=ur://IP to run")]


@pytest.fixture(scope="module")
def robot():
    r = create_device("robot", URL, name="hil", workspace_min_mm=[-2000, -2000, -500],
                      workspace_max_mm=[2000, 2000, 2000])
    r.open()
    yield r
    r.close()


def test_real_robot_status_is_idle_with_a_pose(robot):
    st = robot.status()
    assert st.state is RobotState.IDLE and st.tcp_pose is not None and len(st.joints_rad) == 6


def test_real_robot_small_blocking_and_async_moves(robot):
    p0 = robot.tcp_pose()
    up = Pose(p0.x_mm, p0.y_mm, p0.z_mm + 5.0, p0.rx_rad, p0.ry_rad, p0.rz_rad)
    robot.move_l(up, speed_mm_s=20.0, accel_mm_s2=200.0)
    assert np.allclose(robot.tcp_pose().position_mm, up.position_mm, atol=0.1)
    robot.move_l(p0, speed_mm_s=20.0, accel_mm_s2=200.0, asynchronous=True)
    robot.wait_motion(10.0)
    assert np.allclose(robot.tcp_pose().position_mm, p0.position_mm, atol=0.1)
