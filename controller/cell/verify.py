"""Calibration verify (maintenance): does the DP cameras' hand-eye calibration still hold?

An engineer asks for it on the operator screen with the cell in maintenance (the
PLC's AUTO off, the cell Stopped; :mod:`controller.cell.commands`).  The robot takes a
plate from the feed (or keeps the one it holds), carries it under the DP cameras at
the inspection pose and moves it to a few poses around it: the pose itself, then
``dx``, ``dy`` and turns about the base vertical (``calibration.verify_poses`` of
them).  At each pose both cameras find the plate's corner (the recipe's own locate)
and map it to the base frame through the calibration.  The corner is rigid on the
gripper, so from its position at the first pose and the robot's reported motion its
position at every other pose is known:

    predicted_k = R(theta_k - theta_0) (seen_0 - tcp_0) + tcp_k     (base xy, mm)

The drift of a camera is the largest ``|seen_k - predicted_k|``: a mapping whose
scale, rotation or distortion no longer fits shows there, as does a camera that
moved relative to the robot while the plate crosses its field.  A camera that moved
with the grip offset is told apart by the second figure, the plate geometry: the two
corners' distance against the product's (a camera shifted on its own shows as a
geometry error).  The limit is the wizard's ``max_verify_mm`` (0.05 mm).  The plate
goes back to the feed and the robot parks.  Nothing is written: a calibration that
fails is redone with ``cellctl calibrate``.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from calib import alignment as al
from calib.geometry import rotate_about_base_z
from calib.planar import planar_angle_deg
from cellctl.errors import CellError
from controller.cell.recipe import CycleContext
from controller.cell.runtime import CycleCancelled, CycleNg, Worker

log = logging.getLogger(__name__)

#: the poses around the inspection pose: (dx_mm, dy_mm, dtheta_deg)
OFFSETS = ((0.0, 0.0, 0.0), (4.0, 0.0, 0.0), (0.0, 4.0, 0.0), (0.0, 0.0, 0.5),
           (-4.0, -4.0, -0.5), (4.0, -4.0, 0.3))


def start_verify(ctl, local, user: str) -> str | None:
    """Start the verify job as the controller's worker; returns why not, or None."""
    from controller.wizard_common import WizardSettings
    recipe = ctl.recipes.get(1)
    if recipe is None or recipe.NAME != "dp":
        return "verify needs the DP recipe (its cameras and plate)"
    product = local.selected_product or str(ctl.cfg["dp"]["product_default"])
    try:
        cal = ctl.calibrations.get(recipe.calibration_path(ctl.cfg, product, ctl.calibrations))
    except CellError as exc:
        return f"no calibration to verify: {exc}"
    settings = WizardSettings.from_config(ctl.cfg)
    n = max(1, min(len(OFFSETS) - 1, int(settings.verify_poses)))
    jobs = ctl.jobs
    jobs.last_recipe = recipe           # a plate left in the gripper is returned by DP

    def job(token):
        ctx = CycleContext(cfg=ctl.cfg, token=token, motion=jobs.motion(token),
                           cameras=ctl.cameras, light=ctl.light, calibration=cal,
                           product=product, seq=0, on_frame=jobs.on_frame)
        return run_verify(recipe, ctx, OFFSETS[:n + 1], settings.max_verify_mm, user)
    ctl.worker = Worker("verify", job, ctl.wake).start()
    return None


def finish_verify(ctl, local, worker) -> None:
    """The verify job ended: keep its result (and fault the cell on a device error)."""
    err = worker.result.error
    if err is None:
        local.verify_result = worker.result.value
    else:
        local.verify_result = {"ok": False, "error": str(err), "at": time.time(),
                               "cameras": {}}
        if not isinstance(err, CycleCancelled):
            ctl._fault_from(err, "calibration verify")
    v = local.verify_result
    log.info("calibration verify: %s", v)
    local._tell({"command": "verify", "user": v.get("user", ""), "accepted": bool(v.get("ok")),
                 "message": _summary(v), "state": ctl.state, "args": {}, "at": time.time(),
                 "result": v})


def _summary(v: dict) -> str:
    if v.get("error"):
        return f"verify did not finish: {v['error']}"
    cams = ", ".join(f"{c} {d['drift_mm']:.4f} mm" for c, d in v["cameras"].items())
    return (f"verify {'PASS' if v['ok'] else 'FAIL'}: drift {cams}; plate geometry "
            f"{v['geometry_mm']:.4f} mm (limit {v['limit_mm']} mm)")


def run_verify(recipe, ctx: CycleContext, offsets, limit_mm: float, user: str = "") -> dict:
    """The verify sequence (worker thread); returns the result dict (see the module)."""
    t0 = time.time()
    dp = ctx.cfg["dp"]
    v, a, va = recipe._speeds(ctx)
    ctx.motion.check_robot()
    recipe.do_park(ctx)
    if ctx.motion.holding():
        ctx.state["holding"] = True     # the plate it holds is the mark
    else:
        recipe.do_pick(ctx)
    insp = recipe._inspection_pose(ctx)
    ctx.motion.transfer(insp, insp.z_mm + float(dp["approach_mm"]), v, a, va,
                        what="verify: to inspection")
    try:
        seen, tcps, geometry = _measure(recipe, ctx, insp, offsets, va, a)
    except CycleNg as ng:               # the mark not found: a result, the plate goes back
        recipe.return_held_part(ctx)
        return {"ok": False, "user": user, "at": t0, "error": ng.message, "cameras": {},
                "product": ctx.product, "limit_mm": float(limit_mm)}
    recipe.return_held_part(ctx)
    drift = _drift(seen, tcps)
    cams = list(recipe._product(ctx)["cameras"])
    out = {"ok": False, "user": user, "at": t0, "wall_s": round(time.time() - t0, 2),
           "product": ctx.product, "limit_mm": float(limit_mm), "poses": len(offsets),
           "geometry_mm": round(2.0 * max(geometry), 5),
           "cameras": {c: {"drift_mm": round(float(drift[:, i].max()), 5),
                           "per_pose_mm": [round(float(d), 5) for d in drift[:, i]]}
                       for i, c in enumerate(cams)}}
    out["ok"] = all(d["drift_mm"] <= limit_mm for d in out["cameras"].values()) \
        and out["geometry_mm"] <= 2 * limit_mm
    return out


def _measure(recipe, ctx, insp, offsets, va, a):
    """Visit ``offsets`` about ``insp``; per pose the corners seen (base mm), the TCP
    (x, y mm, angle deg about base z from ``insp``) and the geometry fit error."""
    dp = ctx.cfg["dp"]
    seen: list[np.ndarray] = []
    tcps: list[tuple[float, float, float]] = []
    geometry = []
    expected = al.PlanarPose(insp.x_mm, insp.y_mm, 0.0)
    for k, (dx, dy, dth) in enumerate(offsets):
        goal = rotate_about_base_z(insp, math.radians(dth), (insp.x_mm, insp.y_mm), dx, dy)
        ctx.motion.move_l(goal, va, a, what=f"verify pose {k + 1}")
        ctx.motion.dwell(float(dp["settle_s"]))
        tcp = ctx.motion.tcp()
        radius = float(dp["first_search_radius_mm"] if k == 0 else dp["search_radius_mm"])
        pose, err, base = recipe._locate(ctx, "plate", "verify", k, expected, radius,
                                         coarse=(k == 0))
        seen.append(np.asarray(base, float))
        tcps.append((tcp.x_mm, tcp.y_mm, planar_angle_deg(tcp, insp)))
        geometry.append(float(err))
        # the next pose: this plate pose moved by the commanded step
        nx, ny, nth = offsets[k + 1] if k + 1 < len(offsets) else (dx, dy, dth)
        expected = al.PlanarPose(pose.x_mm + nx - dx, pose.y_mm + ny - dy,
                                 pose.theta_deg + nth - dth)
    return seen, tcps, geometry


def _drift(seen: list[np.ndarray], tcps) -> np.ndarray:
    """(poses - 1, cameras) distances between each corner seen and where the robot's
    reported motion from the first pose puts it (mm)."""
    x0, y0, a0 = tcps[0]
    out = []
    for pts, (x, y, a) in zip(seen[1:], tcps[1:]):
        t = math.radians(a - a0)
        R = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
        pred = (seen[0] - [x0, y0]) @ R.T + [x, y]
        out.append(np.linalg.norm(pts - pred, axis=1))
    return np.asarray(out) if out else np.zeros((1, seen[0].shape[0]))
