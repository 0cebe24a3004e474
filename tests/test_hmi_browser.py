"""The operator screen in a real browser (Debian's chromium driven by Playwright) against
the simulated cell running cycles: one cell, one browser for the whole module.

Screenshots of each panel, a fault and the NG gallery are written to ``CELLCTL_HMI_SHOTS``
(docs/HMI.md's images: ``CELLCTL_HMI_SHOTS=docs/img/hmi pytest tests/test_hmi_browser.py``)
or, by default, to the test's temporary folder.
"""

from __future__ import annotations

import json
import os
import shutil
import statistics
import threading
import time
from pathlib import Path

import pytest

from controller.cell.runner import CellRun
from controller.config import load_config
from controller.hmi.auth import hash_password
from controller.hmi.server import serve_cell
from mocks.plc_emulator import EmulatorPolicy
from mocks.sim_cell import SimCell
from mocks.sim_commission import commission, fast_cfg
from test_hmi_server import stalled_client

pytestmark = pytest.mark.slow

CHROMIUM = next((p for p in (shutil.which("chromium"), shutil.which("chromium-browser"))
                 if p), None)
FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]
PASSWORD = "operator-pass"
TIME_SCALE = 10.0           # the UR emulator's moves 10x faster: short cycles, same paths


def _fast_robot(sim, scale: float) -> None:
    side = sim.robot_control()
    try:
        side.set_time_scale(scale)
    finally:
        side.close()


class Cell:
    """The simulated cell with its screen; records are collected in the background."""

    def __init__(self, tmp: Path):
        cfg = fast_cfg(load_config(None), tmp)
        cfg["cell"]["name"] = "sim-cell (browser test)"
        with SimCell(cfg, seed=7, with_plc=False) as sim:
            _fast_robot(sim, 20.0)           # the teach's moves: same poses, a 20th of the time
            commission(sim, sim.cfg)
        # the PLC resets faults itself, except while a test leaves one to the operator
        self.sim = SimCell(cfg, seed=7, plc_policy=EmulatorPolicy(recipes=(1, 2)))
        self.sim.start()
        self.run = CellRun(cfg, sim=self.sim).start()
        _fast_robot(self.sim, TIME_SCALE)
        hmi = {"bind": "127.0.0.1", "port": 0, "preview_hz": 8.0,
               "users": {"olga": {"role": "operator", "password": hash_password(PASSWORD)},
                         "erik": {"role": "engineer", "password": hash_password(PASSWORD)}}}
        self.screen = serve_cell(self.run.controller, hmi, self.run.session.cyclelog)
        self.records: list = []
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._collect, daemon=True)
        self._t.start()

    def _collect(self):
        while not self._stop.is_set():
            rec = self.run.next_record(0.05)
            if rec is not None:
                rec.t_end = time.monotonic()
                self.records.append(rec)

    def wait_records(self, n: int, timeout_s: float, what: str = "cycles"):
        deadline = time.monotonic() + timeout_s
        while len(self.records) < n:
            if time.monotonic() > deadline:
                c = self.run.controller
                raise AssertionError(f"{what}: {len(self.records)} of {n} cycles in "
                                     f"{timeout_s:.0f} s (cell {c.state}, fault {c.fault_code}: "
                                     f"{c.fault_message})")
            time.sleep(0.05)
        return self.records

    def wait_state(self, cond, timeout_s: float, what: str):
        deadline = time.monotonic() + timeout_s
        while not cond(self.run.controller):
            if time.monotonic() > deadline:
                c = self.run.controller
                raise AssertionError(f"timed out waiting for {what} (cell {c.state}, fault "
                                     f"{c.fault_code}: {c.fault_message})")
            time.sleep(0.01)

    def close(self):
        self.screen.stop()
        self._stop.set()
        self._t.join(2.0)
        try:
            self.run.finish(timeout_s=20.0)
        finally:
            self.run.stop()
            self.sim.stop()


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    if CHROMIUM is None:
        pytest.skip("no chromium on PATH (Debian: apt-get install chromium); the README's test "
                    "command installs it")
    c = Cell(tmp_path_factory.mktemp("hmi-browser"))
    yield c
    c.close()


@pytest.fixture(scope="module")
def page(cell):
    from playwright.sync_api import sync_playwright
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
        pg = browser.new_page(viewport={"width": 1400, "height": 1000})
        pg.console_errors = []
        pg.on("console", lambda m: m.type == "error" and pg.console_errors.append(m.text))
        pg.on("pageerror", lambda e: pg.console_errors.append(f"page error: {e}"))
        pg.goto(cell.screen.url)
        yield pg
        browser.close()


@pytest.fixture(scope="module")
def shots(tmp_path_factory):
    out = Path(os.environ.get("CELLCTL_HMI_SHOTS") or tmp_path_factory.mktemp("shots"))
    out.mkdir(parents=True, exist_ok=True)

    def shot(name: str, pg, selector: str | None = None):
        target = pg.locator(selector) if selector else pg
        path = out / f"{name}.png"
        target.screenshot(path=str(path))
        try:                                   # small files for the docs: 128 colours
            from PIL import Image
        except ImportError:
            return
        with Image.open(path) as im:           # and at most 800 px wide
            rgb = im.convert("RGB")
        if rgb.width > 800:
            rgb = rgb.resize((800, round(rgb.height * 800 / rgb.width)), Image.Resampling.LANCZOS)
        small = rgb.quantize(colors=128, dither=Image.Dither.NONE)
        small.save(path, optimize=True)
    return shot


def wait_js(pg, expr: str, timeout: float = 10000) -> None:
    """Poll the page until the JavaScript expression ``expr`` is true (page.evaluate runs
    outside the page's CSP, which forbids the eval that wait_for_function would need)."""
    deadline = time.monotonic() + timeout / 1000.0
    while not pg.evaluate(expr):
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {expr}")
        time.sleep(0.05)


def _text(pg, selector: str) -> str:
    return pg.locator(selector).inner_text()


def test_the_page_loads_with_no_console_error_and_shows_every_camera(cell, page):
    wait_js(page, "window.hmi && window.hmi.states >= 2", timeout=15000)
    wait_js(page, "Object.keys(window.hmi.frames).length === 3 && "
                           "Object.values(window.hmi.frames).every(n => n > 0)", timeout=15000)
    assert page.console_errors == []
    from controller.cell.machine import STATES
    assert _text(page, "#state") in STATES
    assert _text(page, "#mode") == "AUTO"


def test_the_camera_image_changes_at_least_5_times_in_2_s_while_cycles_run(cell, page):
    """Each camera's canvas on the page changes at least 5 times within one 2 s window
    while a cycle runs.  The 2-core test machine is shared: a window in which other
    processes hold both cores (seen at a load average of 18: 3 to 5 changes) is measured
    again, at most 3 windows; the bound is the same in each, all windows' counts are in
    the failure message."""
    windows = []
    for _ in range(3):
        cell.wait_state(lambda c: c.state == "Execute", 30, "a cycle")
        changes = _canvas_changes(page, 2000)
        windows.append((changes, os.getloadavg()[0]))
        if all(n >= 5 for n in changes.values()):
            break
    assert all(n >= 5 for n in windows[-1][0].values()), windows


def _canvas_changes(page, window_ms: int) -> dict:
    """In the page: every 50 ms a checksum of each camera's canvas pixels for
    ``window_ms``; how many times each changed."""
    page.evaluate("""(ms) => {
      window.samples = {dp1: [], dp2: [], drip: []};
      window.samplesDone = false;
      const t0 = performance.now();
      const id = setInterval(() => {
        for (const cam of Object.keys(window.samples)) {
          const cv = document.querySelector(`.cam[data-camera=${cam}] canvas`);
          const d = cv.getContext("2d").getImageData(0, 0, cv.width, cv.height).data;
          let h = 0;
          for (let i = 0; i < d.length; i += 7) h = (h * 31 + d[i]) >>> 0;
          window.samples[cam].push(h);
        }
        if (performance.now() - t0 > ms) { clearInterval(id); window.samplesDone = true; }
      }, 50);
    }""", window_ms)
    wait_js(page, "window.samplesDone === true", timeout=window_ms + 8000)
    samples = page.evaluate("window.samples")
    return {cam: sum(a != b for a, b in zip(v, v[1:])) for cam, v in samples.items()}


def test_a_finished_cycle_appears_in_the_results_and_the_counts(cell, page):
    rec = cell.wait_records(1, 60)[-1]
    wait_js(page, f"[...document.querySelectorAll('#results tbody tr')].some("
                           f"r => r.children[2].textContent === '{rec.seq}')", timeout=5000)
    row = page.locator("#results tbody tr", has_text=rec.recipe).first.inner_text()
    assert rec.recipe in row
    cells = page.locator("#counts-start td").all_inner_texts()
    assert sum(int(v) for v in cells[:3]) >= 1


def test_an_action_without_login_is_refused(cell, page):
    page.click("#btn-stop")
    wait_js(page, "document.getElementById('action-msg').textContent.includes("
                           "'log in')", timeout=5000)
    assert "refused" in page.get_attribute("#action-msg", "class")
    assert not cell.run.controller.local.holding
    page.console_errors.clear()          # the 401 of that POST is logged by the browser


def test_an_injected_fault_shows_in_the_alarms_and_reset_after_login_clears_it(cell, page,
                                                                                shots):
    ctl = cell.run.controller
    n0 = len(cell.records)
    cell.wait_state(lambda c: c.state == "Execute" and c.cycle is not None
                    and c.cycle.recipe == "dp", 60, "a DP cycle")
    time.sleep(0.3)
    cell.sim.plc.policy.fault_reset = "never"              # this one is the operator's
    try:
        side = cell.sim.robot_control()
        try:
            side.protective_stop()
        finally:
            side.close()
        cell.wait_state(lambda c: c.state == "Aborted", 15, "the fault")
        page.wait_for_selector("#alarms-active tbody tr", timeout=5000)
        wait_js(page, "[...document.querySelectorAll('#alarms-active tbody tr')].some("
                      "r => r.children[0].textContent === '2')", timeout=5000)
        # the alarm comes with the fault (Aborting); the page shows Aborted when its next
        # state message arrives
        wait_js(page, "document.getElementById('state').innerText.trim() === 'Aborted'",
                timeout=5000)
        assert _text(page, "#state") == "Aborted"
        wait_js(page, "document.querySelector('#stacklight .lamp.red').classList"
                               ".contains('on')", timeout=5000)
        shots("fault", page)
        shots("panel_alarms", page, "#panel-alarms")
        time.sleep(1.5)
        assert ctl.state == "Aborted"                          # the PLC leaves it to the operator
        page.click("#login-btn")
        page.fill("#login-user", "olga")
        page.fill("#login-pass", PASSWORD)
        page.click("#login-submit")
        wait_js(page, "document.getElementById('user-label').textContent"
                               ".startsWith('olga')", timeout=10000)
        page.click("#btn-reset")
        wait_js(page, "document.getElementById('action-msg').textContent"
                               ".includes('clearing fault 2')", timeout=5000)
    finally:
        cell.sim.plc.policy.fault_reset = "auto"
    cell.wait_records(n0 + 1, 30, "the faulted cycle")
    i = next(k for k in range(n0, len(cell.records)) if cell.records[k].result == "fault")
    assert cell.records[i].fault_code == 2, cell.records[i].message
    cell.wait_records(i + 2, 90, "the cycle after the fault")
    assert cell.records[i + 1].result == "ok", cell.records[i + 1].message
    page.click("#btn-ack-all")
    wait_js(page, "document.querySelectorAll('#alarms-active tbody tr').length === 0",
                           timeout=5000)
    time.sleep(0.3)
    events = [(e["action"], e["user"], e["accepted"])
              for e in cell.run.session.cyclelog.events()]
    assert ("reset", "olga", True) in events and ("ack", "olga", True) in events


def test_an_ng_cycle_shows_in_the_gallery_and_opens_full_size_with_its_overlay(cell, page,
                                                                               shots):
    n0 = len(cell.records)
    cell.wait_state(lambda c: c.state == "Execute" and c.cycle is not None
                    and c.cycle.recipe == "dp", 60, "a DP cycle")
    # the plate corner drawn 40 px off in dp1: the corners disagree with the product: NG 101
    cell.sim.inject_camera_fault("dp1", "shift", count=3, shift_px=(40.0, 0.0))
    deadline = time.monotonic() + 90
    while not any(r.result == "ng" for r in cell.records[n0:]):
        assert time.monotonic() < deadline, [(r.result, r.message) for r in cell.records[n0:]]
        time.sleep(0.1)
    ng = next(r for r in cell.records[n0:] if r.result == "ng")
    assert ng.result_code == 101, ng.message
    cell.run.session.cyclelog.flush_images(10.0)
    page.wait_for_selector(".thumb .st.ng", timeout=15000)
    page.locator(".thumb", has=page.locator(".st.ng")).first.click()
    wait_js(page, "document.getElementById('viewer').open", timeout=5000)
    time.sleep(1.0)
    assert "NG" in _text(page, "#viewer-title")
    shots("ng_view", page, "#viewer")
    page.click("#viewer-close")
    shots("panel_gallery", page, "#panel-gallery")
    # a shift left armed (it counts grabs) is used up by the DP cycles that follow
    k = cell.records.index(ng) + 1
    deadline = time.monotonic() + 90
    while not any(r.recipe == "dp" and r.result == "ok" for r in cell.records[k:]):
        assert time.monotonic() < deadline, [(r.result, r.message) for r in cell.records[k:]]
        time.sleep(0.1)


def test_the_engineers_verify_runs_only_in_maintenance_and_reports_each_cameras_drift(
        cell, page, shots):
    import httpx
    policy = cell.sim.plc.policy
    with httpx.Client(base_url=cell.screen.url, timeout=10.0) as http:
        csrf = http.post("/api/login", json={"user": "erik", "password": PASSWORD}).json()["csrf"]

        def verify():
            return http.post("/api/action/verify", json={}, headers={"X-CSRF-Token": csrf})
        r = verify()
        assert r.status_code == 409 and "maintenance" in r.json()["error"]
        cell.sim.plc.paused = True                          # no new request ...
        try:
            cell.wait_state(lambda c: c.state == "Idle", 60, "the end of the cycle")
            policy.auto = False                             # ... and the PLC drops AUTO
            cell.wait_state(lambda c: c.state == "Stopped", 10, "maintenance")
            r = verify()
            assert r.status_code == 200, r.text
            cell.wait_state(lambda c: not c.local.verifying and c.local.verify_result, 120,
                            "the verify")
            v = cell.run.controller.local.verify_result
            assert v.get("error") is None and v["ok"], v
            assert set(v["cameras"]) == {"dp1", "dp2"} and v["poses"] == 4
            assert all(0 < c["drift_mm"] <= v["limit_mm"] for c in v["cameras"].values()), v
            wait_js(page, "document.getElementById('verify-result').textContent"
                          ".includes('verify passed')", timeout=5000)
            shots("panel_calibration", page, "#panel-calibration")
            assert not cell.sim.truth()["vacuum"]           # the plate is back on the feed
        finally:
            policy.auto = True
            cell.sim.plc.paused = False
    cell.wait_records(len(cell.records) + 1, 90, "a cycle after the maintenance")


@pytest.mark.bench
def test_stalled_websocket_clients_do_not_delay_the_cycle(cell, page):
    """The cell's own cycle time (CYCLE_REQ seen to DONE written) of drip cycles, without
    and with 5 stalled WebSocket clients: they connect between two cycles and stay for one
    cycle, every other cycle, so the machine's changing load falls on both alike.  Other
    processes only ever add time to a cycle (one cycle here varies by 10-30 % from the
    next when the machine is shared), so each condition is measured by its fast quartile
    (the 25th percentile of its cycle times, timeit's rule made robust to one lucky
    cycle): the two within 5 %.  11 cycles without, 10 with (7 + 8 gave 1.067 once at a
    load average of 20, paired median 0.976; the first, a cycle that may have
    begun before the switch to drip, and any that is not an OK drip cycle left out)."""
    policy = cell.sim.plc.policy
    policy.recipes, policy.between_cycles_s = (2,), 0.2    # drip only, a gap to switch in
    marks, clients = [], []
    try:
        cell.wait_records(len(cell.records) + 1, 120)       # the cycle under way
        for k in range(21):                                 # A B A B ... A
            stalled = k % 2 == 1
            if stalled:
                clients = [stalled_client(cell.screen.url) for _ in range(5)]
            start = len(cell.records)
            cell.wait_records(start + 1, 60, "a timing cycle")
            marks.append((cell.records[start], stalled))
            for c in clients:
                c.close()
            clients = []
    finally:
        policy.recipes, policy.between_cycles_s = (1, 2), 0.0
        for c in clients:
            c.close()
    ok = [(r, st) for i, (r, st) in enumerate(marks) if r.result == "ok" and r.recipe == "drip"]
    a = sorted(r.cycle_s for r, st in ok if not st)
    b = sorted(r.cycle_s for r, st in ok if st)
    detail = [(r.recipe, r.result, round(r.cycle_s, 3), st) for r, st in marks]
    assert len(a) >= 8 and len(b) >= 8, detail
    q25 = statistics.quantiles(b, n=4)[0] / statistics.quantiles(a, n=4)[0]
    paired = [r.cycle_s / statistics.mean([marks[i - 1][0].cycle_s, marks[i + 1][0].cycle_s])
              for i, (r, st) in enumerate(marks) if st]
    print(f"\nfast quartile with/without {q25:.3f}; median of paired ratios "
          f"{statistics.median(paired):.3f} {[round(x, 3) for x in paired]}; "
          f"load {os.getloadavg()}")
    out = os.environ.get("CELLCTL_BENCH_OUT")
    if out:     # benchmarks/bench_hmi.py writes docs/BENCHMARKS.md from these
        Path(out).write_text(json.dumps({
            "q25_ratio": q25, "paired_ratios": paired, "without_s": a, "with_s": b,
            "load": os.getloadavg(), "detail": detail}))
    assert abs(q25 - 1.0) <= 0.05, (q25, paired, os.getloadavg(), detail)


def test_screenshots_of_every_panel(cell, page, shots):
    wait_js(page, "window.hmi.frames.dp1 > 0", timeout=5000)
    cell.wait_state(lambda c: c.state == "Execute" and c.cycle is not None
                    and c.cycle.recipe == "dp", 60, "a DP cycle")
    time.sleep(1.0)                      # its first frames and the state on the page
    for panel in ("cameras", "state", "stats", "results", "export"):
        shots(f"panel_{panel}", page, f"#panel-{panel}")
    page.set_viewport_size({"width": 1400, "height": 2400})
    shots("screen", page)
    page.set_viewport_size({"width": 1400, "height": 1000})
    page.locator(".cam[data-camera=dp1]").click()
    page.click("#viewer-insp")
    time.sleep(0.5)
    shots("camera_dp1", page, "#viewer")
    page.click("#viewer-close")
    page.locator(".cam[data-camera=drip]").click()
    page.click("#viewer-insp")
    time.sleep(0.5)
    shots("camera_drip", page, "#viewer")
    page.click("#viewer-close")
    assert page.console_errors == []
