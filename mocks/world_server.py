"""The simulated cell's world in its own process, served over loopback.

The world (:class:`mocks.world.World`) follows the robot as it *truly* is: a
thread polls the UR emulator's side channel (``state``: true TCP pose and
digital outputs) at ~100 Hz, and every grab polls once more before rendering.
The controller never talks to this process except through the Camera Protocol
(:mod:`mocks.sim_camera`); tests, benchmarks and ``--json`` reports read the
truth through :class:`WorldClient` (``SimCell.truth()``).

Protocol (TCP on a loopback address, one request per line)
-----------------------------------------------------------
Request: one JSON object per line, ``{"cmd": NAME, ...}``.
Reply: one JSON line ``{"ok": true, ...}`` or ``{"ok": false, "error": TEXT}``;
when the reply has ``"nbytes": N > 0`` exactly N raw bytes follow the line.

==================  ===========================================================
``ping``            ``{"cycle", "grabs"}``
``grab``            ``camera``: "dp1" | "dp2" | "drip".  Reply ``shape``,
                    ``dtype`` ("uint8"), ``timestamp_s``, ``grab`` (counter),
                    ``status`` ("complete" | "incomplete"), ``nbytes``, then the
                    C-order pixels.  An armed ``timeout`` fault sends nothing
                    for ``hold_s``; a ``corrupt`` fault sends an incomplete frame.
``trigger``         ``camera``: expose now (the scene is fixed from the robot's pose at
                    this moment) and draw the frame in the background; the reply
                    ``{"ticket", "timestamp_s"}`` comes at once, so the robot may
                    move while the frame is drawn (a camera's exposure end).
``fetch``           ``camera``, ``ticket``: the frame of that trigger, as ``grab``
                    replies (waits for the drawing; faults as ``grab``).
``preview``         ``camera``, ``width`` (px, default 640): a display image for a
                    live view (:mod:`mocks.world_preview`), replied as ``grab``
                    does; never takes an armed fault, never counts as a grab.
``truth``           the whole truth (:meth:`World.truth`), JSON only.
``new_cycle``       a new BLM (random pose) at the station.
``new_batch``       a new random drip batch on the conveyor.
``set_product``     ``product``: the variant (camera servo positions).
``set_light``       ``level``: backlight level seen by the drip camera (0-255).
``set``             ``detection_noise_px``: per-grab jitter of rendered corners.
``operator``        ``action``: what a person does by hand ("clear_conveyor",
                    "hand_drip_part"), for the wizard's simulated operator.
``fault``           ``camera``, ``kind`` ("timeout" | "corrupt" | "shift"), ``count``
                    (grabs affected, default 1), ``hold_s`` (timeout, default 5),
                    ``shift_px`` (shift: the plate corner drawn displaced by [dx, dy]
                    px, a bad detection; default [9, 0]).
``stop``            shut the server down.
==================  ===========================================================

Run: ``python -m mocks.world_server --ur-host 127.0.0.5 --config cfg.json``;
it prints one JSON line ``{"world": "HOST:PORT"}`` when it serves
(:class:`WorldProcess` does this for the simulated cell).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import select
import socket
import socketserver
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from calib.geometry import Pose

log = logging.getLogger(__name__)

POLL_HZ = 100.0
ROOT = Path(__file__).resolve().parents[1]


class WorldService:
    """The world plus the robot tracker and the fault table (thread-safe)."""

    def __init__(self, world, ur_host: str | None, control_port: int | None = None):
        self.world = world
        self.lock = threading.RLock()
        self.faults: dict[str, list[dict]] = {}
        self._pending: dict[str, tuple] = {}     # camera -> the triggered frame in flight
        from mocks.world_preview import PreviewCache
        self.previews = PreviewCache()
        self._ticket = 0
        self._stop = threading.Event()
        self._ctl = None
        self.polls = 0
        self.poll_errors = 0
        if ur_host:
            from mocks.ur_emulator import CONTROL_PORT, UrEmulatorControl
            self._ctl = UrEmulatorControl(ur_host, control_port or CONTROL_PORT, timeout_s=1.0)
        self._thread = threading.Thread(target=self._poll_loop, daemon=True, name="world-poll")

    def start(self) -> None:
        if self._ctl is not None:
            self.poll_now()
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()

    def poll_now(self) -> None:
        if self._ctl is None:
            return
        try:
            st = self._ctl.state()
        except (OSError, RuntimeError, ValueError) as exc:
            self.poll_errors += 1
            if self.poll_errors % 100 == 1:
                log.warning("world: cannot read the robot's state: %s", exc)
            return
        p = st["tcp_pose"]
        with self.lock:
            self.world.update(Pose(*[float(v) for v in p]), st["digital_out"])
            self.polls += 1

    def _poll_loop(self) -> None:
        period = 1.0 / POLL_HZ
        while not self._stop.is_set():
            t0 = time.monotonic()
            self.poll_now()
            self._stop.wait(max(0.0, period - (time.monotonic() - t0)))

    # -- requests ---------------------------------------------------------------------------------
    def handle(self, req: dict) -> tuple[dict, bytes]:
        cmd = req.get("cmd")
        w = self.world
        if cmd == "ping":
            return {"cycle": w.cycle, "grabs": w.grabs}, b""
        if cmd == "grab":
            return self._grab(str(req.get("camera", "")))
        if cmd == "trigger":
            return self._trigger(str(req.get("camera", "")))
        if cmd == "fetch":
            return self._fetch(str(req.get("camera", "")), int(req.get("ticket", -1)))
        if cmd == "preview":
            self.poll_now()
            img, ts, scale = self.previews.preview(w, self.lock, str(req.get("camera", "")),
                                                   req.get("width"))
            reply, data = self._frame(None, ts, 0, img)
            return {**reply, "scale": scale}, data
        if cmd == "truth":
            self.poll_now()
            with self.lock:
                return {"truth": _jsonable(w.truth())}, b""
        with self.lock:
            if cmd == "new_cycle":
                w.new_cycle()
                return {"cycle": w.cycle}, b""
            if cmd == "new_batch":
                w.new_batch()
                return {"parts": len(w.drip.scene.parts)}, b""
            if cmd == "set_product":
                w.set_product(str(req["product"]))
                w.new_cycle()
                return {"product": w.product}, b""
            if cmd == "operator":
                self.poll_now()
                return {"result": _jsonable(w.operator(str(req.get("action"))))}, b""
            if cmd == "set_light":
                w.drip.light_level = int(req["level"])
                return {}, b""
            if cmd == "set":
                if "detection_noise_px" in req:
                    w.s.detection_noise_px = float(req["detection_noise_px"])
                return {"settings": dataclasses.asdict(w.s)}, b""
            if cmd == "fault":
                cam, kind = str(req["camera"]), str(req["kind"])
                if kind not in ("timeout", "corrupt", "shift"):
                    raise ValueError(f"fault kind must be timeout, corrupt or shift, got {kind!r}")
                self.faults.setdefault(cam, []).append(
                    {"kind": kind, "count": int(req.get("count", 1)),
                     "hold_s": float(req.get("hold_s", 5.0)),
                     "shift_px": [float(v) for v in req.get("shift_px", (9.0, 0.0))]})
                return {}, b""
        raise ValueError(f"unknown world command {cmd!r}")

    def _take_fault(self, cam: str) -> dict | None:
        with self.lock:
            q = self.faults.get(cam)
            if not q:
                return None
            f = q[0]
            f["count"] -= 1
            if f["count"] <= 0:
                q.pop(0)
            return dict(f)

    def _expose(self, cam: str):
        """Fix the scene camera ``cam`` sees now -> (fault, timestamp, grab no., job)."""
        if cam not in self.world.cameras:
            raise ValueError(f"no camera {cam!r} (have {', '.join(self.world.cameras)})")
        fault = self._take_fault(cam)
        if fault and fault["kind"] == "timeout":
            return fault, time.time(), 0, None
        self.poll_now()
        with self.lock:
            ts = time.time()
            shift = fault["shift_px"] if fault and fault["kind"] == "shift" else None
            job = self.world.render_job(cam, shift)
            return fault, ts, self.world.grabs, job

    @staticmethod
    def _frame(fault, ts: float, k: int, img) -> tuple[dict, bytes]:
        if img is None:                        # an armed timeout: no answer for hold_s
            time.sleep(fault["hold_s"])
            return {"status": "dropped"}, b""
        data = np.ascontiguousarray(img).tobytes()
        status = "complete"
        if fault and fault["kind"] == "corrupt":
            data, status = data[: len(data) // 3], "incomplete"
        return {"shape": list(img.shape), "dtype": "uint8", "timestamp_s": ts, "grab": k,
                "status": status}, data

    def _grab(self, cam: str) -> tuple[dict, bytes]:
        fault, ts, k, job = self._expose(cam)
        img = job() if job is not None else None   # outside the lock: cameras in parallel
        return self._frame(fault, ts, k, img)

    def _trigger(self, cam: str) -> tuple[dict, bytes]:
        fault, ts, k, job = self._expose(cam)
        slot: dict = {"done": threading.Event(), "img": None, "error": None}

        def draw():
            try:
                slot["img"] = job() if job is not None else None
            except Exception as exc:  # reported by the fetch
                slot["error"] = exc
            finally:
                slot["done"].set()
        with self.lock:
            self._ticket += 1
            ticket = self._ticket
            # one frame in flight per camera, as a camera's single frame buffer: a new
            # trigger drops the frame nobody fetched
            self._pending[cam] = (ticket, fault, ts, k, slot)
        threading.Thread(target=draw, daemon=True, name=f"world-draw-{cam}").start()
        return {"ticket": ticket, "timestamp_s": ts}, b""

    def _fetch(self, cam: str, ticket: int) -> tuple[dict, bytes]:
        with self.lock:
            hit = self._pending.get(cam)
            if hit is None or hit[0] != ticket:
                raise ValueError(f"camera {cam!r} has no triggered frame {ticket} (a later "
                                 "trigger replaced it, or it was fetched)")
            del self._pending[cam]
        _, fault, ts, k, slot = hit
        slot["done"].wait()
        if slot["error"] is not None:
            raise slot["error"]
        return self._frame(fault, ts, k, slot["img"])


def _jsonable(o):
    if isinstance(o, dict):
        return {k: _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, (np.floating, float)):
        return None if not math.isfinite(float(o)) else float(o)
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    return o


class _Handler(socketserver.StreamRequestHandler):
    def handle(self) -> None:
        service: WorldService = self.server.service  # type: ignore[attr-defined]
        for raw in self.rfile:
            try:
                req = json.loads(raw)
                if req.get("cmd") == "stop":
                    self._send({"ok": True}, b"")
                    self.server.stopped.set()  # type: ignore[attr-defined]
                    return
                reply, data = service.handle(req)
                if reply.get("status") == "dropped":
                    continue  # a camera that does not answer this grab
                reply = {"ok": True, **reply, "nbytes": len(data)}
            except Exception as exc:  # every bad request gets an error reply, never a crash
                reply, data = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}, b""
            try:
                self._send(reply, data)
            except OSError:
                return

    def _send(self, reply: dict, data: bytes) -> None:
        self.wfile.write(json.dumps(reply, separators=(",", ":")).encode() + b"\n")
        if data:
            self.wfile.write(data)
        self.wfile.flush()


class _Server(socketserver.ThreadingTCPServer):
    daemon_threads = True
    allow_reuse_address = True


def serve(world, ur_host: str | None, host: str = "127.0.0.1", port: int = 0,
          control_port: int | None = None) -> tuple[_Server, WorldService]:
    """Start serving ``world`` in background threads; returns (server, service)."""
    if not host.startswith("127.") and host != "localhost":
        raise ValueError(f"the world server binds loopback only, got {host!r}")
    service = WorldService(world, ur_host, control_port)
    srv = _Server((host, port), _Handler)
    srv.service = service  # type: ignore[attr-defined]
    srv.stopped = threading.Event()  # type: ignore[attr-defined]
    service.start()
    threading.Thread(target=srv.serve_forever, daemon=True, name="world-server").start()
    return srv, service


class WorldClient:
    """Client of the world server (truth and world commands; also used by sim cameras)."""

    def __init__(self, address: str, timeout_s: float = 10.0):
        host, _, port = address.rpartition(":")
        if not host or not port.isdigit():
            raise ValueError(f"world address must be HOST:PORT, got {address!r}")
        self.host, self.port, self.timeout_s = host, int(port), timeout_s
        self._sock: socket.socket | None = None
        self._file = None
        self._lock = threading.Lock()

    def close(self) -> None:
        with self._lock:
            self._close()

    def _close(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            except OSError:
                pass
        self._sock, self._file = None, None

    def request(self, cmd: str, timeout_s: float | None = None, **args) -> tuple[dict, bytes]:
        """Send one request; returns (reply dict, payload bytes).  Raises TimeoutError,
        ConnectionError or RuntimeError (refused)."""
        msg = json.dumps({"cmd": cmd, **args}).encode() + b"\n"
        with self._lock:
            try:
                if self._sock is None:
                    self._sock = socket.create_connection((self.host, self.port), self.timeout_s)
                    self._file = self._sock.makefile("rb")
                self._sock.settimeout(self.timeout_s if timeout_s is None else timeout_s)
                self._sock.sendall(msg)
                line = self._file.readline()
                if not line:
                    raise ConnectionError("world server closed the connection")
                reply = json.loads(line)
                n = int(reply.get("nbytes", 0))
                data = self._file.read(n) if n else b""
                if len(data) != n:
                    raise ConnectionError("world server sent a short payload")
            except (OSError, ValueError):
                self._close()  # a late reply must never be taken for the next one
                raise
        if not reply.get("ok"):
            raise RuntimeError(f"world refused {cmd!r}: {reply.get('error')}")
        return reply, data

    def truth(self) -> dict:
        return self.request("truth")[0]["truth"]

    def command(self, cmd: str, **args) -> dict:
        return self.request(cmd, **args)[0]


class WorldProcess:
    """The world server as a child process of the simulated cell (:mod:`mocks.sim_cell`).

    Parameters
    ----------
    cfg : dict
        The cell config (the world reads the products' corners and camera centres).
    settings : dict
        :class:`mocks.world.WorldSettings` fields.
    ur_host : str, optional
        The UR emulator whose true pose the world follows.
    """

    def __init__(self, cfg: dict, settings: dict, ur_host: str | None = None):
        self.cfg, self.settings, self.ur_host = cfg, dict(settings), ur_host
        self.address: str | None = None
        self._proc: subprocess.Popen | None = None
        self._cfg_file: str | None = None

    def start(self, timeout_s: float = 30.0) -> "WorldProcess":
        """Start the child; returns once it serves (``address`` is ``HOST:PORT``)."""
        from cellctl.errors import DeviceError
        fd, self._cfg_file = tempfile.mkstemp(prefix="cellctl-world-", suffix=".json")
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(self.cfg, fh)
        cmd = [sys.executable, "-m", "mocks.world_server", "--config", self._cfg_file,
               "--settings", json.dumps(self.settings)]
        if self.ur_host:
            cmd += ["--ur-host", self.ur_host]
        env = dict(os.environ)
        env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
        self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, env=env, cwd=str(ROOT))
        deadline = time.monotonic() + timeout_s
        line = b""
        while time.monotonic() < deadline:
            r, _, _ = select.select([self._proc.stdout], [], [], 0.1)
            if r:
                line = self._proc.stdout.readline()
                break
            if self._proc.poll() is not None:
                break
        try:
            self.address = json.loads(line)["world"]
        except (ValueError, KeyError, TypeError):
            err = b""
            if self._proc.poll() is not None:
                err = self._proc.stderr.read()[-2000:]
            self.stop()
            raise DeviceError(f"the world server did not start: "
                              f"{err.decode('utf-8', 'replace').strip() or 'no ready line'}")
        return self

    def stop(self) -> None:
        """Stop the child (it also leaves when its stdin closes); idempotent."""
        p, self._proc = self._proc, None
        if p is not None:
            try:
                p.stdin.close()
                p.wait(5.0)
            except (OSError, subprocess.TimeoutExpired):
                p.kill()
                p.wait(2.0)
            for s in (p.stdout, p.stderr):
                s.close()
        if self._cfg_file:
            try:
                os.unlink(self._cfg_file)
            except OSError:
                pass
            self._cfg_file = None
        self.address = None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mocks.world_server", description=__doc__.split("\n")[0])
    ap.add_argument("--ur-host", default=None, help="UR emulator loopback address to follow")
    ap.add_argument("--control-port", type=int, default=None)
    ap.add_argument("--config", default=None, help="cell config as JSON (file) or TOML; "
                                                   "default: the embedded one")
    ap.add_argument("--settings", default="{}", help="WorldSettings as a JSON object")
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=0)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s world: %(message)s")
    from controller.config import load_config
    from mocks.world import World, WorldSettings
    if args.config and args.config.endswith(".json"):
        with open(args.config, encoding="utf-8") as fh:
            cfg = json.load(fh)
    else:
        cfg = load_config(args.config)
    s = json.loads(args.settings)
    settings = WorldSettings(**{k: tuple(v) if isinstance(v, list) else v for k, v in s.items()})
    srv, service = serve(World(cfg, settings), args.ur_host, args.host, args.port,
                         args.control_port)
    print(json.dumps({"world": f"{srv.server_address[0]}:{srv.server_address[1]}"}), flush=True)
    # exit when the parent goes away (stdin closes) or on "stop"
    threading.Thread(target=lambda: (sys.stdin.read(), srv.stopped.set()), daemon=True).start()
    try:
        srv.stopped.wait()
    except KeyboardInterrupt:
        pass
    service.stop()
    srv.shutdown()
    srv.server_close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
