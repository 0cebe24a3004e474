"""``cellctl run``: run the cell (the contract of issue 6; keep these names and fields).

    cellctl run [--config C] [--recipe dp|drip] [--cycles N] [--json] [--plc URL]
                [--robot URL] [--camera NAME=URL] [--light URL] [--inject SPEC] [--seed S]
                [--hmi [HOST:]PORT | --no-hmi] [--opcua opc.tcp://HOST:PORT]

With no config: the embedded simulated cell (devices started by cellctl, a
calibration made with the wizard's --auto when none exists), cycles driven by
the PLC emulator until Ctrl-C or N cycles, then a summary.  ``--plc URL``
naming another PLC: the cell follows it, no PLC emulator.  After N cycles, on
Ctrl-C and on SIGTERM the run ends cleanly: the cycle in progress completes
its handshake (RESULT_ACK awaited, DONE cleared), then READY and AUTO drop
and the heartbeat stops before the devices close (a second Ctrl-C stops at
once).  ``--json``: one line per cycle (``cycle, seq, recipe, result, result_code, fault_code,
iterations, residual_mm, residual_deg, cycle_s, vision_ms``, plus
``true_residual_mm`` / ``true_pick_ok`` with simulated devices).  ``--opcua URL``
(or ``[opcua] url``) serves the cell's PackML state, counts, alarms and results over
OPC UA for the run (docs/OPCUA.md); it is started before the cell and stopped after
the devices close, and a server that may not start ends the run before anything moves.

The operator screen (docs/HMI.md) is served while the cell runs when the
config's ``hmi.enabled`` is set (the embedded default: 127.0.0.1:8080) or
``--hmi [HOST:]PORT`` is given; its address is printed before the first cycle.

What the operator sees (stderr; the cycle lines on stdout): the log file's
name first, the products that are not taught, on a terminal one live line
with the cycle in progress (state, step, time since the PLC's request), one
line per finished cycle, and a summary whose every figure is named.

Exit codes (the table of ``cellctl --help``): 0 every cycle ended OK or NG;
1 some cycle faulted (cleared by the PLC or left faulted); 2 an error before or
while running (config, device); 130 interrupted (Ctrl-C or SIGTERM), after the
clean end above.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import sys
import threading
import time

from controller.cli.common import (OutputClosed, add_config_option, add_device_overrides,
                                   config_from_args, simulation, start_run_log, write_out)
from controller.console import console, console_handler

EXIT_OK, EXIT_FAILED, EXIT_INTERRUPTED = 0, 1, 130
LIVE_PERIOD_S = 0.25


def register(subparsers) -> None:
    p = subparsers.add_parser("run", help="run the cell (default: the embedded simulated cell)")
    add_config_option(p)
    p.add_argument("--recipe", choices=("dp", "drip"), default=None,
                   help="recipe the embedded PLC emulator requests (default: its policy, dp)")
    p.add_argument("--product", type=int, default=0,
                   help="PRODUCT the embedded PLC emulator requests (0 = recipe default)")
    p.add_argument("--cycles", type=int, default=None, metavar="N",
                   help="stop after N cycles (default: until Ctrl-C)")
    p.add_argument("--json", action="store_true", help="one JSON line per cycle")
    p.add_argument("--inject", metavar="SPEC", default="",
                   help="simulated cell: NAME@cycle=N or NAME@p=P, comma-separated "
                        "(pstop, estop, robot-drop, plc-heartbeat, plc-drop, camera-timeout, "
                        "camera-corrupt, calib-damage)")
    p.add_argument("--seed", type=int, default=7, help="simulated cell seed")
    p.add_argument("--opcua", metavar="URL", default=None,
                   help="serve the cell over OPC UA at opc.tcp://HOST:PORT (overrides "
                        "opcua.url; off loopback it needs `cellctl opcua make-cert`)")
    screen = p.add_mutually_exclusive_group()
    screen.add_argument("--hmi", metavar="[HOST:]PORT", default=None,
                        help="serve the operator screen at this address (default: the "
                             "config's [hmi]; the embedded cell: 127.0.0.1:8080)")
    screen.add_argument("--no-hmi", action="store_true", help="no operator screen")
    add_device_overrides(p)
    p.set_defaults(func=run)


# -- one line per cycle --------------------------------------------------------------------------
def status_line(r) -> str:
    """``cycle 3 (seq 3) dp OK: 1 correction, residual 8.7 um 0.0001 deg (true 5.5 um);
    16.77 s, vision 357 ms``: every figure named."""
    head = f"cycle {r.cycle} (seq {r.seq}) {r.recipe} {r.result.upper()}"
    if r.result == "fault":
        return f"{head} fault {r.fault_code}: {r.message}; {r.cycle_s:.2f} s"
    if r.result == "ng":
        body = f" {r.result_code}: {r.message}"
    elif r.recipe == "dp":
        moves = f"{r.iterations} correction{'' if r.iterations == 1 else 's'}"
        body = (f": {moves}, residual {r.residual_mm * 1000:.1f} um {r.residual_deg:.4f} deg"
                + (f" (true {r.true_residual_mm * 1000:.1f} um)"
                   if r.true_residual_mm is not None else ""))
    else:
        body = "" if r.true_pick_ok is None else \
            f": picked {'an upper part (true)' if r.true_pick_ok else 'the WRONG part (true)'}"
    return f"{head}{body}; {r.cycle_s:.2f} s, vision {r.vision_ms:.0f} ms"


def live_text(controller, t0: float) -> str:
    """The live line: the cycle in progress (state, recipe step, seconds since the
    PLC's request), or what the cell waits for."""
    now = time.monotonic()
    c = controller.cycle
    state = controller.state
    if c is not None and not c.finished and c.t_request:
        recipe = getattr(getattr(controller, "jobs", None), "last_recipe", None)
        step = getattr(recipe, "step", "") if c.recipe else ""
        where = f"{state} / {step}" if step and step != "done" else state
        what = f"cycle {c.cycle} {c.recipe or ''} product {c.product or '?'}".replace("  ", " ")
        return f"{what}: {where}, {now - c.t_request:.1f} s"
    if state in ("Aborting", "Aborted", "Clearing"):
        return f"cell {state}: fault {controller.fault_code}, waiting for the PLC's FAULT_RESET"
    return f"cell {state}: waiting for the PLC's cycle request ({now - t0:.0f} s running)"


class _LiveLine:
    """On a terminal: redraw the cycle in progress every 0.25 s (a daemon thread)."""

    def __init__(self, run_):
        self.run_, self.t0 = run_, time.monotonic()
        self._stop = threading.Event()
        self._thread = None

    def start(self) -> "_LiveLine":
        if console().tty:
            self._thread = threading.Thread(target=self._loop, name="run-live-line",
                                            daemon=True)
            self._thread.start()
        return self

    def _loop(self) -> None:
        while not self._stop.wait(LIVE_PERIOD_S):
            try:
                console().live(live_text(self.run_.controller, self.t0))
            except Exception:      # a line of text must never stop the run
                pass

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(1.0)
        console().end_live()


# -- the summary -------------------------------------------------------------------------------
def summary_lines(summ: dict, records, simulated: bool) -> list[str]:
    """The run's summary; a figure that does not apply to this run is left out."""
    def um(v):
        return f"{v * 1000:.1f} um"
    lines = [f"summary: {summ['cycles']} cycle{'' if summ['cycles'] == 1 else 's'}: "
             f"{summ['ok']} OK, {summ['ng']} NG (part not processed: not found, not aligned "
             f"or rejected), {summ['fault']} faulted"]
    if summ["cycle_s_median"] is not None:
        lines.append(f"  cycle time, PLC request to DONE: median {summ['cycle_s_median']:.2f} s, "
                     f"95th percentile {summ['cycle_s_p95']:.2f} s")
    if summ["iterations_median"] is not None:
        lines.append(f"  DP corrections per OK cycle (alignment moves before the place): "
                     f"median {summ['iterations_median']:g}")
    if summ["residual_mm_median"] is not None:
        lines.append(f"  DP residual, largest plate-to-target corner distance as the cameras "
                     f"measured it: median {um(summ['residual_mm_median'])}, 95th percentile "
                     f"{um(summ['residual_mm_p95'])} (tolerance: dp.tolerance_mm)")
    if simulated and summ["true_residual_mm_median"] is not None:
        lines.append(f"  DP true residual, the same distance in the simulated world after the "
                     f"place: median {um(summ['true_residual_mm_median'])}, 95th percentile "
                     f"{um(summ['true_residual_mm_p95'])}")
    picks = [r for r in records if r.recipe == "drip" and r.result == "ok"]
    if simulated and picks:
        good = sum(bool(r.true_pick_ok) for r in picks)
        lines.append(f"  drip picks that took an upper part, grasped within 2 mm (simulated "
                     f"world): {good} of {len(picks)}")
    return lines


def _stdout_for_json_only():
    """With ``--json`` stdout must hold nothing but the JSON lines, yet native code
    (ur_rtde prints "Reconnecting..." on a lost link) writes to file descriptor 1.
    Keep a private copy of the real stdout for the JSON and point fd 1 at stderr."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):
        return sys.stdout          # not a real file (captured): nothing native can reach it
    if fd != 1:
        return sys.stdout
    sys.stdout.flush()
    json_fd = os.dup(1)
    os.dup2(2, 1)
    return os.fdopen(json_fd, "w", buffering=1, encoding="utf-8")


class _FaultShownByItsCycleLine(logging.Filter):
    """A fault that ends a cycle is reported by that cycle's line: the controller's own
    ``FAULT n: ...`` record goes to the log file, not a second time to the terminal.
    A fault outside a cycle (the PLC link lost while idle) is still shown."""

    def __init__(self, run_):
        super().__init__()
        self.run_ = run_

    def filter(self, record: logging.LogRecord) -> bool:
        if record.name != "controller.cell.controller" or not str(record.msg).startswith("FAULT"):
            return True
        try:
            c = self.run_.controller.cycle
        except AttributeError:           # no session (yet, or any more)
            return True
        return c is None or c.finished


def report_readiness(session) -> None:
    """Once at start: each product the PLC may request that is not ready, one line
    (a missing model is no warning: a cycle of that product ends NG with the reason)."""
    for line in getattr(session, "not_ready", {}).values():
        console().line(line)


class _Terminated(KeyboardInterrupt):
    """SIGTERM, handled as Ctrl-C: the run ends cleanly."""


def _raise_terminated(_signum, _frame):
    raise _Terminated()


def run(args) -> int:
    from controller.cell.inject import InjectionPlan, parse_spec
    from controller.cell.runner import CellRun
    from cellctl.errors import ConfigError
    cfg = config_from_args(args)
    screen_options(cfg, args)
    plan = InjectionPlan(parse_spec(args.inject), seed=args.seed) if args.inject else None
    if args.cycles is not None and args.cycles < 1:
        raise ConfigError(f"must be >= 1, got {args.cycles}", key="--cycles")
    from controller.opcua.settings import settings_from_config
    opcua = settings_from_config(cfg, args.opcua)     # refused here, before anything starts
    start_run_log(cfg)
    requests = CellRun.plc_requests(args.recipe, args.cycles, (args.product,))
    # SIGTERM (a service manager, `kill`) ends the run as Ctrl-C does: cleanly
    try:
        old_term = signal.signal(signal.SIGTERM, _raise_terminated)
    except ValueError:          # not the main thread (an embedding program): its own policy
        old_term = None
    try:
        with _opcua_server(opcua, cfg) as server, \
                simulation(cfg, seed=args.seed, plc_requests=requests) as sim:
            return _run(args, cfg, sim, plan, server)
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)


@contextlib.contextmanager
def _opcua_server(settings, cfg):
    """The run's OPC UA server (None when not asked for), stopped after the run."""
    if settings is None:
        yield None
        return
    from controller.opcua.server import OpcuaServer
    server = OpcuaServer(settings, cfg).start()
    console().line(settings.describe())
    try:
        yield server
    finally:
        server.stop()


def screen_options(cfg: dict, args) -> None:
    """``--hmi [HOST:]PORT`` / ``--no-hmi`` laid over the config's ``[hmi]`` (checked
    before anything starts)."""
    from controller.hmi.server import parse_bind
    hmi = cfg["hmi"]
    if getattr(args, "no_hmi", False):
        hmi["enabled"] = False
    elif getattr(args, "hmi", None):
        hmi["bind"], hmi["port"] = parse_bind(args.hmi)
        hmi["enabled"] = True


def start_screen(cfg: dict, run_, sim):
    """The operator screen of the running cell, or None (``hmi.enabled`` off)."""
    from controller.config import resolve_path
    from controller.hmi.server import serve_cell
    hmi = dict(cfg["hmi"])
    if not hmi["enabled"]:
        return None
    for k in ("tls_cert", "tls_key"):
        if hmi[k]:
            hmi[k] = str(resolve_path(cfg, hmi[k]))
    # a rehearsal on the simulated cell takes a free port when its own is in use
    hmi["_fallback_port"] = sim is not None
    srv = serve_cell(run_.controller, hmi, run_.session.cyclelog)
    users = len(hmi["users"])
    console().line(f"operator screen: {srv.url} ("
                   + (f"{users} user{'' if users == 1 else 's'} may act" if users else
                      "no users yet: `cellctl hmi add-user NAME --role operator --config "
                      "FILE` lets one act") + ")")
    return srv


#: how long the end of a run waits for the PLC's FAULT_RESET of a last faulted cycle: the
#: emulated PLC resets after its own delay (0.5 s by default, longer under load); a line
#: PLC resets by its own logic or an operator's button, typically within a few seconds.
#: Past the wait the run ends and says "cell left FAULTED" (the fault stays on the PLC).
FAULT_RESET_WAIT_S = {"emulated": 8.0, "external": 3.0}


def _fault_reset_wait_s(sim) -> float:
    return FAULT_RESET_WAIT_S["emulated" if (sim is not None and sim.plc is not None)
                              else "external"]


def _run(args, cfg, sim, plan, server=None) -> int:
    from controller.cell.runner import CellRun, summary
    run_ = CellRun(cfg, sim=sim, cycles=args.cycles, inject=plan, products=(args.product,),
                   wizard_stream=sys.stderr, observers=[server] if server else ())
    interrupted = ""
    json_out = _stdout_for_json_only() if args.json else None
    handler = console_handler()
    dedupe = _FaultShownByItsCycleLine(run_)
    if handler is not None:
        handler.addFilter(dedupe)

    def on_record(rec):
        # through the console: on a terminal the live line is erased first
        text = json.dumps(rec.contract(run_.simulated), separators=(",", ":")) \
            if args.json else status_line(rec)
        try:
            console().line(text, stream=json_out if args.json else sys.stdout)
        except BrokenPipeError:
            raise OutputClosed() from None
    try:
        with run_:
            if server is not None:
                server.attach(run_.controller)
            report_readiness(run_.session)
            screen = start_screen(cfg, run_, sim)
            live = _LiveLine(run_).start()
            try:
                try:
                    run_.run(on_record)
                except KeyboardInterrupt as exc:
                    interrupted = "SIGTERM" if isinstance(exc, _Terminated) else "Ctrl-C"
                if not interrupted:   # give the PLC's FAULT_RESET a moment after the last cycle
                    run_.wait_fault_cleared(_fault_reset_wait_s(sim))
                if screen is not None:          # before the devices close
                    screen.stop()
                    screen = None
                # the cycle in progress completes its handshake, READY/AUTO drop, the
                # heartbeat stops, the devices close; a second Ctrl-C / SIGTERM stops at once
                run_.finish(on_record)
                ctl = run_.controller
                cleared = ctl.state not in ("Aborting", "Aborted", "Clearing")
                fault_left = (ctl.fault_code, ctl.fault_message)
            finally:
                live.stop()
                if screen is not None:
                    screen.stop()
    finally:
        if handler is not None:
            handler.removeFilter(dedupe)
    summ = summary(run_.records)
    out = sys.stderr if args.json else sys.stdout
    lines = summary_lines(summ, run_.records, run_.simulated)
    if plan is not None and plan.fired:
        lines.append("injected: " + ", ".join(f"{n}@cycle={c}" for c, n in plan.fired))
    if not cleared:
        lines.append(f"cell left FAULTED: fault {fault_left[0]}: {fault_left[1]}")
    if interrupted:
        lines.append(f"stopped by {interrupted}")
    write_out("\n".join(lines) + "\n", out)
    if interrupted:
        return EXIT_INTERRUPTED
    if not cleared or summ["fault"]:
        return EXIT_FAILED
    return EXIT_OK
