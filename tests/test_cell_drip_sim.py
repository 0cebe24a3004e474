"""Recipe 2 end to end in the simulated cell: the embedded PLC emulator requests drip
cycles (a new batch on the conveyor each), the cell sets the light, grabs, judges,
picks the best upper part and places it at the output; truth says whether the part
was really on top and grasped within 2 mm."""

from __future__ import annotations

import pytest

from mocks.sim_commission import commission_drip, fast_cfg
from controller.cell.runner import CellRun
from controller.config import load_config
from mocks.sim_cell import SimCell
from sim_speed import ROBOT_URL

pytestmark = pytest.mark.slow


def test_drip_cycles_pick_upper_parts_and_report_counts(tmp_path):
    cfg = fast_cfg(load_config(None), tmp_path)
    cfg["robot"]["url"] = ROBOT_URL       # moves 4x faster (tests/sim_speed.py)
    with SimCell(cfg, seed=11, with_plc=False) as sim:
        commission_drip(sim, sim.cfg)
    requests = CellRun.plc_requests("drip", 3)
    with SimCell(cfg, seed=11, plc_requests=requests) as sim, \
            CellRun(cfg, sim=sim, cycles=3) as run:
        recs = run.run()
        light = sim.truth()["drip_light_level"]
        emu = sim.plc.records()
        log = run.session.cyclelog.cycles()
    assert light == cfg["drip"]["light_level"]
    assert [r.recipe for r in recs] == ["drip"] * 3
    assert all(r.result in ("ok", "ng") for r in recs), [r.message for r in recs]
    ok = [r for r in recs if r.result == "ok"]
    assert ok, [r.message for r in recs]
    assert all(r.true_pick_ok for r in ok), [(r.message, r.extra) for r in ok]
    assert all(r.result_code in (103, 104) for r in recs if r.result == "ng")
    for rec, e in zip(recs, emu):
        assert e.seq_ok and e.seq == rec.seq and e.result_code == rec.result_code
        if rec.result == "ok":
            assert e.parts_found >= e.parts_upper >= 1
    assert [c["status"] for c in log] == [r.result for r in recs]
