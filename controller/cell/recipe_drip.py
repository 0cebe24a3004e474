"""Recipe 2: drip-chamber pick (seed 000).

Steps (sub-states of Execute)::

    park -> light -> grab -> judge -> pick -> place -> retreat -> done
    judge --ng--> done        (NG 103 nothing pickable, NG 104 only scrap)

*judge*: :func:`vision.drip.judge_drip` locates every part and judges its
layer; the part picked is the first of :func:`vision.drip.pick_order`
(upper, non-scrap, best judged) that also passes ``drip.min_score`` and
``drip.max_bend_deg``.  *pick*: the grasp pixel goes to the base frame by
the calibration's drip mapping (``Calibration.drip_pixel_to_base``); the
part's image axis is mapped through the same calibration (two points along
it), so the tool turns by the part's *base-frame* angle: the tool-down
reference pose is rotated about base z (a composed transform) by that angle
plus ``drip.grasp_rz_offset_deg``.
"""

from __future__ import annotations

import logging
import math
import time

from calib.alignment import wrap_deg
from calib.geometry import pose_from_config, rotate_about_base_z
from cellctl.errors import ConfigError, ModelError
from controller.cell.models import ModelCache
from controller.cell.motion import pose_with_z
from controller.cell.recipe import CycleContext, Recipe
from controller.cell.runtime import CycleNg
from controller.config import resolve_path

log = logging.getLogger(__name__)

NG_NONE, NG_SCRAP = 103, 104


class DripRecipe(Recipe):
    NAME = "drip"
    NUMBER = 2
    STEPS = ("park", "light", "grab", "judge", "pick", "place", "retreat", "done")
    TRANSITIONS = [
        {"trigger": "next", "source": "park", "dest": "light"},
        {"trigger": "next", "source": "light", "dest": "grab"},
        {"trigger": "next", "source": "grab", "dest": "judge"},
        {"trigger": "next", "source": "judge", "dest": "pick"},
        {"trigger": "ng", "source": "judge", "dest": "done"},
        {"trigger": "next", "source": "pick", "dest": "place"},
        {"trigger": "next", "source": "place", "dest": "retreat"},
        {"trigger": "next", "source": "retreat", "dest": "done"},
    ]
    #: PLC PRODUCT numbers accepted (one variant: 0 = default, 1)
    PRODUCTS = (0, 1)

    def __init__(self, models: ModelCache | None = None):
        super().__init__()
        self.models = models or ModelCache()

    def product_key(self, cfg: dict, product: int) -> str:
        if int(product) not in self.PRODUCTS:
            raise KeyError(product)
        return "default"

    def known_products(self, cfg: dict) -> list[str]:
        return [str(p) for p in self.PRODUCTS]

    def not_ready(self, cfg: dict, product: str) -> CycleNg | None:
        """NG 103 when the drip template is not taught or does not load."""
        try:
            self.models.drip(cfg, cfg["drip"]["model"])
        except ModelError as exc:
            if resolve_path(cfg, cfg["drip"]["model"]).exists():
                return CycleNg(NG_NONE, f"drip not ready: {exc}")
            cam = cfg["drip"]["camera"]
            return CycleNg(NG_NONE, f"not taught: the drip template (teach with `cellctl "
                                    f"calibrate --camera {cam}` or `cellctl vision teach-drip`)")
        return None

    def prepare(self, cfg: dict) -> list[str]:
        """Check the config (ConfigError); returns the model problems (loaded per cycle)."""
        cam = cfg["drip"]["camera"]
        if cam not in cfg["cameras"]:
            raise ConfigError(f"camera {cam!r} is not configured in [cameras]", key="drip.camera")
        try:
            self.models.drip(cfg, cfg["drip"]["model"])
        except ModelError as exc:
            return [f"drip: {exc}"]
        return []

    def _speeds(self, ctx):
        d = ctx.cfg["drip"]
        return float(d["speed_mm_s"]), float(d["accel_mm_s2"]), float(d["approach_speed_mm_s"])

    # -- steps ---------------------------------------------------------------------------
    def do_park(self, ctx: CycleContext) -> str:
        v, a, va = self._speeds(ctx)
        home = pose_from_config(ctx.cfg["drip"]["home_pose"])
        ctx.motion.transfer(home, home.z_mm, v, a, va, what="park")
        return "next"

    def do_light(self, ctx: CycleContext) -> str:
        d = ctx.cfg["drip"]
        if ctx.light is not None:
            ctx.light.set_level(int(d["light_channel"]), int(d["light_level"]))
        ctx.motion.dwell(float(d["light_settle_s"]))
        return "next"

    def do_grab(self, ctx: CycleContext) -> str:
        cam = ctx.cfg["drip"]["camera"]
        t0 = time.perf_counter()
        ctx.frames[cam] = ctx.cameras.grab(cam, ctx.token)
        ctx.outcome.vision_ms += (time.perf_counter() - t0) * 1000.0
        return "next"

    def do_judge(self, ctx: CycleContext) -> str:
        from vision.drip import judge_drip, pick_order
        d = ctx.cfg["drip"]
        cam = d["camera"]
        model = self.models.drip(ctx.cfg, d["model"])
        t0 = time.perf_counter()
        res = judge_drip(model, ctx.frames[cam].image, judge=d["judge"])
        ctx.outcome.vision_ms += (time.perf_counter() - t0) * 1000.0
        parts = res.parts
        ctx.outcome.parts_found = len(parts)
        ctx.outcome.parts_upper = sum(p.layer == "upper" for p in parts)
        for p in parts:
            if ctx.recorder:
                ctx.recorder.detection("judge", 0, cam, p.x, p.y, p.angle_deg, p.score)
        max_bend = float(d["max_bend_deg"])

        def usable(p):
            return p.score >= float(d["min_score"]) and not (max_bend and abs(p.bend_deg) > max_bend)

        order = [p for p in pick_order(res) if usable(p)]
        ctx.publish(cam, ctx.frames[cam], _overlay(model, res, order))
        if not order:
            upper = [p for p in parts if p.layer == "upper" and p.score >= float(d["min_score"])]
            if upper:
                raise CycleNg(NG_SCRAP, f"{len(upper)} upper part(s), all scrap (deformed)")
            raise CycleNg(NG_NONE, f"no pickable part ({len(parts)} found, "
                                   f"{ctx.outcome.parts_upper} upper"
                                   + (f"; image flags {', '.join(res.flags)}" if res.flags else "")
                                   + ")")
        ctx.state["part"] = order[0]
        return "next"

    def _grasp_pose(self, ctx: CycleContext):
        d = ctx.cfg["drip"]
        p = ctx.state["part"]
        cal = ctx.calibration
        cam = d["camera"]
        x_mm, y_mm = cal.drip_pixel_to_base(p.x, p.y, cam)
        a = math.radians(p.angle_deg)
        x2, y2 = cal.drip_pixel_to_base(p.x + 20.0 * math.cos(a), p.y + 20.0 * math.sin(a), cam)
        base_angle = math.degrees(math.atan2(y2 - y_mm, x2 - x_mm))
        ref = pose_from_config(d["home_pose"])
        ref = type(ref)(x_mm, y_mm, float(d["pick_z_mm"]), ref.rx_rad, ref.ry_rad, ref.rz_rad)
        turn = wrap_deg(base_angle + float(d["grasp_rz_offset_deg"]))
        # a suction grasp is symmetric under a half turn: take the smaller tool rotation
        if turn > 90.0:
            turn -= 180.0
        elif turn < -90.0:
            turn += 180.0
        pose = rotate_about_base_z(ref, math.radians(turn), (x_mm, y_mm))
        return pose, base_angle

    def do_pick(self, ctx: CycleContext) -> str:
        d = ctx.cfg["drip"]
        v, a, va = self._speeds(ctx)
        grasp, base_angle = self._grasp_pose(ctx)
        above = pose_with_z(grasp, grasp.z_mm + float(d["pick_approach_mm"]))
        ctx.motion.transfer(above, above.z_mm, v, a, va, what="to part")
        ctx.motion.move_l(grasp, va, a, what="descend to part")
        ctx.motion.vacuum(True, float(d["vacuum_settle_s"]))
        ctx.motion.move_l(above, va, a, what="lift part")
        o = ctx.outcome
        o.x_mm, o.y_mm, o.theta_deg = grasp.x_mm, grasp.y_mm, base_angle
        return "next"

    def do_place(self, ctx: CycleContext) -> str:
        self._place(ctx)
        return "next"

    def _place(self, ctx: CycleContext) -> None:
        d = ctx.cfg["drip"]
        v, a, va = self._speeds(ctx)
        place = pose_from_config(d["place_pose"])
        above = pose_with_z(place, place.z_mm + float(d["pick_approach_mm"]))
        ctx.motion.transfer(above, above.z_mm, v, a, va, what="to output")
        ctx.motion.move_l(place, va, a, what="lower part")
        ctx.motion.vacuum(False, float(d["vacuum_settle_s"]))
        ctx.motion.move_l(above, va, a, what="leave output")

    def do_retreat(self, ctx: CycleContext) -> str:
        return self.do_park(ctx)

    def return_held_part(self, ctx: CycleContext) -> None:
        """Reset with a part in the gripper: lift, release it at the output, park."""
        v, a, va = self._speeds(ctx)
        tcp = ctx.motion.tcp()
        wmax_z = float(ctx.cfg["robot"]["workspace_max_mm"][2])
        ctx.motion.move_l(pose_with_z(tcp, min(tcp.z_mm + float(ctx.cfg["drip"]["pick_approach_mm"]),
                                               wmax_z)), va, a, what="lift held part")
        self._place(ctx)
        self.do_park(ctx)


def _overlay(model, res, order) -> dict:
    """Every located part for the observers: its outline (the taught footprint at the
    part's pose, image px, x right, y down, a positive angle turning +x toward +y), its
    layer (upper / lower / scrap) and its place in the pick order (1 = picked)."""
    from vision.drip.locate import transform
    fp = model.footprint.astype(float)
    step = max(1, len(fp) // 48)
    rank = {id(p): i + 1 for i, p in enumerate(order)}
    parts = []
    for p in res.parts:
        outline = transform(fp[::step], (p.x, p.y, p.angle_deg))
        parts.append({"x_px": round(p.x, 1), "y_px": round(p.y, 1),
                      "angle_deg": round(p.angle_deg, 2),
                      "layer": "scrap" if p.scrap else p.layer, "score": round(p.score, 3),
                      "order": rank.get(id(p)),
                      "outline_px": [[round(float(x), 1), round(float(y), 1)]
                                     for x, y in outline]})
    return {"recipe": "drip", "step": "judge", "parts": parts, "flags": list(res.flags),
            "ok": bool(order), "message": "" if order else "no pickable part"}
