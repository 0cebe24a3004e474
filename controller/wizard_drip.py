"""The wizard's drip-camera step: light-level sweep, drip template, image -> conveyor mapping.

Sequence (docs/WIZARD.md):

1. the backlight sweep (:func:`controller.light_sweep.sweep_light`, the paper's
   entropy rule without saturation) picks the level; it is stored with the
   calibration and the operator is told to set ``drip.light_level``;
2. the operator clears the conveyor and hangs one drip chamber on the gripper
   (vacuum on); the robot holds it just above the conveyor, in focus;
3. when the drip template is missing, it is taught from that view at the
   grasp point and axis the operator points at;
4. the held part is the mark: a grid over the field plus rotations about the
   tool (the part hangs a few mm off the tool axis, so it stays in view),
   located by :func:`vision.drip.judge_drip`; :func:`calib.planar.fit_planar_mapping`
   solves the mapping of the *grasp point* pixel to base xy together with the
   part's offset from the tool axis, which a pick then needs no more;
5. the part is released over the output.

The operator is an object (:class:`Operator`): a person at a terminal here,
:class:`mocks.sim_operator.SimOperator` in the simulated cell.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np

from calib.geometry import Pose, pose_from_config
from controller.config import resolve_path
from cellctl.errors import CalibrationError

log = logging.getLogger(__name__)


class Operator:
    """A person at the cell, asked through the wizard's prompter."""

    def __init__(self, prompter):
        self.p = prompter

    def do(self, action: str, text: str) -> None:
        if not self.p.ask(f"{text} -- done?", True):
            from controller.wizard import Interrupted
            raise Interrupted(f"the operator did not do: {text}")

    def point(self, what: str, image) -> tuple[float, float, float]:
        if self.p.auto:
            raise CalibrationError(f"teaching needs the operator to point at {what}; run "
                                   "`cellctl calibrate` interactively or teach it with "
                                   "`cellctl vision teach-drip`")
        self.p.say(f"Point at {what}: type X,Y,ANGLE_DEG (px; angle from the smaller to the "
                   "larger chamber, x right, y down, positive turns +x toward +y)")
        line = self.p.inp.readline()
        try:
            x, y, a = (float(v) for v in line.split(","))
        except ValueError:
            raise CalibrationError(f"expected X,Y,ANGLE_DEG, got {line.strip()!r}") from None
        return x, y, a


def calibrate_drip(wiz, cam: str, operator):
    """Run the drip step with the wizard's devices; returns a :class:`CameraResult` with
    ``fit`` (PlanarFit), ``light_level`` and ``light_reason`` attributes."""
    from calib.planar import PlannedPose, fit_planar_mapping, views_from_poses
    from controller.light_sweep import sweep_light
    from controller.wizard import CameraResult, View
    from vision.drip import judge_drip, teach_drip
    from vision.model_io import load_drip_model, save_drip_model
    s, d, p = wiz.s, wiz.cfg["drip"], wiz.p
    res = CameraResult(cam)
    camera = wiz.devs[cam]
    ch = int(d["light_channel"])
    # coarse to fine: 8 levels 32 apart, then the chosen one's neighbours 16 apart (11
    # grabs instead of 16; the entropy rises with the level until the image clips)
    coarse = tuple(range(32, 256, 32)) + (255,)
    level, report = sweep_light(wiz.light, camera, levels=coarse, channel=ch,
                                settle_s=float(d["light_settle_s"]),
                                grab_timeout_s=s.grab_timeout_s,
                                progress=lambda i, n, lv: p.progress(f"{cam} light", i, n + 3))
    fine = sorted({max(0, min(255, int(level) + k)) for k in (-16, 0, 16)})
    level, report = sweep_light(wiz.light, camera, levels=fine, channel=ch,
                                settle_s=float(d["light_settle_s"]),
                                grab_timeout_s=s.grab_timeout_s,
                                progress=lambda i, n, lv: p.progress(f"{cam} light",
                                                                     len(coarse) + i,
                                                                     len(coarse) + n))
    p.progress(f"{cam} light", 1, 1)
    res.light_level, res.light_reason = int(level), str(report.reason)
    p.say(f"{cam}: backlight level {level} ({report.reason}); set drip.light_level = {level}")
    cx, cy = s.drip_centre_mm
    down = pose_from_config(d["place_pose"])
    hold = Pose(cx, cy, float(d["pick_z_mm"]) + s.drip_hold_above_mm, *down.rotvec_rad)
    up = Pose(cx, cy, hold.z_mm + float(d["pick_approach_mm"]), *down.rotvec_rad)
    wiz.move(pose_from_config(d["home_pose"]))
    operator.do("clear_conveyor", f"Clear the conveyor under camera {cam}")
    wiz.move(up)
    wiz.move(hold, wiz._approach_speed("drip"))
    wiz.robot.set_digital_out(wiz.vacuum, True)
    operator.do("hand_drip_part", "Hang one drip chamber on the gripper (vacuum is on)")
    img = wiz.grab(cam)
    path = resolve_path(wiz.cfg, d["model"])
    if path.exists() and not wiz.reteach:
        model = load_drip_model(path)
    else:
        x, y, a = operator.point("the centre of the larger chamber of the held part", img)
        if not p.ask(f"Teach the drip template at ({x:.1f}, {y:.1f}) px, {a:.1f} deg "
                     f"(-> {path})?", True):
            from controller.wizard import Interrupted
            raise Interrupted("the operator declined teaching the drip template")
        model = teach_drip(img, (x, y), a)
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        save_drip_model(path, model)
    n, half = max(2, s.drip_grid_n), s.drip_span_mm / 2
    plan = [PlannedPose(Pose(cx + fx, cy + fy, hold.z_mm, *hold.rotvec_rad), 0.0, "grid")
            for fy in np.linspace(-half, half, n) for fx in np.linspace(-half, half, n)]
    mid = min(range(len(plan)), key=lambda i: abs(plan[i].pose.x_mm - cx) + abs(plan[i].pose.y_mm - cy))
    plan.insert(0, plan.pop(mid))
    from calib.geometry import rotate_about_base_z
    plan += [PlannedPose(rotate_about_base_z(hold, math.radians(a), (cx, cy)), a, "rotation")
             for a in s.drip_angles_deg]
    views = []

    def work(i, img, reported):
        parts = judge_drip(model, img).parts
        if not parts:
            res.missed += 1
            return
        best = max(parts, key=lambda q: q.score)
        views.append(View((best.x, best.y), reported, plan[i].kind, best.score))
    # the held part is judged while the robot moves on to the next pose
    wiz.visit(cam, [pp.pose for pp in plan], work, "mapping")
    res.views, res.ref_pose = views, hold
    if len(views) < 6:
        raise CalibrationError(f"{cam}: the held part was found in only {len(views)} views")
    xy, ang = views_from_poses([v.pose for v in views], hold)
    ang = np.where(np.abs(ang) < 1e-3, 0.0, ang)
    res.fit = fit_planar_mapping(np.array([v.pixel for v in views]), xy, ang,
                                 threshold_mm=s.drip_outlier_mm, min_rotation_deg=1.0)
    wiz.move(up)
    out = pose_from_config(d["place_pose"])
    wiz.move(out)
    wiz.robot.set_digital_out(wiz.vacuum, False)
    f = res.fit
    res.reasons = [] if f.rms_mm <= s.drip_max_rms_mm else [f"rms {f.rms_mm:.3f} mm > "
                                                             f"{s.drip_max_rms_mm}"]
    res.passed = not res.reasons
    p.say(f"{cam}: rms {f.rms_mm:.3f} mm, max {f.max_mm:.3f} mm, {int(f.inliers.sum())}/"
          f"{f.inliers.size} views, part offset {np.round(f.mark_offset_mm, 2).tolist()} mm -> "
          + ("PASS" if res.passed else "FAIL: " + "; ".join(res.reasons)))
    return res
