"""The calibration wizard end to end against the simulated cell (``cellctl calibrate``)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from calib.calibfile import Calibration, CameraCalibration, load_calibration, save_calibration
from controller.config import default_config_text, load_config
from cellctl.errors import CalibrationError
from mocks.sim_cell import SimCell
from sim_speed import ROBOT_URL

ROOT = Path(__file__).resolve().parents[1]


def _cellctl(args, cwd, **kw):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "controller", *args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kw)


@pytest.mark.slow
def test_wizard_auto_calibrates_the_embedded_sim_cell_over_a_damaged_file(tmp_path):
    var = tmp_path / "var"
    var.mkdir()
    damaged = b'{"format": "cellctl-calibration", "version": 1, "cameras": {"dp1": tru'
    (var / "calibration.json").write_bytes(damaged)
    with pytest.raises(CalibrationError, match="damaged"):
        load_calibration(var / "calibration.json")
    # the embedded default but for the robot: its moves 4x faster (tests/sim_speed.py)
    cfg = tmp_path / "cell.toml"
    cfg.write_text(default_config_text().replace('url = "sim://ur"', f'url = "{ROBOT_URL}"', 1))
    p = _cellctl(["calibrate", "--config", str(cfg), "--auto", "--json", "--camera", "dp1",
                  "--grid", "3", "--seed", "3"], tmp_path)
    out, err = p.communicate(timeout=110)
    assert p.returncode == 0, err.decode()[-2000:]
    summary = json.loads(out.decode().strip().splitlines()[-1])
    assert summary["ok"] and summary["written"]
    c = summary["cameras"]["dp1"]
    for key in ("rms_mm", "max_mm", "rotation_centre_mm", "inliers", "truth_error_mm"):
        assert key in c
    assert c["rms_mm"] < 0.02 and c["inliers"] >= 10
    assert c["truth_error_mm"] < 0.1           # over the whole 130 x 97 mm field of view
    assert c["rotation_centre_error_mm"] < 0.1
    assert abs(c["mm_per_px"] - 0.05) < 0.001
    cal = load_calibration(var / "calibration.json", expect_cameras=["dp1"])
    assert cal.camera("dp1").role == "dp"
    assert (var / "calibration.json.bak").read_bytes() == damaged   # the previous one kept
    assert (var / "models" / "dp65_dp1_plate.npz").exists()
    assert (var / "models" / "dp65_dp1_target.npz").exists()
    assert b"progress" not in out and b"[" in err                 # the bar goes to stderr


def _config_file(sim: SimCell, tmp_path: Path) -> Path:
    """The default config with the running simulated cell's endpoints (another process)."""
    text = default_config_text()
    resolved = sim.resolved_config()
    for kind, name in (("robot", "ur"), ("plc", "plc"), ("light", "light")):
        text = text.replace(f'url = "sim://{name}"', f'url = "{resolved[kind]["url"]}"')
    for cam in ("dp1", "dp2", "drip"):
        text = text.replace(f'url = "sim://{cam}"', f'url = "{resolved["cameras"][cam]["url"]}"')
    text = text.replace('data_dir = "var"', f'data_dir = "{tmp_path / "var"}"')
    path = tmp_path / "cell.toml"
    path.write_text(text, "utf-8")
    return path


@pytest.mark.slow
def test_ctrl_c_during_motion_stops_the_robot_and_keeps_the_previous_calibration(tmp_path):
    with SimCell(load_config(), seed=5, with_plc=False) as sim:
        cfg_path = _config_file(sim, tmp_path)
        cfg = load_config(cfg_path)
        assert cfg["robot"]["url"] == sim.urls["robot"]
        previous = tmp_path / "var" / "calibration.json"
        M = np.array([[0.05, 0, 10.0], [0, -0.05, 20.0], [0, 0, 1]])
        save_calibration(previous, Calibration({"dp1": CameraCalibration("dp", "affine2d", M)}))
        before = previous.read_bytes()
        p = _cellctl(["calibrate", "--config", str(cfg_path), "--auto", "--camera", "dp1"],
                     tmp_path)
        err = bytearray()
        t = threading.Thread(target=lambda: err.extend(p.stderr.read()), daemon=True)
        t.start()
        ctl = sim.robot_control()
        try:
            _interrupt_and_check(p, ctl, err, t, previous, before)
        finally:
            ctl.close()
            for f in (p.stdout, p.stderr):
                f.close()


def _interrupt_and_check(p, ctl, err, t, previous, before):
    """Send SIGINT while the plate is held and the robot moves; check what is left."""
    deadline = time.monotonic() + 90
    picked = False
    while time.monotonic() < deadline and p.poll() is None:
        st = ctl.state()
        picked = picked or st["digital_out"][0]
        # the plate is held and the robot moves: the wizard is in its grid / probes
        if picked and st["moving"] and st["tcp_pose"][2] < 80:
            break
        time.sleep(0.01)
    assert p.poll() is None, "the wizard ended before it moved the plate"
    p.send_signal(signal.SIGINT)
    rc = p.wait(timeout=20)
    t.join(5)
    assert rc == 130, err.decode()[-1500:]
    assert b"motion stopped" in err
    st = ctl.state()
    assert not st["moving"]
    pose0 = st["tcp_pose"]
    time.sleep(0.3)
    assert ctl.state()["tcp_pose"] == pose0        # nothing commanded afterwards
    assert st["digital_out"][0]                     # the plate is not dropped
    assert previous.read_bytes() == before          # the previous calibration untouched
    assert load_calibration(previous).camera("dp1").role == "dp"


@pytest.mark.slow
def test_wizard_drip_step_sweeps_the_light_teaches_and_maps_the_conveyor(tmp_path):
    from controller.wizard import Prompter, Wizard, WizardSettings
    from mocks.sim_operator import SimOperator
    cfg = load_config()
    cfg["cell"]["data_dir"] = str(tmp_path / "var")
    cfg["robot"]["url"] = ROBOT_URL           # moves 4x faster (tests/sim_speed.py)
    settings = WizardSettings(drip_grid_n=2, drip_angles_deg=(-45.0, 45.0), speed_mm_s=1000.0,
                              accel_mm_s2=5000.0)   # the simulated cell: no reason to crawl
    with SimCell(cfg, seed=4, with_plc=False) as sim:
        with open(os.devnull, "w") as quiet:
            wiz = Wizard(sim.cfg, Prompter(auto=True, stream=quiet), cameras=["drip"],
                         settings=settings)
            wiz.operator = SimOperator(sim)
            summary = wiz.run()
        res = summary["_results"]["drip"]
        err = sim.truth_mapping_error_mm("drip", res.fit.pixel_to_base)
        assert sim.truth()["drip_dropped"] == 1          # the mark part left at the output
    assert summary["ok"] and summary["written"]
    c = summary["cameras"]["drip"]
    assert 16 <= c["light_level"] <= 255
    assert c["rms_mm"] < 0.3 and abs(c["mm_per_px"] - 0.2) < 0.005
    assert err < 0.5                                     # the pick tolerance is 2 mm
    cal = load_calibration(tmp_path / "var" / "calibration.json", expect_cameras=["drip"])
    x, y = cal.drip_pixel_to_base(1296.0, 972.0)
    assert abs(x - 650.0) < 5 and abs(y - 700.0) < 5     # the field's centre, roughly
    assert (tmp_path / "var" / "models" / "drip.npz").exists()


class _FakeRobot:
    """Records the order of sends; the pose is reached at once."""

    def __init__(self, events):
        self.events, self.pose = events, None

    def move_l(self, pose, v, a, asynchronous=False):
        self.events.append(("move", pose.x_mm))
        self.pose = pose

    def wait_motion(self, timeout_s):
        pass

    def tcp_pose(self):
        return self.pose


class _FakeTriggeredCamera:
    """A triggered camera whose frame is the robot's x at the trigger; fetches listed in
    ``fail`` are lost (a corrupt frame)."""

    name = "dp1"

    def __init__(self, robot, events, fail=()):
        self.robot, self.events, self.fail, self.n, self.x = robot, events, set(fail), 0, None

    def open(self):
        pass

    def close(self):
        pass

    def trigger(self, timeout_s=2.0):
        self.x = self.robot.pose.x_mm
        self.events.append(("trigger", self.x))

    def fetch(self, timeout_s=2.0):
        from controller.devices.base import Frame
        from cellctl.errors import FrameError
        self.n += 1
        if self.n in self.fail:
            raise FrameError("corrupt frame (test)")
        return Frame(np.full((2, 2), self.x), 0.0, self.name)

    def grab(self, timeout_s=2.0):
        self.trigger(timeout_s)
        return self.fetch(timeout_s)


def test_visit_sends_the_next_move_after_the_exposure_and_retakes_a_lost_frame():
    from calib.geometry import Pose
    from controller.wizard import Prompter, Wizard
    events, seen = [], []
    quiet = open(os.devnull, "w")
    wiz = Wizard(load_config(None), Prompter(auto=True, stream=quiet))
    wiz.robot = _FakeRobot(events)
    wiz.devs = {"dp1": _FakeTriggeredCamera(wiz.robot, events, fail={2})}
    poses = [Pose(float(x), 0.0, 100.0, 3.14159, 0.0, 0.0) for x in (10, 20, 30, 40)]

    def work(i, img, pose):
        events.append(("work", i))
        seen.append((i, float(img[0, 0]), pose.x_mm))
    wiz.visit("dp1", poses, work, "test")
    quiet.close()
    # each frame shows the pose of its own exposure; the lost one (view 1) taken again
    assert seen == [(0, 10, 10), (2, 30, 30), (3, 40, 40), (1, 20, 20)]
    # pipelined: a view's frame is worked on after the move to the next pose was sent
    assert events == [("move", 10), ("trigger", 10), ("move", 20), ("work", 0),
                      ("trigger", 20), ("move", 30), ("trigger", 30), ("move", 40),
                      ("work", 2), ("trigger", 40), ("work", 3),
                      ("move", 20), ("trigger", 20), ("work", 1)]
