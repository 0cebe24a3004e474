"""The cell controller: PLC loop, outer machine, cycle worker (interface v1, docs/PLC.md).

One loop thread polls the PLC every ``plc.poll_ms`` (20 ms), watches the PLC
heartbeat, increments the cell heartbeat every 250 ms (always, faulted or
not), runs the outer machine (:mod:`controller.cell.machine`) and writes the
cell's registers (:mod:`controller.cell.plc_io`: results before STATUS).
Everything that can block - recipe steps, robot moves, camera grabs, the
reset and fault-clearing procedures (:class:`~controller.cell.jobs.CellJobs`) -
runs in a :class:`Worker` thread that the loop pre-empts through its token.
What happens is published to :class:`~controller.cell.observer.CellObserver`
objects (an HMI, an OPC UA server).  :meth:`CellController.finish` ends a run
cleanly: the cycle in progress completes its handshake, READY and AUTO drop,
the heartbeat stops.  docs/CONTROLLER.md describes the handshake as
implemented, state by state.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Callable

from cellctl.errors import CalibrationError, CellError, HandshakeError
from controller import plc_map as pm
from controller.cell.commands import LocalCommands
from controller.cell.jobs import CellJobs
from controller.cell.machine import build_machine
from controller.cell.observer import Callbacks, CellObserver, CycleReport, notify
from controller.cell.plc_io import PlcInput, PlcOutput, status_bits
from controller.cell.runtime import CycleCancelled, CycleOutcome, Worker
from controller.faults import fault_code_for
from controller.memory import trim_heap

log = logging.getLogger(__name__)

HEARTBEAT_PERIOD_S = 0.25
ABORT_WAIT_S = 5.0
_FAULTED = ("Aborting", "Aborted", "Clearing")
_BUSY = ("Starting", "Execute", "Holding", "Held", "Unholding", "Completing")
_IN_CYCLE = _BUSY + ("Complete",)
C = pm.Cmd
F = pm.FaultCode


_QUIET = ("Idle", "Stopped", "Aborted")    # no cycle, no handshake in progress


class CellController:
    """Runs the cell against one PLC link.

    Parameters
    ----------
    cfg : dict - the validated config.
    plc : PlcLink (opened by the caller).
    robot : Robot or None (opened by the caller).
    cameras : CameraSet; light : Light or None.
    recipes : {PLC RECIPE number: Recipe}.
    calibrations : CalibrationStore.
    cyclelog : CycleLog or None.
    on_cycle : callable(CycleReport), called from the loop thread when a cycle ends.
    on_cycle_start : callable(CycleReport), called from the loop thread when the PLC
        requests a cycle (before it is checked); the simulation harness injects faults here.
    observers : iterable of CellObserver, optional (see :meth:`add_observer`).
    """

    def __init__(self, cfg: dict, *, plc, robot, cameras, light, recipes: dict,
                 calibrations, cyclelog=None, on_cycle: Callable[[CycleReport], Any] | None = None,
                 on_cycle_start: Callable[[CycleReport], Any] | None = None, observers=()):
        self.cfg = cfg
        self.plc, self.robot, self.cameras, self.light = plc, robot, cameras, light
        self.recipes = dict(recipes)
        self.calibrations = calibrations
        self.cyclelog = cyclelog
        self.jobs = CellJobs(cfg, robot=robot, cameras=cameras, light=light,
                             recipes=self.recipes, calibrations=calibrations, cyclelog=cyclelog)
        self.observers: list[CellObserver] = [Callbacks(on_cycle, on_cycle_start), *observers]
        self.jobs.on_frame = lambda cam, frame, overlay: notify(
            self.observers, "frame_grabbed", cam, frame, overlay)
        #: local commands (an operator screen): the rule of what they may do, in one place
        self.local = LocalCommands(self)
        self.poll_s = cfg["plc"]["poll_ms"] / 1000.0
        self.cycle_timeout_s = float(cfg["cell"]["cycle_timeout_s"])
        self.ack_timeout_s = float(cfg["plc"]["ack_timeout_s"])
        self.inp = PlcInput(cfg["plc"]["heartbeat_timeout_s"])
        self.out = PlcOutput()
        self.model, self.machine = build_machine()
        self.fault_code = 0
        self.fault_message = ""
        self.cycles: list[CycleReport] = []
        self.cycle: CycleReport | None = None
        self.worker: Worker | None = None
        self._armed = False              # CYCLE_REQ seen low since the last request
        self._reset_edge = False         # FAULT_RESET rising edge pending
        self._auto_seen: bool | None = None   # the unit mode last told to the observers
        self._done = self._result_ok = False
        self._exec_s = 0.0
        self._t_state = time.monotonic()
        self._last_tick = time.monotonic()
        self._next_hb = 0.0
        self._next_calib_check = 0.0
        self._next_robot_check = 0.0
        self._calibrated, self._calib_msg = False, ""
        self._stop = threading.Event()
        self._wake = threading.Event()   # a worker finished: poll now, not at the next tick
        self._soon = False               # the next poll 5 ms after this one (DONE after results)
        self._thread: threading.Thread | None = None
        self.state_log: list[tuple[float, str]] = []
        self.max_tick_s = 0.0
        # the end of a run (finish()): no new cycle, then READY/AUTO dropped, loop stopped
        self._stop_after: int | None = None
        self._finishing = False
        self._ending = False
        self._ended = threading.Event()
        self._ignored_req = False

    def add_observer(self, observer: CellObserver) -> None:
        """Tell ``observer`` what the cell does from now on (see :mod:`controller.cell.observer`)."""
        self.observers.append(observer)

    def wake(self) -> None:
        """Poll now (a local command is waiting), not at the next tick."""
        self._wake.set()

    def request_fault_reset(self) -> None:
        """A FAULT_RESET edge from the screen (:mod:`controller.cell.commands`, loop thread)."""
        self._reset_edge = True

    @property
    def finishing(self) -> bool:
        """The run is ending (:meth:`finish` or the last of ``stop_after`` cycles)."""
        return self._finishing

    @property
    def ctx(self):
        """The running (or last) cycle's context."""
        return self.jobs.ctx

    # -- lifecycle ------------------------------------------------------------------------
    @property
    def state(self) -> str:
        return self.model.state

    def start(self) -> "CellController":
        self._calibrated, self._calib_msg = self.calibrations.default_ok()
        self.out.report.state = self.model.packml
        self._thread = threading.Thread(target=self._run, name="cell-plc-loop", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        self._wake.set()
        if self.worker is not None and not self.worker.done:
            self.worker.token.cancel("controller stopped")
            self.worker.join(timeout_s)
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def stop_after(self, cycles: int | None) -> None:
        """End the run after ``cycles`` finished cycles (any result): when the last one
        ends READY stays down, so the PLC requests no more (then call :meth:`finish`)."""
        self._stop_after = None if cycles is None else int(cycles)

    def finish(self, timeout_s: float | None = None) -> dict:
        """End the run cleanly (after N cycles, on Ctrl-C, on SIGTERM) and stop the loop.

        1. Nothing new starts: READY stays down (a CYCLE_REQ is ignored, not a fault).
        2. The cycle in progress runs to its end and completes its handshake: DONE waits
           for RESULT_ACK up to ``plc.ack_timeout_s`` (then fault 8), and is cleared.
        3. STATUS is written once more with READY and AUTO cleared; then the loop stops,
           and with it the cell heartbeat.  In the server role the PLC gets a moment to
           read that STATUS.  The devices stay open: the caller closes them after this.

        Past ``timeout_s`` (default: ``cell.cycle_timeout_s + plc.ack_timeout_s`` + 5 s)
        the cycle is faulted (motion stopped) instead.  Returns ``{"state", "fault_code",
        "cycle_seq", "acked", "waited_s"}`` (``cycle_seq``: the cycle that was in
        progress, or None; ``acked``: its RESULT_ACK came).
        """
        t0 = time.monotonic()
        busy = self.cycle if self.state in _IN_CYCLE else None
        limit = self.cycle_timeout_s + self.ack_timeout_s + 5.0 if timeout_s is None else timeout_s
        self._finishing = True
        self._wake.set()
        while self._thread is not None and not self._quiet() and time.monotonic() - t0 < limit:
            time.sleep(self.poll_s / 2)
        self._ending = True
        self._wake.set()
        if self._thread is not None and not self._ended.wait(max(2.0, 20 * self.poll_s)):
            log.warning("the last STATUS (READY and AUTO off) could not be written: %s",
                        self.out.last_error or "the PLC loop did not answer")
        served = getattr(self.plc, "requests_served", None)
        if callable(served):             # the cell serves: let the PLC read that STATUS
            n0, t1 = served(), time.monotonic()
            while served() < n0 + 6 and time.monotonic() - t1 < 1.0:   # ~3 PLC scans
                time.sleep(0.01)
        self.stop()
        summary = {"state": self.state, "fault_code": self.fault_code,
                   "cycle_seq": busy.seq if busy is not None else None,
                   "acked": busy is not None and self.state not in _FAULTED and busy.finished,
                   "waited_s": round(time.monotonic() - t0, 3)}
        log.info("run ended: %s", summary)
        notify(self.observers, "run_ended", summary)
        return summary

    def _quiet(self) -> bool:
        """No cycle and no handshake in progress, no job running."""
        return self.state in _QUIET and (self.worker is None or self.worker.done)

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            t0 = time.monotonic()
            # read before the tick: only a tick that began with the end requested composed
            # the last STATUS (READY and AUTO off); one already under way may not have
            ending = self._ending
            try:
                self.tick()
            except Exception as exc:  # never let the loop die: internal error = fault 9
                log.exception("cell loop error")
                self._fault(F.INTERNAL, f"internal error in the PLC loop: {type(exc).__name__}: {exc}")
            if ending and self.out.in_sync:
                self._ended.set()        # the last STATUS is out: no more heartbeats
                return
            self.max_tick_s = max(self.max_tick_s, time.monotonic() - t0)
            next_t += self.poll_s
            if self._soon:
                self._soon = False
                next_t = time.monotonic() + 0.005
            delay = next_t - time.monotonic()
            if delay < -self.poll_s:
                next_t = time.monotonic()
                delay = 0.0
            if self._wake.wait(max(0.0, delay)):
                self._wake.clear()
                next_t = time.monotonic()

    # -- one poll ------------------------------------------------------------------------
    def tick(self) -> None:
        now = time.monotonic()
        dt, self._last_tick = now - self._last_tick, now
        ok = self.inp.poll(self.plc)
        auto = bool(self.inp.link_ok and self.inp.level(C.AUTO))
        if auto != self._auto_seen:
            self._auto_seen = auto
            notify(self.observers, "mode_changed", "AUTO" if auto else "MAINTENANCE")
        if now >= self._next_hb:
            self.out.report.heartbeat = (self.out.report.heartbeat + 1) & 0xFFFF
            self._next_hb = now + HEARTBEAT_PERIOD_S
        if ok and not self.inp.level(C.CYCLE_REQ):
            self._armed = True
        if ok and self.inp.rose(C.FAULT_RESET):
            self._reset_edge = True
        if self.state not in ("Aborting", "Aborted") and not self.inp.heartbeat_ok:
            self._fault(F.PLC_LINK_LOST, f"PLC heartbeat unchanged for {self.inp.heartbeat_age_s:.1f} s"
                           + (f" (link: {self.inp.link_error})" if not ok else ""))
        if ok and self.state not in _FAULTED:
            self._check_handshake()
        if self.state == "Execute":
            self._exec_s += dt
        self.local.apply(now)
        getattr(self, f"_in_{self.state}")(now)
        if self._ending and not self._quiet() and self.state not in _FAULTED:
            self._fault(F.INTERNAL, "the run ended before the cycle in progress did")
        self._compose_status()
        self.out.flush(self.plc)

    def _check_handshake(self) -> None:
        cmd = self.inp.cmd
        if self.inp.rose(C.RESULT_ACK) and self.state != "Complete":
            self._fault(F.HANDSHAKE, "RESULT_ACK without DONE", violation=True)
            return
        if self.state in _IN_CYCLE and self.cycle is not None and cmd.seq != self.cycle.seq:
            self._fault(F.HANDSHAKE, f"SEQ changed from {self.cycle.seq} to {cmd.seq} mid-cycle",
                        violation=True)
            return
        if self.inp.rose(C.CYCLE_REQ) and self.state in _IN_CYCLE:
            self._fault(F.HANDSHAKE, "CYCLE_REQ while busy (a new request before RESULT_ACK)",
                        violation=True)
            return
        if (self.inp.level(C.CYCLE_REQ) and self._armed and self.state != "Idle"
                and self.state not in _IN_CYCLE):
            self._armed = False
            self._new_cycle_record()
            self._fault(F.HANDSHAKE, f"CYCLE_REQ while not READY (cell {self.state})", violation=True)

    # -- state handlers (loop thread only) -------------------------------------------------
    def _in_Stopped(self, now: float) -> None:
        if self.local.maintenance_busy():
            return
        if self._auto_ok() and not self._finishing:
            self._enter("reset")

    def _in_Resetting(self, now: float) -> None:
        if not self._auto_ok():
            self._cancel_worker("stop requested")
            self._enter("stop")
            return
        if self.worker is None:
            self.worker = Worker("reset", self.jobs.reset_job, self._wake.set).start()
            return
        if self.worker.done:
            err = self.worker.result.error
            self.worker = None
            if err is not None:
                self._fault_from(err, "reset")
            else:
                self._calibrated, self._calib_msg = self.calibrations.default_ok()
                self._enter("reset_done")

    def _in_Idle(self, now: float) -> None:
        if not self._auto_ok():
            self._enter("stop")
            return
        if now >= self._next_calib_check:
            self._next_calib_check = now + 0.5
            self._calibrated, self._calib_msg = self.calibrations.default_ok()
            if not self._calibrated:
                self._fault(F.CALIBRATION, self._calib_msg)
                return
        if now >= self._next_robot_check and self.robot is not None:
            self._next_robot_check = now + 0.2
            err = self.jobs.robot_problem()
            if err is not None:
                self._fault_from(err, "idle")
                return
        if self.inp.link_ok and self.inp.level(C.CYCLE_REQ) and self._armed:
            if self._finishing:       # READY is down: the run is ending, nothing new starts
                if not self._ignored_req:
                    log.warning("CYCLE_REQ (SEQ %d) ignored: the cell is ending its run",
                                self.inp.cmd.seq)
                    self._ignored_req = True
                return
            self._armed = False
            was_ready = self.out.report.has(pm.Status.READY)
            self._new_cycle_record()
            if not was_ready:
                self._fault(F.HANDSHAKE, f"CYCLE_REQ while not READY ({self._not_ready_reason()})",
                            violation=True)
                return
            self._begin_cycle(now)

    def _in_Starting(self, now: float) -> None:
        self._enter("started")

    def _in_Execute(self, now: float) -> None:
        if not self._auto_ok():
            self.worker.token.request_hold()
            self._enter("hold")
            return
        if self._exec_s > self.cycle_timeout_s:
            self._fault(F.CYCLE_TIMEOUT, f"cycle timeout: not done within {self.cycle_timeout_s:.1f} s")
            return
        if self.worker.done:
            err = self.worker.result.error
            if err is not None:
                self._fault_from(err, "cycle")
                return
            self._stage_results(self.worker.result.value)
            self._enter("complete")
            self._soon = True

    def _in_Holding(self, now: float) -> None:
        if self.worker.token.held or self.worker.done:
            self._enter("held")

    def _in_Held(self, now: float) -> None:
        if self._auto_ok():
            self._enter("unhold")

    def _in_Unholding(self, now: float) -> None:
        self.worker.token.release_hold()
        self._enter("unheld")

    def _in_Completing(self, now: float) -> None:
        if self.out.results_written():
            self._done = True
            self._result_ok = self.out.report.result_code == int(pm.ResultCode.OK)
            self._enter("completed")
            self._finish_cycle()

    def _in_Complete(self, now: float) -> None:
        if self.inp.link_ok and self.inp.level(C.RESULT_ACK):
            self._done = self._result_ok = False
            self.worker = None
            self._enter("ack")
            return
        if now - self._t_state > self.ack_timeout_s:
            self._fault(F.HANDSHAKE, f"no RESULT_ACK within {self.ack_timeout_s:.1f} s of DONE")

    def _in_Stopping(self, now: float) -> None:
        if self.worker is not None:
            self.worker.token.cancel("stop requested")
            if not (self.worker.done or now - self._t_state > ABORT_WAIT_S):
                return
            self.worker = None
        self._enter("stopped")

    def _in_Aborting(self, now: float) -> None:
        if self.worker is not None and not self.worker.done \
                and now - self._t_state < ABORT_WAIT_S:
            return
        if self.worker is not None and not self.worker.done:
            log.error("worker %s did not stop within %.0f s", self.worker.name, ABORT_WAIT_S)
        self.worker = None
        self._reset_edge = False        # a reset must come after the fault is visible
        self._enter("aborted")

    def _in_Aborted(self, now: float) -> None:
        if not self._reset_edge:
            return
        self._reset_edge = False
        if not (self.inp.link_ok and self.inp.heartbeat_ok):
            log.warning("FAULT_RESET ignored: PLC heartbeat/link not healthy")
            return
        self._enter("clear")
        code = self.fault_code
        self.worker = Worker("clear", lambda token: self.jobs.clear_job(token, code),
                             self._wake.set).start()

    def _in_Clearing(self, now: float) -> None:
        if not self.worker.done:
            return
        err = self.worker.result.error
        self.worker = None
        if err is not None:
            self.fault_message = f"fault {self.fault_code} not cleared: {err}"
            log.warning("%s", self.fault_message)
            self._enter("clear_failed")
            return
        log.info("fault %d cleared", self.fault_code)
        self.fault_code, self.fault_message = 0, ""
        self.out.report.fault_code = 0
        self._enter("cleared")

    # -- helpers ---------------------------------------------------------------------------
    def _enter(self, trigger: str) -> None:
        getattr(self.model, trigger)()
        self._t_state = time.monotonic()
        self.out.report.state = self.model.packml
        self.state_log.append((time.time(), self.state))
        del self.state_log[:-1000]
        log.debug("state -> %s", self.state)
        notify(self.observers, "state_changed", self.state, self.model.packml)

    def auto_from_plc(self) -> bool:
        """The PLC lets the cell work: link and heartbeat healthy, AUTO set, STOP clear."""
        return (self.inp.link_ok and self.inp.heartbeat_ok and self.inp.level(C.AUTO)
                and not self.inp.level(C.STOP))

    def _auto_ok(self) -> bool:
        return self.auto_from_plc() and not self.local.holding

    def _ready_now(self) -> bool:
        return (self.state == "Idle" and not self._finishing and self._auto_ok() and self._armed
                and self.inp.level(C.STATION_READY) and self._calibrated
                and self.fault_code == 0)

    def _not_ready_reason(self) -> str:
        return self.inp.not_ready_reason(calibrated=self._calibrated)

    def _compose_status(self) -> None:
        self.out.report.status = status_bits(
            faulted=self.state in _FAULTED, calibrated=self._calibrated,
            auto=self.inp.level(C.AUTO) and not self._ending
            and self.state not in _FAULTED + ("Stopped", "Stopping"),
            busy=self.state in _BUSY, done=self._done and self.state == "Complete",
            result_ok=self._result_ok, ready=self._ready_now())

    def _new_cycle_record(self) -> None:
        cmd = self.inp.cmd
        recipe = self.recipes.get(self.local.recipe_number(cmd.recipe))
        self.cycle = CycleReport(cycle=len(self.cycles) + 1, seq=cmd.seq,
                                 recipe=recipe.NAME if recipe else f"recipe{cmd.recipe}",
                                 product=str(cmd.product), t_request=time.monotonic())
        self.cycles.append(self.cycle)
        del self.cycles[:-10000]
        notify(self.observers, "cycle_started", self.cycle)

    def _stage_results(self, outcome: CycleOutcome) -> None:
        r = self.out.report
        r.result_code = outcome.result_code
        r.fault_code = 0
        r.seq_echo = self.cycle.seq
        r.active_recipe = self.local.recipe_number(self.inp.cmd.recipe) if self.inp.cmd else 0
        r.set_result(x_mm=outcome.x_mm, y_mm=outcome.y_mm, theta_deg=outcome.theta_deg,
                     residual_mm=outcome.residual_mm, residual_deg=outcome.residual_deg)
        r.iterations = outcome.iterations
        r.parts_found, r.parts_upper = outcome.parts_found, outcome.parts_upper
        self.cycle.outcome = outcome
        self.cycle.result_code = outcome.result_code
        self.cycle.result = "ok" if outcome.result_code == 1 else "ng"
        self.cycle.message = outcome.message

    def _finish_cycle(self) -> None:
        c = self.cycle
        if c is None or c.finished:
            return
        c.finished = True
        c.cycle_s = time.monotonic() - c.t_request
        self.jobs.log_cycle_end(c)
        if self._stop_after is not None and \
                sum(r.finished for r in self.cycles) >= self._stop_after:
            self._finishing = True       # the last cycle of the run: READY stays down now
        notify(self.observers, "cycle_finished", c, self.jobs.frames())
        trim_heap()   # the cycle's frames are freed: hand their pages back (controller/memory.py)

    def _cancel_worker(self, reason: str) -> None:
        if self.worker is not None and not self.worker.done:
            self.worker.token.cancel(reason)

    def _begin_cycle(self, now: float) -> None:
        """Idle, a valid request: check recipe, product and calibration, start the job."""
        cmd = self.inp.cmd
        recipe = self.recipes.get(self.local.recipe_number(cmd.recipe))
        if recipe is None:
            self._fault(F.HANDSHAKE, f"unknown RECIPE {cmd.recipe} (known: "
                        f"{', '.join(str(k) for k in sorted(self.recipes))})", violation=True)
            return
        try:
            product = self.local.product_key(recipe, cmd.product)
        except KeyError:
            self._fault(F.HANDSHAKE, f"unknown PRODUCT {cmd.product} for recipe {recipe.NAME} "
                        f"(known: {', '.join(recipe.known_products(self.cfg))})", violation=True)
            return
        c = self.cycle
        c.recipe, c.product = recipe.NAME, product
        self._exec_s = 0.0
        self.jobs.last_recipe = recipe
        if self.cyclelog is not None:
            c.log_id = self.cyclelog.start_cycle(recipe=recipe.NAME, product=product, seq=c.seq,
                                                 cycle_index=c.cycle)
        ng = recipe.not_ready(self.cfg, product)
        if ng is not None:      # a product not taught: NG with the reason, nothing moves
            log.info("cycle %d refused: %s", c.cycle, ng.message)
            self.worker = Worker("cycle", lambda token: CycleOutcome(result_code=ng.code,
                                                                     message=ng.message),
                                 self._wake.set).start()
            self._enter("start")
            return
        try:
            cal = self.calibrations.get(recipe.calibration_path(self.cfg, product,
                                                                self.calibrations))
        except CalibrationError as exc:
            self._fault(F.CALIBRATION, str(exc))
            return
        job = self.jobs.cycle_job(recipe, product, cal, c.seq, c.log_id)
        self.worker = Worker("cycle", job, self._wake.set).start()
        self._enter("start")

    def _fault_from(self, err: BaseException, where: str) -> None:
        if isinstance(err, CycleCancelled):
            code = self.fault_code or F.INTERNAL
            self._fault(code, f"{where} cancelled: {err}")
        elif isinstance(err, CellError):
            self._fault(fault_code_for(err), f"{where}: {err}", violation=isinstance(err, HandshakeError))
        else:
            log.error("%s raised %r", where, err, exc_info=err)
            self._fault(F.INTERNAL, f"internal error in {where}: {type(err).__name__}: {err}")

    def _fault(self, code: int, message: str, violation: bool = False) -> None:
        """Stop motion, set FAULT + FAULT_CODE, clear READY/BUSY (contract step 5)."""
        if self.state in ("Aborting", "Aborted"):
            return
        self.fault_code, self.fault_message = int(code), message
        log.error("FAULT %d: %s", code, message)
        notify(self.observers, "fault", int(code), message)
        if self.worker is not None and not self.worker.done:
            self.worker.token.cancel(message)
        r = self.out.report
        r.fault_code = int(code)
        r.result_code = 0
        self._done = self._result_ok = False
        if self.state == "Idle" and self._armed and self.inp.link_ok \
                and self.inp.level(C.CYCLE_REQ) and not self._finishing:
            # the PLC saw READY and requested a cycle that this fault pre-empts (same tick):
            # it is a requested cycle, so it is recorded (faulted), never lost
            self._armed = False
            self._new_cycle_record()
        if self.cycle is not None and not self.cycle.finished:
            r.seq_echo = self.cycle.seq
            self.cycle.result, self.cycle.fault_code = "fault", int(code)
            self.cycle.result_code = 0
            self.cycle.message = message
            self._finish_cycle()
        self._enter("abort")
