"""The OPC UA server on its own (issue 13): latency and order of state changes, who may
do what, the node table, AccCount from the cycle log.  The cell is replaced by the
observer calls it makes (from a thread, as its PLC loop does) and by a controller
that records Stop / Reset; tests/test_opcua_cell.py runs the real simulated cell."""

from __future__ import annotations

import asyncio
import re
import socket
import statistics
import threading
import time
from pathlib import Path

import pytest

from controller.config import load_config, resolve_path

pytestmark = pytest.mark.timeout(120)

ROOT = Path(__file__).resolve().parents[1]
PASSWORD = "correct-horse-7"
SEQUENCE = [("Resetting", 15), ("Idle", 4), ("Starting", 3), ("Execute", 6),
            ("Completing", 16), ("Complete", 17), ("Resetting", 15), ("Idle", 4),
            ("Starting", 3), ("Execute", 6), ("Aborting", 8), ("Aborted", 9),
            ("Clearing", 1), ("Stopped", 2), ("Resetting", 15), ("Idle", 4)]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class FakeController:
    """What the server calls for Stop / Reset: the cell's LocalCommands (controller.local),
    here one that records the calls, accepts the Stop and refuses the Reset."""

    def __init__(self):
        self.calls: list[tuple[str, str, str]] = []
        self.local = self

    def submit(self, command, user, role, args=None, timeout_s=3.0):
        from controller.cell.commands import CommandRefused
        self.calls.append((command, user, role))
        if command == "reset":
            raise CommandRefused("nothing to reset: the cell is Idle and not faulted")
        return {"command": command, "user": user, "accepted": True,
                "message": "stop: the cell goes to Stopped; Reset releases it"}


def cell_cfg(tmp: Path, **opcua) -> dict:
    from controller.opcua.security import hash_password
    cfg = load_config()
    cfg["cell"]["data_dir"] = str(tmp)
    cfg["opcua"].update(opcua)
    cfg["opcua"]["users"] = {"alice": {"password_hash": hash_password(PASSWORD)}}
    return cfg


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    from controller.cyclelog import CycleLog
    from controller.opcua.server import OpcuaServer
    from controller.opcua.settings import settings_from_config
    tmp = tmp_path_factory.mktemp("opcua")
    cfg = cell_cfg(tmp, commands=True)
    log = CycleLog(resolve_path(cfg, cfg["cell"]["log_db"]))     # two earlier cycles
    for status in ("ok", "ng"):
        log.finish_cycle(log.start_cycle(recipe="drip", product="default", seq=1), status=status)
    log.close()
    url = f"opc.tcp://127.0.0.1:{free_port()}"
    fake = FakeController()
    server = OpcuaServer(settings_from_config(cfg, url), cfg).start().attach(fake)
    try:
        yield {"server": server, "url": url, "fake": fake, "cfg": cfg}
    finally:
        server.stop()


async def _connect(url, user=None, password=None):
    from asyncua import Client
    c = Client(url, timeout=10)
    if user:
        c.set_user(user)
        c.set_password(password)
    await c.connect()
    return c


async def _node(c, key: str):
    from asyncua import ua
    ns = await c.get_namespace_index("urn:cellctl:opcua")
    return c.get_node(ua.NodeId("Cell" + (f".{key.replace('/', '.')}" if key else ""), ns))


def test_every_state_change_reaches_a_subscriber_in_order_and_within_100_ms(served):
    from asyncua import ua
    server = served["server"]

    class Handler:
        got: list = []

        def datachange_notification(self, node, value, data):
            self.got.append((time.time(), value, data.monitored_item.Value.SourceTimestamp))

    def cell_loop():              # the controller's loop thread, a tick apart or less
        for state, number in SEQUENCE:
            server.state_changed(state, number)
            time.sleep(0.005 if state == "Completing" else 0.02)

    async def run():
        c = await _connect(served["url"])
        try:
            h = Handler()
            sub = await c.create_subscription(ua.CreateSubscriptionParameters(
                RequestedPublishingInterval=20, RequestedLifetimeCount=3000,
                RequestedMaxKeepAliveCount=100, PublishingEnabled=True), h)
            await sub.subscribe_data_change(await _node(c, "Status/StateCurrent"), queuesize=200)
            await asyncio.sleep(0.3)
            h.got.clear()
            t = threading.Thread(target=cell_loop)
            t.start()
            await asyncio.get_running_loop().run_in_executor(None, t.join)
            await asyncio.sleep(0.5)
            await sub.delete()
            return list(h.got)
        finally:
            await c.disconnect()
    got = asyncio.run(run())
    assert [v for _, v, _ in got] == [n for _, n in SEQUENCE]
    late = [t - src.timestamp() for t, _, src in got]
    print("state change to subscriber, ms (sorted):", sorted(round(x * 1000) for x in late))
    # the cell's time of the change (SourceTimestamp) to the subscriber's callback
    assert statistics.median(late) < 0.1, [round(x * 1000) for x in late]
    assert max(late) < 1.0, [round(x * 1000) for x in late]


def test_an_anonymous_session_reads_but_its_write_and_method_call_are_refused(served):
    from asyncua import ua
    from asyncua.ua.uaerrors import BadUserAccessDenied

    async def run():
        c = await _connect(served["url"])
        try:
            state = await _node(c, "Status/StateCurrent")
            value = await state.read_value()
            with pytest.raises(BadUserAccessDenied):
                await state.write_value(ua.DataValue(ua.Variant(4, ua.VariantType.Int32)))
            ms = await _node(c, "BaseStateMachine/MachineState")
            stop = await _node(c, "BaseStateMachine/MachineState/Stop")
            with pytest.raises(BadUserAccessDenied):
                await ms.call_method(stop.nodeid)
            return value, await state.read_value()
        finally:
            await c.disconnect()
    before, after = asyncio.run(run())
    assert before == after
    assert served["fake"].calls == []


def test_an_authenticated_user_may_call_stop_and_reset_and_is_named_but_may_not_write(served):
    from asyncua import ua
    from asyncua.ua.uaerrors import BadInvalidState, BadUserAccessDenied

    async def run():
        c = await _connect(served["url"], "alice", PASSWORD)
        try:
            ms = await _node(c, "BaseStateMachine/MachineState")
            await ms.call_method((await _node(c, "BaseStateMachine/MachineState/Stop")).nodeid)
            with pytest.raises(BadInvalidState):     # the controller refused it
                await ms.call_method(
                    (await _node(c, "BaseStateMachine/MachineState/Reset")).nodeid)
            last = await (await _node(c, "LastCommand")).read_value()
            with pytest.raises(BadUserAccessDenied):
                await (await _node(c, "Status/StateCurrent")).write_value(
                    ua.DataValue(ua.Variant(4, ua.VariantType.Int32)))
            return last
        finally:
            await c.disconnect()
    last = asyncio.run(run())
    assert served["fake"].calls == [("stop", "OPC UA user alice", "operator"),
                                    ("reset", "OPC UA user alice", "operator")]
    assert re.search(r"Reset by alice: refused: nothing to reset", last), last


def test_a_wrong_password_is_refused_at_login(served):
    from asyncua.ua.uaerrors import BadUserAccessDenied

    async def run():
        await _connect(served["url"], "alice", "not-the-password")
    with pytest.raises(BadUserAccessDenied):
        asyncio.run(run())


def test_accumulated_counts_start_from_the_cycle_log_and_counts_from_the_servers_start(served):
    from controller.cell.observer import CycleReport
    from controller.cell.runtime import CycleOutcome
    server = served["server"]
    server.cycle_finished(CycleReport(cycle=1, seq=9, recipe="drip", product="default",
                                      result="ok", result_code=1, cycle_s=2.0,
                                      outcome=CycleOutcome(result_code=1, parts_found=3,
                                                           parts_upper=1, x_mm=650.5)), {})

    async def run():
        c = await _connect(served["url"])
        try:
            await c.load_data_type_definitions()
            cycle = await _node(c, "LastResult/Cycle")
            for _ in range(50):                 # written by the server's loop: at most 5 s
                if await cycle.read_value() == 1:
                    break
                await asyncio.sleep(0.1)
            return {k: await (await _node(c, k)).read_value() for k in (
                "Admin/ProdProcessedCount", "Admin/ProdDefectiveCount", "Admin/AccCountOk",
                "Admin/CountOk", "LastResult/X_mm", "LastResult/PartsUpper")}
        finally:
            await c.disconnect()
    v = asyncio.run(run())
    drip = {e.Name: e for e in v["Admin/ProdProcessedCount"]}["drip"]
    assert (drip.ID, drip.Count, drip.AccCount) == (2, 1, 3)   # the log held an OK and an NG
    ng = {e.Name: e for e in v["Admin/ProdDefectiveCount"]}["drip"]
    assert (ng.Count, ng.AccCount) == (0, 1)
    assert (v["Admin/CountOk"], v["Admin/AccCountOk"]) == (1, 2)
    assert (v["LastResult/X_mm"], v["LastResult/PartsUpper"]) == (650.5, 1)


def test_results_that_follow_each_other_faster_than_the_server_writes_all_arrive_in_order(
        served):
    from controller.cell.observer import CycleReport
    server = served["server"]

    class Handler:
        def __init__(self):
            self.got = []

        def datachange_notification(self, node, value, data):
            self.got.append((node.nodeid.Identifier.rsplit(".", 1)[-1], value))

    def cell_loop():                # three results back to back, no pause between them
        for i, result in ((10, "ok"), (11, "ng"), (12, "ok")):
            server.cycle_finished(CycleReport(cycle=i, seq=i, recipe="drip", product="0",
                                              result=result, cycle_s=1.0), {})

    async def run():
        c = await _connect(served["url"])
        try:
            h = Handler()
            sub = await c.create_subscription(20, h)
            await sub.subscribe_data_change([await _node(c, "LastResult/Cycle"),
                                             await _node(c, "LastResult/Result")],
                                            queuesize=100)
            await asyncio.sleep(0.3)
            h.got.clear()
            t = threading.Thread(target=cell_loop)
            t.start()
            await asyncio.get_running_loop().run_in_executor(None, t.join)
            for _ in range(50):
                if ("Cycle", 12) in h.got:
                    break
                await asyncio.sleep(0.1)
            await asyncio.sleep(0.1)
            await sub.delete()
            return h.got
        finally:
            await c.disconnect()
    got = asyncio.run(run())
    assert [v for k, v in got if k == "Cycle"] == [10, 11, 12]
    assert [v for k, v in got if k == "Result"][-2:] == ["ng", "ok"]   # 10's ok may repeat


def test_every_node_below_the_cell_is_browsable_and_listed_in_docs_opcua(served):
    from asyncua import ua
    from controller.opcua.space import markdown_table

    async def walk():
        c = await _connect(served["url"])
        try:
            root = await _node(c, "")
            out = []

            async def down(node, path):
                out.append(path)
                for ref in await node.get_references(refs=ua.ObjectIds.HierarchicalReferences):
                    if ref.NodeClass in (ua.NodeClass.Object, ua.NodeClass.Variable,
                                         ua.NodeClass.Method) and ref.IsForward:
                        await down(c.get_node(ref.NodeId), f"{path}/{ref.BrowseName.Name}")
            await down(root, "Cell")
            return out
        finally:
            await c.disconnect()
    browsed = asyncio.run(walk())
    docs = served["server"].space.docs      # a server with Stop / Reset: what the page shows
    assert sorted(browsed) == sorted(d.path for d in docs)
    table = markdown_table(docs)
    page = (ROOT / "docs" / "OPCUA.md").read_text("utf-8")
    begin, end = "<!-- nodes: `cellctl opcua nodes` -->\n", "<!-- /nodes -->"
    assert begin in page and end in page
    in_page = page.split(begin, 1)[1].split(end, 1)[0]
    assert in_page == table, "docs/OPCUA.md's node table is stale: paste `cellctl opcua nodes`"


def test_the_numbers_of_the_model_are_the_nodeids_and_state_numbers_of_the_nodeset():
    import xml.etree.ElementTree as ET
    from controller.opcua import model as M
    from controller.opcua.space import NODESET
    x = "{http://opcfoundation.org/UA/2011/03/UANodeSet.xsd}"
    nodes = {el.get("NodeId"): el for el in ET.parse(NODESET).getroot() if el.get("NodeId")}

    def name(num):
        return nodes[f"ns=1;i={num}"].get("BrowseName").split(":")[-1]
    for table in (M.TYPE_IDS, M.DATATYPE_IDS, M.REFTYPE_IDS):
        assert {n: name(i) for n, i in table.items()} == {n: n for n in table}
    assert name(72) == "PackMLObjects"
    for sm, states in M.STATES.items():
        type_id = f"ns=1;i={M.TYPE_IDS[sm]}"
        for state, (num, number) in states.items():
            el = nodes[f"ns=1;i={num}"]
            assert name(num) == state
            refs = {(r.get("ReferenceType"), r.get("IsForward", "true"), r.text)
                    for r in el.iter(f"{x}Reference")}
            assert ("HasComponent", "false", type_id) in refs, (sm, state)
            (prop,) = [nodes[t] for kind, _, t in refs if kind == "HasProperty"]
            assert prop.get("BrowseName") == "StateNumber"
            assert int("".join(prop.find(f"{x}Value").itertext())) == number, state
