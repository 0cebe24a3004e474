"""The calibration wizard: how an integrator commissions the cell (``cellctl calibrate``).

Per DP camera the mark is the held plate's corner (as in seed 001): the
wizard picks a plate at the feed, teaches the corner templates when they are
missing, then moves the mark through a grid and rotations, fits the
pixel -> base mapping with the rotation centre (:mod:`calib.planar`), shows
the residuals and a verdict, verifies at fresh random poses and writes the
calibration file (:func:`calib.calibfile.save_calibration`, previous kept as
``.bak``).  See docs/WIZARD.md for the sequence and the reasons.

Nothing is written until every step succeeded: Ctrl-C (KeyboardInterrupt)
at any point stops the motion and leaves the previous calibration in place.
The wizard asks before any motion (:class:`Prompter`); ``--auto`` answers
every question with its default.  It never reads the simulated world's
truth: truth errors are added to the summary by the CLI, outside the wizard.
"""

from __future__ import annotations

import logging
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from calib.geometry import Pose, rotate_about_base_z
from controller.config import resolve_path
from controller.errors import CalibrationError, CellError, VisionError

log = logging.getLogger(__name__)


def pose_from_cfg(v) -> Pose:
    """Config pose [x_mm, y_mm, z_mm, rx_deg, ry_deg, rz_deg] (rotation vector in degrees)."""
    return Pose(float(v[0]), float(v[1]), float(v[2]), *[math.radians(float(a)) for a in v[3:6]])


def _shift(p: Pose, dx=0.0, dy=0.0, dz=0.0) -> Pose:
    return Pose(p.x_mm + dx, p.y_mm + dy, p.z_mm + dz, p.rx_rad, p.ry_rad, p.rz_rad)


@dataclass
class WizardSettings:
    """What the wizard does (mm, deg, s); shown to the operator before any motion."""

    grid_n: int = 4                     # grid points per axis
    grid_span_mm: float = 60.0          # largest grid width along each module edge
    inside_margin_mm: float = 4.0       # the mark keeps this far outside the module edges
    probe_mm: float = 3.0               # probe moves that measure the image direction
    coarse_deg: float = 0.5             # first rotations: a rough mark offset
    angles_deg: tuple = (-30.0, -15.0, 15.0, 30.0)   # rotations about the mark
    speed_mm_s: float = 250.0
    accel_mm_s2: float = 2500.0
    settle_s: float = 0.02
    verify_poses: int = 3
    max_rms_mm: float = 0.02            # verdict thresholds
    max_view_mm: float = 0.08
    max_verify_mm: float = 0.05
    outlier_mm: float = 0.1
    min_score: float = 0.5
    margin_px: float = 150.0
    arm_px: float = 300.0
    polarity: str = "ignore_local_polarity"
    seed: int = 1
    grab_timeout_s: float = 5.0
    grab_retries: int = 2
    # drip camera (its position is not in the config: the conveyor field's centre)
    drip_centre_mm: tuple = (650.0, 700.0)
    drip_hold_above_mm: float = 5.0     # the held part this far above its lying height
    drip_grid_n: int = 3
    drip_span_mm: float = 240.0
    drip_angles_deg: tuple = (-60.0, -30.0, 30.0, 60.0)
    drip_outlier_mm: float = 0.5
    drip_max_rms_mm: float = 0.3


class Interrupted(CellError):
    """The operator declined a step."""


class Prompter:
    """Asks the operator; ``auto=True`` answers every question with its default."""

    def __init__(self, auto: bool = False, stream=None, inp=None):
        self.auto = auto
        self.out = stream or sys.stderr
        self.inp = inp or sys.stdin
        self._bar_open = False

    def say(self, text: str) -> None:
        self._end_bar()
        print(text, file=self.out, flush=True)

    def ask(self, question: str, default: bool = True) -> bool:
        self._end_bar()
        hint = "[Y/n]" if default else "[y/N]"
        if self.auto:
            print(f"{question} {hint} -> {'yes' if default else 'no'} (--auto)", file=self.out,
                  flush=True)
            return default
        print(f"{question} {hint} ", end="", file=self.out, flush=True)
        line = self.inp.readline()
        if not line:
            return default
        a = line.strip().lower()
        return default if not a else a in ("y", "yes", "j", "ja")

    def progress(self, label: str, i: int, n: int) -> None:
        width = 24
        k = int(round(width * i / max(n, 1)))
        print(f"\r{label:<18} [{'#' * k}{'.' * (width - k)}] {i}/{n}", end="", file=self.out,
              flush=True)
        self._bar_open = i < n
        if i >= n:
            print(file=self.out, flush=True)

    def _end_bar(self) -> None:
        if self._bar_open:
            print(file=self.out, flush=True)
            self._bar_open = False


@dataclass
class View:
    pixel: tuple[float, float] | None
    pose: Pose
    kind: str
    score: float = 0.0


@dataclass
class CameraResult:
    name: str
    fit: object = None
    views: list = field(default_factory=list)
    verify_mm: list = field(default_factory=list)
    missed: int = 0
    ref_pose: Pose | None = None
    passed: bool = False
    reasons: list = field(default_factory=list)

    def summary(self) -> dict:
        f = self.fit
        out = {"passed": self.passed, "reasons": self.reasons, "views": len(self.views),
               "missed": self.missed, "verify_mm": [round(v, 5) for v in self.verify_mm]}
        if getattr(self, "light_level", None) is not None:
            out.update(light_level=self.light_level, light_reason=self.light_reason)
        if f is not None:
            s = f.summary()
            out.update(rms_mm=s["rms_mm"], max_mm=s["max_mm"], inliers=s["inliers"],
                       rotation_centre_mm=s["rotation_centre_mm"],
                       mark_offset_mm=s["mark_offset_mm"], mirrored=s["mirrored"],
                       mm_per_px=s["mm_per_px"], outliers=s["outliers"],
                       rotation_centre_std_mm=s["rotation_centre_std_mm"])
        return out


class Wizard:
    """Runs the calibration of the cameras of one product.

    Parameters
    ----------
    cfg : dict
        The resolved cell config (real URLs).
    prompter : Prompter
    cameras : list of str, optional
        Camera names to calibrate (default: every camera of the product with role dp).
    output : Path, optional
        Calibration file (default: the product's, else ``cell.calibration``).
    settings : WizardSettings, optional
    product : str, optional
        Product key (default ``dp.product_default``).
    reteach : bool
        Teach the corner templates again even when they exist.
    """

    def __init__(self, cfg: dict, prompter: Prompter, *, cameras=None, output=None,
                 settings: WizardSettings | None = None, product: str | None = None,
                 reteach: bool = False):
        self.cfg, self.p = cfg, prompter
        self.s = settings or WizardSettings()
        self.product = str(product or cfg["dp"]["product_default"])
        prods = cfg["dp"]["products"]
        if self.product not in prods:
            raise CalibrationError(f"product {self.product!r} is not in dp.products "
                                   f"({', '.join(sorted(prods))})")
        self.prod = prods[self.product]
        dp_cams = sorted(self.prod["cameras"])
        drip_cams = [n for n, c in cfg["cameras"].items() if c.get("role") == "drip"]
        chosen = list(cameras) if cameras else dp_cams + drip_cams
        for c in chosen:
            if c not in cfg["cameras"]:
                raise CalibrationError(f"camera {c!r} is not configured in [cameras] (have "
                                       f"{', '.join(sorted(cfg['cameras']))})")
            if c not in dp_cams and c not in drip_cams:
                raise CalibrationError(f"camera {c!r} is neither a DP camera of product "
                                       f"{self.product} ({', '.join(dp_cams)}) nor a drip camera")
        self.cameras = [c for c in chosen if c in dp_cams]
        self.drip_cameras = [c for c in chosen if c in drip_cams]
        self.operator = None
        self.light = None
        rel = self.prod.get("calibration") or cfg["cell"]["calibration"]
        self.output = Path(output) if output else resolve_path(cfg, rel)
        self.reteach = reteach
        self.rng = np.random.default_rng(self.s.seed)
        self.robot = None
        self.devs: dict = {}
        self.target_img: dict = {}
        self.models: dict = {}
        self.vacuum = int(cfg["robot"]["vacuum_do"])
        self.dp = cfg["dp"]
        #: called as ``on_camera_done(name, CameraResult)`` while the plate is still held
        self.on_camera_done = None

    # -- devices -----------------------------------------------------------------------------------
    def open(self) -> None:
        from controller.devices.registry import create_device
        r = self.cfg["robot"]
        self.robot = create_device("robot", r["url"], name="robot", key="robot.url",
                                   workspace_min_mm=r["workspace_min_mm"],
                                   workspace_max_mm=r["workspace_max_mm"])
        self.robot.open()
        for c in self.cameras + self.drip_cameras:
            cam = create_device("camera", self.cfg["cameras"][c]["url"], name=c,
                                key=f"cameras.{c}.url")
            cam.open()
            self.devs[c] = cam
        if self.drip_cameras:
            self.light = create_device("light", self.cfg["light"]["url"], name="light",
                                       key="light.url")
            self.light.open()

    def close(self) -> None:
        for cam in self.devs.values():
            try:
                cam.close()
            except CellError as exc:
                log.warning("closing %s: %s", cam.name, exc)
        self.devs = {}
        if self.light is not None:
            try:
                self.light.close()
            except CellError as exc:
                log.warning("closing the light: %s", exc)
            self.light = None
        if self.robot is not None:
            try:
                self.robot.close()
            except CellError as exc:
                log.warning("closing the robot: %s", exc)
            self.robot = None

    def check_devices(self) -> None:
        from controller.devices.base import RobotState
        st = self.robot.status()
        if st.state in (RobotState.PROTECTIVE_STOP, RobotState.EMERGENCY_STOP,
                        RobotState.DISCONNECTED, RobotState.NOT_READY):
            raise CalibrationError(f"robot is {st.state.value}: clear it before calibrating")
        self.p.say(f"robot: {st.state.value}, TCP {_fmt(st.tcp_pose)}")
        for c, cam in self.devs.items():
            f = cam.grab(self.s.grab_timeout_s)
            self.p.say(f"camera {c}: {f.image.shape[1]}x{f.image.shape[0]} OK")

    def plan_text(self) -> str:
        s = self.s
        lines = [f"Calibration plan, product {self.product} ({self.prod['name']}), cameras "
                 f"{', '.join(self.cameras)} -> {self.output}",
                 f"  home {self.dp['home_pose']}, feed {self.dp['feed_pose']}, inspection "
                 f"{self.dp['inspection_pose']} (mm, rotation vector deg)",
                 f"  pick a plate at the feed (approach {self.dp['approach_mm']} mm), mark = "
                 "its corner seen by each camera",
                 f"  per camera: grid {s.grid_n}x{s.grid_n} over the fixture outside the module "
                 f"corner ({s.inside_margin_mm} mm off its edges, up to {s.grid_span_mm} mm "
                 f"or the image border), rotations +-{s.coarse_deg} "
                 f"deg about the tool, then {list(s.angles_deg)} deg about the mark, "
                 f"{s.verify_poses} verification poses",
                 f"  speed {s.speed_mm_s} mm/s, accel {s.accel_mm_s2} mm/s2; verdict: rms <= "
                 f"{s.max_rms_mm} mm, every view <= {s.max_view_mm} mm, verification <= "
                 f"{s.max_verify_mm} mm"]
        return "\n".join(lines)

    # -- motion --------------------------------------------------------------------------------------
    def move(self, pose: Pose, speed: float | None = None) -> Pose:
        """Move and wait; returns the reported pose.  The driver waits in short Python
        sleeps, so Ctrl-C lands at once and :meth:`run` stops the robot."""
        self.robot.move_l(pose, speed or self.s.speed_mm_s, self.s.accel_mm_s2, asynchronous=True)
        # the driver's own wait budget counts the linear distance only; a pure tool rotation
        # (the drip step turns 60 deg in place) takes longer
        self.robot.wait_motion(60.0)
        if self.s.settle_s:
            time.sleep(self.s.settle_s)
        return self.robot.tcp_pose()

    def grab(self, cam: str):
        """One image; a timeout or a corrupt frame is retried ``grab_retries`` times."""
        from controller.errors import CameraTimeout, FrameError
        for attempt in range(self.s.grab_retries + 1):
            try:
                return self.devs[cam].grab(self.s.grab_timeout_s).image
            except (CameraTimeout, FrameError) as exc:
                if attempt == self.s.grab_retries:
                    raise
                log.warning("%s: %s; grabbing again", cam, exc)

    def pick_plate(self) -> None:
        if self.robot.get_digital_out(self.vacuum):
            if self.p.ask("The vacuum is on: does the gripper hold a plate already?", True):
                return
            raise CalibrationError("vacuum is on but no plate held: switch it off first")
        feed = pose_from_cfg(self.dp["feed_pose"])
        up = _shift(feed, dz=float(self.dp["approach_mm"]))
        if not self.p.ask(f"Pick a plate at the feed {_fmt(feed)}?", True):
            raise Interrupted("the operator declined the plate pick")
        self.move(up)
        self.move(feed, float(self.dp["approach_speed_mm_s"]))
        self.robot.set_digital_out(self.vacuum, True)
        time.sleep(float(self.dp["vacuum_settle_s"]))
        self.move(up, float(self.dp["approach_speed_mm_s"]))

    def return_plate(self) -> None:
        feed = pose_from_cfg(self.dp["feed_pose"])
        up = _shift(feed, dz=float(self.dp["approach_mm"]))
        self.move(up)
        self.move(feed, float(self.dp["approach_speed_mm_s"]))
        self.robot.set_digital_out(self.vacuum, False)
        time.sleep(float(self.dp["vacuum_settle_s"]))
        self.move(up, float(self.dp["approach_speed_mm_s"]))

    # -- templates -----------------------------------------------------------------------------------
    def _model_path(self, cam: str, which: str) -> Path:
        return resolve_path(self.cfg, self.prod["cameras"][cam][f"{which}_model"])

    def _teach(self, cam: str, which: str, img: np.ndarray, guess) -> object:
        from vision.corner import corner_rois, teach_corner
        from vision.model_io import save_corner_model
        path = self._model_path(cam, which)
        self.p.say(f"{cam}: {which} corner found at ({guess.x:.2f}, {guess.y:.2f}) px, "
                   f"arms at {guess.angle_deg:.2f} and {guess.angle_deg + 90:.2f} deg")
        if not self.p.ask(f"Teach the {which} template of {cam} here (-> {path})?", True):
            raise Interrupted(f"the operator declined teaching the {which} template of {cam}")
        shape, surf = corner_rois((guess.x, guess.y), guess.angle_deg,
                                  arm_px=min(self.s.arm_px, max(80.0, guess.arm_px - 20)),
                                  image_shape=img.shape)
        model = teach_corner(img, (guess.x, guess.y), shape, surf, polarity=self.s.polarity)
        path.parent.mkdir(parents=True, exist_ok=True)
        save_corner_model(path, model)
        return model

    def target_model(self, cam: str):
        """Load or teach the module-corner template from the target-only view."""
        from controller.wizard_teach import guess_target_corner
        from vision.model_io import load_corner_model
        path = self._model_path(cam, "target")
        if path.exists() and not self.reteach:
            return load_corner_model(path)
        return self._teach(cam, "target", self.target_img[cam],
                           guess_target_corner(self.target_img[cam]))

    def plate_model(self, cam: str, img: np.ndarray):
        from controller.wizard_teach import guess_plate_corner
        from vision.model_io import load_corner_model
        path = self._model_path(cam, "plate")
        if path.exists() and not self.reteach:
            return load_corner_model(path)
        return self._teach(cam, "plate", img, guess_plate_corner(img, self.target_img[cam]))

    def find(self, cam: str, img: np.ndarray, model, range_deg: float):
        from vision.corner import find_corner
        m = find_corner(model, img, angle_range_deg=(-range_deg, range_deg),
                        min_score=self.s.min_score)
        return None if m is None else m

    # -- one DP camera ---------------------------------------------------------------------------------
    def _locate_rough(self, cam: str, probe_model=None) -> np.ndarray:
        """The plate corner's pixel position, roughly: from the difference against the
        target-only view, or (``probe_model``, taught from the first view) by matching,
        which does not depend on how the plate's outline meets the films."""
        from controller.wizard_teach import guess_plate_corner
        img = self.grab(cam)
        if probe_model is not None:
            from vision.corner import find_corner
            m = find_corner(probe_model, img, angle_range_deg=(-3.0, 3.0), min_score=0.3)
            if m is not None:
                return np.array([m.x, m.y])
        g = guess_plate_corner(img, self.target_img[cam])
        return np.array([g.x, g.y])

    def _probe_model(self, cam: str):
        """A plate template of the first view, kept in memory for the probe moves."""
        from controller.wizard_teach import guess_plate_corner
        from vision.corner import corner_rois, teach_corner
        img = self.grab(cam)
        g = guess_plate_corner(img, self.target_img[cam])
        shape, surf = corner_rois((g.x, g.y), g.angle_deg,
                                  arm_px=min(self.s.arm_px, max(80.0, g.arm_px - 20)),
                                  image_shape=img.shape)
        return teach_corner(img, (g.x, g.y), shape, surf, polarity=self.s.polarity)

    def _first_view(self, cam: str, insp: Pose) -> tuple[Pose, np.ndarray]:
        """Move to the inspection pose and find the plate corner roughly; where its
        outline cannot be read there (the grip offset puts it near the border or over
        a film edge), step around it a few mm until it can.  Returns the pose used
        and the corner's pixel position."""
        step = self.s.probe_mm
        tries = [(0.0, 0.0)] + [(dx * step, dy * step) for dx, dy in
                                ((1, 0), (-1, 0), (0, 1), (0, -1), (2, 0), (-2, 0), (0, 2),
                                 (0, -2), (2, 2), (-2, -2), (2, -2), (-2, 2))]
        last = None
        for dx, dy in tries:
            pose = _shift(insp, dx, dy)
            self.move(pose)
            try:
                return pose, self._locate_rough(cam)
            except VisionError as exc:
                last = exc
                log.info("%s: plate corner not readable at %+.1f, %+.1f mm from the "
                         "inspection pose; stepping on", cam, dx, dy)
        raise CalibrationError(f"{cam}: the plate corner could not be found near the "
                               f"inspection pose ({last}); is the plate held and in view?")

    def calibrate_camera(self, cam: str) -> CameraResult:
        from calib.planar import PlannedPose, fit_planar_mapping, grid_poses, views_from_poses
        from controller.wizard_teach import guess_target_corner
        s, res = self.s, CameraResult(cam)
        insp, px0 = self._first_view(cam, pose_from_cfg(
            self.prod.get("inspection_pose") or self.dp["inspection_pose"]))
        J = np.zeros((2, 2))          # image px per mm of TCP motion, measured by two probes
        probe_model = self._probe_model(cam)
        for k in range(2):
            # probe one way, and the other way when the corner leaves the view or its
            # outline (near the image border) cannot be read
            for step in (s.probe_mm, -s.probe_mm):
                d = [0.0, 0.0]
                d[k] = step
                self.move(_shift(insp, *d))
                try:
                    J[:, k] = (self._locate_rough(cam, probe_model) - px0) / step
                    break
                except VisionError:
                    if step < 0:
                        raise
                    log.info("%s: probe %+.1f mm along %s lost the corner; probing the "
                             "other way", cam, step, "xy"[k])
        if abs(np.linalg.det(J)) < 1e-6:
            raise CalibrationError(f"{cam}: the plate corner does not move in the image when "
                                   "the robot moves (is it the plate that is seen?)")
        px_per_mm = math.sqrt(abs(np.linalg.det(J)))
        grid_px = self._grid_px(cam, guess_target_corner(self.target_img[cam]), px_per_mm)
        offs = np.linalg.solve(J, (grid_px - px0).T).T       # TCP offsets from insp, mm
        poses = [_shift(insp, float(o[0]), float(o[1])) for o in offs]
        mid = int(np.argmin(np.linalg.norm(grid_px - grid_px.mean(0), axis=1)))
        poses.insert(0, poses.pop(mid))                       # the reference view first
        centre = poses[0]
        res.ref_pose = centre
        self.move(centre)
        model = self.plate_model(cam, self.grab(cam))
        plan = [PlannedPose(p, 0.0, "grid") for p in poses]
        plan += [pp for pp in grid_poses(centre, 1.0, 2, angles_deg=(-s.coarse_deg, s.coarse_deg),
                                         rotate_at="centre") if pp.kind == "rotation"]
        views = self._run_views(cam, model, plan, "grid + coarse", res)
        fit1 = self._fit(views, centre, fit_planar_mapping, views_from_poses)
        fine = [pp for pp in grid_poses(centre, 1.0, 2, angles_deg=s.angles_deg,
                                        mark_offset_mm=fit1.mark_offset_mm, rotate_at="centre")
                if pp.kind == "rotation"]
        views += self._run_views(cam, model, fine, "rotations", res)
        res.views = views
        res.fit = self._fit(views, centre, fit_planar_mapping, views_from_poses)
        span = float(np.ptp(offs, axis=0).min())
        self._verify(cam, model, res, span)
        self._verdict(res)
        return res

    def _grid_px(self, cam: str, blm, px_per_mm: float) -> np.ndarray:
        """Mark positions (px) of the grid: the fixture quadrant outside the module corner,
        ``inside_margin_mm`` off the module's edges, up to the image border (less the
        margin) or ``grid_span_mm``."""
        s = self.s
        h, w = self.target_img[cam].shape[:2]
        a = math.radians(blm.angle_deg)
        e1, e2 = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
        c = np.array([blm.x, blm.y])
        lo = s.inside_margin_mm * px_per_mm

        def inside(q):
            return s.margin_px <= q[0] <= w - s.margin_px and s.margin_px <= q[1] <= h - s.margin_px

        hi = [s.grid_span_mm * px_per_mm + lo] * 2
        for k, d in enumerate((e1, e2)):
            while hi[k] > lo + 40 and not inside(c - hi[k] * d - lo * (e2 if k == 0 else e1)):
                hi[k] *= 0.95
        while hi[0] > lo + 40 and not inside(c - hi[0] * e1 - hi[1] * e2):
            hi = [0.95 * hi[0], 0.95 * hi[1]]
        if min(hi) < lo + 40:
            raise CalibrationError(f"{cam}: no room for a calibration grid outside the module "
                                   "corner (is the corner near the image border?)")
        n = max(2, int(s.grid_n))
        return np.array([c - u * e1 - v * e2 for v in np.linspace(lo, hi[1], n)
                         for u in np.linspace(lo, hi[0], n)])

    def _run_views(self, cam, model, plan, label, res) -> list[View]:
        out = []
        rng = max([abs(pp.angle_deg) for pp in plan] + [0.0]) + 3.0
        for i, pp in enumerate(plan):
            self.p.progress(f"{cam} {label}", i, len(plan))
            reported = self.move(pp.pose)
            m = self.find(cam, self.grab(cam), model, rng)
            if m is None:
                res.missed += 1
                log.warning("%s: mark not found at view %d (%s)", cam, i, pp.kind)
                continue
            out.append(View((m.x, m.y), reported, pp.kind, m.score))
        self.p.progress(f"{cam} {label}", len(plan), len(plan))
        return out

    def _fit(self, views, centre, fit_planar_mapping, views_from_poses):
        if len(views) < 4:
            raise CalibrationError(f"only {len(views)} calibration views found the mark; "
                                   "check the template and the lighting")
        xy, ang = views_from_poses([v.pose for v in views], centre)
        ang = np.where(np.abs(ang) < 1e-3, 0.0, ang)
        px = np.array([v.pixel for v in views])
        return fit_planar_mapping(px, xy, ang, threshold_mm=self.s.outlier_mm)

    def _verify(self, cam, model, res, span) -> None:
        from calib.planar import planar_angle_deg
        fit, centre = res.fit, res.ref_pose
        for i in range(self.s.verify_poses):
            self.p.progress(f"{cam} verify", i, self.s.verify_poses)
            dx, dy = self.rng.uniform(-0.4, 0.4, 2) * span
            a = float(self.rng.uniform(-3.0, 3.0))
            mark = fit.predict_mark_base((centre.x_mm, centre.y_mm), 0.0)
            pose = rotate_about_base_z(centre, math.radians(a), mark, dx, dy)
            reported = self.move(pose)
            m = self.find(cam, self.grab(cam), model, abs(a) + 3.0)
            if m is None:
                res.verify_mm.append(float("inf"))
                continue
            ang = planar_angle_deg(reported, centre)
            pred = fit.predict_mark_base((reported.x_mm, reported.y_mm), ang)
            seen = fit.pixel_to_base([m.x, m.y])[0]
            res.verify_mm.append(float(np.linalg.norm(seen - pred)))
        self.p.progress(f"{cam} verify", self.s.verify_poses, self.s.verify_poses)

    def _verdict(self, res: CameraResult) -> None:
        f, s = res.fit, self.s
        if f.rms_mm > s.max_rms_mm:
            res.reasons.append(f"rms {f.rms_mm:.4f} mm > {s.max_rms_mm}")
        if f.max_mm > s.max_view_mm:
            res.reasons.append(f"a view is off by {f.max_mm:.4f} mm > {s.max_view_mm}")
        if res.verify_mm and max(res.verify_mm) > s.max_verify_mm:
            res.reasons.append(f"verification off by {max(res.verify_mm):.4f} mm > "
                               f"{s.max_verify_mm}")
        res.passed = not res.reasons
        o = f.outliers
        self.p.say(f"{res.name}: rms {f.rms_mm:.4f} mm, max {f.max_mm:.4f} mm, "
                   f"{int(f.inliers.sum())}/{f.inliers.size} views inliers"
                   + (f", rejected {[(d['index'], round(d['residual_mm'], 3)) for d in o]}"
                      if o else "")
                   + f", mark offset {np.round(f.mark_offset_mm, 3).tolist()} mm"
                   f" (std {f.rotation_centre_std_mm:.4f}), mirrored {f.mirrored}; verify "
                   f"{[round(v, 4) for v in res.verify_mm]} mm -> "
                   + ("PASS" if res.passed else "FAIL: " + "; ".join(res.reasons)))

    # -- the whole sequence ------------------------------------------------------------------------------
    def run(self) -> dict:
        """Run the wizard; returns the summary (see docs/WIZARD.md).  Writes the file only
        at the end, when every camera passed (or the operator accepts a failed verdict)."""
        t0 = time.monotonic()
        self.open()
        try:
            self.check_devices()
            self.p.say(self.plan_text())
            if not self.p.ask("Start? The robot will move.", True):
                raise Interrupted("the operator did not start the calibration")
            home = pose_from_cfg(self.dp["home_pose"])
            results = {}
            if self.cameras:
                self.move(home)
                for c in self.cameras:
                    self.target_img[c] = self.grab(c)
                    self.target_model(c)
                self.pick_plate()
                for c in self.cameras:
                    results[c] = self.calibrate_camera(c)
                    if self.on_camera_done is not None:
                        self.on_camera_done(c, results[c])
                self.return_plate()
                self.move(home)
            if self.drip_cameras:
                from controller.wizard_drip import Operator, calibrate_drip
                operator = self.operator or Operator(self.p)
                for c in self.drip_cameras:
                    results[c] = calibrate_drip(self, c, operator)
                    if self.on_camera_done is not None:
                        self.on_camera_done(c, results[c])
                self.move(pose_from_cfg(self.cfg["drip"]["home_pose"]))
            passed = all(r.passed for r in results.values())
            written = False
            if passed or self.p.ask("Not every camera passed. Write the calibration anyway?",
                                    False):
                self.save(results)
                written = True
                self.p.say(f"calibration written to {self.output} (previous kept as .bak)")
            else:
                self.p.say(f"calibration NOT written; {self.output} unchanged")
            return {"ok": passed, "written": written, "file": str(self.output),
                    "product": self.product, "wall_s": round(time.monotonic() - t0, 2),
                    "cameras": {c: r.summary() for c, r in results.items()},
                    "_results": results}
        except BaseException:
            self._stop_robot()
            raise
        finally:
            self.close()

    def _stop_robot(self) -> None:
        if self.robot is None:
            return
        try:
            self.robot.stop()
            self.p.say("motion stopped; vacuum left as it is; previous calibration kept")
        except CellError as exc:
            log.warning("stopping the robot: %s", exc)

    def save(self, results: dict) -> None:
        from calib.calibfile import Calibration, dp_camera_from_fit, load_calibration, \
            save_calibration
        cams = {}
        if self.output.exists():
            try:
                cams = dict(load_calibration(self.output).cameras)
            except CalibrationError as exc:
                self.p.say(f"previous calibration unusable ({exc}); writing a new one")
        plane_z = float(pose_from_cfg(self.prod.get("inspection_pose")
                                      or self.dp["inspection_pose"]).z_mm)
        for c, r in results.items():
            scheme = self.cfg["cameras"][c]["url"].split("://", 1)[0]
            if c in self.drip_cameras:
                cams[c] = _drip_calibration(r, {"name": c, "scheme": scheme},
                                            float(self.cfg["drip"]["pick_z_mm"]))
                continue
            cams[c] = dp_camera_from_fit(
                r.fit, device={"name": c, "scheme": scheme}, plane_z_mm=plane_z,
                ref_pose=r.ref_pose,
                extra_residuals={"verify_mm": r.verify_mm, "missed": r.missed,
                                 "passed": r.passed})
        save_calibration(self.output, Calibration(cams, {"name": "robot"}))


def _drip_calibration(r: CameraResult, device: dict, plane_z_mm: float):
    """The drip camera's entry: grasp-point pixel -> base xy on the conveyor plane."""
    from calib.calibfile import CameraCalibration
    f = r.fit
    M = np.vstack([np.asarray(f.A_base_px, float), [0.0, 0.0, 1.0]])
    s = f.summary()
    params = {"plane_z_mm": plane_z_mm, "mark_offset_mm": s["mark_offset_mm"],
              "mm_per_px": s["mm_per_px"], "mirrored": s["mirrored"],
              "light_level": r.light_level, "light_reason": r.light_reason}
    residuals = {k: s[k] for k in ("rms_mm", "max_mm", "inliers", "views", "outliers")}
    residuals["per_view_mm"] = [float(v) for v in f.residuals_mm]
    residuals["passed"] = r.passed
    return CameraCalibration("drip", "affine2d", M, None, params, residuals, device,
                             time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))


def _fmt(p: Pose | None) -> str:
    if p is None:
        return "unknown"
    return (f"({p.x_mm:.1f}, {p.y_mm:.1f}, {p.z_mm:.1f}) mm, rotvec "
            f"({math.degrees(p.rx_rad):.1f}, {math.degrees(p.ry_rad):.1f}, "
            f"{math.degrees(p.rz_rad):.1f}) deg")
