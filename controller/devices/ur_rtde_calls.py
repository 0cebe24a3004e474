"""Guards around ur_rtde calls: a deadline for calls that can hang, and clients kept alive.

ur_rtde 1.6.5 blocks for good in a control call made into a silent link, and
aborts the process when some clients are destroyed after the robot closed
their socket (docs/RELIABILITY.md bug 3, docs/UR_EMULATOR.md).  The driver
(:mod:`controller.devices.robot_ur`) runs such calls in a :class:`BoundedCall`
and hands clients it must give up to :func:`keep_alive`.
"""

from __future__ import annotations

import ctypes
import logging
import threading

log = logging.getLogger(__name__)

_LEAKED: list = []        # (client, call) pairs given up, never destroyed


class BoundedCall:
    """Run one ur_rtde call in a daemon thread so the caller can stop waiting for it.

    ur_rtde's methods release the GIL, so a call blocked in C++ does not block
    Python.  (Its constructors hold the GIL: they are not run this way.)"""

    def __init__(self, what: str, fn):
        self._fn, self._done = fn, threading.Event()
        self._value = self._exc = None
        self.thread = threading.Thread(target=self._run, name=what, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            self._value = self._fn()
        except BaseException as exc:  # noqa: BLE001 - handed to the waiting caller
            self._exc = exc
        finally:
            self._fn = None
            self._done.set()

    def wait(self, timeout_s: float) -> bool:
        return self._done.wait(timeout_s)

    def result(self):
        if self._exc is not None:
            raise self._exc
        return self._value


def keep_alive(obj, call: BoundedCall | None = None) -> None:
    """Keep an abandoned ur_rtde client alive for the life of the process.

    Destroying one whose call is still blocked, or whose socket the robot closed,
    runs its C++ destructor (disconnect on a dead socket, join of a blocked
    thread) and can hang or abort the process (ur_rtde 1.6.5).  A few kB per
    lost link is the price; ``UrRobot.abandoned_calls`` counts them."""
    ctypes.pythonapi.Py_IncRef(ctypes.py_object(obj))
    _LEAKED.append((obj, call))


def dispose_broken_io(io) -> None:
    """Release an RTDEIOInterface whose socket the robot closed.

    ur_rtde 1.6.5 keeps such an interface marked connected; its destructor then
    sends a pause on the dead socket and the C++ exception aborts the process.
    Reconnect it first (the link is back) so it disconnects cleanly; if that is
    impossible, keep it alive for the life of the process instead of crashing.
    """
    try:
        io.reconnect()
        io.disconnect()
        return
    except RuntimeError as exc:
        log.warning("RTDE IO interface could not be released (%s); keeping it", exc)
    keep_alive(io)
