"""Ground truth of the simulated cell: parts, gripper, cameras (pure numpy, no sockets).

The world knows where everything truly is.  It is driven by the robot's *true*
TCP pose and digital outputs (fed in by :mod:`mocks.world_server`, which polls
the UR emulator's side channel), never by what the controller believes.

Frames and units
----------------
* Base frame of the robot, millimetres, in-plane angles in degrees or radians
  as named; a positive in-plane angle turns base +x toward +y.
* Image frame: pixels, x right, y down, pixel centres at integers; a positive
  image angle turns +x toward +y.
* A part frame (plate, target) has its origin at the part centre, x along the
  length; ``plate_corner_mm`` / ``target_corner_mm`` of the config are in it.

Cameras are orthographic (telecentric) onto the working plane, with a radial
lens distortion applied to the rendered image by ``cv2.remap``: the true
mapping of a detected (distorted) pixel is ``undistort`` then the linear map.
A normal camera looking down has a base->image determinant < 0 (image y down);
``mirrored=True`` flips the image x axis as well (a mirror in the optical path
or a flipped sensor read-out), giving a determinant > 0.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import zlib
from dataclasses import dataclass, field

import cv2
import numpy as np

from calib.geometry import Pose
from mocks.world_geometry import (IMAGE_H, IMAGE_W, CameraModel, Pose2D,  # noqa: F401
                                   _add_noise, mapping_error_mm, tcp_pose2d)
from mocks.world_render import DpRenderCache, moved_design

log = logging.getLogger(__name__)


# -- the world's settings -----------------------------------------------------------------------
@dataclass
class WorldSettings:
    """Everything the world draws its randomness within (mm, deg)."""

    seed: int = 0
    product: str = "1"
    target_nominal: tuple[float, float, float] = (800.0, 0.0, 0.0)   # x, y, theta_deg
    target_jitter: tuple[float, float] = (2.0, 0.3)                   # +-mm, +-deg
    feed_nominal: tuple[float, float, float] = (0.0, -850.0, 0.0)
    feed_offset: tuple[float, float] = (5.0, 3.0)                     # +-mm, +-deg
    feed_top_z_mm: float = 102.0
    blm_top_z_mm: float = 50.0
    plate_thickness_mm: float = 2.0
    grip_tol_z_mm: float = 3.0
    view_z_range_mm: tuple[float, float] = (50.0, 150.0)             # plate seen (in focus) here
    camera_mount_error: tuple[float, float] = (1.5, 2.0)              # +-mm, +-deg
    dp_mm_per_px: float = 0.05
    dp_k1: tuple[float, float] = (2.0e-4, -1.5e-4)
    dp_mirrored: tuple[bool, bool] = (False, True)
    dp_difficulty: str = "easy"
    film_tolerance_px: float = 4.0           # films' lamination tolerance in a module (0.2 mm)
    design_seed: int | None = None           # None: one BLM design per product whatever the seed
    detection_noise_px: float = 0.0          # per-grab jitter of the rendered corners
    drip_centre_xy_mm: tuple[float, float] | None = None   # None: the config's drip.view_centre_mm
    drip_mm_per_px: float = 0.2
    drip_rot_deg: float = 0.5
    drip_k1: float = 1.0e-4
    conveyor_z_mm: float = 0.0
    drip_part_top_mm: float = 8.0
    drip_parts: tuple[int, int] = (3, 7)
    drip_lighting: str = "medium"
    light_nominal_level: int = 160


def _cameras_section(cfg: dict, product: str) -> dict:
    prods = cfg.get("dp", {}).get("products", {})
    if product not in prods:
        raise ValueError(f"product {product!r} not in the config's dp.products "
                         f"({', '.join(sorted(prods)) or 'none'})")
    return prods[product]


@dataclass
class Plate:
    """A diffuser plate lying somewhere (not held): pose of its centre, top surface z."""

    pose: Pose2D
    z_top_mm: float
    where: str = "feed"           # "feed" | "station" | "elsewhere"
    pid: int = 0


@dataclass
class Held:
    """What the vacuum gripper holds: a plate or a drip part, with its offset in the TCP frame."""

    kind: str                     # "plate" | "drip"
    offset: Pose2D                # part frame (plate centre / drip grasp point) in TCP frame
    pid: int = 0
    spec: object = None           # drip: the DripPartSpec as it was picked (shape params)


@dataclass
class PlaceTruth:
    residual_mm: float            # largest plate-to-target corner distance
    residual_deg: float
    corner_errors_mm: list[float] = field(default_factory=list)
    plate_pose: list[float] = field(default_factory=list)
    target_pose: list[float] = field(default_factory=list)


@dataclass
class PickTruth:
    picked: bool
    on_top: bool = False
    grasp_error_mm: float = float("nan")
    ok: bool = False


class World:
    """The simulated cell's ground truth.

    Parameters
    ----------
    cfg : dict
        A loaded cell config (:func:`controller.config.load_config`): the
        products' corner coordinates and camera view centres are read from
        ``cfg["dp"]["products"]``.
    settings : WorldSettings, optional

    Call :meth:`update` with the robot's true TCP pose and digital outputs as
    often as they are polled; call :meth:`new_cycle` when the PLC brings the
    next module / batch; render with :mod:`mocks.world_render`-style helpers
    (:meth:`dp_scene_for`, :meth:`drip_scene_for`).
    """

    def __init__(self, cfg: dict, settings: WorldSettings | None = None):
        self.cfg = cfg
        self.s = settings or WorldSettings()
        self.rng = np.random.default_rng(self.s.seed)
        self.vacuum_do = int(cfg.get("robot", {}).get("vacuum_do", 0))
        self.tcp: Pose | None = None
        self.vacuum = False
        self.held: Held | None = None
        self.plates: list[Plate] = []
        self._pid = 0
        self.last_place: PlaceTruth | None = None
        self.last_pick: PickTruth | None = None
        self.drip_dropped = 0
        self.cycle = 0
        self.grabs = 0
        self.drip_light_level = self.s.light_nominal_level
        self._mount = {n: (self.rng.uniform(-1, 1, 2) * self.s.camera_mount_error[0],
                           self.rng.uniform(-1, 1) * self.s.camera_mount_error[1])
                       for n in ("dp1", "dp2")}
        self._designs: dict = {}
        self._module_no = 0
        self._render_cache = DpRenderCache()
        # their own stream, so the lamination tolerance and the modules' micro-texture leave
        # the world's other draws (BLM poses, grip offsets, drip batches) as they are
        self._lamination_rng = np.random.default_rng([self.s.seed, 0x1a3])
        self.set_product(self.s.product)
        centre = self.s.drip_centre_xy_mm or cfg.get("drip", {}).get("view_centre_mm", (650.0, 700.0))
        self.drip_cam = CameraModel("drip", (float(centre[0]), float(centre[1])), self.s.drip_mm_per_px,
                                    self.s.drip_rot_deg, False, self.s.drip_k1)
        self.new_cycle()
        self.new_batch()

    # -- configuration ----------------------------------------------------------------------------
    def set_product(self, product: str) -> None:
        """Select the product variant: corner coordinates and the cameras' servo positions."""
        sec = _cameras_section(self.cfg, str(product))
        self.product = str(product)
        self.size_mm = tuple(sec["size_mm"])
        self.corner_cfg = {}
        self.cams: dict[str, CameraModel] = {}
        for k, name in enumerate(sorted(sec["cameras"])):
            c = sec["cameras"][name]
            self.corner_cfg[name] = c
            dxy, drot = self._mount.get(name, (np.zeros(2), 0.0))
            self.cams[name] = CameraModel(
                name, (float(c["view_centre_mm"][0] + dxy[0]), float(c["view_centre_mm"][1] + dxy[1])),
                self.s.dp_mm_per_px, float(drot), bool(self.s.dp_mirrored[k % 2]),
                float(self.s.dp_k1[k % 2]))
        self._films = {}
        if hasattr(self, "target"):
            self._lay_modules()

    @property
    def cameras(self) -> dict[str, CameraModel]:
        return {**self.cams, "drip": self.drip_cam}

    # -- cycle / batch ------------------------------------------------------------------------------
    def new_cycle(self) -> None:
        """A new BLM arrives at the station (random pose); placed plates leave with the old one."""
        x, y, th = self.s.target_nominal
        jm, jd = self.s.target_jitter
        self.target = Pose2D(x + self.rng.uniform(-jm, jm), y + self.rng.uniform(-jm, jm),
                             math.radians(th + self.rng.uniform(-jd, jd)))
        self.plates = [p for p in self.plates if p.where != "station"]
        self.cycle += 1
        for _ in self.cams:
            self.rng.integers(2**31)   # one draw per camera, as when each module was a new design
        self._lay_modules()
        self._refill_feed()

    def design(self, cam: str):
        """The product's BLM design as camera ``cam`` sees it (a DpScene, target-only): one
        per product and camera, whatever the world's seed (``WorldSettings.design_seed``
        None) -- a cell commissioned in one session runs the same product in the next."""
        from mocks.dp_scene import CornerPose, random_dp_scene
        key = (self.product, cam)
        if key not in self._designs:
            tag = f"{self.product}:{cam}:{self.s.dp_difficulty}"
            if self.s.design_seed is not None:
                tag += f":{int(self.s.design_seed)}"
            bx, by, ba = self.target_corner_image(cam)
            self._designs[key] = random_dp_scene(np.random.default_rng(zlib.crc32(tag.encode())),
                                                 self.s.dp_difficulty, positive=False,
                                                 blm=CornerPose(bx, by, ba))
        return self._designs[key]

    def _lay_modules(self) -> None:
        """The module at the station as each camera sees it: the product's design moved
        rigidly to the target's pose, each film within the lamination tolerance of its
        place, with this module's own micro-texture (the scene seed)."""
        from mocks.dp_scene import CornerPose
        self._films = {}
        self._module_no += 1          # the render cache draws this module's static layers anew
        for name in self.cams:
            bx, by, ba = self.target_corner_image(name)
            self._films[name] = moved_design(self.design(name), CornerPose(bx, by, ba),
                                              self._lamination_rng, self.s.film_tolerance_px)

    def new_batch(self) -> None:
        """The conveyor brings a new random batch of drip chambers."""
        from mocks.drip_scene import random_drip_scene
        lo, hi = self.s.drip_parts
        self.drip = random_drip_scene(np.random.default_rng(self.rng.integers(2**31)),
                                      int(self.rng.integers(lo, hi + 1)), self.s.drip_lighting)

    def _refill_feed(self) -> None:
        if any(p.where == "feed" for p in self.plates):
            return
        x, y, th = self.s.feed_nominal
        om, od = self.s.feed_offset
        self._pid += 1
        self.plates.append(Plate(Pose2D(x + self.rng.uniform(-om, om), y + self.rng.uniform(-om, om),
                                        math.radians(th + self.rng.uniform(-od, od))),
                                 self.s.feed_top_z_mm, "feed", self._pid))

    # -- corners -------------------------------------------------------------------------------------
    def _corner(self, frame: Pose2D, corner_mm) -> tuple[np.ndarray, float, float]:
        cx, cy = float(corner_mm[0]), float(corner_mm[1])
        p = frame.apply([cx, cy])[0]
        da = frame.theta_rad + (0.0 if cx < 0 else math.pi)   # interior towards the centre
        db = frame.theta_rad + (math.pi / 2 if cy < 0 else -math.pi / 2)
        return p, da, db

    def target_corner_image(self, cam: str) -> tuple[float, float, float]:
        p, da, db = self._corner(self.target, self.corner_cfg[cam]["target_corner_mm"])
        return self.cams[cam].corner_in_image(p, da, db)

    def plate_pose(self) -> Pose2D | None:
        """True pose of the held plate (None when no plate is held)."""
        if self.held is None or self.held.kind != "plate" or self.tcp is None:
            return None
        return tcp_pose2d(self.tcp).compose(self.held.offset)

    def plate_corner_base(self, cam: str, plate: Pose2D | None = None) -> np.ndarray | None:
        plate = plate or self.plate_pose()
        if plate is None:
            return None
        return self._corner(plate, self.corner_cfg[cam]["plate_corner_mm"])[0]

    def visible_plate(self) -> tuple[Pose2D, float] | None:
        """The plate the DP cameras see (held in the focus range, else one lying on the BLM)."""
        pp = self.plate_pose()
        if pp is not None:
            lo, hi = self.s.view_z_range_mm
            if lo <= self.tcp.z_mm <= hi:
                return pp, self.tcp.z_mm
            return None
        for p in self.plates:
            if p.where == "station":
                return p.pose, p.z_top_mm
        return None

    def true_corner_px(self, cam: str, which: str) -> tuple[float, float, float] | None:
        """Where a corner truly appears in camera ``cam``'s image (distorted px, image angle)."""
        if which == "target":
            x, y, a = self.target_corner_image(cam)
        else:
            vp = self.visible_plate()
            if vp is None:
                return None
            p, da, db = self._corner(vp[0], self.corner_cfg[cam]["plate_corner_mm"])
            x, y, a = self.cams[cam].corner_in_image(p, da, db)
        d = self.cams[cam].distort([x, y])[0]
        return float(d[0]), float(d[1]), a

    # -- the robot acts on the world -----------------------------------------------------------------
    def update(self, tcp: Pose, digital_out) -> None:
        """Feed the robot's TRUE TCP pose and digital outputs (sequence of bool)."""
        self.tcp = tcp
        vac = bool(digital_out[self.vacuum_do]) if len(digital_out) > self.vacuum_do else False
        if vac and not self.vacuum:
            self._vacuum_on()
        elif self.vacuum and not vac:
            self._vacuum_off()
        self.vacuum = vac
        fx, fy, _ = self.s.feed_nominal
        away = math.hypot(tcp.x_mm - fx, tcp.y_mm - fy) > math.hypot(*self.size_mm) / 2
        if away or tcp.z_mm > self.s.feed_top_z_mm + 20.0:   # gripper left the feed: next plate
            self._refill_feed()

    def _vacuum_on(self) -> None:
        if self.held is not None:
            return
        t2 = tcp_pose2d(self.tcp)
        for p in self.plates:
            if abs(self.tcp.z_mm - p.z_top_mm) > self.s.grip_tol_z_mm:
                continue
            local = p.pose.inverse().apply([t2.x_mm, t2.y_mm])[0]
            if abs(local[0]) <= self.size_mm[0] / 2 and abs(local[1]) <= self.size_mm[1] / 2:
                self.held = Held("plate", t2.inverse().compose(p.pose), p.pid)
                self.plates.remove(p)
                log.info("world: plate %d attached, offset %s", p.pid, self.held.offset.as_list())
                return
        if abs(self.tcp.z_mm - (self.s.conveyor_z_mm + self.s.drip_part_top_mm)) <= self.s.grip_tol_z_mm:
            self._pick_drip(t2)

    def _pick_drip(self, t2: Pose2D) -> None:
        from mocks.drip_scene import part_polygons, truth
        px = self.drip_cam.base_to_ideal([t2.x_mm, t2.y_mm])[0]
        under = []
        for i, spec in enumerate(self.drip.parts):
            g = part_polygons(spec)
            if any(cv2.pointPolygonTest(s.astype(np.float32), (float(px[0]), float(px[1])), False) >= 0
                   for s in g["shapes"]):
                under.append(i)
        if not under:
            self.last_pick = PickTruth(False)
            log.info("world: vacuum on over the conveyor but no part under the cup")
            return
        i = max(under, key=lambda k: self.drip.parts[k].z)
        tr = truth(self.drip)[i]
        grasp_mm = self.drip_cam.ideal_to_base([tr["x"], tr["y"]])[0]
        err = float(np.hypot(*(grasp_mm - [t2.x_mm, t2.y_mm])))
        on_top = tr["layer"] == "upper"
        self.last_pick = PickTruth(True, on_top, err, on_top and err <= 2.0)
        spec = self.drip.parts.pop(i)
        ang_base = self._drip_base_angle(spec.angle_deg)
        self.held = Held("drip", t2.inverse().compose(Pose2D(grasp_mm[0], grasp_mm[1], ang_base)),
                         -1, spec)
        log.info("world: drip part picked (on top %s, %.2f mm from its grasp point)", on_top, err)

    def _drip_base_angle(self, image_angle_deg: float) -> float:
        Li = np.linalg.inv(self.drip_cam.L_px_per_mm)
        a = math.radians(image_angle_deg)
        d = Li @ np.array([math.cos(a), math.sin(a)])
        return math.atan2(d[1], d[0])

    def _vacuum_off(self) -> None:
        h, self.held = self.held, None
        if h is None:
            return
        t2 = tcp_pose2d(self.tcp)
        pose = t2.compose(h.offset)
        if h.kind == "drip":
            lying = abs(self.tcp.z_mm - (self.s.conveyor_z_mm + self.s.drip_part_top_mm)) \
                <= self.s.grip_tol_z_mm
            ideal = self.drip_cam.base_to_ideal([pose.x_mm, pose.y_mm])[0]
            inside = 0 <= ideal[0] < self.drip_cam.width and 0 <= ideal[1] < self.drip_cam.height
            if lying and inside:   # put back on the conveyor (the wizard's placed marks)
                spec = dataclasses.replace(h.spec, x_px=float(ideal[0]), y_px=float(ideal[1]),
                                           angle_deg=self.drip_cam.image_angle_deg(pose.theta_rad),
                                           z=max([p.z for p in self.drip.parts], default=0) + 1)
                self.drip.parts.append(spec)
            else:
                self.drip_dropped += 1
            return
        where = "elsewhere"
        if abs(self.tcp.z_mm - (self.s.blm_top_z_mm + self.s.plate_thickness_mm)) <= self.s.grip_tol_z_mm:
            where = "station"
            self.last_place = self.place_truth(pose)
            log.info("world: plate placed, true residual %.4f mm", self.last_place.residual_mm)
        elif abs(self.tcp.z_mm - self.s.feed_top_z_mm) <= self.s.grip_tol_z_mm:
            where = "feed"
            self.plates = [p for p in self.plates if p.where != "feed"]
        self.plates.append(Plate(pose, self.tcp.z_mm, where, h.pid))

    def place_truth(self, plate: Pose2D) -> PlaceTruth:
        """Residual of a plate pose against the target: the plate frame should coincide
        with the target frame; largest distance over the four plate corners."""
        L, W = self.size_mm
        corners = np.array([[-L / 2, -W / 2], [L / 2, -W / 2], [L / 2, W / 2], [-L / 2, W / 2]])
        d = np.linalg.norm(plate.apply(corners) - self.target.apply(corners), axis=1)
        dth = math.degrees(math.remainder(plate.theta_rad - self.target.theta_rad, 2 * math.pi))
        return PlaceTruth(float(d.max()), abs(dth), d.tolist(), plate.as_list(), self.target.as_list())

    # -- what an operator does by hand (the simulated operator of the wizard) -------------------------
    def operator(self, action: str) -> dict:
        """``clear_conveyor``: take every part off the conveyor; ``hand_drip_part``: hang one
        nominal drip chamber on the gripper (vacuum on), a few mm off the tool axis, at a
        random angle; returns where its grasp point shows in the drip camera (px, deg)."""
        from mocks.drip_scene import DripPartSpec
        if action == "clear_conveyor":
            self.drip = dataclasses.replace(self.drip, parts=[])
            return {}
        if action == "hand_drip_part":
            if not self.vacuum or self.held is not None or self.tcp is None:
                raise ValueError("hand a part only to an empty gripper with the vacuum on")
            off = Pose2D(*self.rng.uniform(-2.0, 2.0, 2), float(self.rng.uniform(-math.pi, math.pi)))
            self.held = Held("drip", off, -1, DripPartSpec(0.0, 0.0, 0.0))
            return self.held_drip_px() or {}
        raise ValueError(f"unknown operator action {action!r}")

    def held_drip_px(self) -> dict | None:
        """Where the held drip part's grasp point appears (distorted px) and its image angle."""
        if self.held is None or self.held.kind != "drip" or self.tcp is None:
            return None
        pose = tcp_pose2d(self.tcp).compose(self.held.offset)
        d = self.drip_cam.base_to_pixel([pose.x_mm, pose.y_mm])[0]
        return {"x_px": float(d[0]), "y_px": float(d[1]),
                "angle_deg": self.drip_cam.image_angle_deg(pose.theta_rad)}

    # -- rendering -------------------------------------------------------------------------------------
    def dp_scene_for(self, cam: str, seed: int, plate_shift_px=None):
        """The DpScene camera ``cam`` sees now (ideal image, before distortion);
        ``plate_shift_px`` displaces the plate's corner (an injected bad detection)."""
        from mocks.dp_scene import CornerPose
        base = self._films[cam]
        plate = None
        vp = self.visible_plate()
        if vp is not None:
            p, da, db = self._corner(vp[0], self.corner_cfg[cam]["plate_corner_mm"])
            x, y, a = self.cams[cam].corner_in_image(p, da, db)
            if plate_shift_px is not None:
                x, y = x + float(plate_shift_px[0]), y + float(plate_shift_px[1])
            plate = CornerPose(x, y, a)
        # the scene's own seed stays: its textures are fixed to the parts (the sensor noise
        # is added per grab by :meth:`render`)
        jit = self.s.detection_noise_px
        nr = np.random.default_rng(seed)
        if jit > 0 and plate is not None:   # the module's jitter: see render_job
            plate = CornerPose(plate.x_px + nr.normal(0, jit), plate.y_px + nr.normal(0, jit),
                               plate.angle_deg)
        return dataclasses.replace(base, plate=plate, noise_sigma=0.0)

    def render(self, cam: str, plate_shift_px=None) -> np.ndarray:
        """Render camera ``cam`` (``dp1``/``dp2``: (H, W) uint8; ``drip``: (H, W, 3) uint8 BGR)."""
        return self.render_job(cam, plate_shift_px)()

    def render_job(self, cam: str, plate_shift_px=None):
        """What :meth:`render` draws, as a callable: the scene is fixed now (the caller
        holds the world's lock), the drawing may run after the lock is released, so two
        cameras render in parallel."""
        self.grabs += 1
        seed = int(self.rng.integers(2**31 - 1))
        if cam == "drip":
            from mocks.drip_scene import render_drip_scene
            scene, dcam = self.drip_scene_for(seed), self.drip_cam
            return lambda: dcam.apply_distortion(render_drip_scene(scene))
        if cam not in self.cams:
            raise KeyError(f"no camera {cam!r} in the world (have {', '.join(self.cameras)})")
        scene, model = self.dp_scene_for(cam, seed, plate_shift_px), self.cams[cam]
        sigma = self._films[cam].noise_sigma
        cache, key = self._render_cache, self._module_no
        shift = None
        if self.s.detection_noise_px > 0:     # the module jitters per grab as a whole
            jit = np.random.default_rng(seed + 1).normal(0.0, self.s.detection_noise_px, 2)
            shift = (float(jit[0]), float(jit[1]))
        return lambda: _add_noise(cache.render(cam, key, scene, model, shift), sigma, seed)

    def drip_scene_for(self, seed: int):
        parts = list(self.drip.parts)
        if self.held is not None and self.held.kind == "drip" and self.tcp is not None \
                and self.tcp.z_mm < self.s.conveyor_z_mm + 60.0:
            pose = tcp_pose2d(self.tcp).compose(self.held.offset)
            ideal = self.drip_cam.base_to_ideal([pose.x_mm, pose.y_mm])[0]
            parts.append(dataclasses.replace(
                self.held.spec, x_px=float(ideal[0]), y_px=float(ideal[1]),
                angle_deg=self.drip_cam.image_angle_deg(pose.theta_rad),
                z=max([p.z for p in parts], default=0) + 1))
        level = max(0, min(255, int(self.drip_light_level)))
        return dataclasses.replace(self.drip, parts=parts, seed=seed,
                                   exposure=self.drip.exposure * level / self.s.light_nominal_level)

    # -- truth ---------------------------------------------------------------------------------------------
    def truth(self) -> dict:
        """Everything a test or a report may know (JSON-able)."""
        from mocks.drip_scene import truth as drip_truth
        pp = self.plate_pose()
        drip_parts = []
        for t in drip_truth(self.drip):
            xy = self.drip_cam.ideal_to_base([t["x"], t["y"]])[0]
            d = self.drip_cam.distort([t["x"], t["y"]])[0]
            drip_parts.append({"x_mm": float(xy[0]), "y_mm": float(xy[1]), "x_px": float(d[0]),
                               "y_px": float(d[1]), "angle_deg": t["angle_deg"], "layer": t["layer"]})
        return {
            "cycle": self.cycle, "product": self.product, "grabs": self.grabs,
            "cameras": {n: c.to_dict() for n, c in self.cameras.items()},
            "target_pose": self.target.as_list(),
            "tcp_pose": None if self.tcp is None else list(self.tcp.as_tuple()),
            "vacuum": self.vacuum,
            "held": None if self.held is None else {"kind": self.held.kind,
                                                    "offset": self.held.offset.as_list(),
                                                    "drip_px": self.held_drip_px()},
            "plate_pose": None if pp is None else pp.as_list(),
            "corners_px": {n: {"target": self.true_corner_px(n, "target"),
                               "plate": self.true_corner_px(n, "plate")} for n in self.cams},
            "plates": [{"pose": p.pose.as_list(), "z_top_mm": p.z_top_mm, "where": p.where}
                       for p in self.plates],
            "last_place": None if self.last_place is None else dataclasses.asdict(self.last_place),
            "last_pick": None if self.last_pick is None else dataclasses.asdict(self.last_pick),
            "drip_parts": drip_parts, "drip_dropped": self.drip_dropped,
            "drip_light_level": self.drip_light_level,
        }

