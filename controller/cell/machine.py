"""The cell's outer state machine, after PackML (ISA-TR88.00.02).

One :class:`transitions.Machine` holds the outer states; their PackML numbers
go to the PLC's STATE register (HR 29).  The machine is *passive*: only the
controller's PLC loop thread fires its triggers (one thread, no locks); what
happens in a state is done by the loop (:mod:`controller.cell.controller`).
Execute holds the recipe's sub-states, which are separate small machines run
by the cycle worker (:mod:`controller.cell.recipe`); the diagram
(:mod:`controller.cell.diagram`) nests them inside Execute.

PackML mapping used here (documented in docs/CONTROLLER.md)::

    Stopped --reset--> Resetting --reset_done--> Idle --start--> Starting
    Starting --started--> Execute --complete--> Completing --completed--> Complete
    Complete --ack--> Resetting            (the PLC's RESULT_ACK)
    Execute --hold--> Holding --held--> Held --unhold--> Unholding --unheld--> Execute
    Idle/Resetting/Starting --stop--> Stopping --stopped--> Stopped
    any but Aborting/Aborted --abort--> Aborting --aborted--> Aborted
    Aborted --clear--> Clearing --cleared--> Stopped   (--clear_failed--> Aborted)
"""

from __future__ import annotations

from transitions import Machine

from controller.plc_map import PackMLState

#: outer states in diagram order, with their PackML numbers
STATE_NUMBERS: dict[str, int] = {
    "Stopped": int(PackMLState.STOPPED),
    "Resetting": int(PackMLState.RESETTING),
    "Idle": int(PackMLState.IDLE),
    "Starting": int(PackMLState.STARTING),
    "Execute": int(PackMLState.EXECUTE),
    "Holding": int(PackMLState.HOLDING),
    "Held": int(PackMLState.HELD),
    "Unholding": int(PackMLState.UNHOLDING),
    "Completing": int(PackMLState.COMPLETING),
    "Complete": int(PackMLState.COMPLETE),
    "Stopping": int(PackMLState.STOPPING),
    "Aborting": int(PackMLState.ABORTING),
    "Aborted": int(PackMLState.ABORTED),
    "Clearing": int(PackMLState.CLEARING),
}

STATES = list(STATE_NUMBERS)

_ABORTABLE = [s for s in STATES if s not in ("Aborting", "Aborted")]

#: (trigger, source(s), dest) - the whole outer machine
TRANSITIONS: list[dict] = [
    {"trigger": "reset", "source": "Stopped", "dest": "Resetting"},
    {"trigger": "reset_done", "source": "Resetting", "dest": "Idle"},
    {"trigger": "start", "source": "Idle", "dest": "Starting"},
    {"trigger": "started", "source": "Starting", "dest": "Execute"},
    {"trigger": "complete", "source": "Execute", "dest": "Completing"},
    {"trigger": "completed", "source": "Completing", "dest": "Complete"},
    {"trigger": "ack", "source": "Complete", "dest": "Resetting"},
    {"trigger": "hold", "source": "Execute", "dest": "Holding"},
    {"trigger": "held", "source": "Holding", "dest": "Held"},
    {"trigger": "unhold", "source": "Held", "dest": "Unholding"},
    {"trigger": "unheld", "source": "Unholding", "dest": "Execute"},
    {"trigger": "stop", "source": ["Idle", "Resetting", "Starting"], "dest": "Stopping"},
    {"trigger": "stopped", "source": "Stopping", "dest": "Stopped"},
    {"trigger": "abort", "source": _ABORTABLE, "dest": "Aborting"},
    {"trigger": "aborted", "source": "Aborting", "dest": "Aborted"},
    {"trigger": "clear", "source": "Aborted", "dest": "Clearing"},
    {"trigger": "cleared", "source": "Clearing", "dest": "Stopped"},
    {"trigger": "clear_failed", "source": "Clearing", "dest": "Aborted"},
]

INITIAL = "Stopped"


class CellModel:
    """The model object the outer machine drives (``state``, triggers)."""

    state: str

    @property
    def packml(self) -> int:
        """PackML number of the current state (the STATE register)."""
        return STATE_NUMBERS[self.state]


def build_machine(model: object | None = None) -> tuple[object, Machine]:
    """Build the outer machine on ``model`` (a new :class:`CellModel` if None).

    Returns ``(model, machine)``; the model starts in ``Stopped`` and gets a
    method per trigger (``model.reset()``, ``model.may_reset()``...).
    Invalid triggers raise :class:`transitions.MachineError`; the controller
    only fires triggers it checked with ``may_*``.
    """
    model = CellModel() if model is None else model
    machine = Machine(model=model, states=STATES, transitions=TRANSITIONS, initial=INITIAL,
                      auto_transitions=False, send_event=False, queued=False)
    return model, machine
