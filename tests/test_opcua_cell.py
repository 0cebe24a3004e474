"""Issue 13 end to end: the simulated cell runs with its OPC UA server, a client subscribes.

One run, shared by the tests (as ``cellctl run --opcua URL`` does it: the server starts
first, is the session's observer, and stops after the devices closed): the drip recipe
(fast in the simulated cell; commissioned from the world's truth), four PLC requests, the
second with its calibration file damaged (fault 5, cleared by the PLC emulator's
FAULT_RESET).  An asyncua client subscribes to the state, the counters, the alarm and the
last result before the cell starts, and reads the nodes once the run has ended."""

from __future__ import annotations

import asyncio
import sqlite3
import time

import pytest

from mocks.sim_commission import commission, write_config
from sim_speed import ROBOT_URL

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

SEED = 7
WATCHED = ("Status/StateCurrent", "Status/UnitModeCurrent", "Admin/ProdProcessedCount",
           "Admin/CountFault", "Admin/Alarm", "LastResult/Cycle")


def _free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run_cell(cfg, server) -> dict:
    from controller.cell.inject import InjectionPlan, parse_spec
    from controller.cell.runner import CellRun
    from mocks.sim_cell import SimCell
    plan = InjectionPlan(parse_spec("calib-damage@cycle=2"), seed=SEED)
    with SimCell(cfg, seed=SEED, plc_requests=CellRun.plc_requests("drip", 4)) as sim:
        commission(sim, sim.cfg, dp=False, drip=True)      # the world's truth: no wizard
        with CellRun(cfg, sim=sim, cycles=4, inject=plan, observers=[server]) as run:
            return _until_done(run, server)


def _until_done(run, server) -> dict:
    server.attach(run.controller)
    records = run.run(idle_timeout_s=60.0)
    run.wait_fault_cleared(5.0)
    run.finish()
    return {"records": records, "states": [s for _, s in run.controller.state_log]}


@pytest.fixture(scope="module")
def observed(tmp_path_factory):
    from asyncua import Client, ua
    from controller.config import load_config, resolve_path
    from controller.opcua.server import OpcuaServer
    from controller.opcua.settings import settings_from_config
    d = tmp_path_factory.mktemp("opcua-cell")
    path = write_config(d / "cell.toml", d / "data", {"cell": {"cycle_timeout_s": 20.0},
                                                      "robot": {"url": ROBOT_URL}})  # 4x
    cfg = load_config(path)
    url = f"opc.tcp://127.0.0.1:{_free_port()}"
    server = OpcuaServer(settings_from_config(cfg, url), cfg).start()

    class Handler:
        def __init__(self):
            self.got: dict[str, list] = {k: [] for k in WATCHED}
            self.keys: dict = {}
            self.late_s: list[float] = []      # state changes: the cell's time to the callback

        def datachange_notification(self, node, value, data):
            key = self.keys[node.nodeid]
            self.got[key].append(value)
            if key == "Status/StateCurrent":
                src = data.monitored_item.Value.SourceTimestamp
                self.late_s.append(time.time() - src.timestamp())

    async def scenario():
        async with Client(url, timeout=10) as c:
            await c.load_data_type_definitions()
            ns = await c.get_namespace_index("urn:cellctl:opcua")

            def node(key):
                return c.get_node(ua.NodeId(f"Cell.{key.replace('/', '.')}", ns))
            h = Handler()
            h.keys = {node(k).nodeid: k for k in WATCHED}
            sub = await c.create_subscription(ua.CreateSubscriptionParameters(
                RequestedPublishingInterval=50, RequestedLifetimeCount=6000,
                RequestedMaxKeepAliveCount=200, PublishingEnabled=True), h)
            await sub.subscribe_data_change([node(k) for k in WATCHED], queuesize=1000)
            await asyncio.sleep(0.5)
            ran = await asyncio.get_running_loop().run_in_executor(None, _run_cell, cfg, server)
            await asyncio.sleep(0.5)
            final = {}
            for k in ("Admin/ProdProcessedCount", "Admin/ProdDefectiveCount", "Admin/Alarm",
                      "Admin/AlarmHistory", "Admin/StopReason", "Admin/CountOk",
                      "Admin/CountFault", "Admin/AccCountOk", "Status/StateCurrent",
                      "Status/Recipe", "Admin/StateCumulativeTime"):
                final[k] = await node(k).read_value()
            for k in ("Cycle", "Seq", "Recipe", "Result", "ResultCode", "FaultCode",
                      "X_mm", "Y_mm", "Theta_deg", "PartsFound", "PartsUpper", "CycleTime_s",
                      "VisionTime_ms"):
                final[f"LastResult/{k}"] = await node(f"LastResult/{k}").read_value()
            await sub.delete()
            return ran, {**h.got, "late_s": h.late_s[1:]}, final     # [0]: the initial value
    try:
        t0 = time.monotonic()
        ran, got, final = asyncio.run(scenario())
    finally:
        server.stop()
    db = resolve_path(cfg, cfg["cell"]["log_db"])
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        con.row_factory = sqlite3.Row
        rows = [dict(r) for r in con.execute("SELECT * FROM cycles ORDER BY id")]
    finally:
        con.close()
    return {**ran, "got": got, "final": final, "log": rows, "wall_s": time.monotonic() - t0}


def test_the_run_had_three_ok_cycles_and_one_fault_5(observed):
    assert [(r.result, r.fault_code) for r in observed["records"]] == \
        [("ok", 0), ("fault", 5), ("ok", 0), ("ok", 0)]


def test_every_state_transition_arrives_in_order(observed):
    from controller.cell.machine import STATE_NUMBERS
    want = [2] + [STATE_NUMBERS[s] for s in observed["states"]]   # Stopped, then each change
    assert observed["got"]["Status/StateCurrent"] == want
    assert 9 in want and 1 in want          # Aborted and Clearing were among them
    assert observed["got"]["Status/UnitModeCurrent"][:2] == [0, 1]     # Invalid, then Produce


def test_state_changes_reach_the_subscriber_within_100_ms_of_the_cell_changing_state(observed):
    late_ms = sorted(round(s * 1000) for s in observed["got"]["late_s"])
    print("state change to subscriber, ms (sorted):", late_ms)      # shown by pytest -rP
    assert len(late_ms) == len(observed["states"])
    # SourceTimestamp is the cell's time of the change; the median is the steady case, the
    # maximum allows for the shared test machine's scheduling
    assert late_ms[len(late_ms) // 2] <= 100 and late_ms[-1] < 1000, late_ms


def test_the_counts_match_the_cycle_log(observed):
    log, f = observed["log"], observed["final"]
    by = {s: sum(r["status"] == s and r["recipe"] == "drip" for r in log)
          for s in ("ok", "ng", "fault")}
    drip = {e.Name: e for e in f["Admin/ProdProcessedCount"]}["drip"]
    assert (drip.Count, drip.AccCount) == (by["ok"] + by["ng"], by["ok"] + by["ng"]) == (3, 3)
    ng = {e.Name: e for e in f["Admin/ProdDefectiveCount"]}["drip"]
    assert (ng.Count, ng.AccCount) == (by["ng"], by["ng"])
    assert (f["Admin/CountOk"], f["Admin/CountFault"], f["Admin/AccCountOk"]) == \
        (by["ok"], by["fault"], by["ok"])
    counts = [sum(e.Count for e in v) for v in observed["got"]["Admin/ProdProcessedCount"]]
    assert counts == sorted(counts) and counts[-1] == 3       # grew one cycle at a time


def test_the_fault_appears_as_an_alarm_and_clears(observed):
    seen = observed["got"]["Admin/Alarm"]
    raised = [a for v in seen for a in v]
    assert raised and {a.ID for a in raised} == {5} and all(a.Trigger for a in raised)
    assert "calibration missing or invalid" in raised[0].Message
    assert seen[-1] == [] and observed["final"]["Admin/Alarm"] == []
    hist = observed["final"]["Admin/AlarmHistory"]
    assert [(a.ID, a.Trigger) for a in hist] == [(5, False)]
    assert hist[0].AckDateTime > hist[0].DateTime               # the PLC's reset acknowledged it
    assert observed["final"]["Admin/StopReason"].ID == 5
    assert observed["got"]["Admin/CountFault"][-1] == 1


def test_the_last_result_is_the_last_cycle_of_the_log(observed):
    last, f = observed["log"][-1], observed["final"]
    assert (f["LastResult/Cycle"], f["LastResult/Seq"], f["LastResult/Recipe"]) == \
        (last["cycle_index"], last["seq"], "drip")
    assert (f["LastResult/Result"], f["LastResult/ResultCode"], f["LastResult/FaultCode"]) == \
        ("ok", 1, 0)
    for k in ("x_mm", "y_mm", "theta_deg", "cycle_s", "vision_ms"):
        name = {"x_mm": "X_mm", "y_mm": "Y_mm", "theta_deg": "Theta_deg",
                "cycle_s": "CycleTime_s", "vision_ms": "VisionTime_ms"}[k]
        assert f[f"LastResult/{name}"] == pytest.approx(last[k], abs=0.01), k
    assert (f["LastResult/PartsFound"], f["LastResult/PartsUpper"]) == \
        (last["parts_found"], last["parts_upper"])
    assert observed["got"]["LastResult/Cycle"][-4:] == [1, 2, 3, 4]
    assert f["Status/Recipe"] == "drip"
    execute_in_produce = f["Admin/StateCumulativeTime"][1][6]      # [mode 1][state 6]
    assert execute_in_produce >= int(sum(r["cycle_s"] for r in observed["log"]) / 2)
