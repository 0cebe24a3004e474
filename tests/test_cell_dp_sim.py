"""Recipe 1 end to end in the simulated cell (UR emulator over ur_rtde, sim cameras
rendering the world), driven by the test's own PLC over real Modbus.

The cell is commissioned from the world's truth (tests/cell_sim_support.py), so
these tests exercise the controller (recipe, alignment loop, limits, reset
policy), not the wizard.  The test's PLC does not bring a new BLM, so the
target is the one the templates were taught on.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from mocks.sim_commission import commission_dp, fast_cfg
from controller.cell.session import CellSession
from controller.config import load_config
from mocks.sim_cell import SimCell
from sim_speed import ROBOT_URL
from test_cell_handshake import BASE, C, S, Plc

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    d = tmp_path_factory.mktemp("dpsim")
    cfg = fast_cfg(load_config(None), d)
    cfg["robot"]["url"] = ROBOT_URL       # moves 4x faster (tests/sim_speed.py)
    sim = SimCell(cfg, seed=7, with_plc=False).start()
    real = sim.cfg
    commission_dp(sim, real)
    yield sim, real
    sim.stop()


def _session(real, plc: Plc, **robot):
    cfg = dict(real)
    cfg["plc"] = dict(real["plc"], url=f"modbus-tcp://127.0.0.1:{plc.server.port}")
    cfg["robot"] = dict(real["robot"], **robot)
    return CellSession(cfg).start()


def _cycle(plc: Plc, seq: int, timeout_s: float = 90.0):
    plc.cmd(BASE)
    plc.wait(lambda r: r.has(S.READY), 15.0, "READY")
    plc.write(recipe=1, seq=seq)
    plc.cmd(BASE | C.CYCLE_REQ)
    return plc.wait(lambda r: r.has(S.DONE) or r.has(S.FAULT), timeout_s, "DONE or FAULT")


def test_a_correction_beyond_the_limit_is_fault_7_never_sent_and_reset_returns_the_plate(sim):
    simcell, real = sim
    plc = Plc()
    cell = _session(real, plc, max_correction_mm=0.5, max_correction_deg=0.05)
    ctl_robot = simcell.robot_control()
    try:
        rep = _cycle(plc, 1)
        assert rep.has(S.FAULT) and rep.fault_code == 7, cell.controller.fault_message
        assert "per-move limit" in cell.controller.fault_message
        st1 = ctl_robot.state()
        time.sleep(0.5)
        st2 = ctl_robot.state()
        assert np.allclose(st1["tcp_pose"][:3], st2["tcp_pose"][:3], atol=1e-3)
        assert not st2["moving"] and st2["digital_out"][0]        # plate still held
        assert simcell.truth()["held"]["kind"] == "plate"
        plc.cmd(BASE | C.FAULT_RESET)
        plc.wait(lambda r: not r.has(S.FAULT), 5.0, "fault cleared")
        plc.cmd(BASE)
        plc.wait(lambda r: r.has(S.READY), 60.0, "READY after the reset returned the plate")
        t = simcell.truth()
        assert t["held"] is None and not t["vacuum"]
        assert any(p["where"] == "feed" for p in t["plates"])
    finally:
        cell.close()
        ctl_robot.close()
        plc.close()


def test_dp_cycle_aligns_places_within_tolerance_and_reports_the_plate_pose(sim):
    simcell, real = sim
    plc = Plc()
    cell = _session(real, plc)
    try:
        rep = _cycle(plc, 77)
        ctl = cell.controller
        assert rep.has(S.DONE) and rep.has(S.RESULT_OK), (rep, ctl.cycles[-1].message)
        assert rep.seq_echo == 77 and rep.result_code == 1 and rep.active_recipe == 1
        o = ctl.cycles[-1].outcome
        assert 1 <= rep.iterations <= 5 and o.iterations == rep.iterations
        assert o.residual_mm <= real["dp"]["tolerance_mm"]
        assert o.residual_deg <= real["dp"]["tolerance_deg"]
        place = simcell.truth_last_place()
        assert place is not None and place["residual_mm"] <= 0.1, place
        assert place["residual_deg"] <= 0.01
        # X/Y/THETA: the placed plate's pose, as the PLC reads it
        assert abs(rep.x_um / 1000 - place["plate_pose"][0]) < 0.1
        assert abs(rep.y_um / 1000 - place["plate_pose"][1]) < 0.1
        assert abs(rep.theta_mdeg / 1000 - place["plate_pose"][2]) < 0.01
        # the cycle log holds the steps, detections of both cameras and each iteration
        d = cell.cyclelog.details(ctl.cycles[-1].log_id)
        names = [s["name"] for s in d["steps"]]
        assert names[:4] == ["park", "locate_target", "pick", "to_inspection"]
        assert names.count("align") == rep.iterations and names[-1] == "retreat"
        assert {x["camera"] for x in d["detections"]} == {"dp1", "dp2"}
        assert len(d["iterations"]) == rep.iterations + 1
        plc.cmd(BASE | C.RESULT_ACK)
        plc.wait(lambda r: not r.has(S.DONE), 2.0, "DONE cleared")
    finally:
        cell.close()
        plc.close()
