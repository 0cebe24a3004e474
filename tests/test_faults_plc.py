"""Issue 7: the Modbus connection dropped mid-cycle and back within 1 s, in the server role.

The client role (the PLC serves, the cell polls) is covered end to end by
``cellctl run --inject plc-drop`` (tests/test_faults_inject.py).  Here the
cell serves the block (``modbus-server://``) and the PLC emulator is its
Modbus *client*; while the robot moves, the emulator closes its connection
and stays away for 0.5 s and 0.8 s.  The cycle must be survived (no fault, it
ends OK, SEQ_ECHO right) and the following cycle runs.
"""

from __future__ import annotations

import queue
import socket

import pytest

from mocks.sim_commission import commission, write_config
from controller.config import load_config

pytestmark = [pytest.mark.slow, pytest.mark.timeout(150)]
SEED = 17


def _free_port(host: str) -> int:
    s = socket.socket()
    s.bind((host, 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_server_role_drop_mid_cycle_is_survived_and_cycles_go_on(tmp_path):
    from controller.cell.session import CellSession
    from mocks.plc_emulator import EmulatorPolicy, PlcEmulator
    from mocks.sim_cell import SimCell
    url = f"modbus-server://127.0.0.1:{_free_port('127.0.0.1')}"
    cfg = load_config(write_config(tmp_path / "cell.toml", tmp_path / "data",
                                   {"plc": {"url": url}}))
    with SimCell(cfg, seed=SEED, with_plc=False) as sim:
        commission(sim, sim.cfg, dp=False, drip=True)
        assert sim.cfg["plc"]["url"] == url
        q: queue.Queue = queue.Queue()
        with CellSession(sim.cfg, on_cycle=q.put) as cell:
            emu = PlcEmulator(EmulatorPolicy(recipes=(2,), seed=SEED), role="client",
                              cell_url=url, on_new_cycle=sim._on_new_cycle)
            emu.faults.arm_at_cycle("drop", 2, 0.5)
            emu.faults.arm_at_cycle("drop", 3, 0.8)
            emu.start()
            try:
                reps = [q.get(timeout=40) for _ in range(4)]
                recs = emu.wait_cycles(4, 20)
            finally:
                emu.stop()
            assert [(r.result, r.fault_code) for r in reps] == [("ok", 0)] * 4, \
                [(r.cycle, r.result, r.fault_code, r.message) for r in reps]
            assert [r.outcome for r in recs[:4]] == ["ok"] * 4
            assert all(r.seq_ok for r in recs[:4])
            drops = [e for e in emu.events() if "inject drop" in e]
            assert len(drops) == 2, emu.events()
            assert cell.controller.fault_code == 0
