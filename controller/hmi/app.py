"""The operator screen's HTTP and WebSocket endpoints (Starlette).

Viewing (the page, ``GET /api/...``, the WebSocket) is open to clients on this machine
(``hmi.view = "loopback"``, the default), to anyone who reaches the port (``"open"``)
or only after a login (``"login"``).  Every action is a ``POST`` with a JSON body, the
session cookie and the session's ``X-CSRF-Token``; the controller decides whether it
may be done now (:mod:`controller.cell.commands`).  Bad input is a 4xx with a one-line
``{"error": ...}`` and changes nothing.  docs/HMI.md lists the endpoints.
"""

from __future__ import annotations

import asyncio
import hmac
import ipaddress
import json
import logging
from pathlib import Path

from starlette.applications import Starlette
from starlette.middleware import Middleware
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from controller.cell.commands import RULES, CommandRefused

log = logging.getLogger(__name__)

STATIC = Path(__file__).resolve().parent / "static"
COOKIE = "cellctl_session"
MAX_BODY = 16 * 1024
CSP = ("default-src 'self'; img-src 'self' blob: data:; connect-src 'self'; "
       "style-src 'self'; script-src 'self'; frame-ancestors 'none'; base-uri 'none'; "
       "form-action 'self'")


class BadRequest(Exception):
    def __init__(self, status: int, message: str, headers: dict | None = None):
        super().__init__(message)
        self.status, self.message, self.headers = status, message, headers or {}


def error(status: int, message: str, headers: dict | None = None) -> JSONResponse:
    return JSONResponse({"error": message}, status_code=status, headers=headers)


def _loopback(host: str | None) -> bool:
    try:
        return host is not None and ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def build_app(hub, lifespan=None) -> Starlette:
    """The Starlette application of ``hub`` (a :class:`controller.hmi.server.HmiServer`);
    ``lifespan``: an async context manager factory run by the server (the pump)."""

    def session_of(request) -> tuple[str | None, object | None]:
        token = request.cookies.get(COOKIE)
        return token, hub.sessions.get(token)

    def may_view(request) -> bool:
        if hub.view == "open":
            return True
        if hub.view == "loopback" and _loopback(request.client.host if request.client else None):
            return True
        return session_of(request)[1] is not None

    def viewer(handler):
        async def wrapped(request):
            if not may_view(request):
                return error(401, "log in to view this screen (hmi.view is "
                                  f"{hub.view!r})")
            try:
                return await handler(request)
            except BadRequest as exc:
                return error(exc.status, exc.message, exc.headers)
        return wrapped

    async def read_json(request) -> dict:
        ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
        if ctype != "application/json":
            raise BadRequest(415, "send the body as application/json")
        length = request.headers.get("content-length")
        if length is not None and (not length.isdigit() or int(length) > MAX_BODY):
            raise BadRequest(413, f"request body larger than {MAX_BODY} bytes")
        body = b""
        async for chunk in request.stream():
            body += chunk
            if len(body) > MAX_BODY:
                raise BadRequest(413, f"request body larger than {MAX_BODY} bytes")
        try:
            data = json.loads(body or b"{}")
        except (ValueError, UnicodeDecodeError) as exc:
            raise BadRequest(400, f"malformed JSON: {exc}") from None
        if not isinstance(data, dict):
            raise BadRequest(400, "the JSON body must be an object")
        return data

    def origin_ok(headers) -> bool:
        origin = headers.get("origin")
        if not origin:
            return True
        host = headers.get("host", "")
        return origin.split("://", 1)[-1].rstrip("/") == host

    def actor(request, need_csrf: bool = True):
        """The logged-in session of a POST (CSRF checked), or raise BadRequest."""
        if not origin_ok(request.headers):
            raise BadRequest(403, "cross-site request refused (Origin does not match)")
        token, s = session_of(request)
        if s is None:
            raise BadRequest(401, "log in first: every action needs a login")
        if need_csrf and not hmac.compare_digest(request.headers.get("x-csrf-token", ""),
                                                 s.csrf):
            raise BadRequest(403, "missing or wrong CSRF token (reload the page)")
        return token, s

    # -- pages and state --------------------------------------------------------------------
    @viewer
    async def index(request):
        return FileResponse(STATIC / "index.html")

    @viewer
    async def state(request):
        n = _int_param(request, "results", 50, 1, 200)
        return JSONResponse(hub.snapshot(results=n))

    async def session(request):
        _, s = session_of(request)
        info = {"view": hub.view, "may_view": may_view(request), "tls": hub.tls,
                "rules": {k: {"role": r.role, "in_auto": r.in_auto,
                              "in_maintenance": r.in_maintenance, "what": r.what}
                          for k, r in RULES.items()}}
        if s is None:
            return JSONResponse({**info, "user": None, "role": None})
        return JSONResponse({**info, "user": s.user, "role": s.role, "csrf": s.csrf})

    @viewer
    async def camera(request):
        name = request.path_params["name"]
        if name not in hub.camera_names:
            raise BadRequest(404, f"unknown camera {name!r} (known: "
                                  f"{', '.join(hub.camera_names)})")
        which = request.query_params.get("which", "live")
        if which not in ("live", "inspected"):
            raise BadRequest(400, "which must be live or inspected")
        width = _int_param(request, "w", 640, 32, 4096)
        jpeg = await hub.jpeg(name, which == "inspected", width)
        if jpeg is None:
            raise BadRequest(404, f"camera {name!r} has no {which} frame yet")
        return Response(jpeg, media_type="image/jpeg", headers={"Cache-Control": "no-store"})

    @viewer
    async def gallery(request):
        n = _int_param(request, "n", 40, 1, 200)
        return JSONResponse({"images": await hub.run(hub.gallery, n)})

    @viewer
    async def gallery_image(request):
        image_id = _id_param(request.path_params["image_id"])
        width = _int_param(request, "w", 1600, 32, 4096)
        jpeg, scale = await hub.run(hub.gallery_jpeg, image_id, width)
        return Response(jpeg, media_type="image/jpeg", headers={
            "Cache-Control": "no-store", "X-Image-Scale": f"{scale:.6f}"})

    @viewer
    async def export(request):
        fmt = request.path_params["fmt"]
        if fmt not in ("csv", "json"):
            raise BadRequest(404, "export is cycles.csv or cycles.json")
        text = await hub.run(hub.export, fmt)
        media = "text/csv" if fmt == "csv" else "application/x-ndjson"
        return Response(text, media_type=media, headers={
            "Content-Disposition": f'attachment; filename="cycles.{fmt}"'})

    @viewer
    async def events(request):
        n = _int_param(request, "n", 200, 1, 5000)
        return JSONResponse({"events": await hub.run(hub.log_events, n)})

    # -- login and actions -----------------------------------------------------------------------
    async def login(request):
        try:
            if not origin_ok(request.headers):
                raise BadRequest(403, "cross-site request refused (Origin does not match)")
            data = await read_json(request)
            user, password = data.get("user"), data.get("password")
            if not isinstance(user, str) or not isinstance(password, str) or not user \
                    or len(user) > 64 or len(password) > 256:
                raise BadRequest(400, "login needs {\"user\": NAME, \"password\": TEXT}")
            client = request.client.host if request.client else "?"
            wait = hub.limiter.retry_after(user, client)
            if wait > 0:
                hub.record("login", "login", user, False, "rate-limited", {"client": client})
                raise BadRequest(429, f"too many failed logins: try again in {wait:.0f} s",
                                 {"Retry-After": str(int(wait) + 1)})
            role = await hub.run(hub.users.check, user, password)
            if role is None:
                hub.limiter.failed(user, client)
                hub.record("login", "login", user, False, "wrong user or password",
                           {"client": client})
                raise BadRequest(401, "wrong user name or password")
        except BadRequest as exc:
            return error(exc.status, exc.message, exc.headers)
        hub.limiter.succeeded(user, client)
        token, s = hub.sessions.create(user, role)
        hub.record("login", "login", user, True, f"logged in as {role}", {"client": client})
        resp = JSONResponse({"user": user, "role": role, "csrf": s.csrf})
        resp.set_cookie(COOKIE, token, max_age=int(hub.sessions.ttl_s), httponly=True,
                        samesite="strict", secure=hub.tls, path="/")
        return resp

    async def logout(request):
        try:
            token, s = actor(request)
        except BadRequest as exc:
            return error(exc.status, exc.message)
        hub.sessions.drop(token)
        hub.record("login", "logout", s.user, True, "logged out")
        resp = JSONResponse({"user": None})
        resp.delete_cookie(COOKIE, path="/", httponly=True, samesite="strict", secure=hub.tls)
        return resp

    async def action(request):
        command = request.path_params["command"]
        _, s = session_of(request)
        user, args = (s.user if s else "-"), {}
        try:
            if command not in RULES:
                raise BadRequest(404, f"unknown action {command!r} (known: "
                                      f"{', '.join(RULES)})")
            _, s = actor(request)
            args = await read_json(request)
            try:
                res = await hub.run(hub.submit, command, s.user, s.role, args)
            except CommandRefused as exc:
                raise BadRequest(exc.status, exc.message) from None
        except BadRequest as exc:
            hub.record("action", command[:40], user, False, exc.message, args)
            return error(exc.status, exc.message, exc.headers)
        hub.record("action", command, s.user, True, res["message"], args)
        return JSONResponse({"accepted": True, "message": res["message"],
                             "state": res["state"]})

    # -- the live stream -------------------------------------------------------------------------
    async def ws(websocket: WebSocket):
        if not origin_ok(websocket.headers) or not may_view(websocket):
            await websocket.close(code=1008)
            return
        await websocket.accept()
        client = hub.clients.add(websocket)
        try:
            sender = asyncio.ensure_future(client.run())
            while True:                      # the page sends nothing; this notices the close
                msg = await websocket.receive()
                if msg["type"] == "websocket.disconnect":
                    break
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            hub.clients.remove(client)
            sender.cancel()

    routes = [
        Route("/", index), Route("/api/state", state), Route("/api/session", session),
        Route("/api/camera/{name}.jpg", camera), Route("/api/gallery", gallery),
        Route("/api/gallery/{image_id}.jpg", gallery_image),
        Route("/api/export/cycles.{fmt}", export), Route("/api/events", events),
        Route("/api/login", login, methods=["POST"]),
        Route("/api/logout", logout, methods=["POST"]),
        Route("/api/action/{command}", action, methods=["POST"]),
        WebSocketRoute("/ws", ws),
        Mount("/static", StaticFiles(directory=str(STATIC)), name="static"),
    ]

    async def not_found(request, exc):
        return error(exc.status_code if hasattr(exc, "status_code") else 404,
                     f"no such page: {request.url.path}"
                     if getattr(exc, "status_code", 404) == 404 else str(exc.detail))

    return Starlette(routes=routes, exception_handlers={404: not_found, 405: not_found},
                     middleware=[Middleware(SecurityHeaders)], lifespan=lifespan)


class SecurityHeaders:
    """ASGI middleware: every HTTP response says no sniffing, no framing, this CSP."""

    HEADERS = [(b"x-content-type-options", b"nosniff"), (b"x-frame-options", b"DENY"),
               (b"referrer-policy", b"no-referrer"),
               (b"content-security-policy", CSP.encode("ascii"))]

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)

        async def send_with_headers(message):
            if message["type"] == "http.response.start":
                message = {**message, "headers": [*message.get("headers", []),
                                                  *self.HEADERS]}
            await send(message)
        return await self.app(scope, receive, send_with_headers)


def _int_param(request, name: str, default: int, lo: int, hi: int) -> int:
    raw = request.query_params.get(name)
    if raw is None:
        return default
    if not raw.isdigit() or not lo <= int(raw) <= hi:
        raise BadRequest(400, f"{name} must be an integer from {lo} to {hi}, got {raw[:20]!r}")
    return int(raw)


def _id_param(raw: str) -> int:
    if not raw.isdigit() or len(raw) > 12:
        raise BadRequest(400, f"an image id is a positive integer, got {raw[:20]!r}")
    return int(raw)


__all__ = ["build_app", "BadRequest", "COOKIE", "MAX_BODY"]
