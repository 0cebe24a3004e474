"""Recipe 1: diffuser-plate assembly (seed 001, Sec. 3).

Steps (sub-states of Execute)::

    park -> locate_target -> pick -> to_inspection -> locate_plate
    locate_plate --correct--> align --next--> locate_plate   (the alignment loop)
    locate_plate --aligned--> place -> retreat -> done
    locate_target --ng--> done                               (NG 100, nothing held)
    locate_plate --ng--> return_part -> done                 (NG 101/102: plate back to the feed)

*locate*: both cameras grab (in parallel) and find their corner; pixels go
to the base frame through the calibration; the rigid fit of the product's
corner coordinates gives the pose (:func:`calib.alignment.pose_from_corners`).  A
corner not found, or two corners whose distance disagrees with the product's
geometry by more than ``dp.max_fit_error_mm``, is NG 100 (target) / 101
(plate).  *align*: the correction ``T_target * inv(T_plate)``
(:func:`calib.alignment.correction`; this recipe's policy: rotation about the
plate's centre, then translation) is composed onto the TCP pose and
bounded by the per-move limit and the workspace (fault 7, never sent).
The loop ends when the largest corner residual is within ``dp.tolerance_mm``
and the angle within ``dp.tolerance_deg``; NG 102 when it grows (divergence:
above ``divergence_factor`` x the previous plus the tolerance) or after
``dp.max_iterations`` moves.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from dataclasses import replace

import numpy as np

from calib import alignment as al
from calib.geometry import pose_from_config
from cellctl.errors import CalibrationError, ConfigError, ModelError
from controller.cell.match_pool import MatchPool
from controller.cell.models import ModelCache
from controller.cell.motion import pose_with_z
from controller.cell.recipe import CycleContext, Recipe
from controller.cell.runtime import CycleNg
from controller.config import resolve_path
from vision.corner.window import search_window

log = logging.getLogger(__name__)

NG_TARGET, NG_PART, NG_NOT_CONVERGED = 100, 101, 102
#: the recipe's policy: corrections turn about the plate's centre (origin of the part frame)
PIVOT_PART_MM = (0.0, 0.0)


class DpRecipe(Recipe):
    NAME = "dp"
    NUMBER = 1
    STEPS = ("park", "locate_target", "pick", "to_inspection", "locate_plate", "align",
             "place", "retreat", "return_part", "done")
    TRANSITIONS = [
        {"trigger": "next", "source": "park", "dest": "locate_target"},
        {"trigger": "next", "source": "locate_target", "dest": "pick"},
        {"trigger": "ng", "source": "locate_target", "dest": "done"},
        {"trigger": "next", "source": "pick", "dest": "to_inspection"},
        {"trigger": "next", "source": "to_inspection", "dest": "locate_plate"},
        {"trigger": "correct", "source": "locate_plate", "dest": "align"},
        {"trigger": "aligned", "source": "locate_plate", "dest": "place"},
        {"trigger": "ng", "source": "locate_plate", "dest": "return_part"},
        {"trigger": "next", "source": "align", "dest": "locate_plate"},
        {"trigger": "next", "source": "place", "dest": "retreat"},
        {"trigger": "next", "source": "retreat", "dest": "done"},
        {"trigger": "next", "source": "return_part", "dest": "done"},
    ]

    def __init__(self, models: ModelCache | None = None):
        super().__init__()
        self.models = models or ModelCache()
        self._pool: MatchPool | None = None

    def matcher(self, cfg: dict) -> MatchPool:
        """The corner-match workers (started on first use, see :mod:`match_pool`)."""
        n = int(cfg["dp"]["match_workers"])
        if self._pool is None or self._pool.workers != n:
            if self._pool is not None:
                self._pool.close()
            self._pool = MatchPool(n)
        return self._pool

    def warm_up(self, cfg: dict) -> None:
        """Start the corner-match workers (they get ready in the background, ~1 s each)."""
        self.matcher(cfg).start()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.close()

    # -- products ----------------------------------------------------------------------------
    def product_key(self, cfg: dict, product: int) -> str:
        key = str(cfg["dp"]["product_default"]) if int(product) == 0 else str(int(product))
        if key not in cfg["dp"]["products"]:
            raise KeyError(product)
        return key

    def known_products(self, cfg: dict) -> list[str]:
        return ["0"] + sorted(cfg["dp"]["products"])

    def calibration_path(self, cfg: dict, product: str, store):
        return store.path_for(cfg["dp"]["products"][product].get("calibration", ""))

    def not_ready(self, cfg: dict, product: str) -> CycleNg | None:
        """NG 100 (target model) / 101 (plate model) when a model of ``product`` is not
        taught ("not taught: product 2 (teach with ...)") or does not load."""
        pc = cfg["dp"]["products"][product]
        missing = []
        for cam, cc in sorted(pc["cameras"].items()):
            for which, code in (("target_model", NG_TARGET), ("plate_model", NG_PART)):
                try:
                    self.models.corner(cfg, cc[which])
                except ModelError as exc:
                    if resolve_path(cfg, cc[which]).exists():     # there but damaged
                        return CycleNg(code, f"product {product} not ready: {exc}")
                    missing.append(code)
        if not missing:
            return None
        return CycleNg(min(missing), f"not taught: product {product} ({pc['name']}) (teach "
                                     f"with `cellctl calibrate --product {product}`)")

    def prepare(self, cfg: dict) -> list[str]:
        """Check every product (ConfigError); returns the models that do not load yet."""
        if not cfg["dp"]["products"]:
            raise ConfigError("no products configured", key="dp.products")
        for key, pc in cfg["dp"]["products"].items():
            if len(pc["cameras"]) < 2:
                raise ConfigError("a product needs two cameras (two corners)",
                                  key=f"dp.products.{key}.cameras")
            for cam, cc in pc["cameras"].items():
                if cam not in cfg["cameras"]:
                    raise ConfigError(f"camera {cam!r} is not configured in [cameras]",
                                      key=f"dp.products.{key}.cameras.{cam}")
        problems = []
        for key, pc in cfg["dp"]["products"].items():
            for cam, cc in pc["cameras"].items():
                for which in ("plate_model", "target_model"):
                    try:
                        self.models.corner(cfg, cc[which])
                    except ModelError as exc:
                        problems.append(f"dp product {key}: {exc}")
        return problems

    # -- helpers ---------------------------------------------------------------------------------
    def _product(self, ctx: CycleContext) -> dict:
        return ctx.cfg["dp"]["products"][ctx.product]

    def _window(self, ctx: CycleContext, cam: str, model, expected_mm, radius_mm: float,
                shape) -> tuple[int, int, int, int]:
        """Search window (x0, y0, x1, y1) px: the template around every corner position
        within ``radius_mm`` of ``expected_mm`` (base xy), rotated by the search range."""
        cal = ctx.calibration
        u, v = cal.base_to_pixel(cam, float(expected_mm[0]), float(expected_mm[1]))
        A = np.asarray(cal.camera(cam).matrix_base_px, float)[:2, :2]
        r_px = radius_mm / math.sqrt(abs(float(np.linalg.det(A))))
        return search_window(model, (u, v), r_px, float(ctx.cfg["dp"]["search_angle_deg"]),
                             shape)

    def _locate(self, ctx: CycleContext, which: str, step: str, iteration: int, expected,
                radius_mm: float, coarse: bool = False, fast: bool = False):
        """Find ``which`` ("plate"/"target") corners in all cameras -> (pose, fit_err, base pts).

        ``expected``: PlanarPose whose corners (the product's ``{which}_corner_mm``) say
        where to search, +- ``radius_mm``.  ``coarse``: the match angles' agreement is not
        required (the pose comes from the corner positions; see :meth:`do_locate_plate`);
        ``ctx.state["spread_ok"]`` says whether it held.  ``fast``: search from one pyramid
        level more (``dp.first_search_min_radius_px``).
        """
        dp, pc = ctx.cfg["dp"], self._product(ctx)
        pool = self.matcher(ctx.cfg)
        cams = list(pc["cameras"])
        a = float(dp["search_angle_deg"])
        # the target is its back plate's corner: located on that outline alone (the films'
        # edges and textures inside the taught ROI differ on every module)
        band = float(dp["target_outline_px"]) if which == "target" else 0.0
        if band > 0:
            models = {c: self.models.corner_outline(ctx.cfg, pc["cameras"][c][f"{which}_model"],
                                                    band) for c in cams}
        else:
            models = {c: self.models.corner(ctx.cfg, pc["cameras"][c][f"{which}_model"])
                      for c in cams}
        lam = 1.0 if band > 0 else None
        code = NG_PART if which == "plate" else NG_TARGET

        k = max(1, int(dp["candidates"]))

        def find(name, frame):
            img = frame.image
            corner = pc["cameras"][name][f"{which}_corner_mm"]
            exp = expected.apply([corner])[0]
            x0, y0, x1, y1 = self._window(ctx, name, models[name], exp, radius_mm, img.shape)
            windows[name] = [int(x0), int(y0), int(x1), int(y1)]
            if x1 - x0 < 16 or y1 - y0 < 16:
                return []
            roi = np.ascontiguousarray(img[y0:y1, x0:x1])
            # the first plate locate searches the whole field for a corner whose pose only
            # has to be near (it is located again after the correction): one pyramid level
            # more, a third of the time (docs/CONTROLLER.md, "Vision time")
            levels = models[name].auto_levels(roi.shape, min_radius_px=float(
                dp["first_search_min_radius_px"])) if fast else None
            t_match = time.perf_counter()
            ms, cpu_s = pool.find_corners(models[name], roi, angle_range_deg=(-a, a),
                                          min_score=float(dp["min_score"]), max_matches=k,
                                          lambda_=lam, num_levels=levels)
            match_t[name] = (t_match, time.perf_counter(), cpu_s)
            return [replace(m, x=m.x + x0, y=m.y + y0) for m in ms]

        match_t: dict[str, tuple[float, float, float]] = {}
        windows: dict[str, list[int]] = {}
        t0 = time.perf_counter()
        res = ctx.cameras.grab_and(cams, find, ctx.token)
        t1 = time.perf_counter()
        local = [pc["cameras"][cam][f"{which}_corner_mm"] for cam in cams]
        cands = {}
        for cam in cams:
            frame, matches = res[cam]
            ctx.frames[cam] = frame
            cands[cam] = [(m, ctx.calibration.pixel_to_base(cam, m.x, m.y)) for m in matches]
        missing = [cam for cam in cams if not cands[cam]]
        # the combination of candidates (one per camera) that fits the product's geometry
        # best; a false match (a film corner) rarely agrees with the other camera's corner
        # each camera's match angle, turned into the base frame (a mirrored image turns
        # the other way), is the part's rotation since teaching: equal for a rigid part
        sense = {c: -math.copysign(1.0, float(np.linalg.det(np.asarray(
            ctx.calibration.camera(c).matrix_base_px, float)[:2, :2]))) for c in cams}
        max_fit, max_spread = float(dp["max_fit_error_mm"]), float(dp["max_angle_spread_deg"])
        best = (None, None, float("inf"), (), 0.0)
        for combo in itertools.product(*(cands[c] for c in cams)):
            fit = al.pose_from_corners(local, [b for _, b in combo], tolerance_mm=max_fit)
            pose, err = fit.pose, fit.max_residual_mm
            turns = [sense[c] * m.angle_deg for c, (m, _) in zip(cams, combo)]
            spread = max(turns) - min(turns)
            ok = err <= max_fit and (spread <= max_spread or coarse)
            key = (not ok, spread > max_spread, -min(m.score for m, _ in combo) if ok
                   else err + spread)
            if best[0] is None or key < best[0]:
                best = (key, pose, err, combo, spread)
        _, pose, err, combo, spread = best
        # vision = matching both cameras (in parallel: first match start to last match end)
        # + choosing the pose; the grab (image acquisition: the simulated camera's render)
        # is reported apart, as a vision system reports its inspection time
        t2 = time.perf_counter()
        starts = [v[0] for v in match_t.values()] or [t1]
        vis_ms = ((max([v[1] for v in match_t.values()] or [t1]) - min(starts)) + (t2 - t1)) * 1e3
        grab_ms = (min(starts) - t0) * 1e3
        ctx.outcome.vision_ms += vis_ms
        ex = ctx.outcome.extra
        ex.setdefault("vision_ms_per_locate", []).append(round(vis_ms, 2))
        ex.setdefault("grab_ms_per_locate", []).append(round(grab_ms, 2))
        ex.setdefault("locate_ms", []).append(round((t2 - t0) * 1e3, 2))
        # which locate: "target", "plate 0" (the first, over the whole field) or "plate N"
        # (after correction N: the alignment iterations)
        ex.setdefault("locate_what", []).append(which if which == "target"
                                                else f"{which} {iteration}")
        # CPU time of the slower camera's match (in its worker): what the wall time would
        # be with a core per camera and nothing else running
        ex.setdefault("vision_cpu_ms_per_locate", []).append(
            round(max([v[2] for v in match_t.values()] or [0.0]) * 1e3, 2))
        views = {cam: _overlay(step, iteration, which, windows.get(cam), cands[cam],
                               combo[i][0] if combo else None)
                 for i, cam in enumerate(cams)}
        ctx.state["views"] = {cam: (res[cam][0], views[cam]) for cam in cams}
        if missing or err > max_fit or (spread > max_spread and not coarse):
            why = (f"{which} corner not found" if missing else
                   f"{which} corners off the product geometry" if err > max_fit else
                   f"{which} corners disagree on the rotation by {spread:.2f} deg")
            for cam in cams:
                views[cam].update(ok=False, message=why)
        for cam in cams:
            ctx.publish(cam, res[cam][0], views[cam])
        if missing:
            if ctx.recorder:
                for cam in missing:
                    ctx.recorder.detection(step, iteration, cam, float("nan"), float("nan"),
                                           float("nan"), 0.0)
            raise CycleNg(code, f"{which} corner not found by camera {missing[0]}")
        for cam, (m, (x_mm, y_mm)) in zip(cams, combo):
            if ctx.recorder:
                ctx.recorder.detection(step, iteration, cam, m.x, m.y, m.angle_deg, m.score,
                                       x_mm, y_mm)
        if err > max_fit:
            raise CycleNg(code, f"{which} corners {2 * err:.2f} mm off the product geometry "
                                f"(wrong product or a false match)")
        ctx.state["spread_ok"] = spread <= max_spread
        if spread > max_spread and coarse:
            log.info("%s corners: match angles disagree by %.2f deg (an edge of the part along "
                     "another edge, e.g. the module's); pose taken from the corner positions, "
                     "checked again after the correction", which, spread)
        elif spread > max_spread:
            raise CycleNg(code, f"{which} corners disagree on the part's rotation by "
                                f"{spread:.2f} deg (a false match)")
        return pose, err, np.asarray([b for _, b in combo])

    def _speeds(self, ctx):
        dp = ctx.cfg["dp"]
        return float(dp["speed_mm_s"]), float(dp["accel_mm_s2"]), float(dp["approach_speed_mm_s"])

    # -- steps -------------------------------------------------------------------------------------
    def do_park(self, ctx: CycleContext) -> str:
        v, a, va = self._speeds(ctx)
        home = pose_from_config(ctx.cfg["dp"]["home_pose"])
        ctx.motion.transfer(home, home.z_mm, v, a, va, what="park")
        ctx.state.update(iterations=0, history=[], holding=False)
        return "next"

    def do_locate_target(self, ctx: CycleContext) -> str:
        insp = pose_from_config(self._product(ctx)["inspection_pose"]
                                or ctx.cfg["dp"]["inspection_pose"])
        nominal = al.PlanarPose(insp.x_mm, insp.y_mm, 0.0)
        target, err, base = self._locate(ctx, "target", "locate_target", 0, nominal,
                                         float(ctx.cfg["dp"]["search_radius_mm"]))
        ctx.state["target"] = target
        ctx.outcome.extra["target_pose"] = [target.x_mm, target.y_mm, target.theta_deg]
        return "next"

    def do_pick(self, ctx: CycleContext) -> str:
        dp = ctx.cfg["dp"]
        v, a, va = self._speeds(ctx)
        feed = pose_from_config(dp["feed_pose"])
        above = pose_with_z(feed, feed.z_mm + float(dp["approach_mm"]))
        ctx.motion.transfer(above, above.z_mm, v, a, va, what="to feed")
        ctx.motion.move_l(feed, va, a, what="descend to plate")
        ctx.motion.vacuum(True, float(dp["vacuum_settle_s"]))
        ctx.state["holding"] = True
        ctx.motion.move_l(above, va, a, what="lift plate")
        return "next"

    def _inspection_pose(self, ctx: CycleContext):
        dp, pc = ctx.cfg["dp"], self._product(ctx)
        insp = pose_from_config(pc["inspection_pose"] or dp["inspection_pose"])
        if dp["inspection_follows_target"] and "target" in ctx.state:
            nominal = al.PlanarPose(insp.x_mm, insp.y_mm, 0.0)
            shifted = al.apply_correction(insp, al.correction(
                nominal, ctx.state["target"], pivot_part_xy_mm=PIVOT_PART_MM))
            ctx.motion.check_correction(insp, shifted, "target offset from nominal")
            insp = shifted
        return insp

    def do_to_inspection(self, ctx: CycleContext) -> str:
        v, a, va = self._speeds(ctx)
        insp = self._inspection_pose(ctx)
        ctx.motion.transfer(insp, insp.z_mm + float(ctx.cfg["dp"]["approach_mm"]), v, a, va,
                            what="to inspection")
        return "next"

    def do_locate_plate(self, ctx: CycleContext) -> str:
        dp = ctx.cfg["dp"]
        pc = self._product(ctx)
        it = ctx.state["iterations"]
        radius = float(dp["first_search_radius_mm"] if it == 0 else dp["search_radius_mm"])
        # the first locate only has to bring the plate near its goal: where the grip offset
        # lays a plate edge along an edge of the module, that camera's match angle is pulled
        # toward the module's edge while its corner position still fits the geometry; the
        # pose comes from the positions, and the locate after the correction (plate at its
        # goal, its edges 5 mm from the module's) must pass the angle check
        def locate(fast=False):
            return self._locate(ctx, "plate", "locate_plate", it, ctx.state["target"], radius,
                                coarse=(it == 0), fast=fast)
        if it == 0:
            # over the whole field, first from one pyramid level more (a third of the
            # time); where that finds no corner pair fitting the product, at the usual
            # levels (docs/CONTROLLER.md, "Vision time")
            try:
                plate, err, base = locate(fast=True)
            except CycleNg as ng:
                log.info("plate's first locate from the coarser level: %s; searching at the "
                         "usual levels", ng.message)
                ctx.outcome.extra["first_locate_retries"] = \
                    ctx.outcome.extra.get("first_locate_retries", 0) + 1
                plate, err, base = locate()
        else:
            plate, err, base = locate()
        corners = [c["plate_corner_mm"] for c in pc["cameras"].values()]
        r = al.residual(plate, ctx.state["target"], corners)
        self._publish_goal(ctx, r)
        ctx.state["plate"] = plate
        hist = ctx.state["history"]
        hist.append(r)
        c = al.correction(plate, ctx.state["target"], pivot_part_xy_mm=PIVOT_PART_MM)
        if ctx.recorder:
            ctx.recorder.iteration(it, r.mm, r.deg, c.dx_mm, c.dy_mm, c.dtheta_deg)
        o = ctx.outcome
        o.iterations, o.residual_mm, o.residual_deg = it, r.mm, r.deg
        o.x_mm, o.y_mm, o.theta_deg = plate.x_mm, plate.y_mm, plate.theta_deg
        o.extra.setdefault("residuals", []).append([round(r.mm, 5), round(r.deg, 6)])
        if r.mm <= float(dp["tolerance_mm"]) and r.deg <= float(dp["tolerance_deg"]) \
                and ctx.state.get("spread_ok", True):
            return "aligned"
        if len(hist) >= 2 and r.mm > float(dp["divergence_factor"]) * hist[-2].mm \
                + float(dp["tolerance_mm"]):
            raise CycleNg(NG_NOT_CONVERGED, f"alignment diverges: residual {hist[-2].mm:.3f} -> "
                                            f"{r.mm:.3f} mm")
        if it >= int(dp["max_iterations"]):
            raise CycleNg(NG_NOT_CONVERGED, f"not within {dp['tolerance_mm']} mm / "
                                            f"{dp['tolerance_deg']} deg after {it} moves "
                                            f"(residual {r.mm:.3f} mm, {r.deg:.4f} deg)")
        return "correct"

    def _publish_goal(self, ctx: CycleContext, r) -> None:
        """The plate's views again with where each corner must go and the residual."""
        pc, goal = self._product(ctx), ctx.state["target"]
        for cam, (frame, view) in ctx.state.get("views", {}).items():
            gx, gy = goal.apply([pc["cameras"][cam]["plate_corner_mm"]])[0]
            try:
                u, v = ctx.calibration.base_to_pixel(cam, float(gx), float(gy))
            except (CalibrationError, ValueError, np.linalg.LinAlgError):
                continue           # a display detail: never fail a cycle over it
            view.update(goal_px=[round(u, 2), round(v, 2)], residual_mm=round(r.mm, 5),
                        residual_deg=round(r.deg, 5))
            ctx.publish(cam, frame, view)

    def do_align(self, ctx: CycleContext) -> str:
        dp = ctx.cfg["dp"]
        v, a, va = self._speeds(ctx)
        c = al.correction(ctx.state["plate"], ctx.state["target"], pivot_part_xy_mm=PIVOT_PART_MM)
        tcp = ctx.motion.tcp()
        goal = al.apply_correction(tcp, c)
        n = ctx.state["iterations"] + 1
        ctx.motion.move_l(goal, va, a, correction_from=tcp, what=f"alignment move {n}")
        ctx.state["iterations"] = n
        ctx.motion.dwell(float(dp["settle_s"]))
        return "next"

    def do_place(self, ctx: CycleContext) -> str:
        dp = ctx.cfg["dp"]
        v, a, va = self._speeds(ctx)
        tcp = ctx.motion.tcp()
        down = pose_with_z(tcp, tcp.z_mm - float(dp["place_drop_mm"]))
        ctx.motion.move_l(down, va, a, what="place descend")
        ctx.motion.vacuum(False, float(dp["vacuum_settle_s"]))
        ctx.state["holding"] = False
        ctx.motion.move_l(pose_with_z(down, down.z_mm + float(dp["approach_mm"])), va, a,
                          what="retract")
        return "next"

    def do_retreat(self, ctx: CycleContext) -> str:
        v, a, va = self._speeds(ctx)
        home = pose_from_config(ctx.cfg["dp"]["home_pose"])
        ctx.motion.transfer(home, home.z_mm, v, a, va, what="retreat")
        return "next"

    def do_return_part(self, ctx: CycleContext) -> str:
        if ctx.state.get("holding"):
            self.return_held_part(ctx)
        else:
            self.do_retreat(ctx)
        return "next"

    def return_held_part(self, ctx: CycleContext) -> None:
        """NG or reset with a plate in the gripper: put it back on the feed, then park."""
        dp = ctx.cfg["dp"]
        v, a, va = self._speeds(ctx)
        tcp = ctx.motion.tcp()
        wmax_z = float(ctx.cfg["robot"]["workspace_max_mm"][2])
        ctx.motion.move_l(pose_with_z(tcp, min(tcp.z_mm + float(dp["approach_mm"]), wmax_z)),
                          va, a, what="lift held plate")
        feed = pose_from_config(dp["feed_pose"])
        above = pose_with_z(feed, feed.z_mm + float(dp["approach_mm"]))
        ctx.motion.transfer(above, above.z_mm, v, a, va, what="return plate to feed")
        ctx.motion.move_l(feed, va, a, what="lower plate on feed")
        ctx.motion.vacuum(False, float(dp["vacuum_settle_s"]))
        ctx.state["holding"] = False
        ctx.motion.move_l(above, va, a, what="leave feed")
        self.do_retreat(ctx)


def _overlay(step: str, iteration: int, which: str, window, cands, chosen) -> dict:
    """What one DP camera's locate found, for the observers (frame pixels, x right,
    y down; a positive angle turns +x toward +y)."""
    def m(match):
        return {"x_px": round(float(match.x), 2), "y_px": round(float(match.y), 2),
                "angle_deg": round(float(match.angle_deg), 3),
                "score": round(float(match.score), 4)}
    return {"recipe": "dp", "step": step, "iteration": int(iteration), "what": which,
            "window_px": window, "candidates": [m(c) for c, _ in cands],
            "found": m(chosen) if chosen is not None and any(c is chosen for c, _ in cands)
            else None, "ok": True, "message": ""}
