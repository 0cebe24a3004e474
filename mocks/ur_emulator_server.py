"""The UR emulator's servers inside its process: RTDE, dashboard, script and control ports.

Started by :mod:`mocks.ur_emulator` (``python -m mocks.ur_emulator``); see
docs/UR_EMULATOR.md for the protocols.
"""

from __future__ import annotations

import json
import logging
import re
import socket
import threading
import time

from mocks.ur_emulator_model import (ROBOT_MODE_IDLE, ROBOT_MODE_NAMES, ROBOT_MODE_POWER_OFF,
                                     ROBOT_MODE_RUNNING, RUNTIME_PLAYING, SAFETY_MODE_NAMES,
                                     UrModel)
from mocks.ur_emulator_rtde import RtdeConnection

log = logging.getLogger(__name__)

RTDE_PORT, DASHBOARD_PORT, SCRIPT_PORT = 30004, 29999, 30003
CONTROL_PORT = 30099
UR_PORTS = (RTDE_PORT, DASHBOARD_PORT, SCRIPT_PORT)
CONTROLLER_VERSION = (5, 15, 0, 0)
POLYSCOPE_VERSION = "URSoftware 5.15.0.129399 (Dec 13 2026)"
SERIAL_NUMBER = "20255500001"


def _listen(host: str, port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.bind((host, port))
    s.listen(8)
    return s


_PROGRAM_RE = re.compile(r"^(def|sec)\s+\w+\(\)\s*:\s*$.*?^end\s*$\n?", re.M | re.S)


def _check_time_scale(k) -> float:
    """The emulator's time scale (moves take ``1/k`` of their real time), checked."""
    k = float(k)
    if not 0.1 <= k <= 20.0:
        raise ValueError(f"time scale must be in [0.1, 20], got {k}")
    return k


class UrEmulatorServer:
    """The emulator inside its process: sockets, threads and the model.

    Parameters are those of :class:`UrEmulatorProcess`.
    """

    def __init__(self, host: str = "127.0.0.2", *, noise_mm: float = 0.03,
                 gain_error: float = 0.0, seed: int = 0, initial_pose=None, initial_joints=None,
                 stream_hz: float = 250.0, control_port: int = CONTROL_PORT,
                 pstop_unlock_delay_s: float = 0.0, arm: str | None = None,
                 time_scale: float = 1.0):
        if not host.startswith("127."):
            raise ValueError(f"the UR emulator binds loopback addresses only, got {host!r}")
        self.host, self.control_port, self.stream_hz = host, control_port, float(stream_hz)
        pose_m = None
        if initial_pose is not None:
            p = [float(v) for v in initial_pose]
            pose_m = [p[0] / 1000, p[1] / 1000, p[2] / 1000, p[3], p[4], p[5]]
        self.model = UrModel(noise_mm=noise_mm, gain_error=gain_error, seed=seed,
                             initial_pose=pose_m, initial_joints=initial_joints,
                             pstop_unlock_delay_s=pstop_unlock_delay_s,
                             **({"arm": arm} if arm else {}))
        self.model.time_scale = _check_time_scale(time_scale)
        self.lock = threading.Lock()
        self.stop_event = threading.Event()
        self.rtde: list[RtdeConnection] = []
        self.clients: list[socket.socket] = []  # dashboard + script sockets
        self.listeners: dict[int, socket.socket] = {}
        self.refuse_until = 0.0
        self.silent_until = 0.0
        self.drop_armed = None           # (seconds, mode): drop when the next command is taken
        self.threads: list[threading.Thread] = []

    # -- lifecycle --------------------------------------------------------------------
    def start(self) -> None:
        self._open_listeners()
        ctl = _listen(self.host, self.control_port)
        self._spawn(self._accept_loop, ctl, self._serve_control, True)
        self._spawn(self._tick_loop)

    def _open_listeners(self) -> None:
        for port, handler in ((RTDE_PORT, self._serve_rtde), (DASHBOARD_PORT, self._serve_dashboard),
                              (SCRIPT_PORT, self._serve_script)):
            s = _listen(self.host, port)
            self.listeners[port] = s
            self._spawn(self._accept_loop, s, handler, False)

    def _spawn(self, fn, *args) -> None:
        t = threading.Thread(target=fn, args=args, daemon=True)
        t.start()
        self.threads.append(t)

    def shutdown(self) -> None:
        self.stop_event.set()
        self._close_links(close_listeners=True)

    def _close_links(self, close_listeners: bool) -> None:
        if close_listeners:
            for s in list(self.listeners.values()):
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
                s.close()
            self.listeners.clear()
        for c in list(self.rtde):
            c.close()
        for s in list(self.clients):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()
        self.rtde.clear()
        self.clients.clear()

    def drop_link(self, seconds: float, mode: str = "silent", at: str = "now") -> None:
        """Lose the robot link for ``seconds``.

        ``at="now"`` drops at once; ``at="command"`` arms the drop for the moment
        the control script takes its next command (a move or stop), *before* its
        acknowledgement is streamed: the command acts at the robot but the
        client never hears back (the cable pulled while a move is being sent).

        ``silent`` (default, a pulled cable): stop answering and streaming on
        the open connections and refuse new ones.  ``close``: close every
        RTDE/dashboard/script connection and refuse new ones (ur_rtde 1.6.5's
        clients may abort the whole process on a peer-closed socket: see
        docs/UR_EMULATOR.md).  The control port keeps working in both modes.
        """
        if mode not in ("silent", "close"):
            raise ValueError(f"drop_link mode must be 'close' or 'silent', got {mode!r}")
        if at == "command":
            with self.lock:
                self.drop_armed = (float(seconds), mode, self.model.commands_processed)
                self.model.event(f"link drop ({mode}) for {seconds:g} s armed for the next "
                                 "command")
            return
        if at != "now":
            raise ValueError(f"drop_link at must be 'now' or 'command', got {at!r}")
        until = time.monotonic() + float(seconds)
        with self.lock:
            self.model.event(f"link drop ({mode}) for {seconds:g} s")
        if mode == "silent":
            self.silent_until = until
            self.refuse_until = until
            for port in list(self.listeners):
                s = self.listeners.pop(port)
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
                s.close()
        elif mode == "close":
            self.refuse_until = until
            self._close_links(close_listeners=True)
        else:
            raise ValueError(f"drop_link mode must be 'close' or 'silent', got {mode!r}")

    def restore_link(self) -> None:
        """End a link drop now (the tick loop reopens the ports)."""
        now = time.monotonic()
        with self.lock:
            self.drop_armed = None
            self.model.event("link restore requested")
        self.silent_until = min(self.silent_until, now)
        if self.refuse_until:
            self.refuse_until = min(self.refuse_until, now)

    def _silent(self) -> bool:
        return time.monotonic() < self.silent_until

    def _accept_loop(self, lsock: socket.socket, handler, is_control: bool) -> None:
        while not self.stop_event.is_set():
            try:
                conn, _ = lsock.accept()
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._spawn(handler, conn)

    def _tick_loop(self) -> None:
        period = 1.0 / self.stream_hz
        next_t = time.monotonic()
        while not self.stop_event.is_set():
            now = time.monotonic()
            if self.refuse_until and now >= self.refuse_until and not self.listeners:
                self.refuse_until = 0.0
                try:
                    self._open_listeners()
                    with self.lock:
                        self.model.event("link restored")
                except OSError as exc:
                    log.warning("cannot reopen UR ports: %s", exc)
            conns = [c for c in self.rtde if not c.closed]
            self.rtde[:] = conns
            silent = self._silent()
            with self.lock:
                self.model.advance(now)
                armed = self.drop_armed
                if armed is not None and self.model.commands_processed != armed[2]:
                    self.drop_armed = None
                else:
                    armed = None
            if armed is not None:
                self.drop_link(armed[0], armed[1])
                silent = self._silent()
                conns = [c for c in conns if not c.closed]
            with self.lock:
                if not silent:
                    for c in conns:
                        c.stream(now)
            if not silent:
                for c in conns:
                    c.flush()
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                next_t = time.monotonic()

    # -- RTDE ---------------------------------------------------------------------------
    def _serve_rtde(self, conn: socket.socket) -> None:
        c = RtdeConnection(conn, self.model, self.lock, CONTROLLER_VERSION, self.stream_hz)
        orig_handle = c.handle

        def handle(cmd, payload):
            # a pulled cable: nothing arrives until it is back, then TCP delivers what
            # the client sent meanwhile (late), so stop reading rather than drop it
            while self._silent() and not self.stop_event.is_set():
                time.sleep(0.01)
            orig_handle(cmd, payload)
        c.handle = handle
        self.rtde.append(c)
        c.serve()

    # -- dashboard -----------------------------------------------------------------------
    def _serve_dashboard(self, conn: socket.socket) -> None:
        self.clients.append(conn)
        f = conn.makefile("rwb", buffering=0)
        try:
            f.write(b"Connected: Universal Robots Dashboard Server\n")
            for raw in f:
                line = raw.decode("utf-8", "replace").strip()
                while self._silent():
                    time.sleep(0.05)
                with self.lock:
                    reply = self.dashboard(line)
                f.write(reply.encode() + b"\n")
                if line == "quit":
                    break
        except OSError:
            pass
        finally:
            try:
                conn.close()
            except OSError:
                pass

    def dashboard(self, line: str) -> str:
        """Answer one dashboard command (under the lock)."""
        m = self.model
        cmd = line.strip()
        low = cmd.lower()
        m.event(f"dashboard: {cmd}")
        if low == "polyscopeversion":
            return POLYSCOPE_VERSION
        if low == "version":
            return "Version: " + ".".join(map(str, CONTROLLER_VERSION))
        if low == "get serial number":
            return SERIAL_NUMBER
        if low == "get robot model":
            return m.arm.dashboard_model
        if low == "is in remote control":
            return "true"
        if low == "robotmode":
            return f"Robotmode: {ROBOT_MODE_NAMES.get(m.robot_mode, 'UNKNOWN')}"
        if low in ("safetymode", "safetystatus"):
            name = SAFETY_MODE_NAMES.get(m.safety_mode, "UNKNOWN")
            return f"{'Safetymode' if low == 'safetymode' else 'Safetystatus'}: {name}"
        if low == "running":
            return f"Program running: {str(m.runtime_state == RUNTIME_PLAYING).lower()}"
        if low == "programstate":
            state = "PLAYING" if m.runtime_state == RUNTIME_PLAYING else "STOPPED"
            return f"{state} {m.program_name or '<unnamed>'}"
        if low == "get loaded program":
            return "No program loaded"
        if low == "isprogramsaved":
            return "true <unnamed>"
        if low == "unlock protective stop":
            return m.unlock()
        if low == "close safety popup":
            return "closing safety popup"
        if low == "close popup":
            return "closing popup"
        if low.startswith("popup "):
            return "showing popup"
        if low.startswith("addtolog "):
            return "Added log message"
        if low == "power on":
            if m.safety_mode != 1:
                return "Failed to execute: power on (safety mode is not normal)"
            if m.robot_mode == ROBOT_MODE_POWER_OFF:
                m.robot_mode = ROBOT_MODE_IDLE
            return "Powering on"
        if low == "power off":
            m.kill_program("power off")
            m.robot_mode = ROBOT_MODE_POWER_OFF
            return "Powering off"
        if low == "brake release":
            if m.robot_mode == ROBOT_MODE_IDLE and m.safety_mode == 1:
                m.robot_mode = ROBOT_MODE_RUNNING
            return "Brake releasing"
        if low == "restart safety":
            if m.safety_mode in (8, 9):
                m.safety_mode = 1
                m.robot_mode = ROBOT_MODE_POWER_OFF
            return "Restarting safety"
        if low == "play":
            if m.last_program is None or not m.can_run_program():
                return "Failed to execute: play"
            m.upload_script(m.last_program)
            return "Starting program"
        if low == "stop":
            m.kill_program("dashboard stop")
            return "Stopped"
        if low == "pause":
            return "Failed to execute: pause"
        if low == "quit":
            return "Disconnected"
        if low == "shutdown":
            return "Shutting down"
        if low.startswith("load "):
            return f"File not found: {cmd[5:]}"
        if low.startswith("setuserrole "):
            return f"Setting user role: {cmd[12:]}"
        return f"could not understand: '{cmd}'"

    # -- script port ------------------------------------------------------------------------
    def _serve_script(self, conn: socket.socket) -> None:
        self.clients.append(conn)
        buf = ""
        try:
            while True:
                chunk = conn.recv(65536)
                if not chunk:
                    break
                if self._silent():
                    continue
                buf += chunk.decode("utf-8", "replace")
                while True:
                    m = _PROGRAM_RE.search(buf)
                    if m is None:
                        break
                    with self.lock:
                        self.model.upload_script(m.group(0))
                    buf = buf[m.end():]
                if len(buf) > 1 << 22:
                    buf = ""
        except OSError:
            pass
        finally:
            conn.close()

    # -- control side channel ------------------------------------------------------------------
    def _serve_control(self, conn: socket.socket) -> None:
        f = conn.makefile("rwb", buffering=0)
        try:
            for raw in f:
                try:
                    req = json.loads(raw)
                    reply = {"ok": True, **self.control(req)}
                except Exception as exc:  # report any bad request to the caller
                    reply = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
                f.write(json.dumps(reply, separators=(",", ":")).encode() + b"\n")
        except OSError:
            pass
        finally:
            conn.close()

    def control(self, req: dict) -> dict:
        cmd = req.get("cmd")
        m = self.model
        if cmd == "state":
            with self.lock:
                return {"state": m.state_dict()}
        if cmd == "ping":
            return {"host": self.host}
        if cmd == "protective_stop":
            with self.lock:
                m.protective_stop("injected")
            return {}
        if cmd == "emergency_stop":
            with self.lock:
                m.emergency_stop()
            return {}
        if cmd == "release_estop":
            with self.lock:
                m.release_estop()
            return {}
        if cmd == "drop_link":
            self.drop_link(float(req.get("seconds", 1.0)), str(req.get("mode", "silent")),
                           str(req.get("at", "now")))
            return {}
        if cmd == "set_time_scale":
            k = _check_time_scale(req.get("scale", 1.0))
            with self.lock:
                m.time_scale = k
                m.event(f"time scale {k:g} (moves take 1/{k:g} of their real time)")
            return {}
        if cmd == "restore_link":
            self.restore_link()
            return {}
        if cmd == "set_pose":
            p = [float(v) for v in req["pose"]]
            if len(p) != 6:
                raise ValueError("set_pose needs 6 numbers: x_mm, y_mm, z_mm, rx, ry, rz")
            with self.lock:
                m.teleport([p[0] / 1000, p[1] / 1000, p[2] / 1000, p[3], p[4], p[5]])
                m.offset_m[:] = 0.0
                m.event(f"teleported to {p}")
            return {}
        if cmd == "captured_script":
            with self.lock:
                scripts = list(m.captured_scripts)
            idx = int(req.get("index", -1))
            return {"count": len(scripts), "script": scripts[idx] if scripts else None}
        if cmd == "events":
            with self.lock:
                return {"events": list(m.events)}
        raise ValueError(f"unknown control command {cmd!r}")
