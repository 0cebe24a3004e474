"""What the cell publishes for its screens (controller/cell/status.py) and the screen's
password hashes, sessions and login limits (controller/hmi/auth.py), without a server."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from cellctl.errors import ConfigError
from controller.cell.observer import CycleReport
from controller.cell.runtime import CycleOutcome
from controller.cell.status import CellStatus
from controller.config import load_config
from controller.devices.base import Frame
from controller.hmi.auth import LoginLimiter, Sessions, Users, hash_password, verify_password
from controller.hmi.server import parse_bind


def _report(n, result, recipe="dp", cycle_s=2.0, residual=0.01, code=0):
    o = CycleOutcome(result_code=1 if result == "ok" else 101, residual_mm=residual,
                     iterations=1, vision_ms=150.0)
    return CycleReport(cycle=n, seq=n, recipe=recipe, product="1", result=result,
                       result_code=o.result_code if result != "fault" else 0, fault_code=code,
                       cycle_s=cycle_s, outcome=None if result == "fault" else o, log_id=n,
                       finished=True)


def test_counts_yield_and_cycle_time_since_start_and_since_a_counter_reset():
    st = CellStatus(load_config(None))
    for i, (res, ct) in enumerate([("ok", 2.0), ("ok", 3.0), ("ng", 4.0), ("fault", 1.0)], 1):
        st.cycle_finished(_report(i, res, cycle_s=ct, code=4 if res == "fault" else 0), {})
    snap = st.snapshot()
    assert snap["counts"]["start"] == {"ok": 2, "ng": 1, "fault": 1}
    assert snap["stats"]["yield_start"] == 0.5
    assert snap["stats"]["cycle_s"] == {"last": 1.0, "median": 2.5, "worst": 4.0, "n": 4}
    assert [r["cycle_index"] for r in snap["results"]] == [4, 3, 2, 1]      # newest first
    st.command_done({"command": "reset_counts", "accepted": True, "user": "olga",
                     "at": time.time(), "args": {}})
    st.cycle_finished(_report(5, "ok"), {})
    snap = st.snapshot()
    assert snap["counts"]["reset"] == {"ok": 1, "ng": 0, "fault": 0}
    assert snap["counts"]["start"]["ok"] == 3 and snap["counts"]["reset_by"] == "olga"
    json.dumps(snap)                                   # JSON-able as it is


def test_an_alarm_is_active_until_cleared_and_acknowledged_and_kept_in_the_history():
    st = CellStatus(load_config(None))
    st.state_changed("Execute", 6)
    st.fault(2, "robot in protective_stop")
    st.state_changed("Aborting", 8)
    st.state_changed("Aborted", 9)
    active = st.snapshot()["alarms"]["active"]
    assert len(active) == 1 and active[0]["code"] == 2 and active[0]["cleared_at"] is None
    st.command_done({"command": "ack", "accepted": True, "user": "olga", "at": time.time(),
                     "args": {"alarm": active[0]["id"]}})
    assert st.snapshot()["alarms"]["active"][0]["acked_by"] == "olga"     # acked, not cleared
    st.state_changed("Clearing", 1)
    st.state_changed("Stopped", 2)
    snap = st.snapshot()
    assert snap["alarms"]["active"] == []
    hist = snap["alarms"]["history"][0]
    assert hist["cleared_at"] >= hist["acked_at"] >= hist["raised_at"]


def test_the_buffer_is_bounded_and_an_observer_call_keeps_only_a_reference():
    st = CellStatus(load_config(None), history=20, alarms=5, events=30)
    img = np.zeros((1944, 2592), np.uint8)
    for i in range(1000):
        st.frame_grabbed("dp1", Frame(img, time.time(), "dp1"), None)
    for i in range(100):
        st.cycle_finished(_report(i + 1, "ok"), {})
        st.fault(4, f"camera {i}")
    assert len(st.results) == 20 and len(st.alarms) == 5 and len(st.events) == 30
    assert st.frame("dp1").frame.image is img         # no copy, no processing
    assert st.frame_seqs()["dp1"] == (1000, 0)


def test_an_inspected_frame_keeps_its_overlay_and_an_ng_cycle_keeps_it_for_the_gallery():
    st = CellStatus(load_config(None))
    img = np.zeros((8, 8), np.uint8)
    st.frame_grabbed("dp1", Frame(img, 0.0, "dp1"), {"recipe": "dp", "ok": False})
    st.frame_grabbed("dp1", Frame(img, 0.0, "dp1"), None)          # a live frame after it
    assert st.frame("dp1").overlay is None
    assert st.frame("dp1", inspected=True).overlay == {"recipe": "dp", "ok": False}
    st.cycle_finished(_report(7, "ng"), {"dp1": None})
    assert st.overlays[7]["dp1"]["ok"] is False


def test_password_hashes_are_salted_scrypt_and_verify_only_the_right_password():
    a, b = hash_password("correct horse"), hash_password("correct horse")
    assert a.startswith("scrypt$16384$8$1$") and a != b          # a fresh salt each time
    assert verify_password("correct horse", a) and not verify_password("correct hors", a)
    with pytest.raises(ConfigError, match="at least 8"):
        hash_password("short")
    for bad in ("plain", "scrypt$3$8$1$AAAA$BBBB", "bcrypt$x"):
        with pytest.raises(ConfigError, match="not a password hash"):
            Users({"olga": {"role": "operator", "password": bad}})
    with pytest.raises(ConfigError, match="role must be one of operator, engineer"):
        Users({"olga": {"role": "admin", "password": a}})
    users = Users({"olga": {"role": "operator", "password": a}})
    assert users.check("olga", "correct horse") == "operator"
    assert users.check("olga", "nope nope") is None and users.check("nobody", "x") is None


def test_login_limits_count_failures_per_user_and_address_within_the_window():
    lim = LoginLimiter(attempts=2, window_s=0.3)
    lim.failed("olga", "10.0.0.1")
    assert lim.retry_after("olga", "10.0.0.2") == 0
    lim.failed("olga", "10.0.0.2")
    assert lim.retry_after("olga", "10.0.0.3") > 0               # the user name is limited
    assert lim.retry_after("erik", "10.0.0.1") == 0
    time.sleep(0.35)
    assert lim.retry_after("olga", "10.0.0.3") == 0


def test_sessions_expire_and_a_logout_drops_the_session():
    s = Sessions(minutes=0.005)                                  # 0.3 s
    token, sess = s.create("olga", "operator")
    assert s.get(token) is sess and len(sess.csrf) >= 24 and s.get("forged") is None
    s.drop(token)
    assert s.get(token) is None
    token, _ = s.create("olga", "operator")
    time.sleep(0.35)
    assert s.get(token) is None


@pytest.mark.parametrize("text, expect", [("8080", ("127.0.0.1", 8080)),
                                          ("0.0.0.0:9000", ("0.0.0.0", 9000)),
                                          ("[::1]:8443", ("::1", 8443))])
def test_hmi_bind_address_parses_host_and_port(text, expect):
    assert parse_bind(text) == expect


@pytest.mark.parametrize("text", ["", "host:", "12345678", "a:b"])
def test_a_bad_hmi_bind_address_is_a_config_error(text):
    with pytest.raises(ConfigError, match=r"\[HOST:\]PORT"):
        parse_bind(text)
