"""Renderer of drip-chamber scenes on a red 650 nm backlight, with ground truth.

A drip chamber (seed 000) is a translucent, flexible part: an elongated body
with two unequal bubble chambers joined by a neck, and a flexible tube end on
each side.  It lies on a transparent conveyor over a red surface light and is
seen from above by a colour camera.

Physics modelled (per pixel, float, then quantised to uint8 BGR):

* **Transmission.**  The backlight passes every part above it; each part
  multiplies the light by its transmission map (interior ~0.8, the walls,
  where the light is refracted away from the lens, ~0.3-0.45).
* **Diffusion by the upper part.**  A translucent part scatters the light that
  enters it from below, so whatever lies beneath a part (a lower part, its
  edges, its ambient reflection) is seen *blurred and dimmed* through it;
  parts are composed bottom-up: ``acc = (blur(acc) inside the footprint) * T``.
  A part's own walls stay sharp (it is in the depth of field, Eqs. 3-6).
* **Ambient light.**  Room light reflected by the parts' surfaces adds a
  whitish term where parts are, lowering the contrast; three levels
  (``low``, ``medium``, ``intense``) as in the paper's Table 1.
* **Flexibility.**  The tube ends bend (``end_bend_deg``); the small chamber
  turns about the neck against the large one (``bend_deg``); scale spreads a
  few per cent; sensor noise, mild vignetting and exposure drift.

Coordinates: pixels, x right, y down; an angle is positive when it turns +x
toward +y.  A part's angle is the direction of its axis from the centre of the
small chamber to the centre of the large chamber; its grasp point is the
centre of the large chamber.

Ground truth layer: a part is ``"lower"`` when a part with a higher ``z``
covers at least :data:`COVER_MIN_PX` pixels of its footprint, else ``"upper"``
(a part that overlaps nothing is "upper", as the paper counts it).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, asdict

import cv2
import numpy as np

log = logging.getLogger(__name__)

WIDTH, HEIGHT = 2592, 1944
#: pixels of a part's footprint that a higher part must cover to make it "lower"
COVER_MIN_PX = 150
LIGHTING = {  # ambient level (fraction of full scale) reflected by the parts / conveyor
    "low": dict(ambient=0.03, backlight=1.00),
    "medium": dict(ambient=0.11, backlight=0.97),
    "intense": dict(ambient=0.19, backlight=0.94),
}
BACKLIGHT_BGR = np.array([0.07, 0.11, 0.93], np.float32)  # 650 nm LED seen by a Bayer sensor
BLUR_SIGMA_PX = 5.0       # diffusion of what lies beneath a part
DIM_BELOW = 0.88          # extra loss of light scattered out of the path by the upper part

# Part geometry in the part frame (px at scale 1): u along the axis (small -> large
# chamber), v = u turned +90 deg (x right, y down).  Origin = centre of the large chamber.
LARGE = dict(c=0.0, a=72.0, b=50.0)
SMALL = dict(c=-190.0, a=46.0, b=34.0)
NECK = dict(u0=-150.0, u1=-60.0, hw=19.0)
HINGE_U = -106.0
TUBE_LARGE = dict(u0=66.0, length=105.0, hw=11.0)
TUBE_SMALL = dict(u0=-230.0, length=105.0, hw=9.0)


@dataclass
class DripPartSpec:
    """One part of a scene.

    x_px, y_px : grasp point (centre of the large chamber) in the image.
    angle_deg : direction of the large-chamber half of the axis (x right, y down,
        positive turns +x toward +y).  With ``bend_deg`` != 0 the truth angle
        (small -> large chamber centre) differs slightly; see :func:`truth`.
    z : stacking order, higher is on top.
    bend_deg : turn of the small chamber about the neck.
    end_bend_deg : (small-side tube, large-side tube) total bend of each end.
    scale : size factor (1.0 = nominal).
    """

    x_px: float
    y_px: float
    angle_deg: float
    z: int = 0
    bend_deg: float = 0.0
    end_bend_deg: tuple[float, float] = (0.0, 0.0)
    scale: float = 1.0


@dataclass
class DripScene:
    """A scene: parts, lighting level, noise and seed (for the noise)."""

    parts: list[DripPartSpec] = field(default_factory=list)
    lighting: str = "medium"
    noise_sigma: float = 2.5
    seed: int = 0
    width: int = WIDTH
    height: int = HEIGHT
    exposure: float = 1.0


# -- geometry --------------------------------------------------------------------
def _superellipse(c: float, a: float, b: float, n: int = 72, p: float = 2.6) -> np.ndarray:
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ct, st = np.cos(t), np.sin(t)
    u = c + a * np.sign(ct) * np.abs(ct) ** (2 / p)
    v = b * np.sign(st) * np.abs(st) ** (2 / p)
    return np.stack([u, v], 1)


def _tube(u0: float, length: float, hw: float, bend_deg: float, sign: float) -> np.ndarray:
    """Polygon of a tube leaving the chamber at u0 along sign*u, bending uniformly."""
    n = 16
    s = np.linspace(0, length, n)
    k = math.radians(bend_deg) / length
    th = k * s
    # centre line by integrating the heading
    du = np.concatenate([[0], np.cumsum(np.cos(th[:-1]) * np.diff(s))])
    dv = np.concatenate([[0], np.cumsum(np.sin(th[:-1]) * np.diff(s))])
    cu, cv = u0 + sign * du, sign * dv
    nu, nv = -np.sin(th) * sign, np.cos(th)   # normal to the heading (in the u,v frame)
    left = np.stack([cu + hw * nu * sign, cv + hw * nv], 1)
    right = np.stack([cu - hw * nu * sign, cv - hw * nv], 1)
    return np.concatenate([left, right[::-1]], 0)


def _rot(pts: np.ndarray, deg: float, about=(0.0, 0.0)) -> np.ndarray:
    r = math.radians(deg)
    c, s = math.cos(r), math.sin(r)
    p = pts - np.asarray(about)
    return np.stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1]], 1) + np.asarray(about)


def part_polygons(spec: DripPartSpec) -> dict:
    """Polygons of one part in image pixels.

    Returns
    -------
    dict with ``"shapes"`` (list of (N, 2) float arrays: filled regions, their union
    is the footprint), ``"chambers"`` (the two chamber outlines), ``"small_c"``,
    ``"large_c"`` (chamber centres, (2,) float, image px).
    """
    large = _superellipse(**LARGE)
    small = _superellipse(**SMALL)
    neck_l = np.array([[NECK["u0"], -NECK["hw"]], [HINGE_U, -NECK["hw"]],
                       [HINGE_U, NECK["hw"]], [NECK["u0"], NECK["hw"]]])
    neck_r = np.array([[HINGE_U - 4, -NECK["hw"]], [NECK["u1"], -NECK["hw"]],
                       [NECK["u1"], NECK["hw"]], [HINGE_U - 4, NECK["hw"]]])
    tube_l = _tube(TUBE_LARGE["u0"], TUBE_LARGE["length"], TUBE_LARGE["hw"],
                   spec.end_bend_deg[1], +1)
    tube_s = _tube(TUBE_SMALL["u0"], TUBE_SMALL["length"], TUBE_SMALL["hw"],
                   spec.end_bend_deg[0], -1)
    hinge = (HINGE_U, 0.0)
    small_side = [_rot(p, spec.bend_deg, hinge) for p in (small, neck_l, tube_s)]
    small_c = _rot(np.array([[SMALL["c"], 0.0]]), spec.bend_deg, hinge)[0]
    shapes_pf = small_side + [neck_r, large, tube_l]
    a = math.radians(spec.angle_deg)
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]) * spec.scale
    t = np.array([spec.x_px, spec.y_px])

    def to_img(p):
        return p @ R.T + t

    return {"shapes": [to_img(p) for p in shapes_pf],
            "chambers": [to_img(small_side[0]), to_img(large)],
            "small_c": to_img(small_c[None])[0], "large_c": t.copy()}


def _bbox(polys, margin, w, h):
    allp = np.concatenate(polys, 0)
    x0 = int(max(0, math.floor(allp[:, 0].min() - margin)))
    y0 = int(max(0, math.floor(allp[:, 1].min() - margin)))
    x1 = int(min(w, math.ceil(allp[:, 0].max() + margin)))
    y1 = int(min(h, math.ceil(allp[:, 1].max() + margin)))
    return x0, y0, x1, y1


def _fill(polys, shape, off, shift=4) -> np.ndarray:
    m = np.zeros(shape, np.uint8)
    pts = [np.round((p - off) * (1 << shift)).astype(np.int32) for p in polys]
    cv2.fillPoly(m, pts, 255, lineType=cv2.LINE_AA, shift=shift)
    return m


def part_maps(spec: DripPartSpec, w: int = WIDTH, h: int = HEIGHT):
    """Footprint (0..1) and transmission maps of one part in its bounding box.

    Returns (x0, y0, x1, y1), footprint float32 (h', w'), transmission float32.
    """
    g = part_polygons(spec)
    box = _bbox(g["shapes"], 3 * BLUR_SIGMA_PX + 4, w, h)
    x0, y0, x1, y1 = box
    shape = (y1 - y0, x1 - x0)
    if shape[0] <= 0 or shape[1] <= 0:
        return box, None, None
    off = np.array([x0, y0], float)
    fp8 = _fill(g["shapes"], shape, off)
    ch8 = _fill(g["chambers"], shape, off)
    k = max(3, int(round(5 * spec.scale)) | 1)
    wall = cv2.subtract(fp8, cv2.erode(fp8, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))))
    kc = max(3, int(round(8 * spec.scale)) | 1)
    chwall = cv2.subtract(ch8, cv2.erode(ch8, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kc, kc))))
    fp = fp8.astype(np.float32) / 255.0
    T = 1.0 - 0.20 * fp
    T *= 1.0 - 0.62 * wall.astype(np.float32) / 255.0
    T *= 1.0 - 0.45 * chwall.astype(np.float32) / 255.0
    T *= 1.0 - 0.06 * ch8.astype(np.float32) / 255.0
    T = cv2.GaussianBlur(T, (0, 0), 0.8)  # the part's own edges: sharp but not ideal
    return box, fp, T


# -- rendering -------------------------------------------------------------------
def render_drip_scene(scene: DripScene) -> np.ndarray:
    """Render a scene.

    Returns
    -------
    ndarray (height, width, 3) uint8, BGR.
    """
    if scene.lighting not in LIGHTING:
        raise ValueError(f"lighting must be one of {sorted(LIGHTING)}, got {scene.lighting!r}")
    w, h = scene.width, scene.height
    rng = np.random.default_rng(scene.seed)
    acc = np.ones((h, w), np.float32)       # transmitted backlight
    amb = np.zeros((h, w), np.float32)      # ambient light reflected by parts
    for spec in sorted(scene.parts, key=lambda p: p.z):
        (x0, y0, x1, y1), fp, T = part_maps(spec, w, h)
        if fp is None:
            continue
        sub = acc[y0:y1, x0:x1]
        bl = cv2.GaussianBlur(sub, (0, 0), BLUR_SIGMA_PX)
        acc[y0:y1, x0:x1] = (sub * (1 - fp) + bl * DIM_BELOW * fp) * T
        asub = amb[y0:y1, x0:x1]
        abl = cv2.GaussianBlur(asub, (0, 0), BLUR_SIGMA_PX)
        refl = 0.40 * fp + 0.30 * (1.0 - T)  # walls reflect more (Fresnel at grazing angles)
        amb[y0:y1, x0:x1] = (asub * (1 - fp) + abl * 0.7 * fp) * T + refl
    L = LIGHTING[scene.lighting]
    yy, xx = np.mgrid[0:h:8, 0:w:8].astype(np.float32)
    vig = 1.0 - 0.10 * (((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (h / 2)) ** 2) / 2
    vig = cv2.resize(vig, (w, h), interpolation=cv2.INTER_LINEAR)
    back = cv2.multiply(acc, vig)
    cv2.add(amb, 0.25, dst=amb)
    shared = np.zeros((h, w), np.float32)
    if scene.noise_sigma > 0:
        cv2.setRNGSeed(int(rng.integers(2**31)))
        cv2.randn(shared, 0.0, 0.7 * scene.noise_sigma)  # Bayer demosaicing: shared part
    # out_c = k_c * back + a_c * ambient + shared noise
    kb = L["backlight"] * scene.exposure * 255.0
    ka = L["ambient"] * 255.0
    M = np.array([[kb * BACKLIGHT_BGR[c], ka * (0.95, 1.0, 0.9)[c], 1.0] for c in range(3)],
                 np.float32)
    img = cv2.transform(cv2.merge([back, amb, shared]), M)
    if scene.noise_sigma > 0:
        own = np.empty_like(img)
        cv2.randn(own, (0.0, 0.0, 0.0), (0.5 * scene.noise_sigma,) * 3)
        cv2.add(img, own, dst=img)
    cv2.max(img, 0.0, dst=img)
    return cv2.convertScaleAbs(img)


# -- truth -------------------------------------------------------------------------
def footprint_full(spec: DripPartSpec, w: int = WIDTH, h: int = HEIGHT) -> np.ndarray:
    """Boolean full-frame footprint of one part (for truth and tests)."""
    m = np.zeros((h, w), np.uint8)
    g = part_polygons(spec)
    cv2.fillPoly(m, [np.round(p * 16).astype(np.int32) for p in g["shapes"]], 1, shift=4)
    return m.astype(bool)


def truth(scene: DripScene) -> list[dict]:
    """Ground truth per part, in the order of ``scene.parts``.

    Each dict: ``x``, ``y`` (grasp = centre of the large chamber, px), ``angle_deg``
    (direction small -> large chamber centre; x right, y down, positive turns +x
    toward +y), ``layer`` ("upper" | "lower"), ``covered_px`` (footprint pixels
    covered by higher parts), ``overlaps`` (indices of parts whose footprints
    intersect), ``bend_deg``, ``z``.
    """
    w, h = scene.width, scene.height
    fps = [footprint_full(p, w, h) for p in scene.parts]
    out = []
    for i, p in enumerate(scene.parts):
        g = part_polygons(p)
        d = g["large_c"] - g["small_c"]
        ang = math.degrees(math.atan2(d[1], d[0]))
        covered = np.zeros((h, w), bool)
        overlaps = []
        for j, q in enumerate(scene.parts):
            if j == i:
                continue
            inter = fps[i] & fps[j]
            if inter.any():
                overlaps.append(j)
                if q.z > p.z:
                    covered |= inter
        cpx = int(covered.sum())
        out.append(dict(x=float(g["large_c"][0]), y=float(g["large_c"][1]), angle_deg=ang,
                        layer="lower" if cpx >= COVER_MIN_PX else "upper", covered_px=cpx,
                        overlaps=overlaps, bend_deg=p.bend_deg, z=p.z, scale=p.scale))
    return out


# -- random scenes -----------------------------------------------------------------
def _chamber_mask(spec, w, h, ds=4):
    g = part_polygons(spec)
    m = np.zeros((h // ds, w // ds), np.uint8)
    cv2.fillPoly(m, [np.round(c / ds * 16).astype(np.int32) for c in g["chambers"]], 1, shift=4)
    return m.astype(bool)


def random_drip_scene(rng: np.random.Generator, n_parts: int | None = None,
                      lighting: str = "medium", density: float | None = None,
                      noise_sigma: float | None = None, max_bend_deg: float = 4.0,
                      scrap_bend_deg: float | None = None) -> DripScene:
    """Draw a random scene.

    Parameters
    ----------
    rng : numpy Generator (seeded by the caller).
    n_parts : 1-8; random when None.
    lighting : "low" | "medium" | "intense".
    density : 0..1, probability that a new part is dropped onto an existing one
        (overlap); random in [0.2, 0.8] when None.
    noise_sigma : sensor noise (grey levels); random in [1.5, 4] when None.
    max_bend_deg : the small bend between the chambers is drawn in +-this.
    scrap_bend_deg : when given, the first part gets this bend (a scrap part).

    Placement keeps every grasp point in the frame and rejects drops where a
    chamber would be more than 30 % hidden by another part's chambers (a part
    nobody could locate, in the paper's set-up as here).
    """
    if n_parts is None:
        n_parts = int(rng.integers(1, 9))
    if not 1 <= n_parts <= 30:
        raise ValueError("n_parts must be 1-30")
    if density is None:
        density = float(rng.uniform(0.2, 0.8))
    w, h = WIDTH, HEIGHT
    parts: list[DripPartSpec] = []
    cmasks: list[np.ndarray] = []
    margin = 90
    tries = 0
    while len(parts) < n_parts and tries < 400:
        tries += 1
        if parts and rng.random() < density:
            base = parts[int(rng.integers(len(parts)))]
            r = rng.uniform(90, 330)
            t = rng.uniform(0, 2 * np.pi)
            x, y = base.x_px + r * math.cos(t), base.y_px + r * math.sin(t)
        else:
            x, y = rng.uniform(margin, w - margin), rng.uniform(margin, h - margin)
        if not (margin <= x <= w - margin and margin <= y <= h - margin):
            continue
        spec = DripPartSpec(
            x_px=float(x), y_px=float(y), angle_deg=float(rng.uniform(-180, 180)),
            z=0, bend_deg=float(rng.uniform(-max_bend_deg, max_bend_deg)),
            end_bend_deg=(float(rng.uniform(-35, 35)), float(rng.uniform(-35, 35))),
            scale=float(rng.uniform(0.96, 1.04)))
        if scrap_bend_deg is not None and not parts:
            spec.bend_deg = float(scrap_bend_deg)
        cm = _chamber_mask(spec, w, h)
        area = cm.sum()
        ok = area > 0
        for om in cmasks:
            inter = (cm & om).sum()
            if inter > 0.3 * area or inter > 0.3 * om.sum():
                ok = False
                break
        # both chamber centres in the frame
        g = part_polygons(spec)
        sc = g["small_c"]
        if not (20 <= sc[0] <= w - 20 and 20 <= sc[1] <= h - 20):
            ok = False
        if not ok:
            continue
        parts.append(spec)
        cmasks.append(cm)
    zs = rng.permutation(len(parts))
    for p, z in zip(parts, zs):
        p.z = int(z)
    if noise_sigma is None:
        noise_sigma = float(rng.uniform(1.5, 4.0))
    return DripScene(parts=parts, lighting=lighting, noise_sigma=noise_sigma,
                     seed=int(rng.integers(2**31)), exposure=float(rng.uniform(0.93, 1.05)))


def teach_scene(angle_deg: float = 0.0, lighting: str = "medium") -> DripScene:
    """A single straight, nominal part in the middle of the frame (a teach image)."""
    return DripScene(parts=[DripPartSpec(WIDTH / 2, HEIGHT / 2, angle_deg)],
                     lighting=lighting, noise_sigma=1.5, seed=1)


def scene_to_dict(scene: DripScene) -> dict:
    """JSON-able description (for logs and simulated-camera metadata)."""
    return asdict(scene)
