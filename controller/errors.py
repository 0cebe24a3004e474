"""The one error tree of cellctl.

Every error the project raises on purpose derives from :class:`CellError`.
Errors carry context (``device``, ``state``, ``request``) so that the CLI and
the cycle log can say *what* failed *where* without a traceback.  I/O errors
also derive from the matching builtin (``OSError``, ``TimeoutError``,
``ConnectionError``, ``ValueError``) so generic handlers keep working.

Each error also names the PLC ``fault_code`` it maps to (see
``docs/PLC_INTERFACE.md``, FAULT_CODE register); 0 means "not a fault by
itself" (for example a vision miss, which is an NG result, not a fault).
"""

from __future__ import annotations


class CellError(Exception):
    """Root of all cellctl errors.

    Parameters
    ----------
    message : str
        What went wrong, in words an operator can act on.
    device : str, optional
        The device (name or URL) involved.
    state : str, optional
        The cell or device state when it happened.
    request : str, optional
        What was being asked when it happened.
    """

    fault_code: int = 9  # internal error unless a subclass says otherwise

    def __init__(self, message: str, *, device: str | None = None,
                 state: str | None = None, request: str | None = None):
        super().__init__(message)
        self.message = message
        self.device = device
        self.state = state
        self.request = request

    def __str__(self) -> str:
        parts = [self.message]
        ctx = [f"{k}={v}" for k, v in (("device", self.device), ("state", self.state),
                                        ("request", self.request)) if v]
        if ctx:
            parts.append(f"({', '.join(ctx)})")
        return " ".join(parts)


class ConfigError(CellError, ValueError):
    """A configuration file or option is malformed.

    ``path`` and ``key`` name the file and the dotted key at fault.
    """

    def __init__(self, message: str, *, path: str | None = None, key: str | None = None,
                 **kw):
        where = ":".join(p for p in (path, key) if p)
        super().__init__(f"{where}: {message}" if where else message, **kw)
        self.path = path
        self.key = key


class DeviceError(CellError, OSError):
    """A device failed to do what was asked."""


class DeviceTimeout(DeviceError, TimeoutError):
    """A device did not answer in time."""


class DeviceConnectionError(DeviceError, ConnectionError):
    """A device link could not be opened or was lost."""


# -- robot -------------------------------------------------------------------
class RobotError(DeviceError):
    fault_code = 3


class RobotConnectionError(RobotError, DeviceConnectionError):
    """The robot link is lost (fault 3)."""
    fault_code = 3


class RobotStopped(RobotError):
    """The robot is in protective or emergency stop (fault 2)."""
    fault_code = 2


class MotionLimitError(CellError, ValueError):
    """A commanded motion lies outside the workspace or per-move limits (fault 7).

    Raised *before* anything is sent to the robot.
    """
    fault_code = 7


# -- PLC ----------------------------------------------------------------------
class PlcError(DeviceError):
    fault_code = 1


class PlcConnectionError(PlcError, DeviceConnectionError):
    """The Modbus link to/from the PLC is lost (fault 1 when it lasts)."""
    fault_code = 1


class HandshakeError(CellError):
    """The PLC broke the handshake of PLC_INTERFACE.md (fault 8)."""
    fault_code = 8


# -- camera / light ------------------------------------------------------------
class CameraError(DeviceError):
    fault_code = 4


class CameraTimeout(CameraError, DeviceTimeout):
    """No frame within the grab timeout (fault 4 after retries)."""
    fault_code = 4


class FrameError(CameraError, ValueError):
    """A frame arrived but is corrupt or unreadable (retried, then fault 4)."""
    fault_code = 4


class LightError(DeviceError):
    fault_code = 4


class LightTimeout(LightError, DeviceTimeout):
    """The light controller did not answer in time (fault 4, like a camera)."""
    fault_code = 4


# -- vision ---------------------------------------------------------------------
class VisionError(CellError):
    fault_code = 9


class ImageError(VisionError, ValueError):
    """An input image has the wrong dtype, channels, size or content."""


class ModelError(VisionError, ValueError):
    """A vision model file is missing, of another version, or damaged."""


# -- calibration ----------------------------------------------------------------
class CalibrationError(CellError, ValueError):
    """Calibration missing, damaged, mismatched, or a fit that failed (fault 5)."""
    fault_code = 5


class CycleTimeout(CellError, TimeoutError):
    """The cycle ran past its timeout (fault 6)."""
    fault_code = 6
