"""Issue 7 faults with the real cell in-process, in the simulated cell, robot really moving.

The cell (:class:`controller.cell.session.CellSession`: real Modbus link, real
ur_rtde driver, simulated cameras over the world server) runs the drip recipe
cycle after cycle against the embedded PLC emulator.  Each test injects one
fault *while the robot moves* (watched through the UR emulator's side channel:
true pose, digital outputs, its event log of every command received) and
checks what the cell must do: the fault code of the cycle, what the robot was
(not) told to do, and that the following cycle runs and ends OK.  The
handshake unit tests with a scripted recipe are in tests/test_cell_handshake.py;
these are the same faults with real motion and the real PLC emulator.
"""

from __future__ import annotations

import queue
import re
import time

import pytest

from mocks.sim_commission import commission, write_config
from controller.config import load_config

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]

SEED = 11
VAC = 0


class Cell:
    def __init__(self, sim, session):
        self.sim, self.session = sim, session
        self.ctl = sim.robot_control()
        self.q: queue.Queue = queue.Queue()
        self.delivered = 0          # cycle reports the cell has handed over so far

    def on_cycle(self, report) -> None:
        self.delivered += 1
        self.q.put(report)

    @property
    def controller(self):
        return self.session.controller

    def next_report(self, timeout_s: float = 40.0):
        self.sim.plc.paused = False      # let a PLC held by idle(hold_plc=True) go on
        try:
            return self.q.get(timeout=timeout_s)
        except queue.Empty:
            c = self.controller
            raise AssertionError(f"no cycle ended within {timeout_s} s (cell {c.state}, "
                                 f"fault {c.fault_code}: {c.fault_message})") from None

    def drain(self):
        while True:
            try:
                self.q.get_nowait()
            except queue.Empty:
                return

    def wait_state(self, pred, timeout_s: float = 20.0, what: str = "robot condition"):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            st = self.ctl.state()
            if pred(st):
                return st
            time.sleep(0.01)
        raise AssertionError(f"{what} not seen within {timeout_s} s")

    def events_since(self, mark: str) -> list[str]:
        """The emulator's events from the last one containing ``mark`` on."""
        ev = self.ctl.events()
        idx = max(i for i, e in enumerate(ev) if mark in e)
        return ev[idx:]

    def events_after(self, last: str) -> list[str]:
        """The emulator's events after the event ``last`` (exact string)."""
        ev = self.ctl.events()
        return ev[ev.index(last) + 1:] if last in ev else ev

    def idle(self, timeout_s: float = 90.0, hold_plc: bool = False) -> None:
        """Wait until the cell is between cycles and clear the report queue.

        ``hold_plc=True`` keeps the PLC emulator from requesting the next cycle until
        :meth:`next_report`, and waits until the cell has reported every cycle the PLC
        requested: a one-shot injection armed then lands in the very next cycle, and the
        queue holds no report of an earlier one.
        """
        plc = self.sim.plc
        if hold_plc:
            plc.paused = True
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            between = self.controller.state in (("Idle",) if hold_plc else ("Idle", "Complete"))
            if between and (not hold_plc or self.delivered >= plc.cycles_requested):
                break
            time.sleep(0.02)
        else:   # a report still to come would be taken for the next cycle's
            c = self.controller
            raise AssertionError(f"cell not between cycles within {timeout_s} s (cell {c.state}, "
                                 f"{self.delivered} reports of {plc.cycles_requested} requested)")
        self.drain()


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    from controller.cell.session import CellSession
    from mocks.plc_emulator import EmulatorPolicy
    from mocks.sim_cell import SimCell
    d = tmp_path_factory.mktemp("faults-cell")
    cfg = load_config(write_config(d / "cell.toml", d / "data",
                                   {"cell": {"cycle_timeout_s": 20.0}}))
    policy = EmulatorPolicy(recipes=(2,), seed=SEED)
    with SimCell(cfg, seed=SEED, plc_policy=policy) as sim:
        commission(sim, sim.cfg, dp=False, drip=True)
        session = CellSession(sim.cfg)
        c = Cell(sim, session)
        session.on_cycle = c.on_cycle
        session.start()
        try:
            first = c.next_report(60.0)
            assert first.result == "ok", (first.result, first.fault_code, first.message)
            yield c
        finally:
            session.close()
            c.ctl.close()


def _vacuum_off(event: str) -> bool:
    m = re.search(r"standard_digital_output 0x([0-9a-f]+) -> 0x([0-9a-f]+)", event)
    return bool(m) and bool(int(m.group(1), 16) >> VAC & 1) and not int(m.group(2), 16) >> VAC & 1


def _moves_z_mm(events) -> list[float]:
    """z (mm) of every moveL/moveJ target the emulator received (it logs metres)."""
    out = []
    for e in events:
        m = re.search(r"move[lj] to \[([^\]]+)\]", e)
        if m:
            out.append(float(m.group(1).split(",")[2]) * 1000.0)
    return out


def _held_and_moving(st) -> bool:
    return bool(st["digital_out"][VAC]) and bool(st["moving"])


def test_protective_stop_while_holding_a_part_keeps_vacuum_and_commands_nothing(cell):
    cell.idle()
    st = cell.wait_state(_held_and_moving, what="a held part in motion")
    cell.ctl.protective_stop()
    rep = cell.next_report()
    assert (rep.result, rep.fault_code) == ("fault", 2), rep.message
    st = cell.ctl.state()
    assert st["digital_out"][VAC], "vacuum switched off during the protective stop"
    truth = cell.sim.truth()
    assert truth["held"] is not None and truth["held"]["kind"] == "drip"
    # recovery: the PLC emulator pulses FAULT_RESET, the cell unlocks, then its reset
    # procedure returns the held part (drip: to the output) before the next cycle
    nxt = cell.next_report()
    assert (nxt.result, nxt.fault_code) == ("ok", 0), nxt.message
    ev = cell.events_since("protective stop (")
    unlock = next(i for i, e in enumerate(ev) if "protective stop unlocked" in e)
    assert not [e for e in ev[:unlock] if re.search(r"\bmove[lj] to", e)], ev[:unlock]
    vac_off = [i for i, e in enumerate(ev) if _vacuum_off(e)]
    assert all(i > unlock for i in vac_off), ev
    assert cell.sim.truth()["held"] is None


def test_heartbeat_loss_mid_move_holds_motion_fault_1_then_recovers(cell):
    cell.idle()
    cell.wait_state(lambda s: s["moving"], what="motion")
    plc = cell.sim.plc
    n_plc_events = len(plc.events())
    plc.inject_heartbeat_stop(600.0)     # stale until resumed below: no race with a clock
    try:
        rep = cell.next_report()
        assert (rep.result, rep.fault_code) == ("fault", 1), rep.message
        # never early: the cell saw the heartbeat unchanged for its 2 s timeout (its own
        # clock; a clock started at the injection would include however late the
        # loaded PLC emulator's last increment was)
        age = re.search(r"unchanged for ([0-9.]+) s", rep.message)
        assert age and float(age.group(1)) >= 2.0, rep.message
        # motion held: the robot decelerates to a stop and is told nothing more while the
        # PLC heartbeat is stale, even when the PLC pulses FAULT_RESET
        last = cell.ctl.events()[-1]
        # the worker stops the robot at its next motion poll and ends; Aborted follows it
        deadline = time.monotonic() + 30.0
        while cell.controller.state != "Aborted":
            assert time.monotonic() < deadline, cell.controller.state
            time.sleep(0.02)
        cell.wait_state(lambda s: not s["moving"], timeout_s=20.0, what="robot stopped")
        p0 = cell.ctl.state()["tcp_pose"]
        deadline = time.monotonic() + 30.0
        while not any("FAULT still set after FAULT_RESET" in e
                      for e in plc.events()[n_plc_events:]):
            assert time.monotonic() < deadline, "the PLC emulator never tried FAULT_RESET"
            time.sleep(0.05)
        p1 = cell.ctl.state()["tcp_pose"]
        assert max(abs(a - b) for a, b in zip(p0[:3], p1[:3])) < 0.05, (p0, p1)
        assert not [e for e in cell.events_after(last) if re.search(r"\bmove[lj] to", e)]
        assert cell.controller.state in ("Aborting", "Aborted")
        assert cell.controller.fault_code == 1
    finally:
        plc.inject_heartbeat_stop(0.0)   # the heartbeat comes back
    nxt = cell.next_report()
    assert (nxt.result, nxt.fault_code) == ("ok", 0), nxt.message


def test_motion_outside_the_workspace_is_fault_7_and_never_sent(cell):
    cfg = cell.controller.cfg
    wmin = list(cfg["robot"]["workspace_min_mm"])
    pick_z = float(cfg["drip"]["pick_z_mm"])
    cell.idle()
    last = cell.ctl.events()[-1]
    cfg["robot"]["workspace_min_mm"] = [wmin[0], wmin[1], pick_z + 10.0]
    try:
        rep = cell.next_report()
    finally:
        cfg["robot"]["workspace_min_mm"] = wmin
    assert (rep.result, rep.fault_code) == ("fault", 7), rep.message
    sent_z = _moves_z_mm(cell.events_after(last))
    assert all(z >= pick_z + 10.0 - 1e-3 for z in sent_z), sent_z
    assert min(_moves_z_mm(cell.ctl.events())) < pick_z + 10.0   # the limit does bite
    nxt = cell.next_report()
    assert (nxt.result, nxt.fault_code) == ("ok", 0), nxt.message


def test_cycle_timeout_mid_move_is_fault_6_stops_the_robot_then_next_cycle_runs(cell):
    ctrl = cell.controller
    cell.idle()
    ctrl.cycle_timeout_s = 1.0
    try:
        rep = cell.next_report()
    finally:
        ctrl.cycle_timeout_s = float(ctrl.cfg["cell"]["cycle_timeout_s"])
    assert (rep.result, rep.fault_code) == ("fault", 6), rep.message
    st = cell.wait_state(lambda s: not s["moving"], timeout_s=2.0, what="robot stopped")
    assert st is not None
    nxt = cell.next_report()
    assert (nxt.result, nxt.fault_code) == ("ok", 0), nxt.message


@pytest.mark.parametrize("kind", ["unknown-recipe", "unknown-product", "req-while-busy",
                                  "ack-without-done", "wrong-seq"])
def test_plc_handshake_violation_is_fault_8_then_next_cycle_runs(cell, kind):
    cell.idle(hold_plc=True)
    cell.sim.plc.inject_nonsense(kind)
    rep = cell.next_report()
    assert (rep.result, rep.fault_code) == ("fault", 8), (kind, rep.message)
    nxt = cell.next_report()
    assert (nxt.result, nxt.fault_code) == ("ok", 0), (kind, nxt.message)
    recs = cell.sim.plc.records()
    assert any(r.outcome == "fault" and r.fault_code == 8 for r in recs[-3:]), recs[-3:]
