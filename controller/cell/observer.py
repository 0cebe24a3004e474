"""What the cell publishes: the cycle report and the observers that are told.

A :class:`CellObserver` is told, from the controller's PLC loop thread, when
the outer state changes, when the unit mode (the PLC's AUTO) changes, when the PLC
requests a cycle, when a cycle ends (with its frames), when a fault is raised, when a
local command (an operator screen's button) was decided and when the run ends; and,
from the thread that grabbed it (the cycle worker, a camera thread, the live view), each
frame a camera gave with what vision found in it.  An operator screen
(HMI), an OPC UA server or a recorder subscribes with
:meth:`controller.cell.controller.CellController.add_observer` (or
``CellSession(observers=[...])``).  Every method must return at once: an
observer that does I/O queues the work to its own thread.  An observer that
raises is logged and the cell goes on; observers never drive the cell (every
action goes through the PLC or the controller's own rules).

    class Printer(CellObserver):
        def cycle_finished(self, report, frames):
            print(report.cycle, report.result, sorted(frames))
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

from controller.cell.runtime import CycleOutcome

log = logging.getLogger(__name__)


@dataclass
class CycleReport:
    """One requested cycle as the cell saw it (``cellctl run --json`` is built from it)."""

    cycle: int
    seq: int
    recipe: str
    product: str
    result: str = "running"          # ok | ng | fault
    result_code: int = 0
    fault_code: int = 0
    message: str = ""
    cycle_s: float = 0.0
    outcome: CycleOutcome | None = None
    log_id: int | None = None
    t_request: float = 0.0           # monotonic
    t_wall: float = field(default_factory=time.time)
    finished: bool = False


class CellObserver:
    """Base of the cell's observers: every method a no-op (override what you need)."""

    def state_changed(self, state: str, packml: int) -> None:
        """The outer machine entered ``state`` (PackML number ``packml``)."""

    def mode_changed(self, mode: str) -> None:
        """The unit mode changed: ``"AUTO"`` while the PLC gives AUTO over a live link,
        ``"MAINTENANCE"`` otherwise (told once at the first PLC poll, then on each change)."""

    def cycle_started(self, report: CycleReport) -> None:
        """The PLC requested a cycle (called before the request is checked)."""

    def cycle_finished(self, report: CycleReport, frames: dict) -> None:
        """A cycle ended (ok, ng or fault); ``frames``: camera name -> last Frame."""

    def fault(self, code: int, message: str) -> None:
        """A fault was raised (FAULT_CODE ``code``)."""

    def frame_grabbed(self, camera: str, frame, overlay: dict | None) -> None:
        """Camera ``camera`` gave ``frame`` (a :class:`~controller.devices.base.Frame`).

        ``overlay``: what vision found in it, JSON-able, in the frame's pixels (x right,
        y down; a positive angle turns +x toward +y): ``{"recipe", "step", ...}`` as the
        recipe publishes it (docs/HMI.md, "Overlays"), or None for a live-view frame that
        no vision step looked at.  Called from the grabbing thread: keep a reference,
        never process the image here.
        """

    def command_done(self, entry: dict) -> None:
        """A local command was decided: ``{"command", "user", "accepted", "message", ...}``
        (:mod:`controller.cell.commands`)."""

    def run_ended(self, summary: dict) -> None:
        """The controller stopped (:meth:`CellController.finish`'s summary)."""


class Callbacks(CellObserver):
    """The plain ``on_cycle`` / ``on_cycle_start`` callables as an observer."""

    def __init__(self, on_cycle=None, on_cycle_start=None):
        self.on_cycle, self.on_cycle_start = on_cycle, on_cycle_start

    def cycle_started(self, report: CycleReport) -> None:
        if self.on_cycle_start is not None:
            self.on_cycle_start(report)

    def cycle_finished(self, report: CycleReport, frames: dict) -> None:
        if self.on_cycle is not None:
            self.on_cycle(report)


def notify(observers, method: str, *args) -> None:
    """Call ``method`` on every observer; one that raises is logged, never propagated."""
    for obs in list(observers):
        try:
            getattr(obs, method)(*args)
        except Exception:  # an observer must not stop the cell
            log.exception("observer %s.%s failed", type(obs).__name__, method)
