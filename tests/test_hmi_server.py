"""The operator screen's server against a real controller and the test's PLC (Modbus TCP):
login, roles, CSRF, rate limits, bad input, the event table, and the local commands going
through the controller's own paths (docs/HMI.md, "What the screen may do")."""

from __future__ import annotations

import json
import time

import httpx
import pytest

from controller.cell.status import CellStatus
from controller.cyclelog import CycleLog
from controller.hmi.auth import hash_password
from controller.hmi.server import HmiServer
from test_cell_handshake import BASE, C, S, _ready, cell  # noqa: F401  (cell: the fixture)

PASSWORDS = {"olga": "operator-pass", "erik": "engineer-pass"}


@pytest.fixture(scope="module")
def users():
    return {"olga": {"role": "operator", "password": hash_password(PASSWORDS["olga"])},
            "erik": {"role": "engineer", "password": hash_password(PASSWORDS["erik"])}}


@pytest.fixture
def screen(cell, users):
    plc, ctl, recipe, tmp = cell
    log = CycleLog(tmp / "cycles.sqlite")
    status = CellStatus(ctl.cfg).attach(ctl)
    ctl.add_observer(status)
    srv = HmiServer(ctl, status, {"bind": "127.0.0.1", "port": 0, "users": users,
                                  "preview_hz": 0, "login_attempts": 3,
                                  "login_window_s": 30}, log).start()
    client = httpx.Client(base_url=srv.url, timeout=10.0)
    try:
        yield srv, client, plc, ctl, recipe, log
    finally:
        client.close()
        srv.stop()
        log.close()


def _login(client, user):
    r = client.post("/api/login", json={"user": user, "password": PASSWORDS[user]})
    assert r.status_code == 200, r.text
    return r.json()["csrf"]


def _act(client, csrf, command, **args):
    return client.post(f"/api/action/{command}", json=args, headers={"X-CSRF-Token": csrf})


def _events(log, n=50):
    time.sleep(0.2)                   # written by the screen's worker thread
    return log.events(last=n)


def test_an_action_without_login_is_refused_changes_nothing_and_is_recorded(screen):
    srv, client, plc, ctl, _, log = screen
    _ready(plc)
    r = client.post("/api/action/stop", json={})
    assert r.status_code == 401 and "log in" in r.json()["error"]
    time.sleep(0.3)
    assert ctl.state == "Idle" and not ctl.local.holding
    ev = _events(log)[-1]
    assert (ev["action"], ev["user"], ev["accepted"]) == ("stop", "-", False)


def test_login_sets_an_httponly_samesite_strict_cookie_and_actions_need_the_csrf_token(screen):
    srv, client, plc, ctl, _, log = screen
    _ready(plc)
    r = client.post("/api/login", json={"user": "olga", "password": PASSWORDS["olga"]})
    cookie = r.headers["set-cookie"].lower()
    assert "httponly" in cookie and "samesite=strict" in cookie and "path=/" in cookie
    csrf = r.json()["csrf"]
    no_token = client.post("/api/action/stop", json={})
    assert no_token.status_code == 403 and "CSRF" in no_token.json()["error"]
    assert not ctl.local.holding
    ok = _act(client, csrf, "stop")
    assert ok.status_code == 200 and ok.json()["accepted"], ok.text
    plc_view = plc.wait(lambda rep: rep.state == 2, 2.0, "Stopped")    # PackML Stopped
    assert not plc_view.has(S.READY)
    released = _act(client, csrf, "reset")
    assert released.status_code == 200 and "released" in released.json()["message"]
    plc.wait(lambda rep: rep.has(S.READY), 3.0, "READY again")
    acts = [(e["action"], e["user"], e["accepted"]) for e in _events(log)
            if e["kind"] == "action"]
    assert ("stop", "olga", False) in acts and ("stop", "olga", True) in acts \
        and ("reset", "olga", True) in acts
    assert all(e["at"] > 0 for e in _events(log))


def test_failed_logins_are_rate_limited_even_for_the_right_password(screen):
    srv, client, *_ = screen
    for _ in range(3):
        r = client.post("/api/login", json={"user": "olga", "password": "wrong-password"})
        assert r.status_code == 401
    r = client.post("/api/login", json={"user": "olga", "password": PASSWORDS["olga"]})
    assert r.status_code == 429 and int(r.headers["retry-after"]) >= 1
    assert "too many failed logins" in r.json()["error"]


def test_the_operator_may_not_verify_and_the_engineer_may_not_in_auto(screen):
    srv, client, plc, ctl, _, log = screen
    _ready(plc)
    r = _act(client, _login(client, "olga"), "verify")
    assert r.status_code == 403 and "engineer" in r.json()["error"]
    client.cookies.clear()
    r = _act(client, _login(client, "erik"), "verify")
    assert r.status_code == 409 and "maintenance" in r.json()["error"]
    r = _act(client, _login(client, "erik"), "select_recipe", recipe="dp")
    assert r.status_code == 409 and "AUTO" in r.json()["error"]
    assert ctl.local.selected_recipe is None and ctl.state == "Idle"


def test_bad_input_is_a_4xx_with_a_clear_message_and_changes_nothing(screen, tmp_path):
    srv, client, plc, ctl, _, log = screen
    _ready(plc)
    csrf = _login(client, "olga")
    hdr = {"X-CSRF-Token": csrf}
    cases = [
        (client.post("/api/action/stop", content=b"{not json", headers={
            **hdr, "Content-Type": "application/json"}), 400, "malformed JSON"),
        (client.post("/api/action/stop", content=b"[1, 2]", headers={
            **hdr, "Content-Type": "application/json"}), 400, "must be an object"),
        (client.post("/api/action/stop", content=b"x" * 20000, headers={
            **hdr, "Content-Type": "application/json"}), 413, "larger than"),
        (client.post("/api/action/stop", data={"a": "1"}, headers=hdr), 415, "application/json"),
        (client.post("/api/action/launch", json={}, headers=hdr), 404, "unknown action"),
        (_act(client, csrf, "ack", alarm="; DROP TABLE"), 409, "positive integer"),
        (client.get("/api/camera/nope.jpg"), 404, "unknown camera"),
        (client.get("/api/state?results=lots"), 400, "results must be an integer"),
        (client.get("/api/gallery/abc.jpg"), 400, "positive integer"),
        (client.get("/api/gallery/9999.jpg"), 404, "no image 9999"),
        (client.get("/static/../controller/config.py"), 404, "no such page"),
        (client.get("/api/export/cycles.xml"), 404, "cycles.csv or cycles.json"),
    ]
    for resp, status, text in cases:
        assert resp.status_code == status, (resp.request.url, resp.text)
        assert text in resp.json()["error"], resp.text
        assert "\n" not in resp.json()["error"]
    # a row whose path lies outside the image store is never served
    outside = tmp_path / "secret.png"
    outside.write_bytes(b"\x89PNG not really")
    cid = log.start_cycle(recipe="dp", product="1", seq=1)
    log.finish_cycle(cid, status="ng")
    with log._tx() as db:
        db.execute("INSERT INTO images (cycle_id, camera, path, bytes, at) VALUES (?,?,?,?,?)",
                   (cid, "dp1", str(outside), 10, time.time()))
    image_id = log.images_of()[0]["image_id"]
    r = client.get(f"/api/gallery/{image_id}.jpg")
    assert r.status_code == 403 and "outside the image store" in r.json()["error"]
    time.sleep(0.3)
    assert ctl.state == "Idle" and not ctl.local.holding


def test_hold_holds_the_cycle_with_the_plcs_path_and_unhold_lets_it_finish(screen):
    srv, client, plc, ctl, recipe, log = screen
    _ready(plc)
    csrf = _login(client, "olga")
    assert _act(client, csrf, "hold").status_code == 409          # no cycle runs
    plc.write(recipe=1, seq=41)
    plc.cmd(BASE | C.CYCLE_REQ)
    plc.wait(lambda r: r.has(S.BUSY), 2.0, "BUSY")
    assert recipe.started.wait(2.0)
    r = _act(client, csrf, "hold")
    assert r.status_code == 200, r.text
    plc.wait(lambda r: r.state == 11, 2.0, "Held")                 # PackML Held
    recipe.gate.set()
    time.sleep(0.3)
    assert ctl.state == "Held" and not plc.cell().has(S.DONE)     # parked at the checkpoint
    assert _act(client, csrf, "unhold").status_code == 200
    rep = plc.wait(lambda r: r.has(S.DONE), 3.0, "DONE")
    assert rep.seq_echo == 41 and rep.result_code == 1


def test_screen_reset_clears_a_fault_through_clearing_as_fault_reset_does(screen):
    srv, client, plc, ctl, recipe, log = screen
    _ready(plc)
    plc.write(recipe=7, seq=5)                                     # unknown RECIPE: fault 8
    plc.cmd(BASE | C.CYCLE_REQ)
    plc.wait(lambda r: r.has(S.FAULT), 2.0, "FAULT")
    plc.cmd(BASE)
    snap = srv.snapshot()
    assert snap["alarms"]["active"][0]["code"] == 8
    csrf = _login(client, "olga")
    r = _act(client, csrf, "reset")
    assert r.status_code == 200 and "clearing fault 8" in r.json()["message"]
    plc.wait(lambda r: not r.has(S.FAULT) and r.has(S.READY), 3.0, "cleared and READY")
    states = [s for _, s in ctl.state_log]
    assert "Clearing" in states[states.index("Aborted"):]
    alarm = srv.snapshot()["alarms"]["history"][0]
    assert alarm["cleared_at"] is not None and alarm["acked_at"] is None
    assert _act(client, csrf, "ack", alarm=alarm["id"]).status_code == 200
    time.sleep(0.1)
    assert srv.snapshot()["alarms"]["active"] == []
    assert _act(client, csrf, "reset").status_code == 409          # nothing to reset now


def test_recipe_zero_takes_the_engineers_selection_made_in_maintenance(screen):
    srv, client, plc, ctl, recipe, log = screen
    _ready(plc)
    plc.cmd(C.STATION_READY)                                       # the PLC drops AUTO
    plc.wait(lambda r: r.state == 2, 2.0, "Stopped")
    csrf = _login(client, "erik")
    assert _act(client, csrf, "select_recipe", recipe="drip").status_code == 409  # unknown
    r = _act(client, csrf, "select_recipe", recipe="dp")
    assert r.status_code == 200, r.text
    recipe.gate.set()
    _ready(plc)
    plc.write(recipe=0, seq=9)
    plc.cmd(BASE | C.CYCLE_REQ)
    rep = plc.wait(lambda r: r.has(S.DONE) or r.has(S.FAULT), 3.0, "DONE")
    assert rep.has(S.DONE) and rep.active_recipe == 1 and rep.seq_echo == 9


def stalled_client(url: str):
    """A WebSocket client that completes the handshake and then never reads (a frozen
    browser tab): a raw socket with a small receive buffer."""
    import base64
    import os
    import socket
    from urllib.parse import urlparse
    u = urlparse(url)
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect((u.hostname, u.port))
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall((f"GET /ws HTTP/1.1\r\nHost: {u.hostname}:{u.port}\r\nUpgrade: websocket\r\n"
                  f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                  "Sec-WebSocket-Version: 13\r\n\r\n").encode())
    head = b""
    while b"\r\n\r\n" not in head:
        head += sock.recv(1)
    assert head.startswith(b"HTTP/1.1 101"), head
    return sock


def test_the_websocket_sends_the_state_and_stalled_clients_are_only_left_behind(screen):
    from websockets.sync.client import connect
    srv, client, plc, ctl, *_ = screen
    _ready(plc)
    url = srv.url.replace("http", "ws") + "ws"
    stalled = [stalled_client(srv.url) for _ in range(3)]
    try:
        time.sleep(1.0)
        with connect(url) as ws:
            msg = json.loads(ws.recv(timeout=5.0))
            assert msg["type"] == "state" and msg["state"]["state"] == "Idle"
            assert msg["state"]["plc"]["connected"] and msg["state"]["mode"] == "AUTO"
            while msg["clients"] != 4:           # the first is the latest before it came
                msg = json.loads(ws.recv(timeout=2.0))
        assert ctl.state == "Idle" and ctl.max_tick_s < 0.5
    finally:
        for s in stalled:
            s.close()
