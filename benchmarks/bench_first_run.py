"""The README's two commands, as a new user runs them: time and what the terminal shows.

    python -m benchmarks.bench_first_run [--cycles 10] [--install] [--tests] [--no-write]

Runs ``cellctl run --cycles N`` in an empty folder on a pseudo-terminal (as in a
terminal window: progress bars and the live cycle line are drawn) and checks what an
operator sees: no warning on the embedded cell, no line that starts with a timestamp,
no Python or OpenCV warning text, progress shown, an explained summary.  ``--install``
first times the README's set-up (a new venv, ``pip install -e .``) in that folder;
``--tests`` times the README's test command (``python -m pytest -q`` in the repository).
Wall-clock figures on a shared machine are pessimistic: the load average is recorded
with each, and the CPU time of the child processes.  Writes the ``first-run`` section
of docs/BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.report import machine_line, write_section

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from term_screen import BAR, TIMESTAMP, run_in_pty, screen_lines  # noqa: E402

FORBIDDEN = ("Warning:", "RuntimeWarning", "Mean of empty slice", "[ WARN", "global loadsave",
             ">>>>>", "Traceback", "true drip picks ok -")


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _timed(fn):
    load0, cpu0, t0 = os.getloadavg()[0], _children_cpu_s(), time.monotonic()
    out = fn()
    return out, time.monotonic() - t0, _children_cpu_s() - cpu0, (load0, os.getloadavg()[0])


def install(folder: Path) -> Path:
    subprocess.run([sys.executable, "-m", "venv", str(folder / ".venv")], check=True)
    pip = folder / ".venv" / "bin" / "pip"
    subprocess.run([str(pip), "install", "-q", "-e", str(ROOT)], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return folder / ".venv" / "bin" / "cellctl"


def first_run(cellctl: list[str], folder: Path, cycles: int) -> tuple[int, str]:
    env = dict(os.environ, TERM="xterm", PYTHONPATH=str(ROOT))
    return run_in_pty(cellctl + ["run", "--cycles", str(cycles)], cwd=folder, env=env,
                      timeout_s=1800)


def check(raw: str) -> dict:
    shown = screen_lines(raw)
    return {
        "exit code 0": None,
        "first line names the log file": bool(shown) and shown[0].startswith("log: "),
        "no warning line": not [s for s in shown if s.startswith(("warning:", "error:"))],
        "no line starting with a timestamp": not [s for s in shown if TIMESTAMP.match(s)],
        "no Python/OpenCV warning text": not [f for f in FORBIDDEN if f in raw],
        "progress bars drawn": bool(BAR.search(raw)),
        "live cycle line drawn": bool(re.search(r"cycle \d+ dp product \d+: Execute / ", raw)),
        "summary explained": any(s.startswith("summary: ") for s in shown)
        and any(s.startswith("  cycle time, PLC request to DONE") for s in shown),
    }


def trimmed(raw: str, keep: int = 12) -> list[str]:
    shown = screen_lines(raw)
    if len(shown) <= 2 * keep:
        return shown
    return shown[:keep] + [f"... ({len(shown) - 2 * keep} lines) ..."] + shown[-keep:]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_first_run")
    ap.add_argument("--cycles", type=int, default=10)
    ap.add_argument("--install", action="store_true", help="time the venv + pip install too")
    ap.add_argument("--tests", action="store_true", help="time the README's test command too")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    folder = Path(tempfile.mkdtemp(prefix="cellctl-first-run-"))
    rows = []
    try:
        if args.install:
            exe, wall, cpu, load = _timed(lambda: install(folder))
            cellctl = [str(exe)]
            rows.append(("`python3 -m venv .venv && .venv/bin/pip install -e .`", wall, cpu,
                         load))
        else:
            cellctl = [sys.executable, "-m", "controller"]
        (rc, raw), wall, cpu, load = _timed(lambda: first_run(cellctl, folder, args.cycles))
        rows.append((f"`cellctl run --cycles {args.cycles}` (empty folder, a terminal)", wall,
                     cpu, load))
        checks = check(raw)
        checks["exit code 0"] = rc == 0
        if args.tests:
            (trc, tout), twall, tcpu, tload = _timed(lambda: _tests())
            rows.append((f"`python -m pytest -q` ({_tail(tout)})", twall, tcpu, tload))
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    for what, wall, cpu, load in rows:
        print(f"{what}: {wall:.0f} s wall, {cpu:.0f} s CPU of the child processes, "
              f"load {load[0]:.1f} -> {load[1]:.1f}")
    for k, ok in checks.items():
        print(f"  [{'x' if ok else ' '}] {k}")
    for s in screen_lines(raw):     # what failed the warning check, in full
        if s.startswith(("warning:", "error:")):
            print(f"  -> {s}")
    print("\n".join(trimmed(raw)))
    if not args.no_write:
        write_section("first-run", _markdown(rows, checks, raw, args))
    return 0 if all(checks.values()) else 1


def _tests() -> tuple[int, str]:
    p = subprocess.run([sys.executable, "-m", "pytest", "-q"],
                       cwd=ROOT, capture_output=True, text=True, timeout=3600)
    return p.returncode, p.stdout


def _tail(out: str) -> str:
    lines = [s for s in out.strip().splitlines() if " passed" in s or " failed" in s]
    return lines[-1].strip("= ") if lines else "no summary"


def _markdown(rows, checks, raw, args) -> str:
    cmd = "python -m benchmarks.bench_first_run" + (" --install" if args.install else "") + \
        (" --tests" if args.tests else "") + \
        (f" --cycles {args.cycles}" if args.cycles != 10 else "")
    out = ["## The README's commands as a new user runs them (`benchmarks/bench_first_run.py`)",
           "", f"Command: `{cmd}`; {machine_line()}.  Wall time on a shared machine is "
           "pessimistic: the load average (1 min, before -> after) and the CPU time of the "
           "child processes are given with it.", "",
           "| step | wall | CPU (children) | load |", "|---|---|---|---|"]
    for what, wall, cpu, load in rows:
        out.append(f"| {what} | {wall:.0f} s | {cpu:.0f} s | {load[0]:.1f} -> {load[1]:.1f} |")
    out += ["", "What the terminal showed, checked:", ""]
    out += [f"- [{'x' if ok else ' '}] {k}" for k, ok in checks.items()]
    out += ["", "The screen at the end (trimmed):", "", "```"] + trimmed(raw) + ["```"]
    return "\n".join(out)


if __name__ == "__main__":
    sys.exit(main())
