"""Benchmark of the OPC UA server (issue 13: data changes reach subscribers within 100 ms).

    .venv/bin/python -m benchmarks.bench_opcua [--cycles N] [--no-write]

The server runs as in ``cellctl run --opcua`` (its own thread and event loop, fed by the
observer calls); a thread plays the cell's PLC loop: N synthetic cycles (default 100) of
six state changes each (Resetting, Idle, Starting, Execute, Completing, Complete) 5 to 40
ms apart, with a cycle result at each Complete.  Three asyncua clients, in a process of their own as a
plant system's would be, subscribe to ``Status/StateCurrent`` and ``LastResult/Cycle``
at publishing intervals of 20, 50 and 250 ms (queue 2000).  Reported: for each client, every change arrived in order or not,
and the latency from the cell's SourceTimestamp to the client's callback (median, p95,
max); and what an observer call costs the cell's thread (wall time, thread CPU time),
which is all the cell ever waits for.  Writes the "opcua" section of docs/BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import socket
import statistics
import tempfile
import threading
import time

from benchmarks.report import machine_line, write_section

INTERVALS_MS = (20, 50, 250)
CYCLE = [("Resetting", 15), ("Idle", 4), ("Starting", 3), ("Execute", 6),
         ("Completing", 16), ("Complete", 17)]
GAPS_S = (0.005, 0.04, 0.02, 0.03, 0.005, 0.01)      # after each state of CYCLE


def _pct(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(cycles: int) -> dict:
    import json
    import signal
    import subprocess
    import sys
    from controller.cell.observer import CycleReport
    from controller.config import load_config
    from controller.opcua.server import OpcuaServer
    from controller.opcua.settings import settings_from_config
    cfg = load_config(None)
    cfg["cell"]["data_dir"] = tempfile.mkdtemp(prefix="bench_opcua_")
    url = f"opc.tcp://127.0.0.1:{_free_port()}"
    server = OpcuaServer(settings_from_config(cfg, url), cfg).start()
    wall, cpu = [], []
    sent: list[int] = []

    def cell_loop():
        def timed(fn, *a):
            t0, c0 = time.perf_counter(), time.thread_time()
            fn(*a)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
        for i in range(cycles):
            for (state, number), gap in zip(CYCLE, GAPS_S):
                timed(server.state_changed, state, number)
                sent.append(number)
                if state == "Complete":
                    timed(server.cycle_finished, CycleReport(
                        cycle=i + 1, seq=i + 1, recipe="drip", product="0", result="ok",
                        result_code=1, cycle_s=3.0), {})
                time.sleep(gap)

    proc = subprocess.Popen([sys.executable, "-m", "benchmarks.bench_opcua", "--client", url],
                            stdout=subprocess.PIPE, text=True)
    try:
        load0 = os.getloadavg()[0]
        assert proc.stdout.readline().strip() == "subscribed", "the client did not start"
        t = threading.Thread(target=cell_loop, name="bench-cell-loop")
        t.start()
        t.join()
        time.sleep(1.5)
        proc.send_signal(signal.SIGINT)       # the client prints what it saw and ends
        handlers = {int(k): v for k, v in json.loads(proc.communicate(timeout=60)[0]).items()}
        load1 = os.getloadavg()[0]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        server.stop()
    out = {"cycles": cycles, "changes": len(sent), "load": (load0, load1),
           "observer_wall_us": (statistics.median(wall) * 1e6, _pct(wall, 0.99) * 1e6,
                                max(wall) * 1e6),
           "observer_cpu_us": (statistics.median(cpu) * 1e6, _pct(cpu, 0.99) * 1e6),
           "clients": {}}
    for ms, h in handlers.items():
        late = [x * 1000 for x in h["late"]]
        out["clients"][ms] = {
            "in_order": h["states"] == sent, "received": len(h["states"]),
            "results_in_order": h["cycles"] == list(range(1, cycles + 1)),
            "late_ms": (statistics.median(late), _pct(late, 0.95), max(late)) if late else
            (float("nan"),) * 3,
            "within_100": sum(x <= 100.0 for x in late) / max(1, len(late))}
    return out


def client(url: str) -> None:
    """The plant side, in its own process: three subscriptions; prints "subscribed", and
    on SIGINT, as one JSON line, what each saw (states, latencies in s, result cycles)."""
    import json
    import signal
    import sys
    from asyncua import Client, ua

    class Handler:
        def __init__(self):
            self.states, self.late, self.cycles = [], [], []

        def datachange_notification(self, node, value, data):
            if node.nodeid.Identifier == "Cell.Status.StateCurrent":
                src = data.monitored_item.Value.SourceTimestamp
                self.states.append(value)
                self.late.append(time.time() - src.timestamp())
            else:
                self.cycles.append(value)

    async def scenario():
        clients, handlers = [], {}
        stop = asyncio.Event()
        asyncio.get_running_loop().add_signal_handler(signal.SIGINT, stop.set)
        try:
            for ms in INTERVALS_MS:
                c = Client(url, timeout=10)
                await c.connect()
                clients.append(c)
                ns = await c.get_namespace_index("urn:cellctl:opcua")
                h = handlers[ms] = Handler()
                sub = await c.create_subscription(ua.CreateSubscriptionParameters(
                    RequestedPublishingInterval=ms, RequestedLifetimeCount=10000,
                    RequestedMaxKeepAliveCount=100, PublishingEnabled=True), h)
                await sub.subscribe_data_change(
                    [c.get_node(ua.NodeId("Cell.Status.StateCurrent", ns)),
                     c.get_node(ua.NodeId("Cell.LastResult.Cycle", ns))], queuesize=2000)
            await asyncio.sleep(1.0)
            for h in handlers.values():           # the initial values
                h.states.clear(), h.late.clear(), h.cycles.clear()
            print("subscribed", flush=True)
            await stop.wait()
        finally:
            for c in clients:
                await c.disconnect()
        return handlers
    json.dump({ms: vars(h) for ms, h in asyncio.run(scenario()).items()}, sys.stdout)


def markdown(r: dict) -> str:
    rows = ["| publishing interval | changes received / sent | all in order (state, result) "
            "| latency median | p95 | max | within 100 ms |", "|---|---|---|---|---|---|---|"]
    for ms, c in r["clients"].items():
        med, p95, mx = c["late_ms"]
        rows.append(f"| {ms} ms | {c['received']} / {r['changes']} | "
                    f"{'yes' if c['in_order'] else 'NO'}, "
                    f"{'yes' if c['results_in_order'] else 'NO'} | {med:.0f} ms | "
                    f"{p95:.0f} ms | {mx:.0f} ms | {100 * c['within_100']:.1f} % |")
    w, cpu = r["observer_wall_us"], r["observer_cpu_us"]
    return "\n".join([
        "## OPC UA server (`benchmarks/bench_opcua.py`, issue 13)",
        "",
        f"{machine_line()}; load average {r['load'][0]:.1f} -> {r['load'][1]:.1f} (the "
        "machine is shared with other sessions).  Command: `.venv/bin/python -m "
        "benchmarks.bench_opcua "
        f"--cycles {r['cycles']}`.",
        "",
        f"{r['cycles']} synthetic cycles, {r['changes']} state changes 5 to 40 ms apart from "
        "a thread playing the cell's PLC loop; three clients in another process subscribed to "
        "`Status/StateCurrent` and `LastResult/Cycle` (queue 2000).  Latency: the cell's "
        "SourceTimestamp to the client's callback.  Target: within 100 ms.",
        "",
        *rows,
        "",
        f"An observer call (what the cell's thread waits for): thread CPU median "
        f"{cpu[0]:.0f} us, p99 {cpu[1]:.0f} us; wall median {w[0]:.0f} us, p99 {w[1]:.0f} "
        f"us, max {w[2]:.0f} us.  The wall time's tail is the server thread holding "
        "Python's GIL (asyncua runs in the cell's process), not the call's own work.",
        "",
        _verdict(r),
    ])


def _verdict(r: dict) -> str:
    within = [ms for ms, c in r["clients"].items() if c["late_ms"][2] <= 100.0]
    complete = all(c["in_order"] and c["results_in_order"] for c in r["clients"].values())
    return ("Every change reached every client, in order." if complete else
            "Some client missed a change or saw it out of order (see the table).") + (
        f"  Every change within 100 ms (max) at a publishing interval of "
        f"{', '.join(f'{ms} ms' for ms in within)}" if within else
        "  No client saw every change within 100 ms") + (
        "; the latency follows the interval the client asks for." if within else ".")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cycles", type=int, default=100)
    ap.add_argument("--no-write", action="store_true")
    ap.add_argument("--client", metavar="URL", help=argparse.SUPPRESS)   # the plant side
    args = ap.parse_args(argv)
    import logging
    logging.getLogger("asyncua").setLevel(logging.ERROR)
    if args.client:
        client(args.client)
        return 0
    r = run(args.cycles)
    md = markdown(r)
    print(md)
    if not args.no_write:
        write_section("opcua", md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
