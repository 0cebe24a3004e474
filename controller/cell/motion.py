"""Guarded robot motion for the cycle worker.

Every move is checked *before* anything is sent: the target must lie inside
the configured workspace box (the TCP path of a linear move between two points
of a box stays in the box), and a correction move must stay within the
per-move limits; otherwise :class:`~cellctl.errors.MotionLimitError`
(fault 7) and the robot never sees the command.  Moves are sent
asynchronously and polled every ``poll_s`` (5 ms) against the cancel token
and the robot's safety state, so a fault, a STOP or a protective stop stops
the robot within one PLC poll period:

* cancel (fault/abort): ``robot.stop()`` then :class:`CycleCancelled`; a
  command is sent only under :meth:`CancelToken.sending`, so none leaves once
  the loop's ``cancel()`` has returned;
* hold (STOP): ``robot.stop()``, park until released, re-send the same target;
* protective/emergency stop seen: :class:`~cellctl.errors.RobotStopped`
  (fault 2); nothing more is commanded.  The vacuum is never switched off by
  a fault: a held part stays held.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from calib.geometry import Pose, matrix_to_rotvec
from controller.devices.base import Robot, RobotState
from cellctl.errors import (MotionLimitError, RobotConnectionError, RobotError, RobotStopped)
from controller.cell.runtime import CancelToken, CycleCancelled

log = logging.getLogger(__name__)

_STOPPED = (RobotState.PROTECTIVE_STOP, RobotState.EMERGENCY_STOP)


class _StoppedShort(Exception):
    """Internal: no motion reported and the TCP not at the target."""


def pose_with_z(p: Pose, z_mm: float) -> Pose:
    return Pose(p.x_mm, p.y_mm, float(z_mm), p.rx_rad, p.ry_rad, p.rz_rad)


def rotation_angle_deg(a: Pose, b: Pose) -> float:
    """Angle (deg) of the rotation taking ``a``'s orientation to ``b``'s."""
    Ra, Rb = a.to_matrix()[:3, :3], b.to_matrix()[:3, :3]
    return math.degrees(float(np.linalg.norm(matrix_to_rotvec(Rb @ Ra.T))))


class Motion:
    """The worker's only way to move the robot.

    Parameters
    ----------
    robot : Robot
    workspace_min_mm, workspace_max_mm : (3,) float, base frame TCP box.
    max_correction_mm, max_correction_deg : per-move limit of correction moves.
    vacuum_do : digital output of the vacuum.
    token : CancelToken of the running job.
    poll_s : motion poll period (s).
    arrive_mm, arrive_deg : how close the TCP must end to the target.
    """

    def __init__(self, robot: Robot, *, workspace_min_mm, workspace_max_mm,
                 max_correction_mm: float, max_correction_deg: float, vacuum_do: int,
                 token: CancelToken, poll_s: float = 0.005, arrive_mm: float = 0.5,
                 arrive_deg: float = 0.05):
        self.robot = robot
        self.wmin = np.asarray(workspace_min_mm, float)
        self.wmax = np.asarray(workspace_max_mm, float)
        self.max_corr_mm = float(max_correction_mm)
        self.max_corr_deg = float(max_correction_deg)
        self.vacuum_do = int(vacuum_do)
        self.token = token
        self.poll_s = poll_s
        self.arrive_mm, self.arrive_deg = arrive_mm, arrive_deg
        self.motion_s = 0.0          # time spent in moves (for the cycle-time breakdown)
        self.dwell_s = 0.0           # vacuum / settle dwells
        self.moves_sent = 0

    # -- checks (nothing is sent) -------------------------------------------------------
    def check_workspace(self, target: Pose, what: str = "move") -> None:
        p = target.position_mm
        if np.any(p < self.wmin - 1e-9) or np.any(p > self.wmax + 1e-9):
            raise MotionLimitError(
                f"{what}: target ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm lies outside the "
                f"workspace {self.wmin.tolist()}..{self.wmax.tolist()} mm; not sent",
                device=getattr(self.robot, "name", "robot"))

    def check_correction(self, current: Pose, target: Pose, what: str = "correction") -> None:
        d_mm = float(np.linalg.norm(target.position_mm - current.position_mm))
        d_deg = rotation_angle_deg(current, target)
        if d_mm > self.max_corr_mm or d_deg > self.max_corr_deg:
            raise MotionLimitError(
                f"{what} of {d_mm:.2f} mm / {d_deg:.3f} deg exceeds the per-move limit "
                f"{self.max_corr_mm} mm / {self.max_corr_deg} deg (robot.max_correction_*); "
                "not sent", device=getattr(self.robot, "name", "robot"))

    # -- state -----------------------------------------------------------------------------
    def tcp(self) -> Pose:
        return self.robot.tcp_pose()

    def check_robot(self) -> None:
        st = self.robot.status()
        if st.state in _STOPPED:
            raise RobotStopped(f"robot in {st.state.value}", device=self.robot.name)
        if st.state == RobotState.DISCONNECTED:
            raise RobotConnectionError("robot link lost", device=self.robot.name)

    # -- motion -------------------------------------------------------------------------------
    def move_l(self, target: Pose, speed_mm_s: float, accel_mm_s2: float, *,
               correction_from: Pose | None = None, what: str = "move") -> None:
        """Linear move to ``target``; checked, sent asynchronously, polled.

        ``correction_from``: the pose the correction starts from; the move is
        then also bounded by the per-move correction limit.
        """
        self.check_workspace(target, what)
        if correction_from is not None:
            self.check_correction(correction_from, target, what)
        self.token.checkpoint()
        t0 = time.monotonic()
        resent = False
        try:
            while True:
                self._send(target, speed_mm_s, accel_mm_s2)
                try:
                    if self._wait(target, speed_mm_s, accel_mm_s2, what):
                        return
                except _StoppedShort:
                    # the controller reported no motion and the TCP is not at the target
                    # (a move not taken up): re-send once, then it is a robot fault
                    if resent:
                        raise RobotError(f"{what}: the robot stopped short of the target",
                                         device=self.robot.name) from None
                    log.warning("%s: robot stopped short of the target; move re-sent", what)
                    resent = True
                    continue
                # held: the robot was stopped; wait for release, then re-send
                self.token.checkpoint()
        finally:
            self.motion_s += time.monotonic() - t0

    def move_z(self, z_mm: float, speed_mm_s: float, accel_mm_s2: float, what: str = "move z"):
        cur = self.tcp()
        self.move_l(pose_with_z(cur, z_mm), speed_mm_s, accel_mm_s2, what=what)

    def transfer(self, target: Pose, safe_z_mm: float, speed_mm_s: float, accel_mm_s2: float,
                 approach_speed_mm_s: float, what: str = "transfer") -> None:
        """Up to ``safe_z_mm``, across at that height, down to ``target``."""
        cur = self.tcp()
        z = min(max(safe_z_mm, cur.z_mm, target.z_mm), float(self.wmax[2]))
        if cur.z_mm < z - 0.01:
            self.move_l(pose_with_z(cur, z), approach_speed_mm_s, accel_mm_s2, what=f"{what} lift")
        self.move_l(pose_with_z(target, z), speed_mm_s, accel_mm_s2, what=f"{what} across")
        if z - target.z_mm > 0.01:
            self.move_l(target, approach_speed_mm_s, accel_mm_s2, what=f"{what} descend")

    def vacuum(self, on: bool, settle_s: float = 0.0) -> None:
        t0 = time.monotonic()
        with self.token.sending():      # the gripper is not switched after a fault's cancel
            self.robot.set_digital_out(self.vacuum_do, bool(on))
        self.token.sleep(settle_s)
        self.dwell_s += time.monotonic() - t0

    def dwell(self, seconds: float) -> None:
        """A settle time (counted apart from motion and vision)."""
        t0 = time.monotonic()
        self.token.sleep(seconds)
        self.dwell_s += time.monotonic() - t0

    def holding(self) -> bool:
        return bool(self.robot.get_digital_out(self.vacuum_do))

    # -- internals -------------------------------------------------------------------------
    def _send(self, target: Pose, speed: float, accel: float) -> None:
        self.check_robot()
        with self.token.sending():      # no move leaves after a fault's cancel
            self.robot.move_l(target, speed, accel, asynchronous=True)
        self.moves_sent += 1

    def _arrived(self, target: Pose) -> bool:
        cur = self.robot.tcp_pose()
        return (float(np.linalg.norm(cur.position_mm - target.position_mm)) <= self.arrive_mm
                and rotation_angle_deg(cur, target) <= self.arrive_deg)

    def _wait(self, target: Pose, speed: float, accel: float, what: str) -> bool:
        """Poll until arrived (True) or held (False); raise on cancel/stop/timeout."""
        dist = float(np.linalg.norm(target.position_mm - self.robot.tcp_pose().position_mm))
        limit_s = 3.0 * (dist / max(speed, 1e-6) + 2.0 * speed / max(accel, 1e-6)) + 2.0
        t0 = time.monotonic()
        still_since = None
        while True:
            if self.token.cancelled:
                self._stop_robot()
                raise CycleCancelled(self.token.reason or "cancelled")
            if self.token.hold_requested:
                self._stop_robot()
                return False
            st = self.robot.status()
            if st.state in _STOPPED:
                # a UR driver says when the stop came from a target beyond the arm's reach
                why = getattr(self.robot, "stop_reason", lambda: None)()
                raise RobotStopped(f"robot went into {st.state.value} during {what}"
                                   + (f": {why}" if why else ""), device=self.robot.name)
            if st.state == RobotState.DISCONNECTED:
                raise RobotConnectionError(f"robot link lost during {what}",
                                           device=self.robot.name)
            moving = self.robot.is_moving()
            if not moving:
                if self._arrived(target):
                    return True
                still_since = still_since or time.monotonic()
                if time.monotonic() - still_since > 0.5:
                    raise _StoppedShort()
            else:
                still_since = None
            if time.monotonic() - t0 > limit_s:
                self._stop_robot()
                raise RobotError(f"{what}: not at the target after {limit_s:.1f} s",
                                 device=self.robot.name)
            time.sleep(self.poll_s)

    def _stop_robot(self) -> None:
        try:
            self.robot.stop()
        except (RobotError, OSError) as exc:
            log.warning("stopping the robot failed: %s", exc)
