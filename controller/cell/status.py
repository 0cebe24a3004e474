"""What the cell publishes, kept for its screens: a small bounded buffer, no web code.

:class:`CellStatus` is a :class:`~controller.cell.observer.CellObserver`: every method
the controller (or a camera thread, or the live view) calls only takes a lock, stores
a reference or a few numbers and returns, so the cycle never waits for a screen.
What it keeps is bounded: the latest frame per camera (and the latest one vision
looked at, with its overlay), the latest state, counts since start and since a
counter reset, the last ``history`` cycles (results, cycle time, residual), the
alarms (active, and a history with raise / acknowledge / clear times) and an event
queue of ``events`` entries.  A reader (the operator screen's web server, an OPC UA
server) calls :meth:`snapshot`, :meth:`frame` and :meth:`events_since` from its own
thread; a slow reader misses frames, it never holds the cell up.

    status = CellStatus(cfg)
    session = CellSession(cfg, observers=[status]); session.start()
    status.attach(session.controller)          # PLC link, robot, calibration on read
"""

from __future__ import annotations

import itertools
import logging
import statistics
import threading
import time
from collections import deque
from dataclasses import dataclass

from controller.cell.observer import CellObserver
from controller.cyclelog import CYCLE_FIELDS

log = logging.getLogger(__name__)

FAULTED = ("Aborting", "Aborted", "Clearing")
FAULT_TEXT = {
    1: "PLC link lost (heartbeat or connection)", 2: "robot protective / emergency stop",
    3: "robot link lost", 4: "camera (or light) failure", 5: "calibration missing or invalid",
    6: "cycle timeout", 7: "motion outside limits", 8: "PLC handshake violation",
    9: "internal error"}


@dataclass
class FrameSlot:
    """The latest frame of one camera: ``seq`` grows with every new frame."""

    seq: int
    frame: object                  # controller.devices.base.Frame
    overlay: dict | None
    t: float                       # time.time() it was published


class CellStatus(CellObserver):
    """The cell's state for screens (thread-safe; every observer method returns at once).

    Parameters
    ----------
    cfg : dict - the cell's config (camera names, recipes).
    history : int - cycles kept for the results table and the trend (200).
    alarms : int - alarm history length; events : int - event queue length.
    """

    def __init__(self, cfg: dict, *, history: int = 200, alarms: int = 200,
                 events: int = 500):
        self.cfg = cfg
        self._lock = threading.Lock()
        self._ids = itertools.count(1)
        self.started_at = time.time()
        self.state, self.packml, self.state_since = "Stopped", 2, time.time()
        self.counts = {"ok": 0, "ng": 0, "fault": 0}
        self.counts_reset = {"ok": 0, "ng": 0, "fault": 0}
        self.reset_at, self.reset_by = self.started_at, ""
        self.results: deque[dict] = deque(maxlen=history)
        self.current: dict | None = None
        self.alarms: deque[dict] = deque(maxlen=alarms)
        self.events: deque[dict] = deque(maxlen=events)
        self.frames: dict[str, FrameSlot] = {}
        self.inspected: dict[str, FrameSlot] = {}
        self.overlays: dict[int, dict] = {}        # cycle log id -> {camera: overlay}
        self._frame_seq = itertools.count(1)
        self.version = 0
        self.controller = None
        self._robot_cache: tuple[float, dict] = (0.0, {})
        self._cal_cache: tuple[float, dict] = (0.0, {})

    def attach(self, controller) -> "CellStatus":
        """Read the PLC link, robot and calibration of ``controller`` on :meth:`snapshot`."""
        self.controller = controller
        return self

    # -- observer side (cell threads: return at once) ---------------------------------------
    def _event(self, kind: str, **data) -> None:
        self.events.append({"id": next(self._ids), "t": time.time(), "kind": kind, **data})
        self.version += 1

    def state_changed(self, state: str, packml: int) -> None:
        with self._lock:
            was = self.state
            self.state, self.packml, self.state_since = state, int(packml), time.time()
            if was in FAULTED and state not in FAULTED:
                for a in self.alarms:
                    if a["cleared_at"] is None:
                        a["cleared_at"] = time.time()
            self._event("state", state=state, packml=int(packml))

    def cycle_started(self, report) -> None:
        with self._lock:
            self.current = {"cycle": report.cycle, "seq": report.seq, "recipe": report.recipe,
                            "product": report.product, "t": time.time()}
            self._event("cycle_started", cycle=report.cycle, seq=report.seq)

    def cycle_finished(self, report, frames: dict) -> None:
        o = report.outcome
        row = {k: None for k in CYCLE_FIELDS}
        row.update(id=report.log_id, cycle_index=report.cycle, recipe=report.recipe,
                   product=report.product, seq=report.seq, status=report.result,
                   result_code=report.result_code, fault_code=report.fault_code,
                   message=report.message, started_at=report.t_wall, ended_at=time.time(),
                   cycle_s=round(report.cycle_s, 3))
        if o is not None:
            dp = report.recipe == "dp"
            row.update(iterations=o.iterations, residual_mm=o.residual_mm if dp else None,
                       residual_deg=o.residual_deg if dp else None, x_mm=o.x_mm, y_mm=o.y_mm,
                       theta_deg=o.theta_deg, parts_found=None if dp else o.parts_found,
                       parts_upper=None if dp else o.parts_upper,
                       vision_ms=round(o.vision_ms, 1))
        with self._lock:
            if report.result in self.counts:
                self.counts[report.result] += 1
                self.counts_reset[report.result] += 1
            self.results.append(row)
            self.current = None
            if report.result in ("ng", "fault") and report.log_id is not None:
                self.overlays[report.log_id] = {
                    c: s.overlay for c, s in self.inspected.items() if c in frames}
                for k in sorted(self.overlays)[:-100]:
                    del self.overlays[k]
            self._event("cycle", cycle=report.cycle, seq=report.seq, result=report.result,
                        code=report.fault_code or report.result_code)

    def fault(self, code: int, message: str) -> None:
        with self._lock:
            alarm = {"id": next(self._ids), "code": int(code),
                     "text": FAULT_TEXT.get(int(code), f"fault {code}"), "message": message,
                     "raised_at": time.time(), "acked_at": None, "acked_by": "",
                     "cleared_at": None, "state": self.state}
            self.alarms.append(alarm)
            self._event("fault", code=int(code), message=message, alarm=alarm["id"])

    def frame_grabbed(self, camera: str, frame, overlay: dict | None) -> None:
        slot = FrameSlot(next(self._frame_seq), frame, overlay, time.time())
        with self._lock:
            self.frames[camera] = slot
            if overlay is not None:
                self.inspected[camera] = slot

    def command_done(self, entry: dict) -> None:
        with self._lock:
            if entry.get("accepted") and entry.get("command") == "ack":
                which = entry.get("args", {}).get("alarm")
                for a in self.alarms:
                    if a["acked_at"] is None and (which == "all" or a["id"] == which):
                        a["acked_at"], a["acked_by"] = entry["at"], entry["user"]
            if entry.get("accepted") and entry.get("command") == "reset_counts":
                self.counts_reset = {"ok": 0, "ng": 0, "fault": 0}
                self.reset_at, self.reset_by = entry["at"], entry["user"]
            self._event("command", **{k: entry.get(k) for k in (
                "command", "user", "accepted", "message", "args")})

    def run_ended(self, summary: dict) -> None:
        with self._lock:
            self._event("run_ended", **summary)

    # -- reader side (any thread) --------------------------------------------------------------
    def frame(self, camera: str, inspected: bool = False) -> FrameSlot | None:
        """The latest frame of ``camera`` (or the latest one vision looked at)."""
        with self._lock:
            return (self.inspected if inspected else self.frames).get(camera)

    def frame_seqs(self) -> dict:
        """``{camera: (live seq, inspected seq)}`` (0: none yet)."""
        with self._lock:
            return {c: (self.frames[c].seq if c in self.frames else 0,
                        self.inspected[c].seq if c in self.inspected else 0)
                    for c in self.cfg.get("cameras", {})}

    def events_since(self, after_id: int = 0) -> list[dict]:
        with self._lock:
            return [dict(e) for e in self.events if e["id"] > after_id]

    def alarm(self, alarm_id: int) -> dict | None:
        with self._lock:
            return next((dict(a) for a in self.alarms if a["id"] == alarm_id), None)

    def snapshot(self, results: int = 50) -> dict:
        """Everything the screen shows but the images, JSON-able."""
        now = time.time()
        with self._lock:
            rows = list(self.results)
            snap = {
                "now": now, "started_at": self.started_at, "version": self.version,
                "state": {"state": self.state, "packml": self.packml,
                          "since": self.state_since, "current": dict(self.current or {})},
                "counts": {"start": dict(self.counts), "reset": dict(self.counts_reset),
                           "reset_at": self.reset_at, "reset_by": self.reset_by},
                "alarms": {"active": [dict(a) for a in self.alarms
                                      if a["cleared_at"] is None or a["acked_at"] is None],
                           "history": [dict(a) for a in list(self.alarms)[::-1]]},
                "cameras": {c: self._camera_info(c, now) for c in self.cfg.get("cameras", {})},
            }
        snap["results"] = rows[-results:][::-1]
        snap["stats"] = _stats(rows, snap["counts"], self.started_at, now)
        snap["trend"] = [{"cycle": r["cycle_index"], "cycle_s": r["cycle_s"],
                          "residual_mm": r["residual_mm"] if r["recipe"] == "dp"
                          and r["status"] == "ok" else None, "status": r["status"]}
                         for r in rows]
        snap["state"].update(self._live(now))
        snap["calibration"] = self._calibration(now)
        return snap

    def _camera_info(self, cam: str, now: float) -> dict:
        live, insp = self.frames.get(cam), self.inspected.get(cam)
        return {"role": self.cfg["cameras"][cam].get("role", ""),
                "seq": live.seq if live else 0, "age_s": round(now - live.t, 2) if live else None,
                "inspected_seq": insp.seq if insp else 0,
                "inspected_age_s": round(now - insp.t, 2) if insp else None,
                "overlay": insp.overlay if insp else None,
                "overlay_on_live": bool(live and insp and live.seq == insp.seq)}

    def _live(self, now: float) -> dict:
        """The PLC link, the mode, the robot and the selections, read from the controller."""
        ctl = self.controller
        if ctl is None:
            return {"mode": "unknown", "plc": {}, "robot": {}, "stack_light": "off"}
        inp, local = ctl.inp, ctl.local
        cmd = inp.cmd
        plc = {"connected": bool(inp.link_ok), "heartbeat_age_s": round(inp.heartbeat_age_s, 2),
               "heartbeat_ok": bool(inp.heartbeat_ok), "error": inp.link_error,
               "recipe": cmd.recipe if cmd else None, "product": cmd.product if cmd else None,
               "seq": cmd.seq if cmd else None,
               "bits": [b.name for b in _bits(cmd)]}
        auto = bool(inp.link_ok and cmd is not None and "AUTO" in plc["bits"])
        last = ctl.cycle
        out = {"mode": "AUTO" if auto else "MAINTENANCE", "plc": plc,
               "robot": self._robot(now), "fault_code": ctl.fault_code,
               "fault_message": ctl.fault_message,
               "recipe": last.recipe if last else None, "product": last.product if last else None,
               "screen_stop": local.stop_latched, "screen_hold": local.hold_latched,
               "selected_recipe": local.selected_recipe, "selected_product": local.selected_product,
               "verifying": local.verifying, "ready": "READY" in _bits_out(ctl)}
        out["stack_light"] = _stack_light(self.state, auto, out)
        return out

    def _robot(self, now: float) -> dict:
        t, cached = self._robot_cache
        robot = getattr(self.controller, "robot", None)
        if robot is None or now - t < 0.5:
            return cached
        try:
            st = robot.status()
            info = {"state": st.state.value, "mode": st.robot_mode, "safety": st.safety_mode,
                    "tcp_mm": None if st.tcp_pose is None else
                    [round(v, 2) for v in st.tcp_pose.as_tuple()[:3]]}
        except Exception as exc:  # a display read: never raise into the reader
            info = {"state": "unknown", "error": str(exc)}
        self._robot_cache = (now, info)
        return info

    def _calibration(self, now: float) -> dict:
        t, cached = self._cal_cache
        ctl = self.controller
        if ctl is None or now - t < 2.0:
            return {**cached, "verify": getattr(getattr(ctl, "local", None), "verify_result",
                                                None)}
        info: dict = {"file": str(ctl.calibrations.default_path), "cameras": {}, "error": ""}
        try:
            cal = ctl.calibrations.get()
            for name, c in sorted(cal.cameras.items()):
                r, p = c.residuals, c.params
                info["cameras"][name] = {
                    "role": c.role, "date": c.date, "rms_mm": r.get("rms_mm"),
                    "max_mm": r.get("max_mm"), "rotation_centre_mm": p.get("rotation_centre_mm"),
                    "passed": r.get("passed"), "verify_mm": r.get("verify_mm")}
        except Exception as exc:  # CalibrationError: shown, never raised into the reader
            info["error"] = str(exc)
        self._cal_cache = (now, info)
        return {**info, "verify": ctl.local.verify_result}


def _bits(cmd) -> list:
    from controller.plc_map import Cmd
    return [b for b in Cmd if cmd is not None and cmd.cmd & b]


def _bits_out(ctl) -> list[str]:
    from controller.plc_map import Status
    st = ctl.out.report.status
    return [b.name for b in Status if st & b]


def _stack_light(state: str, auto: bool, live: dict) -> str:
    """red: faulted; amber: stopped, held or not in AUTO; green: working in AUTO."""
    if state in FAULTED:
        return "red"
    if not auto or state in ("Stopped", "Stopping", "Holding", "Held") or live["screen_stop"]:
        return "amber"
    return "green"


def _stats(rows: list[dict], counts: dict, started_at: float, now: float) -> dict:
    done = [r for r in rows if r["cycle_s"] is not None]
    ct = [r["cycle_s"] for r in done]
    vis = [r["vision_ms"] for r in done if r["vision_ms"] is not None]
    its = [r["iterations"] for r in done if r["recipe"] == "dp" and r["status"] == "ok"
           and r["iterations"] is not None]
    res = [r["residual_mm"] for r in done if r["recipe"] == "dp" and r["status"] == "ok"
           and r["residual_mm"] is not None]

    def yield_of(c):
        n = c["ok"] + c["ng"] + c["fault"]
        return round(c["ok"] / n, 4) if n else None
    window = [r for r in done if r["ended_at"] and r["ended_at"] >= now - 600.0]
    span_min = min(600.0, now - started_at) / 60.0
    ok_window = sum(r["status"] == "ok" for r in window)
    return {
        "yield_start": yield_of(counts["start"]), "yield_reset": yield_of(counts["reset"]),
        "cycle_s": {"last": ct[-1] if ct else None,
                    "median": round(statistics.median(ct), 3) if ct else None,
                    "worst": max(ct) if ct else None, "n": len(ct)},
        "parts_per_min": round(ok_window / span_min, 2) if span_min > 0 else None,
        "vision_ms": {"last": vis[-1] if vis else None,
                      "median": round(statistics.median(vis), 1) if vis else None},
        "iterations": {"last": its[-1] if its else None,
                       "median": statistics.median(its) if its else None},
        "residual_mm": {"last": res[-1] if res else None,
                        "median": round(statistics.median(res), 5) if res else None},
    }


__all__ = ["CellStatus", "FrameSlot", "FAULT_TEXT"]
