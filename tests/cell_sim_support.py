"""Commissioning of the simulated cell for the controller's end-to-end tests.

This prepares what the calibration wizard would (corner templates, a
calibration file) *from the simulated world's truth*, so that the controller's
tests exercise the recipes, the handshake and the alignment independently of
the wizard (which has its own tests): the calibration is the world's true
camera mapping (affine part; the lens distortion is below 0.3 px at the image
border and ~0 at the corners), the templates are taught at the true corner
pixels from images the simulated cameras render.  Not imported by cellctl.
"""

from __future__ import annotations

import numpy as np

from calib.calibfile import Calibration, CameraCalibration, save_calibration
from controller.cell.motion import pose_from_config, pose_with_z
from controller.config import resolve_path
from controller.devices.registry import create_device


def truth_calibration(sim, cfg: dict) -> Calibration:
    cams = {}
    for name in sorted({c for pc in cfg["dp"]["products"].values() for c in pc["cameras"]}):
        cm = sim.truth_camera(name)
        Linv = np.linalg.inv(cm.L_px_per_mm)
        t = np.asarray(cm.centre_xy_mm, float) - Linv @ cm.principal_px
        M = np.eye(3)
        M[:2, :2], M[:2, 2] = Linv, t
        cams[name] = CameraCalibration("dp", "affine2d", M, None,
                                       {"mm_per_px": cm.mm_per_px}, {"rms_mm": 0.0})
    return Calibration(cams, {"name": "robot"})


def _teach(img, corner, arm_px=300.0):
    from vision.corner import corner_rois, teach_corner
    x, y, a = corner
    shape, surf = corner_rois((x, y), a, arm_px=arm_px, image_shape=img.shape)
    return teach_corner(img, (x, y), shape, surf, polarity="ignore_local_polarity")


def commission_dp(sim, cfg: dict, product: str = "1") -> None:
    """Teach target/plate templates of ``product`` and write the calibration file."""
    from vision.model_io import save_corner_model
    pc = cfg["dp"]["products"][product]
    cams = {n: create_device("camera", cfg["cameras"][n]["url"], name=n) for n in pc["cameras"]}
    robot = create_device("robot", cfg["robot"]["url"], name="robot")
    for c in cams.values():
        c.open()
    robot.open()
    try:
        dp = cfg["dp"]
        home = pose_from_config(dp["home_pose"])
        robot.move_l(home, 1000, 5000)
        truth = sim.truth()["corners_px"]
        for n, cam in cams.items():
            img = cam.grab(5.0).image
            model = _teach(img, truth[n]["target"])
            path = resolve_path(cfg, pc["cameras"][n]["target_model"])
            path.parent.mkdir(parents=True, exist_ok=True)
            save_corner_model(path, model)
        feed = pose_from_config(dp["feed_pose"])
        up = pose_with_z(feed, feed.z_mm + dp["approach_mm"])
        robot.move_l(up, 1000, 5000)
        robot.move_l(feed, 300, 5000)
        robot.set_digital_out(int(cfg["robot"]["vacuum_do"]), True)
        robot.move_l(up, 300, 5000)
        insp = pose_from_config(pc["inspection_pose"] or dp["inspection_pose"])
        robot.move_l(pose_with_z(insp, insp.z_mm + 100), 1000, 5000)
        robot.move_l(insp, 300, 5000)
        truth = sim.truth()["corners_px"]
        for n, cam in cams.items():
            img = cam.grab(5.0).image
            model = _teach(img, truth[n]["plate"])
            save_corner_model(resolve_path(cfg, pc["cameras"][n]["plate_model"]), model)
        robot.move_l(pose_with_z(insp, insp.z_mm + 100), 1000, 5000)
        robot.move_l(up, 1000, 5000)
        robot.move_l(feed, 300, 5000)
        robot.set_digital_out(int(cfg["robot"]["vacuum_do"]), False)
        robot.move_l(up, 300, 5000)
        robot.move_l(home, 1000, 5000)
    finally:
        for c in cams.values():
            c.close()
        robot.close()
    rel = pc.get("calibration") or cfg["cell"]["calibration"]
    save_calibration(resolve_path(cfg, rel), truth_calibration(sim, cfg))


def fast_cfg(cfg: dict, data_dir, products=("1",)) -> dict:
    """Faster moves, data in ``data_dir``, only ``products`` (each commissioned by the test)."""
    cfg["dp"]["products"] = {k: v for k, v in cfg["dp"]["products"].items() if k in products}
    cfg["_base_dir"] = str(data_dir)
    cfg["cell"]["data_dir"] = str(data_dir)
    cfg["dp"].update(speed_mm_s=1500.0, approach_speed_mm_s=500.0, accel_mm_s2=8000.0,
                     vacuum_settle_s=0.05)
    cfg["drip"].update(speed_mm_s=1500.0, approach_speed_mm_s=500.0, accel_mm_s2=8000.0)
    return cfg


def commission_drip(sim, cfg: dict) -> None:
    """Teach the drip template (H4's nominal teach image) and add the drip camera's true
    mapping to the calibration file."""
    from calib.calibfile import load_calibration
    from mocks.drip_scene import render_drip_scene, teach_scene
    from vision.drip import MODEL_KIND, teach_drip
    from vision.model_io import save_model
    ts = teach_scene(angle_deg=0.0)
    model = teach_drip(render_drip_scene(ts), (ts.parts[0].x_px, ts.parts[0].y_px), 0.0)
    path = resolve_path(cfg, cfg["drip"]["model"])
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays, meta = model.to_arrays()
    save_model(path, MODEL_KIND, arrays, meta)
    name = cfg["drip"]["camera"]
    cm = sim.truth_camera(name)
    Linv = np.linalg.inv(cm.L_px_per_mm)
    M = np.eye(3)
    M[:2, :2], M[:2, 2] = Linv, np.asarray(cm.centre_xy_mm, float) - Linv @ cm.principal_px
    cal_path = resolve_path(cfg, cfg["cell"]["calibration"])
    cal = load_calibration(cal_path) if cal_path.exists() else Calibration({}, {"name": "robot"})
    cal.cameras[name] = CameraCalibration("drip", "affine2d", M, None,
                                          {"mm_per_px": cm.mm_per_px}, {"rms_mm": 0.0})
    save_calibration(cal_path, cal)
