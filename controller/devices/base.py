"""The device Protocols: Robot, PlcLink, Camera, Light.

Each device kind has one small typed Protocol.  Real and simulated backends
implement the same Protocol and are chosen by a URL-like string through
:mod:`controller.devices.registry`; the cell logic never asks which one it has.

Every device has an explicit lifecycle: ``open()`` (connect/configure),
``close()`` (release; idempotent).  Errors come from :mod:`cellctl.errors`.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from calib.geometry import Pose


# -- Robot ------------------------------------------------------------------------
class RobotState(enum.Enum):
    DISCONNECTED = "disconnected"
    IDLE = "idle"                    # connected, program ready, not moving
    MOVING = "moving"
    PROTECTIVE_STOP = "protective_stop"
    EMERGENCY_STOP = "emergency_stop"
    NOT_READY = "not_ready"          # connected but powered off / program not running


@dataclass(frozen=True)
class RobotStatus:
    state: RobotState
    tcp_pose: Pose | None
    joints_rad: tuple[float, ...] | None
    robot_mode: int | None = None
    safety_mode: int | None = None
    digital_out: tuple[bool, ...] = ()


@runtime_checkable
class Robot(Protocol):
    """A 6-axis robot arm with a vacuum gripper on a digital output.

    Poses are TCP poses in the base frame (mm, rotation vector in rad).
    Linear speeds in mm/s and accelerations in mm/s^2; joint speeds in rad/s.
    Motion methods raise :class:`~cellctl.errors.RobotStopped` when the
    robot is (or goes) into protective/emergency stop,
    :class:`~cellctl.errors.RobotConnectionError` when the link is lost and
    :class:`~cellctl.errors.MotionLimitError` (before sending anything) for a
    target outside the configured workspace.
    """

    name: str

    def open(self) -> None: ...
    def close(self) -> None: ...
    def status(self) -> RobotStatus: ...
    def tcp_pose(self) -> Pose: ...
    def move_l(self, target: Pose, speed_mm_s: float = 100.0, accel_mm_s2: float = 500.0,
               asynchronous: bool = False) -> None: ...
    def move_j(self, joints_rad, speed_rad_s: float = 0.5, accel_rad_s2: float = 1.0,
               asynchronous: bool = False) -> None: ...
    def is_moving(self) -> bool: ...
    def wait_motion(self, timeout_s: float) -> None: ...
    def stop(self) -> None: ...
    def set_digital_out(self, pin: int, value: bool) -> None: ...
    def get_digital_out(self, pin: int) -> bool: ...
    def unlock_protective_stop(self) -> None: ...


# -- PLC link -----------------------------------------------------------------------
@runtime_checkable
class PlcLink(Protocol):
    """The register block of docs/PLC.md, seen from the cell.

    Works in both roles (client of the PLC's server, or server for a PLC
    client); the cell code does not know which.  Addresses are 0-based
    holding registers.  ``read_plc_block`` returns HR 0-7 as written by the
    PLC; ``write_cell`` writes cell-owned registers (HR 16-35).
    Raises :class:`~cellctl.errors.PlcConnectionError` while the link is
    down (the backend reconnects with backoff on its own).
    """

    name: str

    def open(self) -> None: ...
    def close(self) -> None: ...
    def read_plc_block(self) -> list[int]: ...
    def read_cell_block(self) -> list[int]: ...
    def write_cell(self, address: int, values: list[int]) -> None: ...


# -- Camera -------------------------------------------------------------------------
@dataclass(frozen=True)
class Frame:
    """One image from a camera.

    image : ndarray (H, W) uint8 gray, or (H, W, 3) uint8 BGR.
    timestamp_s : time.time() when the exposure was taken.
    camera : the camera's name in the config.
    meta : backend-specific extras (file path, sim truth reference...).
    """

    image: np.ndarray
    timestamp_s: float
    camera: str
    meta: dict = field(default_factory=dict)


@runtime_checkable
class Camera(Protocol):
    name: str

    def open(self) -> None: ...
    def close(self) -> None: ...
    def grab(self, timeout_s: float = 2.0) -> Frame: ...


@runtime_checkable
class TriggeredCamera(Camera, Protocol):
    """A camera whose exposure is started apart from the image transfer (an optional
    capability: HALCON's ``grab_image_start`` / ``grab_image_async``, a GenICam
    software trigger and its ExposureEnd).

    ``trigger`` returns when the exposure has ended, so the scene (the robot) may move
    while the frame is read out; ``fetch`` returns that frame.  One frame is in flight
    at a time: a second ``trigger`` drops an unfetched frame.  Use :func:`expose`,
    which falls back to ``grab`` for cameras without the capability.
    """

    def trigger(self, timeout_s: float = 2.0) -> None: ...
    def fetch(self, timeout_s: float = 2.0) -> Frame: ...


@runtime_checkable
class PreviewCamera(Camera, Protocol):
    """A camera that gives display images apart from its inspection images (an optional
    capability, for an operator screen's live view).

    ``preview`` returns a :class:`Frame` for display only (it may be smaller than an
    inspection frame), or None when the camera has no live image (a replay of files).
    It never takes the place of an inspection grab: it does not advance a replay, count
    as a triggered frame or use up what a grab would get, and it may be called from
    another thread while a grab runs.  ``meta["scale"]``: the preview's pixels per
    inspection-frame pixel (1 when not downscaled).  A camera without it is previewed
    by ``grab`` when no cycle uses it (a live camera: every grab is its newest image).
    """

    def preview(self, timeout_s: float = 1.0) -> Frame | None: ...


def expose(camera: Camera, timeout_s: float = 2.0):
    """Expose ``camera`` now; returns a callable that returns the :class:`Frame`.

    When this returns the scene may change: a :class:`TriggeredCamera` has ended its
    exposure (the frame is collected by the callable), any other camera has been
    grabbed whole.  Errors are the camera's (CameraTimeout, FrameError, CameraError),
    from this call or from the callable.
    """
    if isinstance(camera, TriggeredCamera):
        camera.trigger(timeout_s)
        return lambda: camera.fetch(timeout_s)
    frame = camera.grab(timeout_s)
    return lambda: frame


# -- Light ------------------------------------------------------------------------------
@runtime_checkable
class Light(Protocol):
    """A backlight / ring-light controller: level 0-255 per channel (1-based)."""

    name: str

    def open(self) -> None: ...
    def close(self) -> None: ...
    def set_level(self, channel: int, level: int) -> None: ...
    def get_level(self, channel: int) -> int: ...
