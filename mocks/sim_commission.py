"""Commission the simulated cell from the world's truth (tests, benchmarks, the soak).

The controller's end-to-end tests, the fault tests and the cell benchmarks
exercise the recipes, the handshake and the alignment, not how well the
calibration wizard commissions (it has its own tests and benchmark).  This
module prepares what the wizard would, from the simulated world's truth:

* the calibration file: per camera the true mapping (the affine part of
  :class:`mocks.world.CameraModel`; the lens distortion of the simulated cameras
  is below 0.3 px at the image border and ~0 at the corners);
* the corner templates of a DP product, taught at the true corner pixels from
  images the simulated cameras render at the taught poses (robot moved over RTDE);
* the drip template, taught on the drip renderer's single-part teach scene.

It also writes config files for ``cellctl run --config FILE`` (the embedded
default with a data folder, faster moves and optional extra keys), so that a
subprocess finds the same calibration and models.

Simulation only (it reads the world's truth); never imported by ``cellctl``.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from controller.config import default_config_text, resolve_path

#: faster moves than the shipped defaults (the tests measure behaviour, not speed)
FAST = {
    "dp": {"speed_mm_s": 1500.0, "approach_speed_mm_s": 500.0, "accel_mm_s2": 8000.0,
           "vacuum_settle_s": 0.05},
    "drip": {"speed_mm_s": 3000.0, "approach_speed_mm_s": 1500.0, "accel_mm_s2": 20000.0,
             "vacuum_settle_s": 0.05, "light_settle_s": 0.0},
}


# -- config files ------------------------------------------------------------------------------
def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def config_text(overrides: dict[str, dict]) -> str:
    """The embedded default config with ``{section: {key: value}}`` replaced or added.

    ``section`` is a TOML table name as written in the default (``"cell"``,
    ``"dp.products.2"``); keys not in the default are appended to the table.
    """
    out: list[str] = []
    section = None
    pending = {k: dict(v) for k, v in overrides.items()}

    def flush():
        for k, v in pending.pop(section, {}).items():
            out.append(f"{k} = {_toml_value(v)}")

    for line in default_config_text().splitlines():
        m = re.match(r"^\[([^\]]+)\]\s*$", line)
        if m:
            flush()
            section = m.group(1)
            out.append(line)
            continue
        km = re.match(r"^([A-Za-z_][A-Za-z0-9_]*)\s*=", line)
        if km and km.group(1) in pending.get(section, {}):
            out.append(f"{km.group(1)} = {_toml_value(pending[section].pop(km.group(1)))}")
            continue
        out.append(line)
    flush()
    if pending:
        raise KeyError(f"sections not in the default config: {sorted(pending)}")
    return "\n".join(out) + "\n"


def write_config(path: Path, data_dir: Path, extra: dict[str, dict] | None = None,
                 fast: bool = True) -> Path:
    """Write a config for the simulated cell with its data in ``data_dir``.

    Product 2 shares the default calibration file (only product 1 is commissioned).
    """
    # no operator screen unless asked for (tests and benchmarks measure the cell)
    ov: dict[str, dict] = {"cell": {"data_dir": str(data_dir)},
                           "dp.products.2": {"calibration": ""}, "hmi": {"enabled": False}}
    if fast:
        for sec, kv in FAST.items():
            ov.setdefault(sec, {}).update(kv)
    for sec, kv in (extra or {}).items():
        ov.setdefault(sec, {}).update(kv)
    path = Path(path)
    path.write_text(config_text(ov), encoding="utf-8")
    return path


def fast_cfg(cfg: dict, data_dir, products=("1",)) -> dict:
    """``cfg`` (a loaded config) with faster moves, its data in ``data_dir`` and only
    ``products`` (each to be commissioned by the caller)."""
    cfg["dp"]["products"] = {k: v for k, v in cfg["dp"]["products"].items() if k in products}
    cfg["_base_dir"] = str(data_dir)
    cfg["cell"]["data_dir"] = str(data_dir)
    cfg["dp"].update(FAST["dp"])
    cfg["drip"].update(speed_mm_s=1500.0, approach_speed_mm_s=500.0, accel_mm_s2=8000.0)
    return cfg


# -- calibration ---------------------------------------------------------------------------------
def truth_calibration(sim, cfg: dict, cameras) -> "object":
    """A :class:`calib.calibfile.Calibration` with the true mapping of ``cameras``."""
    from calib.calibfile import Calibration, CameraCalibration
    cams = {}
    for name in cameras:
        cm = sim.truth_camera(name)
        Linv = np.linalg.inv(cm.L_px_per_mm)
        M = np.eye(3)
        M[:2, :2] = Linv
        M[:2, 2] = np.asarray(cm.centre_xy_mm, float) - Linv @ cm.principal_px
        role = cfg["cameras"].get(name, {}).get("role", "dp")
        cams[name] = CameraCalibration(role, "affine2d", M, None,
                                       {"mm_per_px": cm.mm_per_px}, {"rms_mm": 0.0})
    return Calibration(cams, {"name": "robot"})


def add_truth_calibration(sim, cfg: dict, cameras, rel: str = "") -> Path:
    """Write (or extend) the calibration file ``rel`` (default ``cell.calibration``) with
    the true mapping of ``cameras``; returns its path."""
    from calib.calibfile import load_calibration, save_calibration
    path = resolve_path(cfg, rel or cfg["cell"]["calibration"])
    path.parent.mkdir(parents=True, exist_ok=True)
    cal = truth_calibration(sim, cfg, cameras)
    if path.exists():
        old = load_calibration(path)
        old.cameras.update(cal.cameras)
        cal = old
    save_calibration(path, cal)
    return path


# -- templates ---------------------------------------------------------------------------------------
def _teach_corner(img, corner, arm_px: float = 300.0):
    from vision.corner import corner_rois, teach_corner
    x, y, a = corner
    shape, surf = corner_rois((x, y), a, arm_px=arm_px, image_shape=img.shape)
    return teach_corner(img, (x, y), shape, surf, polarity="ignore_local_polarity")


def _plate_over_fixture(truth: dict, plate_corner_mm, z_mm: float, out_mm: float = 12.0):
    """TCP pose (tool down) that holds the plate square to the target, moved ``out_mm``
    toward ``plate_corner_mm`` (x and y): that corner, 5 mm inside the module's in the
    default products, then lies over the fixture whatever the grip offset."""
    import math
    from calib.geometry import Pose, rotate_about_base_z
    from mocks.world_geometry import Pose2D
    tx, ty, tdeg = truth["target_pose"]
    ox, oy, odeg = truth["held"]["offset"]
    sx, sy = math.copysign(out_mm, plate_corner_mm[0]), math.copysign(out_mm, plate_corner_mm[1])
    goal = Pose2D(tx, ty, math.radians(tdeg)).compose(Pose2D(sx, sy, 0.0)).compose(
        Pose2D(ox, oy, math.radians(odeg)).inverse())
    return rotate_about_base_z(Pose(0.0, 0.0, z_mm, math.pi, 0.0, 0.0), goal.theta_rad, (0, 0),
                               goal.x_mm, goal.y_mm)


def teach_dp(sim, cfg: dict, product: str = "1") -> None:
    """Teach target and plate templates of ``product`` at the true corner pixels: the
    target from the view with the robot parked, the plate with its corner held over the
    fixture next to the module (per camera)."""
    from calib.geometry import pose_from_config
    from controller.cell.motion import pose_with_z
    from controller.devices.registry import create_device
    from vision.model_io import save_corner_model
    pc = cfg["dp"]["products"][product]
    dp = cfg["dp"]
    cams = {n: create_device("camera", cfg["cameras"][n]["url"], name=n) for n in pc["cameras"]}
    robot = create_device("robot", cfg["robot"]["url"], name="robot")
    for c in cams.values():
        c.open()
    robot.open()
    try:
        home = pose_from_config(dp["home_pose"])
        robot.move_l(home, 1000, 5000)
        truth = sim.truth()["corners_px"]
        for n, cam in cams.items():
            path = resolve_path(cfg, pc["cameras"][n]["target_model"])
            path.parent.mkdir(parents=True, exist_ok=True)
            save_corner_model(path, _teach_corner(cam.grab(5.0).image, truth[n]["target"]))
        feed = pose_from_config(dp["feed_pose"])
        up = pose_with_z(feed, feed.z_mm + dp["approach_mm"])
        vac = int(cfg["robot"]["vacuum_do"])
        robot.move_l(up, 1000, 5000)
        robot.move_l(feed, 300, 5000)
        robot.set_digital_out(vac, True)
        sim.truth()      # the world reads the gripper now, at the feed (see below)
        robot.move_l(up, 300, 5000)
        insp = pose_from_config(pc["inspection_pose"] or dp["inspection_pose"])
        robot.move_l(pose_with_z(insp, insp.z_mm + 100), 1000, 5000)
        robot.move_l(insp, 300, 5000)
        for n, cam in cams.items():
            # as an integrator teaches it: the plate's corner held over the dark fixture,
            # outside the module, so the template carries the plate's own edges (the films'
            # edges next to it would lock the template onto the module)
            robot.move_l(_plate_over_fixture(sim.truth(), pc["cameras"][n]["plate_corner_mm"],
                                             insp.z_mm), 300, 5000)
            truth = sim.truth()["corners_px"]
            save_corner_model(resolve_path(cfg, pc["cameras"][n]["plate_model"]),
                              _teach_corner(cam.grab(5.0).image, truth[n]["plate"]))
        robot.move_l(pose_with_z(insp, insp.z_mm + 100), 1000, 5000)
        robot.move_l(up, 1000, 5000)
        robot.move_l(feed, 300, 5000)
        robot.set_digital_out(vac, False)
        # the world follows the gripper by polling the emulator (100 Hz); a truth request
        # polls once more, so the plate is gripped / released here even when that thread
        # is late on a busy machine and the robot runs at a test's time scale
        sim.truth()
        robot.move_l(up, 300, 5000)
        robot.move_l(home, 1000, 5000)
    finally:
        for c in cams.values():
            c.close()
        robot.close()


def teach_drip_model(cfg: dict) -> None:
    """Teach the drip template on the renderer's single-part teach scene."""
    from mocks.drip_scene import render_drip_scene, teach_scene, truth
    from vision.drip import teach_drip
    from vision.model_io import save_drip_model
    scene = teach_scene(0.0)
    t = truth(scene)[0]
    model = teach_drip(render_drip_scene(scene), (t["x"], t["y"]), t["angle_deg"])
    path = resolve_path(cfg, cfg["drip"]["model"])
    path.parent.mkdir(parents=True, exist_ok=True)
    save_drip_model(path, model)


# -- whole recipes ----------------------------------------------------------------------------------
def commission_dp(sim, cfg: dict, product: str = "1") -> None:
    """Teach ``product``'s templates and write its calibration file (the true mapping of
    every DP camera of the config)."""
    teach_dp(sim, cfg, product)
    cams = sorted({c for pc in cfg["dp"]["products"].values() for c in pc["cameras"]})
    add_truth_calibration(sim, cfg, cams, cfg["dp"]["products"][product].get("calibration", ""))


def commission_drip(sim, cfg: dict) -> None:
    """Teach the drip template and add the drip camera's true mapping to ``cell.calibration``."""
    teach_drip_model(cfg)
    add_truth_calibration(sim, cfg, [cfg["drip"]["camera"]])


def commission(sim, cfg: dict, *, dp: bool = True, drip: bool = True) -> None:
    """Calibration file (DP cameras of product 1 and the drip camera) and the models of
    the chosen recipes; ``cfg`` is the resolved config of the running
    :class:`mocks.sim_cell.SimCell`."""
    cams = sorted(cfg["dp"]["products"]["1"]["cameras"])
    if drip:
        cams.append(cfg["drip"]["camera"])
    add_truth_calibration(sim, cfg, cams)
    if dp:
        teach_dp(sim, cfg, "1")
    if drip:
        teach_drip_model(cfg)


def commission_config(config_path: Path, seed: int, *, dp: bool = True,
                      drip: bool = True) -> None:
    """Start the simulated cell of ``config_path`` with ``seed`` and commission it."""
    from controller.config import load_config
    from mocks.sim_cell import SimCell
    cfg = load_config(config_path)
    with SimCell(cfg, seed=seed, with_plc=False) as sim:
        commission(sim, sim.cfg, dp=dp, drip=drip)
