"""What the OPC UA server publishes, kept from the cell's observer calls.

:class:`CellTally` is the thin adapter between :class:`~controller.cell.observer.CellObserver`
calls and the address space: the state and the unit mode with the time spent in each,
counts per recipe since the server started and accumulated over the cycle log, the
alarms (active, history, the last stop reason), the last cycle's result and the
machine speed.  Every ``on_*`` method takes a lock, changes a few numbers and returns
(the cell's PLC loop calls them); :meth:`snapshot` is read from the server's thread.

The alarm entries have the field names of the operator screen's status module
(issue 12: ``id, code, text, message, raised_at, acked_at, cleared_at``), so the
counts and alarms can be read from that module's snapshot once it is on main; the
times, the accumulated counts and the speed are this module's own.

Counting: a cycle that ended OK or NG is a processed part, NG a defective one; a
faulted cycle is an alarm, not a part.  The accumulated counts start from the cycle
log's own rows (:func:`counts_from_log`), so they never reset while the log is kept.
"""

from __future__ import annotations

import logging
import sqlite3
import statistics
import threading
import time
from collections import deque
from pathlib import Path

from controller.opcua.model import MODE_OF_CELL, N_MODES, N_STATES, fault_text

log = logging.getLogger(__name__)

FAULTED = ("Aborting", "Aborted", "Clearing")
SPEED_WINDOW_S = 60.0          # CurMachSpeed: parts processed in the last minute
SPEED_CYCLES = 20              # MachSpeed: from the median of the last 20 OK cycle times


def counts_from_log(db_path: str | Path) -> dict[str, dict[str, int]]:
    """``{recipe: {"ok": n, "ng": n, "fault": n}}`` over every row of the cycle log at
    ``db_path`` (read-only; an absent or unreadable log counts nothing, with a warning
    for the unreadable one)."""
    p = Path(db_path)
    if not p.exists():
        return {}
    try:
        con = sqlite3.connect(f"file:{p}?mode=ro", uri=True, timeout=5.0)
        try:
            rows = con.execute("SELECT recipe, status, COUNT(*) FROM cycles "
                               "WHERE status IN ('ok', 'ng', 'fault') "
                               "GROUP BY recipe, status").fetchall()
        finally:
            con.close()
    except sqlite3.Error as exc:
        log.warning("OPC UA: the accumulated counts start at 0: cycle log %s unreadable (%s)",
                    p, exc)
        return {}
    out: dict[str, dict[str, int]] = {}
    for recipe, status, n in rows:
        out.setdefault(str(recipe), {"ok": 0, "ng": 0, "fault": 0})[status] = int(n)
    return out


def _zero() -> dict[str, int]:
    return {"ok": 0, "ng": 0, "fault": 0}


class CellTally:
    """The cell as the OPC UA server shows it (thread-safe).

    Parameters
    ----------
    recipes : {recipe name: PLC RECIPE number} - the entries of the count arrays.
    acc_base : ``{recipe: {"ok", "ng", "fault"}}`` counted before this server started
        (:func:`counts_from_log`).
    history : int - alarms kept in the history.
    clock, wall : monotonic and wall-clock sources (tests give their own).
    """

    def __init__(self, recipes: dict[str, int], *, acc_base: dict | None = None,
                 history: int = 100, clock=time.monotonic, wall=time.time):
        self.recipes = dict(recipes)
        self._clock, self._wall = clock, wall
        self._lock = threading.Lock()
        now = clock()
        self.started_at = wall()
        self._t0 = now
        self.state, self.packml, self.state_since = "Stopped", 2, self.started_at
        self.mode, self.mode_since = 0, self.started_at
        self._t_state = self._t_mode = self._t_mark = now
        self._mode_cum = [0.0] * N_MODES
        self._state_cum = [[0.0] * N_STATES for _ in range(N_MODES)]
        self.counts = {r: _zero() for r in self.recipes}
        self.acc = {r: dict(_zero(), **(acc_base or {}).get(r, {})) for r in self.recipes}
        self.alarms_active: list[dict] = []
        self.alarm_history: deque[dict] = deque(maxlen=int(history))
        self.stop_reason: dict | None = None
        self.last_result: dict | None = None
        self.cycle: dict | None = None         # the cycle in progress (recipe, product)
        self._ids = 0
        self._ends: deque[float] = deque()     # monotonic end times of processed cycles
        self._ok_cycle_s: deque[float] = deque(maxlen=SPEED_CYCLES)

    # -- observer side (the cell's loop thread) ---------------------------------------------
    def _mark(self, now: float) -> None:
        dt = now - self._t_mark
        self._mode_cum[self.mode] += dt
        self._state_cum[self.mode][self.packml] += dt
        self._t_mark = now

    def on_state(self, state: str, packml: int) -> None:
        with self._lock:
            now, wall = self._clock(), self._wall()
            self._mark(now)
            was = self.state
            self.state, self.packml, self.state_since = state, int(packml), wall
            self._t_state = now
            if state == "Clearing":             # the reset was given: the alarm is acknowledged
                for a in self.alarms_active:
                    a["acked_at"] = a["acked_at"] or wall
            if was in FAULTED and state not in FAULTED:
                for a in self.alarms_active:
                    a["cleared_at"] = wall
                self.alarms_active = []

    def on_mode(self, mode: str) -> None:
        with self._lock:
            now = self._clock()
            self._mark(now)
            self.mode = MODE_OF_CELL.get(mode, 0)
            self.mode_since, self._t_mode = self._wall(), now

    def on_cycle_started(self, report) -> None:
        with self._lock:
            self.cycle = {"cycle": report.cycle, "seq": report.seq, "recipe": report.recipe,
                          "product": report.product}

    def on_cycle_finished(self, report) -> dict:
        o = report.outcome
        res = {"cycle": report.cycle, "seq": report.seq, "recipe": report.recipe,
               "product": report.product, "result": report.result,
               "result_code": report.result_code, "fault_code": report.fault_code,
               "message": report.message, "cycle_s": float(report.cycle_s),
               "ended_at": self._wall()}
        for k in ("x_mm", "y_mm", "theta_deg", "residual_mm", "residual_deg", "vision_ms"):
            res[k] = float(getattr(o, k)) if o is not None else 0.0
        for k in ("iterations", "parts_found", "parts_upper"):
            res[k] = int(getattr(o, k)) if o is not None else 0
        with self._lock:
            self.last_result = res
            self.cycle = {"cycle": report.cycle, "seq": report.seq, "recipe": report.recipe,
                          "product": report.product}
            if report.recipe not in self.counts:
                self.counts[report.recipe] = _zero()
                self.acc[report.recipe] = _zero()
            if report.result in ("ok", "ng", "fault"):
                self.counts[report.recipe][report.result] += 1
                self.acc[report.recipe][report.result] += 1
            if report.result in ("ok", "ng"):
                self._ends.append(self._clock())
            if report.result == "ok":
                self._ok_cycle_s.append(float(report.cycle_s))
        return dict(res)

    def on_fault(self, code: int, message: str) -> dict:
        with self._lock:
            self._ids += 1
            alarm = {"id": self._ids, "code": int(code), "text": fault_text(code),
                     "message": message, "raised_at": self._wall(), "acked_at": None,
                     "cleared_at": None}
            self.alarms_active.append(alarm)
            self.alarm_history.appendleft(alarm)
            self.stop_reason = alarm
            return dict(alarm)

    # -- reader side (the server's thread) ---------------------------------------------------
    def snapshot(self) -> dict:
        """Everything the address space shows, as plain data (times in seconds)."""
        with self._lock:
            now = self._clock()
            run = now - self._t_mark
            mode_cum = list(self._mode_cum)
            mode_cum[self.mode] += run
            state_cum = [list(row) for row in self._state_cum]
            state_cum[self.mode][self.packml] += run
            mode_cur = [0.0] * N_MODES
            mode_cur[self.mode] = now - self._t_mode
            state_cur = [[0.0] * N_STATES for _ in range(N_MODES)]
            state_cur[self.mode][self.packml] = now - self._t_state
            while self._ends and now - self._ends[0] > SPEED_WINDOW_S:
                self._ends.popleft()
            window = min(SPEED_WINDOW_S, now - self._t0)
            cur_speed = len(self._ends) * 60.0 / window if window >= 1.0 else 0.0
            speed = 60.0 / statistics.median(self._ok_cycle_s) if self._ok_cycle_s else 0.0
            return {
                "state": self.state, "packml": self.packml, "state_since": self.state_since,
                "mode": self.mode, "mode_since": self.mode_since,
                "since_reset_s": self._wall() - self.started_at,
                "mode_current_s": mode_cur, "mode_cumulative_s": mode_cum,
                "state_current_s": state_cur, "state_cumulative_s": state_cum,
                "counts": {r: dict(c) for r, c in self.counts.items()},
                "acc": {r: dict(c) for r, c in self.acc.items()},
                "alarms_active": [dict(a) for a in self.alarms_active],
                "alarm_history": [dict(a) for a in self.alarm_history],
                "stop_reason": dict(self.stop_reason) if self.stop_reason else None,
                "last_result": dict(self.last_result) if self.last_result else None,
                "cycle": dict(self.cycle) if self.cycle else None,
                "mach_speed": speed, "cur_mach_speed": cur_speed,
            }
