"""Recipe runner: the Execute state's sub-states, one small machine per recipe.

A recipe declares its steps (``STEPS``, first is the entry, ``"done"`` the
exit) and the transitions between them (``TRANSITIONS``); each step ``s`` is
a method ``do_s(ctx) -> trigger``.  A step that raises :class:`CycleNg` fires
the ``ng`` trigger from that step (every step that can end NG declares it:
e.g. an NG with the plate in the gripper goes through ``return_part``).  Any
other exception leaves the recipe: the loop turns it into a fault.  The
runner passes the cancel token's checkpoint between steps (STOP parks here)
and records each step's timestamps for the cycle log.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

from transitions import Machine

from controller.cell.runtime import CancelToken, CycleNg, CycleOutcome, StepRecord

log = logging.getLogger(__name__)


@dataclass
class CycleContext:
    """Everything one cycle's steps see.

    devices: ``motion`` (the guarded robot), ``cameras`` (name -> grabber),
    ``light``; ``calibration`` for this product; ``cfg`` the whole config;
    ``product`` the product key; ``log`` (a per-cycle recorder, may be None);
    ``on_frame(camera, frame, overlay)`` tells the cell's observers what a vision
    step saw (:meth:`publish`; None: nobody listens).
    """

    cfg: dict
    token: CancelToken
    motion: Any
    cameras: Any
    light: Any
    calibration: Any
    product: str
    seq: int
    recorder: Any = None
    outcome: CycleOutcome = field(default_factory=CycleOutcome)
    steps: list[StepRecord] = field(default_factory=list)
    ng: CycleNg | None = None
    frames: dict = field(default_factory=dict)      # last frame per camera (NG images)
    state: dict = field(default_factory=dict)       # recipe scratch space
    on_frame: Any = None

    def publish(self, camera: str, frame, overlay: dict) -> None:
        """Tell the observers (an operator screen) that ``camera``'s ``frame`` showed
        ``overlay`` (JSON-able, frame pixels; see
        :meth:`controller.cell.observer.CellObserver.frame_grabbed`).  Returns at once."""
        if self.on_frame is not None and frame is not None:
            self.on_frame(camera, frame, overlay)


class Recipe:
    """Base class; subclasses set NAME, NUMBER, STEPS, TRANSITIONS, do_<step>."""

    NAME = "recipe"
    NUMBER = 0
    STEPS: tuple[str, ...] = ("done",)
    TRANSITIONS: list[dict] = []
    #: products this recipe accepts besides its configured ones (PRODUCT numbers)
    step: str

    def __init__(self):
        self.machine = Machine(model=self, states=list(self.STEPS),
                               transitions=self.TRANSITIONS, initial=self.STEPS[0],
                               auto_transitions=False, model_attribute="step")

    # -- products -------------------------------------------------------------------------
    def product_key(self, cfg: dict, product: int) -> str:
        """The product key for PLC PRODUCT ``product``; raise KeyError if unknown."""
        raise KeyError(product)

    def known_products(self, cfg: dict) -> list[str]:
        """PLC PRODUCT numbers this recipe accepts (for messages)."""
        return []

    def calibration_path(self, cfg: dict, product: str, store):
        """The calibration file this product needs (default: the cell's)."""
        return store.path_for("")

    def not_ready(self, cfg: dict, product: str) -> CycleNg | None:
        """Why a cycle of ``product`` cannot run (a model not taught or not loading), as
        the NG it then ends with before any motion; None when it can run.  Asked at
        start (the session reports each product once) and when the PLC requests one."""
        return None

    def prepare(self, cfg: dict) -> list[str]:
        """Check config (raise ConfigError) and load models before the first cycle;
        returns what is not ready yet (a cycle of that recipe will then fault)."""
        return []

    def warm_up(self, cfg: dict) -> None:
        """Start, in the background, what the first cycle would otherwise wait for."""

    def close(self) -> None:
        """Release what the recipe holds between cycles (worker processes); idempotent."""

    # -- the run ------------------------------------------------------------------------------
    def run(self, ctx: CycleContext) -> CycleOutcome:
        self.machine.set_state(self.STEPS[0])
        while self.step != "done":
            ctx.token.checkpoint()
            name = self.step
            if ctx.recorder is not None:
                ctx.recorder.step_started(name)
            t0 = time.time()
            outcome = "ok"
            try:
                trigger = getattr(self, f"do_{name}")(ctx)
            except CycleNg as ng:
                outcome = "ng"
                if ctx.ng is None:
                    ctx.ng = ng
                    ctx.outcome.result_code = ng.code
                    ctx.outcome.message = ng.message
                trigger = "ng"
            except BaseException:
                ctx.steps.append(StepRecord(name, t0, time.time(), "fault"))
                if ctx.recorder is not None:
                    ctx.recorder.step(ctx.steps[-1])
                raise
            ctx.steps.append(StepRecord(name, t0, time.time(), outcome))
            if ctx.recorder is not None:
                ctx.recorder.step(ctx.steps[-1])
            self.trigger(trigger)
        if ctx.ng is None:
            ctx.outcome.result_code = 1
        step_s: dict[str, float] = {}
        for rec in ctx.steps:
            step_s[rec.name] = step_s.get(rec.name, 0.0) + rec.t_end - rec.t_start
        ctx.outcome.extra["step_s"] = {k: round(v, 4) for k, v in step_s.items()}
        return ctx.outcome

    def return_held_part(self, ctx: CycleContext) -> None:
        """Reset policy for a part still held after a fault (see docs/CONTROLLER.md)."""
