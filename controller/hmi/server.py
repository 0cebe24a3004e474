"""The operator screen's server, inside the cell process: uvicorn in its own thread.

:func:`serve_cell` subscribes a :class:`~controller.cell.status.CellStatus` to a running
controller, starts the live view (:mod:`controller.cell.liveview`) and serves the
page.  The web side has its own thread and event loop: it reads the status buffer
every 100 ms (a *pump*: new frames are JPEG-encoded once, in a worker thread, whoever
watches), and each WebSocket client has a sender with one slot per stream (the state,
each camera's live and inspected frame): a newer message replaces one not yet sent,
so a slow or stalled client only misses frames, it never holds up the pump, the
other clients or the cell.  :meth:`HmiServer.stop` closes every socket and thread.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import ipaddress
import json
import logging
import socket
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2

from cellctl.errors import CellError, ConfigError
from controller.cell.liveview import LiveView
from controller.cell.status import CellStatus
from controller.hmi.auth import LoginLimiter, Sessions, Users
from controller.hmi.frames import encode_jpeg, frame_message, frame_scale

log = logging.getLogger(__name__)

LIVE_WIDTH, INSPECTED_WIDTH = 640, 1280
PUMP_S, STATE_S = 0.1, 0.25
SEND_TIMEOUT_S = 30.0


class Client:
    """One WebSocket viewer: the latest message per stream, sent one at a time."""

    def __init__(self, websocket):
        self.ws = websocket
        self.pending: dict[str, object] = {}
        self.wake = asyncio.Event()
        self.sent = self.dropped = 0
        self.closed = False

    def offer(self, key: str, message) -> None:
        if key in self.pending:
            self.dropped += 1                # the client is behind: the older one goes
        self.pending[key] = message
        self.wake.set()

    async def run(self) -> None:
        try:
            while not self.closed:
                await self.wake.wait()
                self.wake.clear()
                while self.pending:
                    key = "state" if "state" in self.pending else next(iter(self.pending))
                    msg = self.pending.pop(key)
                    send = self.ws.send_text(msg) if isinstance(msg, str) \
                        else self.ws.send_bytes(msg)
                    await asyncio.wait_for(send, SEND_TIMEOUT_S)
                    self.sent += 1
        except (asyncio.TimeoutError, RuntimeError, OSError) as exc:
            log.info("screen client dropped: %s", type(exc).__name__)
            self.closed = True
            try:
                await self.ws.close(code=1011)
            except Exception:  # already gone
                pass
        except Exception as exc:  # the client went away mid-send
            if type(exc).__name__ not in ("WebSocketDisconnect", "ClientDisconnected"):
                log.debug("screen client: %r", exc)
            self.closed = True


class Clients:
    def __init__(self):
        self._clients: list[Client] = []
        self.latest: dict[str, object] = {}      # what a newly connected client gets first

    def add(self, websocket) -> Client:
        c = Client(websocket)
        for key, msg in self.latest.items():
            c.offer(key, msg)
        self._clients.append(c)
        return c

    def remove(self, client: Client) -> None:
        client.closed = True
        client.wake.set()
        if client in self._clients:
            self._clients.remove(client)

    def offer(self, key: str, message) -> None:
        self.latest[key] = message
        for c in list(self._clients):
            c.offer(key, message)

    def __len__(self) -> int:
        return len(self._clients)


def is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def parse_bind(text: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """``[HOST:]PORT`` -> ``(host, port)`` (``[::1]:8080`` for IPv6); ConfigError if bad."""
    text = str(text).strip()
    host, port = default_host, text
    if text.startswith("["):
        host, _, port = text[1:].partition("]")
        port = port.lstrip(":")
    elif ":" in text:
        host, _, port = text.rpartition(":")
    if not port.isdigit() or not 0 <= int(port) <= 65535 or not host:
        raise ConfigError(f"--hmi takes [HOST:]PORT (e.g. 8080 or 127.0.0.1:8080), got {text!r}",
                          key="--hmi")
    return host, int(port)


class HmiServer:
    """The screen of one running cell.

    Parameters
    ----------
    controller : CellController (running); status : CellStatus (one of its observers).
    hmi : dict - the config's ``[hmi]`` section (bind, port, view, users, preview_hz,
        session_minutes, login_attempts, login_window_s, tls_cert, tls_key).
    cyclelog : CycleLog or None (events, the NG gallery, the export).
    """

    def __init__(self, controller, status: CellStatus, hmi: dict, cyclelog=None):
        self.controller, self.status, self.cyclelog = controller, status, cyclelog
        self.cfg = hmi
        self.host, self.port = str(hmi.get("bind", "127.0.0.1")), int(hmi.get("port", 8080))
        self.view = str(hmi.get("view", "loopback"))
        self.tls_cert, self.tls_key = str(hmi.get("tls_cert", "")), str(hmi.get("tls_key", ""))
        self.tls = bool(self.tls_cert and self.tls_key)
        self.users = Users(hmi.get("users", {}))
        self.sessions = Sessions(float(hmi.get("session_minutes", 480.0)))
        self.limiter = LoginLimiter(int(hmi.get("login_attempts", 5)),
                                    float(hmi.get("login_window_s", 60.0)))
        self.camera_names = sorted(controller.cameras.cameras) if controller.cameras else []
        self.clients = Clients()
        self.live = LiveView(controller.cameras, controller.observers,
                             float(hmi.get("preview_hz", 8.0)))
        self._pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="hmi")
        self._jpegs: dict[tuple, tuple[int, bytes, float]] = {}
        self._sock: socket.socket | None = None
        self._server = None
        self._thread: threading.Thread | None = None
        self.frames_encoded = 0
        self.fallback_port = bool(hmi.get("_fallback_port", False))

    # -- lifecycle -----------------------------------------------------------------------------
    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{'https' if self.tls else 'http'}://{host}:{self.port}/"

    def _bind(self) -> socket.socket:
        fam = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        for port in ([self.port, 0] if self.fallback_port else [self.port]):
            sock = socket.socket(fam, socket.SOCK_STREAM)
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                sock.bind((self.host, port))
                sock.listen(64)
            except OSError as exc:
                sock.close()
                if port == self.port and self.fallback_port:
                    log.warning("the operator screen's port %d is in use: serving on a free "
                                "port instead", self.port)
                    continue
                raise CellError(f"the operator screen cannot listen on {self.host}:{port}: "
                                f"{exc.strerror or exc} (another cellctl run? choose another "
                                "port with --hmi PORT, or --no-hmi)") from None
            self.port = sock.getsockname()[1]
            return sock
        raise CellError("the operator screen found no port to listen on")

    def start(self, timeout_s: float = 10.0) -> "HmiServer":
        import uvicorn
        from controller.hmi.app import build_app
        if not is_loopback(self.host) and not self.tls:
            log.warning("the operator screen is served on %s without TLS: logins and "
                        "sessions cross the network in clear text (set hmi.tls_cert and "
                        "hmi.tls_key)", self.host)
        self._sock = self._bind()
        app = build_app(self, lifespan=self._lifespan)
        config = uvicorn.Config(app, log_config=None, access_log=False, lifespan="on",
                                ws="websockets-sansio", ws_max_size=64 * 1024,
                                timeout_graceful_shutdown=2,
                                ssl_certfile=self.tls_cert or None,
                                ssl_keyfile=self.tls_key or None)
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._serve, name="hmi-server", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + timeout_s
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                self.stop()
                raise CellError("the operator screen's server did not start")
            time.sleep(0.01)
        self.live.start()
        log.info("operator screen at %s", self.url)
        return self

    def _serve(self) -> None:
        try:
            self._server.run(sockets=[self._sock])
        except Exception:  # reported by start() / stop()
            log.exception("the operator screen's server failed")

    @contextlib.asynccontextmanager
    async def _lifespan(self, app):
        task = asyncio.ensure_future(self._pump())
        try:
            yield
        finally:
            task.cancel()
            for c in list(self.clients._clients):
                self.clients.remove(c)

    def stop(self) -> None:
        """Stop the live view, close every client and the listening socket, end threads."""
        self.live.stop()
        if self._server is not None:
            self._server.should_exit = True
        if self._thread is not None:
            self._thread.join(10.0)
            if self._thread.is_alive():
                log.warning("the operator screen's server thread did not end")
            self._thread = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> "HmiServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- the pump (the server's event loop) ---------------------------------------------------------
    async def _pump(self) -> None:
        sent: dict[tuple[str, bool], int] = {}
        last_state, next_state = "", 0.0
        while True:
            t0 = time.monotonic()
            try:
                seqs = self.status.frame_seqs()
                # the small live frames first: a large inspected one never delays them
                for inspected in (False, True):
                    for cam, both in seqs.items():
                        seq = both[1] if inspected else both[0]
                        if seq and sent.get((cam, inspected)) != seq:
                            sent[(cam, inspected)] = seq
                            msg = await self.run(self._frame_message, cam, inspected)
                            if msg is not None:
                                self.clients.offer(f"{cam}:{'i' if inspected else 'l'}", msg)
                now = time.monotonic()
                if now >= next_state:
                    next_state = now + STATE_S
                    text = await self.run(self._state_text)
                    if text != last_state:
                        last_state = text
                        self.clients.offer("state", text)
            except asyncio.CancelledError:
                raise
            except Exception:  # the pump must go on (a bad frame, a closed log)
                log.exception("operator screen pump")
            await asyncio.sleep(max(0.01, PUMP_S - (time.monotonic() - t0)))

    def _state_text(self) -> str:
        return json.dumps({"type": "state", **self.snapshot()}, default=str,
                          separators=(",", ":"))

    def _frame_message(self, cam: str, inspected: bool) -> bytes | None:
        slot = self.status.frame(cam, inspected)
        if slot is None:
            return None
        width = INSPECTED_WIDTH if inspected else LIVE_WIDTH
        jpeg, scale = self._encode(cam, inspected, slot, width)
        insp = slot if inspected else self.status.frame(cam, True)
        header = {"type": "frame", "camera": cam, "which": "inspected" if inspected else "live",
                  "seq": slot.seq, "t": slot.t, "scale": scale * frame_scale(slot.frame),
                  "overlay": insp.overlay if insp is not None else None,
                  "overlay_seq": insp.seq if insp is not None else 0,
                  "overlay_t": insp.t if insp is not None else None}
        return frame_message(header, jpeg)

    def _encode(self, cam: str, inspected: bool, slot, width: int) -> tuple[bytes, float]:
        key = (cam, inspected, width)
        hit = self._jpegs.get(key)
        if hit is not None and hit[0] == slot.seq:
            return hit[1], hit[2]
        jpeg, scale = encode_jpeg(slot.frame.image, width)
        self._jpegs[key] = (slot.seq, jpeg, scale)
        self.frames_encoded += 1
        return jpeg, scale

    # -- what the endpoints use (app.py) -----------------------------------------------------------
    async def run(self, func, *args):
        """``func(*args)`` in the screen's worker threads (never on the event loop)."""
        return await asyncio.get_running_loop().run_in_executor(self._pool, func, *args)

    def snapshot(self, results: int = 50) -> dict:
        snap = self.status.snapshot(results=results)
        snap["cell_name"] = self.controller.cfg["cell"]["name"]
        snap["clients"] = len(self.clients)
        snap["products"] = {k: v.get("name", k) for k, v in
                            self.controller.cfg["dp"]["products"].items()}
        snap["recipes"] = {r.NAME: n for n, r in self.controller.recipes.items()}
        snap["live_errors"] = {k: v for k, v in self.live.errors.items() if v}
        return snap

    async def jpeg(self, cam: str, inspected: bool, width: int) -> bytes | None:
        slot = self.status.frame(cam, inspected)
        if slot is None:
            return None
        jpeg, _ = await self.run(self._encode, cam, inspected, slot, width)
        return jpeg

    def submit(self, command: str, user: str, role: str, args: dict) -> dict:
        return self.controller.local.submit(command, user, role, args)

    def record(self, kind: str, action: str, user: str, accepted: bool, message: str,
               detail: dict | None = None) -> None:
        """Write one event (who did what, when) into the cycle log, off the event loop."""
        log.info("screen %s %s by %s: %s (%s)", kind, action, user,
                 "accepted" if accepted else "refused", message)
        if self.cyclelog is None:
            return
        at = time.time()

        def write():
            try:
                self.cyclelog.add_event(kind=kind, action=action, user=user,
                                        accepted=accepted, message=message, detail=detail,
                                        at=at)
            except CellError as exc:
                log.error("event not recorded: %s", exc)
        try:
            self._pool.submit(write)
        except RuntimeError:     # shutting down: write now
            write()

    def log_events(self, n: int) -> list[dict]:
        return self.cyclelog.events(last=n) if self.cyclelog is not None else []

    def export(self, fmt: str) -> str:
        from controller.hmi.app import BadRequest
        if self.cyclelog is None:
            raise BadRequest(404, "this cell runs without a cycle log")
        buf = io.StringIO(newline="")
        (self.cyclelog.export_csv if fmt == "csv" else self.cyclelog.export_json)(buf)
        return buf.getvalue()

    def gallery(self, n: int) -> list[dict]:
        if self.cyclelog is None:
            return []
        out = []
        for row in self.cyclelog.images_of(last=n):
            ov = self.status.overlays.get(row["cycle_id"], {}).get(row["camera"])
            if ov is None:
                ov = self._overlay_from_log(row["cycle_id"], row["camera"])
            row.pop("path")
            out.append({**row, "overlay": ov})
        return out

    def _overlay_from_log(self, cycle_id: int, camera: str) -> dict | None:
        """The cycle log's detections of ``camera`` as an overlay (after a restart)."""
        dets = [d for d in self.cyclelog.details(cycle_id)["detections"]
                if d["camera"] == camera and d["x_px"] is not None and d["x_px"] == d["x_px"]]
        if not dets:
            return None
        last = max(d["iteration"] or 0 for d in dets)
        pts = [{"x_px": d["x_px"], "y_px": d["y_px"], "angle_deg": d["angle_deg"],
                "score": d["score"]} for d in dets if (d["iteration"] or 0) == last]
        return {"recipe": "log", "step": dets[-1]["step"], "found": None, "candidates": pts,
                "ok": False, "message": "from the cycle log's detections"}

    def gallery_jpeg(self, image_id: int, width: int) -> tuple[bytes, float]:
        from controller.hmi.app import BadRequest
        row = self.cyclelog.image(image_id) if self.cyclelog is not None else None
        if row is None:
            raise BadRequest(404, f"no image {image_id} in the cycle log")
        store = Path(self.cyclelog.image_dir).resolve()
        path = Path(row["path"]).resolve()
        if not path.is_relative_to(store):
            raise BadRequest(403, f"image {image_id} lies outside the image store {store}")
        if not path.is_file():
            raise BadRequest(404, f"image {image_id} was deleted (cell.image_budget_mb)")
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise BadRequest(404, f"image {image_id} cannot be read")
        return encode_jpeg(img, width)


def serve_cell(controller, hmi: dict, cyclelog=None) -> HmiServer:
    """Subscribe a CellStatus to the running ``controller`` and start its screen."""
    status = CellStatus(controller.cfg).attach(controller)
    controller.add_observer(status)
    return HmiServer(controller, status, hmi, cyclelog).start()
