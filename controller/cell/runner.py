"""Run the cell for ``cellctl run`` and the benchmarks: N cycles, records, a clean end.

:class:`CellRun` runs a :class:`~controller.cell.session.CellSession` on the
config's URLs and decides nothing inside the cell logic.  With simulated
devices the caller (``cellctl run``: :func:`controller.devices.registry.open_simulation`)
starts the simulated cell first and hands it in as ``sim``: the ``sim://``
devices attach to it, a calibration is made with the wizard's ``--auto`` when
none exists, and each record carries the truth.  Per cycle it yields a
:class:`RunRecord`: the ``--json`` contract fields plus, with simulated devices,
the truth.
"""

from __future__ import annotations

import logging
import math
import queue
import statistics
import time
from dataclasses import dataclass

from cellctl.errors import CellError
from controller.cell.session import CellSession
from controller.config import resolve_path

log = logging.getLogger(__name__)

RECIPE_NUMBERS = {"dp": 1, "drip": 2}


class _NullStream:
    def write(self, text: str) -> int:
        log.info("wizard: %s", text.rstrip())
        return len(text)

    def flush(self) -> None:
        pass


@dataclass
class RunRecord:
    """One line of ``cellctl run --json`` (the contract's fields first)."""

    cycle: int
    seq: int
    recipe: str
    result: str
    result_code: int
    fault_code: int
    iterations: int
    residual_mm: float
    residual_deg: float
    cycle_s: float
    vision_ms: float
    true_residual_mm: float | None = None
    true_pick_ok: bool | None = None
    message: str = ""
    motion_s: float = 0.0
    extra: dict | None = None

    def contract(self, simulated: bool) -> dict:
        d = {"cycle": self.cycle, "seq": self.seq, "recipe": self.recipe, "result": self.result,
             "result_code": self.result_code, "fault_code": self.fault_code,
             "iterations": self.iterations, "residual_mm": round(self.residual_mm, 5),
             "residual_deg": round(self.residual_deg, 6), "cycle_s": round(self.cycle_s, 3),
             "vision_ms": round(self.vision_ms, 1)}
        if simulated:
            if self.recipe == "drip":
                d["true_pick_ok"] = self.true_pick_ok
            else:
                d["true_residual_mm"] = (None if self.true_residual_mm is None
                                         else round(self.true_residual_mm, 5))
        return d


class CellRun:
    """The whole ``cellctl run``: start, iterate cycle records, stop.

    Parameters
    ----------
    cfg : dict - loaded config (overrides applied).
    sim : the running simulated cell the config's ``sim://`` devices attach to
        (:class:`mocks.sim_cell.SimCell`, started by the caller), or None.
    cycles : int | None - stop after this many cycles.
    inject : InjectionPlan or None (simulated cell only).
    products : PRODUCT numbers the PLC requests (the simulated cell's calibration).
    wizard_stream : where the --auto wizard prints (default: the log).
    observers : CellObservers told from the controller's start (an OPC UA server).
    """

    def __init__(self, cfg: dict, *, sim=None, cycles: int | None = None, inject=None,
                 products: tuple[int, ...] = (0,), wizard_stream=None, observers=()):
        self.cfg = cfg
        self.observers = tuple(observers)
        self.sim = sim
        self.wizard_stream = wizard_stream
        self.cycles = cycles
        self.inject = inject
        self.products = products
        self.session: CellSession | None = None
        self._controller = None
        self._q: queue.Queue = queue.Queue()
        self.records: list[RunRecord] = []

    @property
    def simulated(self) -> bool:
        return self.sim is not None

    def _has_world(self) -> bool:
        """The simulated cell renders the cameras (it knows the truth, it can calibrate)."""
        return self.sim is not None and getattr(self.sim, "world", None) is not None

    @staticmethod
    def plc_requests(recipe: str | None, cycles: int | None, products=(0,)) -> dict:
        """What the simulated cell's PLC emulator is to request (``cellctl run``'s
        ``--recipe``, ``--cycles``, ``--product``), for ``open_simulation(plc_requests=)``."""
        out: dict = {"products": tuple(products)}
        if recipe:
            out["recipes"] = (RECIPE_NUMBERS[recipe],)
        if cycles:
            out["cycles"] = int(cycles)
        return out

    # -- start / stop ---------------------------------------------------------------------
    def start(self) -> "CellRun":
        try:
            self._start()
        except BaseException:
            self.stop()
            raise
        return self

    def _start(self) -> None:
        cfg = self.cfg
        if self._has_world():
            self._ensure_calibrated(cfg)
        elif self.inject is not None and self.inject.items:
            raise CellError("--inject needs the simulated cell (a config with sim:// devices)")
        plan, sim = self.inject, self.sim

        def start_hook(rep):
            plan.on_cycle_start(rep, sim, cfg)
        hook = start_hook if (plan is not None and sim is not None) else None
        self.session = CellSession(cfg, on_cycle=self._q.put, on_cycle_start=hook,
                                   observers=self.observers).start()
        self._controller = self.session.controller
        self._controller.stop_after(self.cycles)

    def _ensure_calibrated(self, cfg: dict) -> None:
        """Simulated cell only: `cellctl calibrate --auto` (with the simulated operator)
        for each product this run requests that has no calibration yet."""
        default = str(cfg["dp"]["product_default"])
        wanted = {default if int(p) == 0 else str(p) for p in self.products}
        todo = []
        for key in sorted(wanted):
            pc = cfg["dp"]["products"].get(key)
            if pc is None:
                continue            # an unknown product is the PLC's fault 8, not ours
            path = resolve_path(cfg, pc.get("calibration") or cfg["cell"]["calibration"])
            if not path.exists() and all(path != p for _, p in todo):
                todo.append((key, path))
        if not todo:
            return
        # what the first run does, not a warning: through the wizard's stream (the terminal)
        text = ("no calibration yet: calibrating the simulated cell with the wizard (--auto, "
                "about 2 minutes)")
        if self.wizard_stream is not None:
            from controller.console import console_for
            console_for(self.wizard_stream).line(text)
        log.info(text)
        for key, path in todo:
            self.sim.set_product(key)
            summary = self.sim.calibrate(stream=self.wizard_stream or _NullStream(),
                                         product=key)
            if not summary.get("written"):
                raise CellError(f"the calibration wizard did not write {path}: "
                                f"{summary.get('cameras')}")
        self.sim.set_product(default)

    def finish(self, on_record=None, timeout_s: float | None = None) -> dict:
        """End the run cleanly and close the cell: the cycle in progress completes its
        handshake (RESULT_ACK awaited, DONE cleared), READY and AUTO drop, the heartbeat
        stops, then the devices close (:meth:`CellController.finish`).  The cycles that
        ended meanwhile are recorded (and given to ``on_record``).  Returns the
        controller's summary of the end."""
        if self.session is None:
            return {}
        try:
            end = self.session.finish(timeout_s)
        finally:
            self.session = None
        while (rec := self.next_record(0.0)) is not None:
            if on_record is not None:
                on_record(rec)
        return end

    def stop(self) -> None:
        """Stop at once and close the cell (a cycle in progress is cancelled); the
        simulated cell, if any, is the caller's to stop."""
        if self.session is not None:
            self.session.close()
            self.session = None

    def __enter__(self) -> "CellRun":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- cycles ---------------------------------------------------------------------------------
    @property
    def controller(self):
        return self._controller

    def next_record(self, timeout_s: float) -> RunRecord | None:
        """The next finished cycle (with truth in simulation), or None after the timeout."""
        try:
            rep = self._q.get(timeout=timeout_s)
        except queue.Empty:
            return None
        rec = self._record(rep)
        if self.inject is not None:
            self.inject.on_cycle_end(rep)
        self.records.append(rec)
        return rec

    def _record(self, rep) -> RunRecord:
        o = rep.outcome
        rec = RunRecord(cycle=rep.cycle, seq=rep.seq, recipe=rep.recipe, result=rep.result,
                        result_code=rep.result_code, fault_code=rep.fault_code,
                        iterations=o.iterations if o else 0,
                        residual_mm=o.residual_mm if o else 0.0,
                        residual_deg=o.residual_deg if o else 0.0, cycle_s=rep.cycle_s,
                        vision_ms=o.vision_ms if o else 0.0, message=rep.message,
                        motion_s=o.motion_s if o else 0.0, extra=o.extra if o else None)
        if self._has_world():
            try:
                t = self.sim.truth()
            except (OSError, RuntimeError, CellError) as exc:
                log.warning("truth not available: %s", exc)
                t = {}
            placed = rep.result == "ok" and rep.recipe == "dp"
            picked = rep.result == "ok" and rep.recipe == "drip"
            lp, lk = t.get("last_place"), t.get("last_pick")
            if rep.recipe == "dp":
                rec.true_residual_mm = float(lp["residual_mm"]) if (placed and lp) else None
                if rec.extra is not None and placed and lp:
                    rec.extra["true_residual_deg"] = float(lp["residual_deg"])
            else:
                rec.true_pick_ok = bool(lk["ok"]) if (picked and lk) else False
        return rec

    def run(self, on_record=None, idle_timeout_s: float | None = None):
        """Collect records until ``cycles`` are done (or forever); returns the records."""
        idle = idle_timeout_s or (2 * float(self.cfg["cell"]["cycle_timeout_s"]) + 60.0)
        last = time.monotonic()
        while not self.cycles or len(self.records) < self.cycles:
            rec = self.next_record(0.5)
            if rec is None:
                if self.sim is not None and self.sim.plc is not None \
                        and time.monotonic() - last > idle:
                    c = self.controller
                    raise CellError(f"no cycle finished for {idle:.0f} s (cell {c.state}, "
                                    f"fault {c.fault_code}: {c.fault_message})")
                continue
            last = time.monotonic()
            if on_record is not None:
                on_record(rec)
        return self.records

    def wait_fault_cleared(self, timeout_s: float = 5.0) -> bool:
        """After the last cycle: give the PLC's FAULT_RESET a moment; True if not faulted."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.controller.state not in ("Aborting", "Aborted", "Clearing"):
                return True
            time.sleep(0.05)
        return self.controller.state not in ("Aborting", "Aborted", "Clearing")


def percentile(vals, q):
    vals = sorted(v for v in vals if v is not None and not math.isnan(v))
    if not vals:
        return None
    k = (len(vals) - 1) * q
    lo, hi = int(math.floor(k)), int(math.ceil(k))
    return vals[lo] + (vals[hi] - vals[lo]) * (k - lo)


def summary(records: list[RunRecord]) -> dict:
    """Counts, cycle time median/p95, iterations, residuals (measured and true)."""
    ok = [r for r in records if r.result == "ok"]
    dp_ok = [r for r in ok if r.recipe == "dp"]
    drip = [r for r in records if r.recipe == "drip" and r.result == "ok"]
    true_res = [r.true_residual_mm for r in dp_ok if r.true_residual_mm is not None]
    return {
        "cycles": len(records), "ok": len(ok),
        "ng": sum(r.result == "ng" for r in records),
        "fault": sum(r.result == "fault" for r in records),
        "cycle_s_median": percentile([r.cycle_s for r in records], 0.5),
        "cycle_s_p95": percentile([r.cycle_s for r in records], 0.95),
        "iterations_median": statistics.median([r.iterations for r in dp_ok]) if dp_ok else None,
        "residual_mm_median": percentile([r.residual_mm for r in dp_ok], 0.5),
        "residual_mm_p95": percentile([r.residual_mm for r in dp_ok], 0.95),
        "true_residual_mm_median": percentile(true_res, 0.5),
        "true_residual_mm_p95": percentile(true_res, 0.95),
        "true_pick_ok_share": (sum(bool(r.true_pick_ok) for r in drip) / len(drip)) if drip
        else None,
    }
