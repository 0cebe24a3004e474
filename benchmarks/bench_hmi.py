"""The operator screen must not slow the cell: cycle time with and without 5 stalled
WebSocket clients (issue 12), written to docs/BENCHMARKS.md.

Runs the browser test module's timing measurement (marked ``bench``, skipped in the
default suite) with ``CELLCTL_BENCH=1`` and reads the figures it leaves behind::

    python -m benchmarks.bench_hmi [--no-write]

Needs Debian's chromium (the browser tests' own requirement).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from benchmarks.report import machine_line, write_section

ROOT = Path(__file__).resolve().parents[1]
TEST = "tests/test_hmi_browser.py::test_stalled_websocket_clients_do_not_delay_the_cycle"
CMD = "python -m benchmarks.bench_hmi"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-write", action="store_true", help="print only")
    args = ap.parse_args(argv)
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "hmi.json"
        env = dict(os.environ, CELLCTL_BENCH="1", CELLCTL_BENCH_OUT=str(out))
        p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-s", "-p",
                            "no:cacheprovider", TEST], cwd=ROOT, env=env,
                           capture_output=True, text=True)
        if not out.exists():
            sys.stderr.write(p.stdout[-3000:] + p.stderr[-2000:])
            print("bench_hmi: the measurement did not run (see above)", file=sys.stderr)
            return 2
        res = json.loads(out.read_text())
    q25, paired = res["q25_ratio"], res["paired_ratios"]
    verdict = "met" if abs(q25 - 1.0) <= 0.05 else "NOT met"
    md = "\n".join([
        "## Operator screen: cycle time with 5 stalled WebSocket clients (`benchmarks/bench_hmi.py`)",
        "",
        f"Machine: {machine_line()}; load average (1/5/15 min) {load0[0]:.1f}/{load0[1]:.1f}/"
        f"{load0[2]:.1f} before, {res['load'][0]:.1f}/{res['load'][1]:.1f}/{res['load'][2]:.1f} "
        "after (shared machine: wall time is pessimistic and noisy).",
        f"Command: `{CMD}`.  The simulated cell runs drip cycles with the screen served; "
        "5 WebSocket clients that never read connect before every other cycle and stay "
        "for that cycle (A B A B ...); the figure is the cell's own cycle time (CYCLE_REQ "
        "seen to DONE written).",
        "",
        "| figure | without clients | with 5 stalled clients | ratio | target |",
        "|---|---|---|---|---|",
        f"| cycles (OK drip) | {len(res['without_s'])} | {len(res['with_s'])} | | |",
        f"| fast quartile (25th percentile) cycle time | "
        f"{statistics.quantiles(res['without_s'], n=4)[0]:.3f} s | "
        f"{statistics.quantiles(res['with_s'], n=4)[0]:.3f} s | {q25:.3f} | "
        f"within 5 %: {verdict} |",
        f"| median cycle time | {statistics.median(res['without_s']):.3f} s | "
        f"{statistics.median(res['with_s']):.3f} s | "
        f"{statistics.median(res['with_s']) / statistics.median(res['without_s']):.3f} | |",
        f"| median of paired ratios (a stalled cycle / the mean of its neighbours) | | | "
        f"{statistics.median(paired):.3f} | |",
    ])
    print(md)
    if not args.no_write:
        write_section("hmi", md)
    return 0 if verdict == "met" else 1


if __name__ == "__main__":
    sys.exit(main())
