"""`cellctl run` against devices started outside it, as on a line PC.

* The UR controller emulator and the light emulator run in one process (``cellctl sim
  --no-plc``), the line PLC emulator in another (``python -m mocks.plc_emulator``), the
  drip camera is a ``file://`` image: real protocols only (RTDE / dashboard, serial,
  Modbus TCP).
* ``cellctl run`` runs in a subprocess.  In the first test it runs with the ``mocks``
  package made unimportable (a ``sys.meta_path`` blocker): the controller never needs the
  simulated devices when the config names none (issue 16, item 1).
* The end of a run (issue 16, item 6): after N cycles, on Ctrl-C and on SIGTERM the cell
  finishes the handshake of the cycle in progress (the PLC's RESULT_ACK is awaited and
  DONE cleared: the independent PLC records no "DONE not cleared"), then drops READY and
  AUTO, stops its heartbeat, and only then disconnects: the PLC's last view of the cell
  shows neither READY nor AUTO, and a heartbeat that stood still over its last reads.
  Both Modbus roles: the PLC serves (``--plc modbus-tcp://``) or the cell serves and the
  PLC is its client (``--plc modbus-server://``).
"""

from __future__ import annotations

import json
import os
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.conftest import ROOT

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

SEED = 11
NO_MOCKS = r"""
import atexit, importlib.abc, json, os, sys
attempts = []
class NoMocks(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "mocks" or name.startswith("mocks."):
            attempts.append(name)
            raise ModuleNotFoundError(f"No module named {name!r} (blocked)", name=name)
        return None
sys.meta_path.insert(0, NoMocks())
atexit.register(lambda: open(os.environ["NO_MOCKS_REPORT"], "w").write(json.dumps(
    {"attempts": attempts, "loaded": sorted(m for m in sys.modules
                                            if m.split(".")[0] == "mocks")})))
"""
CELLCTL = "import sys; from controller.cli import main; sys.exit(main(sys.argv[1:]))"


def _json_line(proc, timeout_s: float = 30.0) -> dict:
    r, _, _ = select.select([proc.stdout], [], [], timeout_s)
    line = proc.stdout.readline() if r else ""
    if not line:
        proc.kill()
        raise AssertionError(f"no JSON line from {proc.args[:4]}: {proc.stderr.read()[-2000:]}")
    return json.loads(line)


def _env(**extra) -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT), **extra)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def outside(tmp_path_factory):
    """The robot and light emulators in their own process; the drip image, its model and
    a calibration mapping the image onto the conveyor, prepared in this process."""
    from calib.calibfile import save_calibration
    from controller.config import load_config
    from mocks.drip_scene import random_drip_scene, render_drip_scene
    from mocks.sim_commission import teach_drip_model, truth_calibration, write_config
    from mocks.world_geometry import CameraModel
    d = tmp_path_factory.mktemp("outside")
    img = d / "drip.png"
    cv2.imwrite(str(img), render_drip_scene(random_drip_scene(np.random.default_rng(SEED), 4)))
    base = load_config(write_config(d / "base.toml", d / "data"))
    teach_drip_model(base)
    cam = CameraModel("drip", tuple(base["drip"]["view_centre_mm"]), 0.2, 0.5)

    class Truth:                                  # the camera's geometry, as the world's
        def truth_camera(self, name):
            return cam
    save_calibration(d / "data" / base["cell"]["calibration"],
                     truth_calibration(Truth(), base, ["drip"]))
    sim = subprocess.Popen([sys.executable, "-m", "controller", "sim", "--no-plc"], cwd=d,
                           env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True)
    try:
        urls = _json_line(sim)
        _fast_robot(urls["robot_control"])
        yield {"dir": d, "image": img, "robot": urls["robot"], "light": urls["light"]}
    finally:
        sim.send_signal(signal.SIGTERM)
        sim.wait(20)
        sim.stdout.close()
        sim.stderr.close()


def _fast_robot(control: str) -> None:
    """The emulator's moves 4x faster from now on (tests/sim_speed.py), through its side
    channel as a test rig would; the cell sees the same robot over RTDE."""
    from mocks.ur_emulator import UrEmulatorControl
    from sim_speed import TIME_SCALE
    host, port = control.rsplit(":", 1)
    ctl = UrEmulatorControl(host, int(port))
    try:
        ctl.set_time_scale(TIME_SCALE)
    finally:
        ctl.close()


def _config(outside, plc_url: str, name: str) -> Path:
    from mocks.sim_commission import write_config
    cam = {"url": f"file://{outside['image']}"}
    return write_config(outside["dir"] / name, outside["dir"] / "data", extra={
        "robot": {"url": outside["robot"]}, "light": {"url": outside["light"]},
        "plc": {"url": plc_url}, "cameras.dp1": cam, "cameras.dp2": cam,
        "cameras.drip": cam, "dp": {"match_workers": 0}})


class Plc:
    """The independent line PLC: the emulator in its own process, recipe 2 (drip)."""

    def __init__(self, role: str, cycles: int = 0):
        args = ["--recipes", "2", "--cycles", str(cycles)]
        if role == "server":
            args += ["--port", "0"]
        else:
            self.cell_url = f"modbus-server://127.0.0.1:{_free_port()}"
            args += ["--role", "client", "--cell", self.cell_url]
        self.proc = subprocess.Popen([sys.executable, "-m", "mocks.plc_emulator", *args],
                                     env=_env(), cwd=ROOT, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        first = _json_line(self.proc)
        self.url = first["plc"] if role == "server" else self.cell_url

    def stop(self) -> tuple[list[dict], dict]:
        """Stop the PLC; returns its cycle records and its last view of the cell."""
        self.proc.send_signal(signal.SIGTERM)
        out, _ = self.proc.communicate(timeout=20)
        lines = [json.loads(x) for x in out.splitlines() if x.startswith("{")]
        view = next(x["cell_view"] for x in lines if "cell_view" in x)
        return [x for x in lines if "seq" in x], view


def _cellctl(cfg: Path, *args, blocked: Path | None = None):
    code = (NO_MOCKS if blocked is not None else "") + CELLCTL
    env = _env(NO_MOCKS_REPORT=str(blocked)) if blocked is not None else _env()
    return subprocess.Popen([sys.executable, "-c", code, "run", "--config", str(cfg), "--json",
                             *args], cwd=cfg.parent, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _cell_status(url: str):
    """STATUS (HR 16) as the cell serves / writes it, read by a third Modbus client."""
    from controller import plc_map as pm
    from controller.devices.plc_modbus import ModbusTcpLink
    host, port = url.split("://")[1].rsplit(":", 1)
    link = ModbusTcpLink(host, int(port), timeout_s=0.3, retries=2)
    try:
        link.open()
        return pm.CellReport.decode(link.read_cell_block())
    finally:
        link.close()


def _wait_busy(url: str, timeout_s: float = 60.0) -> None:
    from controller import plc_map as pm
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if _cell_status(url).has(pm.Status.BUSY):
                return
        except Exception:           # the cell is not up yet (server role: not serving)
            pass
        time.sleep(0.05)
    raise AssertionError("the cell never went BUSY")


def _check_clean_end(records: list[dict], view: dict, n_done: int) -> None:
    assert len(records) >= n_done, records
    for rec in records[:n_done]:
        assert rec["outcome"] in ("ok", "ng"), rec
        assert not any("DONE not cleared" in n for n in rec["notes"]), rec
        assert rec["seq_ok"], rec
    # the PLC's last view of the cell: no READY, no AUTO, nothing in progress, and the
    # heartbeat stood still over its last reads (it stopped before the link went away)
    assert not {"READY", "AUTO", "BUSY", "DONE"} & set(view["status"]), view
    assert view["heartbeat_same_reads"] >= 2, view


def test_controller_runs_a_cycle_with_the_mocks_package_unavailable(outside, tmp_path):
    plc = Plc("server", cycles=1)
    report = tmp_path / "imports.json"
    try:
        p = _cellctl(_config(outside, plc.url, "blocked.toml"), "--cycles", "1",
                     blocked=report)
        out, err = p.communicate(timeout=120)
    finally:
        records, view = plc.stop()
    assert p.returncode == 0, err[-2000:]
    lines = [json.loads(x) for x in out.splitlines() if x.startswith("{")]
    assert len(lines) == 1 and lines[0]["recipe"] == "drip", (out, err[-1500:])
    assert lines[0]["result"] in ("ok", "ng") and lines[0]["fault_code"] == 0, lines
    assert "true_pick_ok" not in lines[0]          # no simulated cell, no truth
    assert json.loads(report.read_text()) == {"attempts": [], "loaded": []}
    _check_clean_end(records, view, 1)
    assert records[0]["seq"] == lines[0]["seq"]


def test_with_mocks_unavailable_a_sim_config_is_one_clear_line(tmp_path):
    p = subprocess.Popen([sys.executable, "-c", NO_MOCKS + CELLCTL, "run", "--cycles", "1"],
                         cwd=tmp_path, env=_env(NO_MOCKS_REPORT=str(tmp_path / "r.json")),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 2, err
    assert err.strip().splitlines()[-1].startswith("cellctl: error: the simulated cell is not "
                                                   "available"), err
    assert "Traceback" not in err


@pytest.mark.parametrize("role", ["server", "client"])
def test_after_n_cycles_the_last_handshake_completes_before_ready_auto_and_heartbeat_stop(
        outside, role):
    plc = Plc(role)                    # an independent PLC: it would go on requesting
    try:
        p = _cellctl(_config(outside, plc.url, f"n-{role}.toml"), "--cycles", "2")
        out, err = p.communicate(timeout=150)
    finally:
        records, view = plc.stop()
    assert p.returncode == 0, err[-2000:]
    lines = [json.loads(x) for x in out.splitlines() if x.startswith("{")]
    assert [x["cycle"] for x in lines] == [1, 2], err[-1500:]
    _check_clean_end(records, view, 2)
    assert [r["seq"] for r in records[:2]] == [x["seq"] for x in lines]
    assert len(records) == 2, records          # READY stayed down: no third request


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_a_signal_mid_cycle_finishes_that_cycle_and_its_handshake_first(outside, sig):
    plc = Plc("server")
    try:
        p = _cellctl(_config(outside, plc.url, f"sig-{sig.name}.toml"))
        _wait_busy(plc.url)
        p.send_signal(sig)
        out, err = p.communicate(timeout=120)
    finally:
        records, view = plc.stop()
    # the exit-code table (issue 14): 130 interrupted, Ctrl-C and SIGTERM alike, after the
    # clean end of the cycle in progress
    assert p.returncode == 130, err[-2000:]
    lines = [json.loads(x) for x in out.splitlines() if x.startswith("{")]
    assert len(lines) == 1 and lines[0]["fault_code"] == 0, (lines, err[-1500:])
    assert f"stopped by {'Ctrl-C' if sig == signal.SIGINT else 'SIGTERM'}" in err
    _check_clean_end(records, view, 1)
    assert len(records) == 1 and records[0]["seq"] == lines[0]["seq"], records
