"""Run-time plumbing of a cycle: the cancel/hold token, NG results, the worker.

The PLC loop thread owns the state machine; recipe steps run in a worker
thread (:class:`Worker`).  The loop pre-empts a step through the
:class:`CancelToken`: ``cancel()`` (a fault or an abort: the step stops the
robot and raises :class:`CycleCancelled` at its next check, within one
motion poll of ~5 ms) or ``request_hold()`` (STOP: the robot is stopped and
the step waits at :meth:`CancelToken.checkpoint` until ``release_hold()``).
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

log = logging.getLogger(__name__)

#: the longest cancel() waits for a motion command being sent (the driver's own call
#: deadline bounds a send; past this the flag is set anyway and the worker's poll stops it)
GATE_WAIT_S = 2.0


class CycleNg(Exception):
    """A cycle that ends NG (a result, not a fault): ``code`` is a RESULT_CODE."""

    def __init__(self, code: int, message: str):
        super().__init__(message)
        self.code = int(code)
        self.message = message


class CycleCancelled(Exception):
    """Raised in the worker when the loop cancelled the running job."""


class CancelToken:
    """Cancel / hold flags shared by the loop (writer) and the worker (reader)."""

    def __init__(self):
        self._cancel = threading.Event()
        self._hold = threading.Event()
        self._held = threading.Event()
        self._wake = threading.Event()
        # held by the worker while it checks the token and sends a motion command, and
        # by cancel(): once cancel() returns, no new motion command leaves the worker (a
        # check followed by a send is otherwise a window in which a fault is missed)
        self._gate = threading.Lock()
        self.reason = ""

    # -- loop side ---------------------------------------------------------------------
    def cancel(self, reason: str) -> None:
        got = self._gate.acquire(timeout=GATE_WAIT_S)   # a send is one short request
        try:
            self.reason = reason
            self._cancel.set()
            self._wake.set()
        finally:
            if got:
                self._gate.release()
        if not got:
            log.error("cancel: a motion command still being sent after %.1f s", GATE_WAIT_S)

    def request_hold(self) -> None:
        self._hold.set()
        self._wake.set()

    def release_hold(self) -> None:
        self._hold.clear()
        self._wake.set()

    @property
    def held(self) -> bool:
        """True while the worker is parked at a checkpoint with motion stopped."""
        return self._held.is_set()

    # -- worker side ------------------------------------------------------------------
    @property
    def cancelled(self) -> bool:
        return self._cancel.is_set()

    @property
    def hold_requested(self) -> bool:
        return self._hold.is_set()

    def check(self) -> None:
        """Raise :class:`CycleCancelled` if the loop cancelled the job."""
        if self._cancel.is_set():
            raise CycleCancelled(self.reason or "cancelled")

    @contextlib.contextmanager
    def sending(self):
        """Around a motion command: raise :class:`CycleCancelled` if cancelled, and keep
        :meth:`cancel` waiting until the command is out (then the worker's next poll
        stops it), so a command is never sent after the cancel."""
        with self._gate:
            self.check()
            yield

    def checkpoint(self) -> None:
        """Between steps: raise if cancelled; park here while a hold is requested."""
        self.check()
        if self._hold.is_set():
            self._held.set()
            try:
                while self._hold.is_set() and not self._cancel.is_set():
                    self._wake.wait(0.05)
                    self._wake.clear()
            finally:
                self._held.clear()
            self.check()

    def sleep(self, seconds: float) -> None:
        """Sleep ``seconds`` but wake (and raise) at once when cancelled."""
        deadline = time.monotonic() + max(0.0, seconds)
        while True:
            self.check()
            left = deadline - time.monotonic()
            if left <= 0:
                return
            self._cancel.wait(min(left, 0.01))


@dataclass
class JobResult:
    """What a worker job left: its return value or the exception it raised."""

    value: Any = None
    error: BaseException | None = None
    t_start: float = 0.0
    t_end: float = 0.0


class Worker:
    """One job (a cycle, a reset, a clear) in its own daemon thread."""

    def __init__(self, name: str, func: Callable[[CancelToken], Any],
                 on_done: Callable[[], Any] | None = None):
        self.name = name
        self._on_done = on_done
        self.token = CancelToken()
        self.result = JobResult()
        self._func = func
        self._thread = threading.Thread(target=self._run, name=f"cell-{name}", daemon=True)

    def start(self) -> "Worker":
        self.result.t_start = time.monotonic()
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            self.result.value = self._func(self.token)
        except BaseException as exc:  # handed to the loop, which turns it into a fault
            if not isinstance(exc, (CycleCancelled,)):
                log.debug("job %s ended by %r", self.name, exc, exc_info=True)
            self.result.error = exc
        finally:
            self.result.t_end = time.monotonic()
            if self._on_done is not None:
                self._on_done()

    @property
    def done(self) -> bool:
        return not self._thread.is_alive() and self.result.t_end > 0

    def join(self, timeout_s: float) -> bool:
        self._thread.join(timeout_s)
        return not self._thread.is_alive()


@dataclass
class StepRecord:
    name: str
    t_start: float          # time.time()
    t_end: float
    outcome: str = "ok"     # ok | ng | fault | cancelled


@dataclass
class CycleOutcome:
    """What a recipe run produced (the loop turns it into PLC registers)."""

    result_code: int = 0
    message: str = ""
    x_mm: float = 0.0
    y_mm: float = 0.0
    theta_deg: float = 0.0
    iterations: int = 0
    residual_mm: float = 0.0
    residual_deg: float = 0.0
    parts_found: int = 0
    parts_upper: int = 0
    vision_ms: float = 0.0
    motion_s: float = 0.0
    extra: dict = field(default_factory=dict)
