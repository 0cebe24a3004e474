"""Local commands (an operator screen's buttons) and the one rule of what they may do.

The line PLC is the master of the line (docs/PLC.md): the screen adds requests the
PLC could make through its CMD bits, never more.  Every local command goes through
:meth:`LocalCommands.submit` (any thread); the controller's PLC loop decides and
carries it out in its own tick (:meth:`LocalCommands.apply`), through the paths the
PLC's bits take: the screen's Stop is the PLC's STOP (a cycle in progress holds with
the robot stopped, between cycles the cell goes to Stopped), its Reset the PLC's
FAULT_RESET (Clearing, when the PLC link and heartbeat are healthy).  Nothing the
screen does starts motion by itself: after any of its commands the cell moves only
while the PLC gives AUTO, except the engineer's calibration verify, which runs only in
maintenance (the PLC's AUTO off, the cell Stopped).  The table :data:`RULES` is the
rule; docs/HMI.md prints it.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from dataclasses import dataclass

from controller import plc_map as pm

log = logging.getLogger(__name__)

ROLES = ("operator", "engineer")
ROLE_RANK = {"operator": 1, "engineer": 2}
_IN_CYCLE = ("Starting", "Execute", "Holding", "Held", "Unholding")


@dataclass(frozen=True)
class Rule:
    """Who may give a command and in which mode (AUTO: the PLC's AUTO bit set)."""

    role: str
    in_auto: bool
    in_maintenance: bool
    what: str


RULES: dict[str, Rule] = {
    "stop": Rule("operator", True, True,
                 "as the PLC's STOP: a cycle in progress holds (robot stopped), between "
                 "cycles the cell goes to Stopped; latched until Unhold or Reset"),
    "hold": Rule("operator", True, True,
                 "a running cycle holds (robot stopped, cycle timeout paused) until Unhold"),
    "unhold": Rule("operator", True, True,
                   "releases the screen's own hold or stop; the cycle goes on only while the "
                   "PLC gives AUTO and no STOP"),
    "reset": Rule("operator", True, True,
                  "Aborted: Clearing, the path of the PLC's FAULT_RESET (the PLC link and "
                  "heartbeat must be healthy); Stopped by the screen: releases that stop"),
    "ack": Rule("operator", True, True, "acknowledges an alarm (changes nothing in the cell)"),
    "reset_counts": Rule("operator", True, True,
                         "starts the screen's 'since reset' counters anew (changes nothing "
                         "in the cell)"),
    "verify": Rule("engineer", False, True,
                   "calibration verify: the robot takes a plate under the DP cameras and "
                   "measures its corner at a few poses (cell Stopped, no job running)"),
    "select_recipe": Rule("engineer", False, True,
                          "the recipe used when the PLC sends RECIPE 0 (none chosen)"),
    "select_product": Rule("engineer", False, True,
                           "the DP product used when the PLC sends PRODUCT 0"),
}


class CommandRefused(Exception):
    """A local command the rule does not allow now; ``status``: 403 (role) or 409 (state)."""

    def __init__(self, message: str, status: int = 409):
        super().__init__(message)
        self.message, self.status = message, int(status)


@dataclass
class _Pending:
    command: str
    user: str
    args: dict
    done: threading.Event
    result: dict | None = None


class LocalCommands:
    """The controller's entry point for local commands (``controller.local``)."""

    def __init__(self, controller):
        self.ctl = controller
        self._q: queue.Queue[_Pending] = queue.Queue(maxsize=32)
        self.stop_latched = False        # the screen's Stop (acts as the PLC's STOP)
        self.hold_latched = False        # the screen's Hold
        self.selected_recipe: int | None = None
        self.selected_product: str | None = None
        self.verify_result: dict | None = None
        self.verifying = False

    # -- any thread -----------------------------------------------------------------------
    def submit(self, command: str, user: str, role: str, args: dict | None = None,
               timeout_s: float = 3.0) -> dict:
        """Give ``command`` as ``user`` (``role``); returns the decision
        ``{"command", "user", "accepted", "message", "state", "at"}`` or raises
        :class:`CommandRefused` (403: the role may not; 409: not now, and why)."""
        rule = RULES.get(command)
        if rule is None:
            raise CommandRefused(f"unknown command {command!r} (known: {', '.join(RULES)})",
                                 404)
        if ROLE_RANK.get(role, 0) < ROLE_RANK[rule.role]:
            res = self._entry(command, user, False, f"{command} needs the {rule.role} role "
                              f"({user} is {role or 'not logged in'})", args)
            self._tell(res)
            raise CommandRefused(res["message"], 403)
        p = _Pending(command, user, dict(args or {}), threading.Event())
        try:
            self._q.put_nowait(p)
        except queue.Full:
            raise CommandRefused("the controller is busy with other commands; try again",
                                 409) from None
        self.ctl.wake()
        if not p.done.wait(timeout_s):
            raise CommandRefused("the controller did not answer (its loop is not running)", 409)
        if not p.result["accepted"]:
            raise CommandRefused(p.result["message"], 409)
        return p.result

    @property
    def holding(self) -> bool:
        """The screen holds or stops the cell now (the loop reads this as a STOP)."""
        return self.stop_latched or self.hold_latched

    # -- the PLC loop thread ----------------------------------------------------------------
    def apply(self, now: float) -> None:
        """Decide and carry out the queued commands (called at the start of each tick)."""
        while True:
            try:
                p = self._q.get_nowait()
            except queue.Empty:
                return
            try:
                ok, msg = self._decide(p)
            except Exception as exc:  # a command must never take the loop down
                log.exception("local command %s failed", p.command)
                ok, msg = False, f"{p.command} failed: {type(exc).__name__}: {exc}"
            p.result = self._entry(p.command, p.user, ok, msg, p.args)
            log.info("local command %s by %s: %s (%s)", p.command, p.user,
                     "accepted" if ok else "refused", msg)
            self._tell(p.result)
            p.done.set()

    def _entry(self, command, user, accepted, message, args) -> dict:
        return {"command": command, "user": user, "accepted": bool(accepted),
                "message": message, "state": self.ctl.state, "args": dict(args or {}),
                "at": time.time()}

    def _tell(self, entry: dict) -> None:
        from controller.cell.observer import notify
        notify(self.ctl.observers, "command_done", entry)

    @property
    def in_auto(self) -> bool:
        inp = self.ctl.inp
        return bool(inp.link_ok and inp.level(pm.Cmd.AUTO))

    def _decide(self, p: _Pending) -> tuple[bool, str]:
        rule, ctl, state = RULES[p.command], self.ctl, self.ctl.state
        if self.in_auto and not rule.in_auto:
            return False, (f"{p.command} is for maintenance only: the PLC has the cell in "
                           "AUTO (the PLC drops AUTO for maintenance)")
        return getattr(self, f"_do_{p.command}")(p, state)

    def _do_stop(self, p, state):
        if self.stop_latched:
            return True, "already stopped by the screen"
        self.stop_latched = True
        if state in _IN_CYCLE:
            return True, "stop: the cycle holds (robot stopped); Unhold resumes it"
        return True, "stop: the cell goes to Stopped; Reset releases it"

    def _do_hold(self, p, state):
        if state not in ("Starting", "Execute", "Unholding"):
            return False, f"nothing to hold: no cycle is running (cell {state})"
        self.hold_latched = True
        return True, "hold: the cycle holds (robot stopped, cycle timeout paused)"

    def _do_unhold(self, p, state):
        if not self.holding:
            return False, "the screen holds nothing (a hold by the PLC is the PLC's to release)"
        self.stop_latched = self.hold_latched = False
        why = self.ctl.inp.not_ready_reason(calibrated=True) if not self.ctl.auto_from_plc() \
            else ""
        return True, ("released" + (f"; the PLC still holds the cell ({why})" if why else ""))

    def _do_reset(self, p, state):
        ctl = self.ctl
        if state == "Aborted":
            if not (ctl.inp.link_ok and ctl.inp.heartbeat_ok):
                return False, ("a fault reset needs a live PLC (link up, heartbeat changing): "
                               + (ctl.inp.link_error or
                                  f"heartbeat unchanged for {ctl.inp.heartbeat_age_s:.1f} s"))
            ctl.request_fault_reset()
            return True, f"clearing fault {ctl.fault_code}"
        if state == "Clearing":
            return False, "already clearing"
        if self.stop_latched:
            self.stop_latched = self.hold_latched = False
            return True, "released the screen's stop; the cell resets while the PLC gives AUTO"
        return False, f"nothing to reset: the cell is {state} and not faulted"

    def _do_ack(self, p, state):
        alarm = p.args.get("alarm")
        if not (alarm == "all" or (isinstance(alarm, int) and not isinstance(alarm, bool)
                                   and alarm > 0)):
            return False, "ack needs {\"alarm\": ID} (a positive integer) or {\"alarm\": \"all\"}"
        return True, f"alarm {alarm} acknowledged"

    def _do_reset_counts(self, p, state):
        return True, "counters reset"

    def _do_verify(self, p, state):
        from controller.cell.verify import start_verify
        if state != "Stopped" or self.verifying or (ctl_w := self.ctl.worker) is not None \
                and not ctl_w.done:
            return False, f"verify needs the cell Stopped with no job running (cell {state})"
        if self.ctl.robot is None:
            return False, "verify needs the robot"
        err = start_verify(self.ctl, self, p.user)
        if err:
            return False, err
        self.verifying = True
        return True, "calibration verify started (the robot moves)"

    def _do_select_recipe(self, p, state):
        value = p.args.get("recipe")
        by_name = {r.NAME: n for n, r in self.ctl.recipes.items()}
        number = by_name.get(value, value if isinstance(value, int) else None)
        if number not in self.ctl.recipes:
            return False, (f"unknown recipe {value!r} (known: "
                           f"{', '.join(sorted(by_name))})")
        self.selected_recipe = int(number)
        return True, f"recipe {self.ctl.recipes[number].NAME} for RECIPE 0"

    def _do_select_product(self, p, state):
        value = p.args.get("product")
        known = sorted(self.ctl.cfg["dp"]["products"])
        if not isinstance(value, str) or value not in known:
            return False, f"unknown product {value!r} (known: {', '.join(known)})"
        self.selected_product = value
        return True, f"product {value} for PRODUCT 0"

    # -- what the controller asks ----------------------------------------------------------------
    def recipe_number(self, plc_recipe: int) -> int:
        """The recipe a PLC RECIPE stands for: 0 (none chosen) takes the screen's choice."""
        if plc_recipe == 0 and self.selected_recipe is not None:
            return self.selected_recipe
        return plc_recipe

    def product_key(self, recipe, plc_product: int) -> str:
        """The product key (KeyError if unknown); PRODUCT 0 of DP takes the screen's choice."""
        if plc_product == 0 and self.selected_product is not None and recipe.NAME == "dp":
            return self.selected_product
        return recipe.product_key(self.ctl.cfg, plc_product)

    def maintenance_busy(self) -> bool:
        """In Stopped: True while the verify job runs (cancelled when the PLC sets AUTO or
        the run ends); its result is collected when it ends."""
        w = self.ctl.worker
        if w is None or w.name != "verify":
            return False
        if not w.done:
            if self.in_auto or self.ctl.finishing:
                w.token.cancel("the PLC set AUTO (or the run ends): maintenance stops")
            return True
        self.ctl.worker = None
        self.verifying = False
        from controller.cell.verify import finish_verify
        finish_verify(self.ctl, self, w)
        return False
