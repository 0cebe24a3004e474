"""Issue 7: the cell process killed (SIGKILL) mid-cycle, holding a part, then restarted.

The simulated cell (UR emulator, world, PLC emulator, light) runs in this test
process; the cell runs in a child process on the resolved URLs (a
:class:`controller.cell.session.CellSession`, exactly what ``cellctl run``
builds).  After two finished cycles the child is killed with SIGKILL while the
robot moves a part with the vacuum on.  A new cell on the same devices and the
same cycle log must then come up *stopped* (the PLC keeps AUTO off for a
moment), report the gripper state (vacuum on: a part is held), mark the
interrupted cycle in the log and keep every committed record; when the PLC
gives AUTO again, the reset procedure returns the held part and the
following cycles run OK.  (tests/test_cyclelog.py kills a bare log writer;
this is the whole cell.)
"""

from __future__ import annotations

import json
import logging
import os
import queue
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mocks.sim_commission import commission, write_config
from sim_speed import ROBOT_URL
from controller.config import load_config, resolve_path

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]

ROOT = Path(__file__).resolve().parents[1]
SEED = 5
VAC = 0
CHILD = """
import json, sys, time
from controller.cell.session import CellSession
cfg = json.load(open(sys.argv[1]))
s = CellSession(cfg).start()
print("up", flush=True)
while True:
    time.sleep(1)
"""


def _wait(pred, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(0.02)
    raise AssertionError(f"{what} not seen within {timeout_s} s")


def test_sigkill_mid_cycle_restart_comes_up_stopped_reports_gripper_keeps_records(
        tmp_path, caplog):
    from controller.cell.session import CellSession
    from controller.cyclelog import CycleLog
    from mocks.plc_emulator import EmulatorPolicy
    from mocks.sim_cell import SimCell
    cfg0 = load_config(write_config(tmp_path / "cell.toml", tmp_path / "data",
                                    {"robot": {"url": ROBOT_URL}}))     # moves 4x faster
    policy = EmulatorPolicy(recipes=(2,), seed=SEED, cycle_timeout_s=4.0)
    with SimCell(cfg0, seed=SEED, plc_policy=policy) as sim:
        commission(sim, sim.cfg, dp=False, drip=True)
        cfg = sim.resolved_config()       # the child runs no simulated cell: the endpoints
        cfg_file = tmp_path / "resolved.json"
        cfg_file.write_text(json.dumps(cfg))
        ctl = sim.robot_control()
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        child = subprocess.Popen([sys.executable, "-c", CHILD, str(cfg_file)], cwd=str(ROOT),
                                 env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                 text=True)
        try:
            assert child.stdout.readline().strip() == "up"
            _wait(lambda: sum(r.outcome == "ok" for r in sim.plc.records()) >= 2, 60,
                  "two OK cycles")
            _wait(lambda: (lambda s: s["digital_out"][VAC] and s["moving"])(ctl.state()), 20,
                  "a held part in motion")
            policy.auto = False             # the PLC drops AUTO: the new cell must stay stopped
            os.kill(child.pid, signal.SIGKILL)
            assert child.wait(10) == -signal.SIGKILL
        finally:
            if child.poll() is None:
                child.kill()
                child.wait(5)
            child.stdout.close()
        done_before = [r for r in sim.plc.records() if r.outcome in ("ok", "ng")]
        time.sleep(0.5)
        assert ctl.state()["digital_out"][VAC], "the vacuum dropped with the dead process"

        q: queue.Queue = queue.Queue()
        caplog.set_level(logging.INFO, logger="controller")
        with CellSession(cfg, on_cycle=q.put) as cell:
            c = cell.controller
            # comes up stopped (no AUTO from the PLC), says a part is held
            time.sleep(0.5)
            assert c.state == "Stopped"
            assert c.out.report.state == 2
            assert cell.gripper_holding is True
            assert any("vacuum is ON" in r.getMessage() for r in caplog.records)
            # the interrupted cycle is marked, every committed record kept
            assert cell.cyclelog.interrupted_on_open == 1
            rows = cell.cyclelog.cycles()
            by_seq = {r["seq"]: r for r in rows}
            for rec in done_before:
                assert rec.seq in by_seq and by_seq[rec.seq]["status"] == rec.outcome, rec
            assert [r["status"] for r in rows].count("interrupted") == 1
            assert rows[-1]["status"] == "interrupted"
            # AUTO back: reset returns the held part, then the cycles run
            policy.auto = True
            rep = q.get(timeout=40)
            assert (rep.result, rep.fault_code) == ("ok", 0), rep.message
            rep2 = q.get(timeout=40)
            assert (rep2.result, rep2.fault_code) == ("ok", 0), rep2.message
            assert sim.truth()["held"] is None
        ctl.close()
    log = CycleLog(resolve_path(cfg, cfg["cell"]["log_db"]))
    try:
        st = [r["status"] for r in log.cycles()]
    finally:
        log.close()
    assert st.count("interrupted") == 1 and st[-2:] == ["ok", "ok"]
