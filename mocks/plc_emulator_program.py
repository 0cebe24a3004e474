"""The emulated PLC's program (its scan loop) and its fault injector.

Split from :mod:`mocks.plc_emulator` to keep modules small; see that module
for the behaviour.  One scan: heartbeat, read HR 16-35, one step of the
handshake, write HR 0-7, sleep ``poll_s``.
"""

from __future__ import annotations

import logging
import threading
import time

from controller import plc_map as pm
from cellctl.errors import ConfigError

log = logging.getLogger(__name__)

#: one-shot nonsense writes (:meth:`FaultInjector.arm_nonsense`)
NONSENSE_KINDS = ("random", "unknown-recipe", "unknown-product", "req-while-busy",
                  "ack-without-done", "wrong-seq")
#: how long a "req-while-busy" glitch holds CYCLE_REQ low before its new edge: long
#: enough for a master polling every 20 ms to see the drop even when it is late (one
#: scan is not: a polled signal shorter than the poll period may fall between reads)
GLITCH_HOLD_S = 0.2
#: faults that :meth:`FaultInjector.arm_at_cycle` fires when a cycle goes BUSY
CYCLE_FAULT_KINDS = ("heartbeat-stop", "drop") + NONSENSE_KINDS


class FaultInjector:
    """Pending injected faults of the PLC emulator (thread-safe)."""

    def __init__(self, rng):
        self._rng = rng
        self._lock = threading.Lock()
        self._hb_stop_until = 0.0
        self._nonsense: set[str] = set()
        self._at_cycle: list[tuple[int, str, float]] = []

    def heartbeat_stop(self, duration_s: float) -> None:
        with self._lock:
            self._hb_stop_until = time.monotonic() + float(duration_s)

    def heartbeat_stopped(self, now: float) -> bool:
        return now < self._hb_stop_until

    def arm_nonsense(self, kind: str) -> None:
        if kind not in NONSENSE_KINDS:
            raise ConfigError(f"unknown nonsense kind {kind!r} (known: {', '.join(NONSENSE_KINDS)})")
        with self._lock:
            self._nonsense.add(kind)

    def take(self, kind: str) -> bool:
        with self._lock:
            if kind in self._nonsense:
                self._nonsense.discard(kind)
                return True
            return False

    def arm_at_cycle(self, kind: str, cycle: int, duration_s: float) -> None:
        if kind not in CYCLE_FAULT_KINDS:
            raise ConfigError(f"unknown PLC fault {kind!r} (known: {', '.join(CYCLE_FAULT_KINDS)})")
        with self._lock:
            self._at_cycle.append((int(cycle), kind, float(duration_s)))

    def due(self, cycle: int) -> list[tuple[str, float]]:
        with self._lock:
            now = [(k, d) for c, k, d in self._at_cycle if c == cycle]
            self._at_cycle = [e for e in self._at_cycle if e[0] != cycle]
        return now

    def random_block(self) -> list[int]:
        return [int(v) for v in self._rng.integers(0, 0x10000, size=pm.PLC_BLOCK_COUNT)]


class PlcProgram:
    """The scan loop of :class:`mocks.plc_emulator.PlcEmulator` (runs in its thread)."""

    def __init__(self, emu):
        self.emu, self.p = emu, emu.policy
        self.cmd = 0
        self.hb = 0
        self.recipe = self.seq = self.product = 0
        self.next_seq = self.p.seq_start
        self.phase = "wait_ready"
        self.t_phase = time.monotonic()
        self.t_next = 0.0
        self.rec = None
        self.outcome = "ok"
        self.reset_state = "wait_delay"
        self.t_reset = 0.0
        self.glitch, self.t_glitch = None, 0.0

    def run(self) -> None:
        next_hb = time.monotonic()
        while not self.emu._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                if not self.emu.faults.heartbeat_stopped(now):
                    self.hb = (self.hb + 1) & 0xFFFF
                next_hb = now + self.p.heartbeat_period_s
            cell = self.emu._read_cell()
            if cell is not None:
                self.step(pm.CellReport.decode(cell), now)
            regs = [self.cmd, self.hb, self.recipe, self.seq, self.product, 0, 0, 0]
            if self.emu.faults.take("random"):
                regs = self.emu.faults.random_block()
                self.emu._event(f"nonsense write HR 0-7 = {regs}")
            self.emu._write_plc(regs)
            self.emu._stop.wait(self.p.poll_s)

    # -- helpers -------------------------------------------------------------------------------
    def _bits(self, on: int = 0, off: int = 0) -> None:
        self.cmd = (self.cmd | int(on)) & ~int(off) & 0xFFFF

    def _goto(self, phase: str, now: float) -> None:
        self.phase, self.t_phase = phase, now

    def _copy_results(self, rep: pm.CellReport) -> None:
        r = self.rec
        for name in ("result_code", "fault_code", "seq_echo", "active_recipe", "x_um", "y_um",
                     "theta_mdeg", "iterations", "residual_um", "residual_mdeg", "parts_found",
                     "parts_upper", "status"):
            setattr(r, name, getattr(rep, name))
        r.seq_ok = rep.seq_echo == r.seq

    def _finish(self, outcome: str) -> None:
        if self.rec is not None:
            self.emu._finish(self.rec, outcome)
        self.rec = None

    # -- one scan step ------------------------------------------------------------------------
    def step(self, rep: pm.CellReport, now: float) -> None:
        base = (pm.Cmd.STATION_READY if self.p.station_ready else 0) | \
               (pm.Cmd.AUTO if self.p.auto else 0)
        self._bits(on=base, off=(pm.Cmd.STATION_READY | pm.Cmd.AUTO) & ~base)
        if rep.has(pm.Status.FAULT) and self.phase != "fault":
            self._enter_fault(rep, now)
        getattr(self, f"_{self.phase}")(rep, now)

    def _enter_fault(self, rep: pm.CellReport, now: float) -> None:
        self.emu.faults_seen += 1
        self.emu._event(f"cell FAULT {rep.fault_code} "
                        f"({pm._enum_name(pm.FaultCode, rep.fault_code)}) in phase {self.phase}")
        if self.rec is not None:
            self._copy_results(rep)
            self.rec.fault_code = rep.fault_code
            self._finish("fault")
        self._bits(off=pm.Cmd.CYCLE_REQ | pm.Cmd.RESULT_ACK | pm.Cmd.FAULT_RESET)
        self.reset_state = "wait_delay"
        self.glitch = None
        self._goto("fault", now)

    def _fault(self, rep: pm.CellReport, now: float) -> None:
        if not rep.has(pm.Status.FAULT):
            self._bits(off=pm.Cmd.FAULT_RESET)
            self.emu._event("cell fault cleared")
            self.t_next = now + self.p.between_cycles_s
            self._goto("wait_ready", now)
            return
        if self.reset_state == "wait_delay":
            manual = self.emu._manual_reset.is_set()
            if manual or (self.p.fault_reset == "auto"
                          and now - self.t_phase >= self.p.fault_reset_delay_s):
                self.emu._manual_reset.clear()
                self._bits(on=pm.Cmd.FAULT_RESET)
                self.reset_state, self.t_reset = "holding", now
                self.emu._event("FAULT_RESET raised")
        elif now - self.t_reset > self.p.fault_reset_hold_s:
            # the cause is not gone: drop the bit, try another edge after the delay
            self._bits(off=pm.Cmd.FAULT_RESET)
            self.reset_state = "wait_delay"
            self.t_phase = now
            self.emu._event("FAULT still set after FAULT_RESET; will retry")

    def _wait_ready(self, rep: pm.CellReport, now: float) -> None:
        e, p = self.emu, self.p
        if e.paused or now < self.t_next:
            return
        if p.cycles is not None and e.cycles_requested >= p.cycles:
            return
        if not rep.has(pm.Status.READY):
            return
        n = e.cycles_requested
        self.recipe = p.recipes[n % len(p.recipes)]
        self.product = p.products[n % len(p.products)]
        if e.faults.take("unknown-recipe"):
            self.recipe = 99
        if e.faults.take("unknown-product"):
            self.product = 99
        self.seq = self.next_seq
        self.next_seq = self.next_seq % 0xFFFF + 1   # 1..65535, never 0
        if e.on_new_cycle is not None:
            try:
                e.on_new_cycle(self.seq, self.recipe, self.product)
            except Exception:  # the scene hook must not stop the PLC
                log.exception("on_new_cycle hook failed")
        self.rec = e._new_record(self.seq, self.recipe, self.product)
        self._goto("arming", now)   # RECIPE/PRODUCT/SEQ go out in this scan

    def _arming(self, rep: pm.CellReport, now: float) -> None:
        self._bits(on=pm.Cmd.CYCLE_REQ)
        self._goto("wait_busy", now)

    def _wait_busy(self, rep: pm.CellReport, now: float) -> None:
        if rep.has(pm.Status.BUSY) or rep.has(pm.Status.DONE):
            self.rec.t_busy = time.time()
            self._goto("wait_done", now)
            self._busy_injections()
            if rep.has(pm.Status.DONE):
                self._wait_done(rep, now)
        elif now - self.t_phase > self.p.busy_timeout_s:
            self.rec.notes.append(f"BUSY not set within {self.p.busy_timeout_s} s")
            self._copy_results(rep)
            self._bits(off=pm.Cmd.CYCLE_REQ)
            self._finish("busy-timeout")
            self._goto("wait_ready", now)

    def _busy_injections(self) -> None:
        e, idx = self.emu, self.rec.index
        for kind, duration in e.faults.due(idx):
            e._event(f"armed fault {kind} fires in cycle {idx}")
            if kind == "heartbeat-stop":
                e.inject_heartbeat_stop(duration)
            elif kind == "drop":
                e.inject_drop(duration)
            else:
                e.faults.arm_nonsense(kind)
        if e.faults.take("req-while-busy"):
            self.glitch = "drop_req"
        if e.faults.take("ack-without-done"):
            self._bits(on=pm.Cmd.RESULT_ACK)
            self.rec.notes.append("nonsense: RESULT_ACK without DONE")
        if e.faults.take("wrong-seq"):
            self.seq = (self.seq % 0xFFFF) + 1
            self.next_seq = (self.seq % 0xFFFF) + 1
            self.rec.notes.append(f"nonsense: SEQ changed to {self.seq} while busy")

    def _wait_done(self, rep: pm.CellReport, now: float) -> None:
        if self.glitch == "drop_req":
            self._bits(off=pm.Cmd.CYCLE_REQ)
            self.glitch, self.t_glitch = "raise_req", now
        elif self.glitch == "raise_req" and now - self.t_glitch >= GLITCH_HOLD_S:
            self._bits(on=pm.Cmd.CYCLE_REQ)
            self.glitch = None
            self.rec.notes.append("nonsense: new CYCLE_REQ edge while busy")
        if rep.has(pm.Status.DONE) and self.glitch is None:
            self.rec.t_done = time.time()
            self._copy_results(rep)
            if not self.rec.seq_ok:
                self.rec.notes.append(f"SEQ_ECHO {rep.seq_echo} != SEQ {self.rec.seq}")
            ok = rep.has(pm.Status.RESULT_OK) and rep.result_code == pm.ResultCode.OK
            self.outcome = "ok" if ok else "ng"
            self._bits(on=pm.Cmd.RESULT_ACK, off=pm.Cmd.CYCLE_REQ)
            self._goto("wait_done_clear", now)
        elif now - self.t_phase > self.p.cycle_timeout_s:
            self.rec.notes.append(f"DONE not set within {self.p.cycle_timeout_s} s")
            self._copy_results(rep)
            self._bits(off=pm.Cmd.CYCLE_REQ | pm.Cmd.RESULT_ACK)
            self._finish("cycle-timeout")
            self._goto("wait_ready", now)

    def _wait_done_clear(self, rep: pm.CellReport, now: float) -> None:
        timed_out = now - self.t_phase > self.p.done_clear_timeout_s
        if not rep.has(pm.Status.DONE) or timed_out:
            if timed_out:
                self.rec.notes.append(f"DONE not cleared within {self.p.done_clear_timeout_s} s")
            self._bits(off=pm.Cmd.RESULT_ACK)
            self._finish(self.outcome)
            self.t_next = now + self.p.between_cycles_s
            self._goto("wait_ready", now)
