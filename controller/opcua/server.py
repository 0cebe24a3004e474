"""The OPC UA server in the cell process: its own thread and event loop, fed by the cell.

:class:`OpcuaServer` is a :class:`~controller.cell.observer.CellObserver`.  Each
observer call (the cell's PLC loop thread) updates the :class:`~controller.opcua.tally.CellTally`
under its lock and hands the event to the server's loop with
``loop.call_soon_threadsafe`` -- it never waits for the server, so the cycle's timing
does not see it.  The loop writes the event into the address space at once (every state
change and every cycle result, in order, from the event itself) and asyncua's
subscriptions take it to the clients at their
publishing interval; the times and speeds are refreshed every second besides.

    server = OpcuaServer(settings, cfg).start()      # listening, or a one-line CellError
    session = CellSession(cfg, observers=[server]).start()
    server.attach(session.controller)                 # Stop / Reset reach this cell
    ...
    server.stop()                                     # sockets closed, thread joined
"""

from __future__ import annotations

import asyncio
import datetime as dt
import errno
import logging
import threading
import time

from cellctl.errors import CellError, ConfigError
from controller.cell.observer import CellObserver
from controller.opcua.security import (CALLER, CellPermissions, CellUsers, TrustedClients,
                                       certificate_problem)
from controller.opcua.settings import OpcuaSettings
from controller.opcua.tally import CellTally, counts_from_log

log = logging.getLogger(__name__)

REFRESH_S = 1.0
START_TIMEOUT_S = 60.0
UTC = dt.timezone.utc


class OpcuaServer(CellObserver):
    """The cell's OPC UA server (see the module docstring).

    Parameters
    ----------
    settings : OpcuaSettings - from :func:`controller.opcua.settings.settings_from_config`.
    cfg : dict - the cell's config (recipe and product names).
    recipes : {recipe name: PLC RECIPE number}; default dp 1, drip 2.
    """

    def __init__(self, settings: OpcuaSettings, cfg: dict, *, recipes: dict | None = None):
        from controller.cell.runner import RECIPE_NUMBERS
        self.settings, self.cfg = settings, cfg
        self.recipes = dict(recipes or RECIPE_NUMBERS)
        base = counts_from_log(settings.log_db) if settings.log_db is not None else {}
        self.tally = CellTally(self.recipes, acc_base=base, history=settings.alarm_history)
        self.controller = None
        self.dropped = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._queue: asyncio.Queue | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._lock = threading.Lock()
        self._error: BaseException | None = None
        self.space = None
        self.publisher = None
        self.last_command = ""

    # -- lifecycle -------------------------------------------------------------------------
    def start(self) -> "OpcuaServer":
        """Listen on ``settings.url``; raises CellError (one line) when it cannot."""
        s = self.settings
        if s.secure_only and not s.has_certificate:      # settings made by hand: same rule
            raise ConfigError(f"{s.url} is not a loopback address: the OPC UA server needs "
                              f"its certificate {s.certificate} and key {s.private_key} "
                              "(`cellctl opcua make-cert`)", key="opcua.certificate")
        if s.has_certificate:
            why = certificate_problem(s.certificate, s.private_key, s.application_uri)
            if why:
                raise ConfigError(why, key="opcua.certificate")
        self._thread = threading.Thread(target=self._run, name="opcua-server", daemon=True)
        self._thread.start()
        if not self._ready.wait(START_TIMEOUT_S):
            raise CellError(f"the OPC UA server at {s.url} did not start within "
                            f"{START_TIMEOUT_S:.0f} s")
        if self._error is not None:
            self._thread.join(5.0)
            self._thread = None
            raise _start_error(self._error, s.url) from None
        log.info("%s", s.describe())
        return self

    def stop(self, timeout_s: float = 10.0) -> None:
        """Close the clients' sessions and the listening socket, end the thread."""
        loop, thread = self._loop, self._thread
        if loop is not None and thread is not None and thread.is_alive():
            try:
                loop.call_soon_threadsafe(self._queue.put_nowait, None)
            except RuntimeError:         # the loop has already closed
                pass
        if thread is not None:
            thread.join(timeout_s)
            if thread.is_alive():
                log.error("the OPC UA server thread did not end within %.0f s", timeout_s)
        self._thread = None

    def __enter__(self) -> "OpcuaServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def attach(self, controller) -> "OpcuaServer":
        """Stop and Reset (when ``opcua.commands`` is on) go to ``controller.local``."""
        self.controller = controller
        return self

    @property
    def url(self) -> str:
        return self.settings.url

    # -- observer side (the cell's threads: return at once) -------------------------------
    def _push(self, *event) -> None:
        """Hand ``event`` to the server's loop (call with ``self._lock`` held: the tally's
        change and the event's place in the queue are one step)."""
        loop = self._loop
        if loop is None or self._queue is None:
            return
        try:
            loop.call_soon_threadsafe(self._queue.put_nowait, (time.time(), *event))
        except RuntimeError:             # the server has stopped: nothing to publish to
            self.dropped += 1

    def state_changed(self, state: str, packml: int) -> None:
        with self._lock:
            self.tally.on_state(state, packml)
            self._push("state", state, int(packml))

    def mode_changed(self, mode: str) -> None:
        with self._lock:
            self.tally.on_mode(mode)
            self._push("mode", mode)

    def cycle_started(self, report) -> None:
        with self._lock:
            self.tally.on_cycle_started(report)
            self._push("cycle_started")

    def cycle_finished(self, report, frames: dict) -> None:
        with self._lock:
            self._push("cycle", self.tally.on_cycle_finished(report))

    def fault(self, code: int, message: str) -> None:
        with self._lock:
            self.tally.on_fault(code, message)
            self._push("fault")

    def run_ended(self, summary: dict) -> None:
        with self._lock:
            self._push("run_ended")

    # -- the server's thread ------------------------------------------------------------------
    def _run(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as exc:     # reported by start() (before ready) or logged
            if not self._ready.is_set():
                self._error = exc
                self._ready.set()
            else:
                log.exception("the OPC UA server stopped")

    async def _main(self) -> None:
        from asyncua import Server, ua
        from controller.opcua.publisher import Publisher
        from controller.opcua.space import build
        s = self.settings
        with self._lock:                 # from here on every cell event is queued, in order
            self._loop = asyncio.get_running_loop()
            self._queue = asyncio.Queue()
            first = (self.tally.state, self.tally.packml, self.tally.state_since)
        try:
            server = Server(user_manager=CellUsers(s.users, s.anonymous))
            await server.init()
            host = f"[{s.host}]" if ":" in s.host else s.host
            server.set_endpoint(f"opc.tcp://{host}:{s.port}")
            server.set_server_name(f"cellctl {s.cell_name}")
            await server.set_application_uri(s.application_uri)
            policies = [ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt] \
                if s.has_certificate else []
            if not s.secure_only:
                policies.insert(0, ua.SecurityPolicyType.NoSecurity)
            if s.has_certificate:
                await server.load_certificate(str(s.certificate))
                await server.load_private_key(str(s.private_key))
                if s.client_certificates is not None:
                    server.set_certificate_validator(TrustedClients(s.client_certificates))
            server.set_security_policy(policies,
                                       permission_ruleset=CellPermissions(s.commands))
            tokens = ([ua.AnonymousIdentityToken] if s.anonymous else []) + \
                ([ua.UserNameIdentityToken] if s.users else [])
            server.set_identity_tokens(tokens)
            commands = {"Stop": self._method("stop"), "Reset": self._method("reset")} \
                if s.commands else None
            self.space = await build(server, cell_name=s.cell_name,
                                     alarm_history=s.alarm_history, commands=commands)
            self.publisher = pub = Publisher(server, self.space, recipes=self.recipes,
                                             cfg=self.cfg)
            await pub.state(first[0], first[1], _utc(first[2]))
            await pub.refresh(self.tally.snapshot())
            await server.start()
        except BaseException:
            with self._lock:
                self._loop = None
            raise
        try:
            self._ready.set()
            await self._serve(pub)
        finally:
            with self._lock:
                self._loop = None
            await server.stop()

    async def _serve(self, pub) -> None:
        q = self._queue
        next_refresh = time.monotonic() + REFRESH_S
        while True:
            try:
                item = await asyncio.wait_for(q.get(), max(0.0, next_refresh - time.monotonic()))
            except asyncio.TimeoutError:
                await pub.refresh(self.tally.snapshot())
                next_refresh = time.monotonic() + REFRESH_S
                continue
            if item is None:
                return
            try:
                t, kind, *args = item
                if kind == "state":
                    await pub.state(args[0], args[1], _utc(t))
                elif kind == "cycle":
                    await pub.result(args[0], _utc(t))
                await pub.refresh(self.tally.snapshot(), _utc(t))
            except Exception:            # one bad write must not end the server
                log.exception("OPC UA: publishing %s failed", item[1])

    def _method(self, command: str):
        """Stop / Reset: the operator screen's commands, through the cell's one rule of
        what a local command may do (:class:`controller.cell.commands.LocalCommands`,
        decided in the PLC loop's tick; the caller's session is an authenticated user)."""
        from asyncua import ua

        async def call(parent):
            from controller.cell.commands import CommandRefused
            user = CALLER.get() or "?"
            local = getattr(self.controller, "local", None)
            if local is None:
                ok, msg = False, "the cell is not running yet"
            else:
                try:
                    entry = await asyncio.get_running_loop().run_in_executor(
                        None, local.submit, command, f"OPC UA user {user}", "operator")
                    ok, msg = True, str(entry["message"])
                except CommandRefused as exc:
                    ok, msg = False, exc.message
            when = dt.datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
            self.last_command = (f"{when} {command.capitalize()} by {user}: "
                                 f"{'accepted' if ok else 'refused'}: {msg}")
            log.log(logging.WARNING if ok else logging.INFO, "OPC UA: %s", self.last_command)
            await self.publisher.put("LastCommand", self.last_command)
            return [] if ok else ua.StatusCode(ua.StatusCodes.BadInvalidState)
        return call


def _utc(t: float) -> dt.datetime:
    return dt.datetime.fromtimestamp(t, UTC)


def _start_error(exc: BaseException, url: str) -> CellError:
    if isinstance(exc, CellError):
        return exc
    if isinstance(exc, OSError) and exc.errno in (errno.EADDRINUSE, errno.EADDRNOTAVAIL,
                                                   errno.EACCES):
        why = {errno.EADDRINUSE: "the port is in use (another server or cellctl?)",
               errno.EADDRNOTAVAIL: "that address is not one of this machine's",
               errno.EACCES: "permission denied (a port below 1024 needs root)"}[exc.errno]
        return ConfigError(f"the OPC UA server cannot listen on {url}: {why}", key="opcua.url")
    return CellError(f"the OPC UA server at {url} did not start: {type(exc).__name__}: {exc}")
