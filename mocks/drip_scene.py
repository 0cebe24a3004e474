"""Renderer of drip-chamber scenes on a red 650 nm backlight, with ground truth.

A drip chamber (seed 000) is a translucent, flexible part: an elongated body
with two unequal bubble chambers joined by a neck, and a flexible tube end on
each side.  It lies on a transparent conveyor over a red surface light and is
seen from above by a colour camera.  The part itself (its design and per-part
shape) is in :mod:`mocks.drip_part`; a scene has one design.

Physics modelled (per pixel, float, then quantised to uint8 BGR):

* **Transmission.**  The backlight passes every part above it; each part
  multiplies the light by its transmission map (interior ~0.8, the walls,
  where the light is refracted away from the lens, ~0.3-0.45; a brighter
  lens-like core, a dark drip tip, a collar, by design).
* **Diffusion by the upper part.**  A translucent part scatters the light that
  enters it from below, so whatever lies beneath a part (a lower part, its
  edges, its ambient reflection) is seen *blurred and dimmed* through it;
  parts are composed bottom-up: ``acc = (blur(acc) inside the footprint) * T``.
  A part's own walls stay sharp (it is in the depth of field, Eqs. 3-6).
* **Ambient light.**  Room light reflected by the parts' surfaces adds a
  whitish term where parts are (more at the walls, glints by design), lowering
  the contrast and lifting green and blue; three levels (``low``, ``medium``,
  ``intense``) as in the paper's Table 1, or any backlight / ambient level.
* **Flexibility.**  The tube ends bend (``end_bend_deg``, S-curves) and vary in
  length; the small chamber turns about the neck against the large one
  (``bend_deg``); scale spreads a few per cent; sensor noise, mild vignetting
  and exposure drift.

Coordinates: pixels, x right, y down; an angle is positive when it turns +x
toward +y.  A part's angle is the direction of its axis from the centre of the
small chamber to the centre of the large chamber; its grasp point is the
centre of the large chamber.

Ground truth layer: a part is ``"lower"`` when a part with a higher ``z``
covers at least :data:`COVER_MIN_PX` pixels of its footprint, else ``"upper"``
(a part that overlaps nothing is "upper", as the paper counts it).  ``cut``:
a chamber leaves the frame; ``scrap``: bent at the neck by >= :data:`SCRAP_BEND_DEG`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass, field

import cv2
import numpy as np

from mocks.drip_part import (DEFAULT_DESIGN, DripDesign, DripPartSpec, design_to_dict,
                             part_maps, random_design, random_part_shape)
from mocks.drip_part import part_polygons as _part_polygons

log = logging.getLogger(__name__)

WIDTH, HEIGHT = 2592, 1944
#: pixels of a part's footprint that a higher part must cover to make it "lower"
COVER_MIN_PX = 150
#: a part bent at the neck by at least this is scrap in the truth
SCRAP_BEND_DEG = 12.0
LIGHTING = {  # ambient level (fraction of full scale) reflected by the parts / conveyor
    "low": dict(ambient=0.03, backlight=1.00),
    "medium": dict(ambient=0.11, backlight=0.97),
    "intense": dict(ambient=0.19, backlight=0.94),
}
BACKLIGHT_BGR = (0.07, 0.11, 0.93)  # 650 nm LED seen by a Bayer sensor
AMBIENT_BGR = (0.95, 1.0, 0.9)
#: legacy names (the default design's values)
BLUR_SIGMA_PX = DEFAULT_DESIGN.blur_below_px
DIM_BELOW = DEFAULT_DESIGN.dim_below


@dataclass
class DripScene:
    """A scene: parts of one design, lighting, noise and seed (for the noise).

    lighting : "low" | "medium" | "intense" (the table :data:`LIGHTING`); ``backlight``
    and ``ambient`` (fractions of full scale) override its levels when given;
    ``backlight_bgr`` / ``ambient_bgr`` : the colour of each as the camera sees it.
    """

    parts: list[DripPartSpec] = field(default_factory=list)
    lighting: str = "medium"
    noise_sigma: float = 2.5
    seed: int = 0
    width: int = WIDTH
    height: int = HEIGHT
    exposure: float = 1.0
    design: DripDesign = DEFAULT_DESIGN
    backlight: float | None = None
    ambient: float | None = None
    backlight_bgr: tuple = BACKLIGHT_BGR
    ambient_bgr: tuple = AMBIENT_BGR


def part_polygons(spec: DripPartSpec, design: DripDesign = DEFAULT_DESIGN) -> dict:
    """Polygons of one part in image px (see :func:`mocks.drip_part.part_polygons`)."""
    return _part_polygons(spec, design)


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
    d = scene.design
    rng = np.random.default_rng(scene.seed)
    acc = np.ones((h, w), np.float32)       # transmitted backlight
    amb = np.zeros((h, w), np.float32)      # ambient light reflected by parts
    for spec in sorted(scene.parts, key=lambda p: p.z):
        (x0, y0, x1, y1), fp, T, hi = part_maps(spec, w, h, d)
        if fp is None:
            continue
        sub = acc[y0:y1, x0:x1]
        bl = cv2.GaussianBlur(sub, (0, 0), d.blur_below_px)
        acc[y0:y1, x0:x1] = (sub * (1 - fp) + bl * d.dim_below * fp) * T
        asub = amb[y0:y1, x0:x1]
        abl = cv2.GaussianBlur(asub, (0, 0), d.blur_below_px)
        refl = 0.40 * fp + 0.30 * (1.0 - T)  # walls reflect more (Fresnel at grazing angles)
        if d.reflection > 0:
            refl = refl + hi
        amb[y0:y1, x0:x1] = (asub * (1 - fp) + abl * 0.7 * fp) * T + refl
    L = LIGHTING[scene.lighting]
    backlight = L["backlight"] if scene.backlight is None else float(scene.backlight)
    ambient = L["ambient"] if scene.ambient is None else float(scene.ambient)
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
    kb = backlight * scene.exposure * 255.0
    ka = ambient * 255.0
    M = np.array([[kb * scene.backlight_bgr[c], ka * scene.ambient_bgr[c], 1.0] for c in range(3)],
                 np.float32)
    img = cv2.transform(cv2.merge([back, amb, shared]), M)
    if scene.noise_sigma > 0:
        own = np.empty_like(img)
        cv2.randn(own, (0.0, 0.0, 0.0), (0.5 * scene.noise_sigma,) * 3)
        cv2.add(img, own, dst=img)
    cv2.max(img, 0.0, dst=img)
    return cv2.convertScaleAbs(img)


# -- truth -------------------------------------------------------------------------
def footprint_full(spec: DripPartSpec, w: int = WIDTH, h: int = HEIGHT,
                   design: DripDesign = DEFAULT_DESIGN) -> np.ndarray:
    """Boolean full-frame footprint of one part (for truth and tests)."""
    m = np.zeros((h, w), np.uint8)
    g = part_polygons(spec, design)
    cv2.fillPoly(m, [np.round(p * 16).astype(np.int32) for p in g["shapes"]], 1, shift=4)
    return m.astype(bool)


def _footprint_box(spec, design, w, h, ds=1):
    """Footprint on its own bounding box: (x0, y0, mask bool)."""
    g = part_polygons(spec, design)
    allp = np.concatenate(g["shapes"], 0)
    x0, y0 = np.floor(allp.min(0)).astype(int) - 2
    x1, y1 = np.ceil(allp.max(0)).astype(int) + 2
    m = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.fillPoly(m, [np.round((p - (x0, y0)) * 16).astype(np.int32) for p in g["shapes"]], 1,
                 shift=4)
    # only what lies in the frame counts
    fx0, fy0 = max(0, -x0), max(0, -y0)
    fx1, fy1 = min(m.shape[1], w - x0), min(m.shape[0], h - y0)
    inframe = np.zeros_like(m)
    if fx1 > fx0 and fy1 > fy0:
        inframe[fy0:fy1, fx0:fx1] = 1
    return int(x0), int(y0), (m & inframe).astype(bool)


def _intersect(a, b) -> np.ndarray:
    """Pixels common to two boxed masks, as a boxed mask of a (x0, y0, bool)."""
    ax, ay, am = a
    bx, by, bm = b
    x0, y0 = max(ax, bx), max(ay, by)
    x1, y1 = min(ax + am.shape[1], bx + bm.shape[1]), min(ay + am.shape[0], by + bm.shape[0])
    out = np.zeros_like(am)
    if x1 <= x0 or y1 <= y0:
        return out
    out[y0 - ay:y1 - ay, x0 - ax:x1 - ax] = (am[y0 - ay:y1 - ay, x0 - ax:x1 - ax]
                                             & bm[y0 - by:y1 - by, x0 - bx:x1 - bx])
    return out


def truth(scene: DripScene) -> list[dict]:
    """Ground truth per part, in the order of ``scene.parts``.

    Each dict: ``x``, ``y`` (grasp = centre of the large chamber, px), ``angle_deg``
    (direction small -> large chamber centre; x right, y down, positive turns +x
    toward +y), ``layer`` ("upper" | "lower"), ``covered_px`` (footprint pixels
    in the frame covered by higher parts), ``overlaps`` (indices of parts whose
    footprints intersect), ``bend_deg``, ``z``, ``scale``, ``cut`` (a chamber leaves
    the frame), ``scrap`` (bent by >= :data:`SCRAP_BEND_DEG`).
    """
    w, h = scene.width, scene.height
    d = scene.design
    fps = [_footprint_box(p, d, w, h) for p in scene.parts]
    out = []
    for i, p in enumerate(scene.parts):
        g = part_polygons(p, d)
        dv = g["large_c"] - g["small_c"]
        ang = math.degrees(math.atan2(dv[1], dv[0]))
        covered = np.zeros_like(fps[i][2])
        overlaps = []
        for j, q in enumerate(scene.parts):
            if j == i:
                continue
            inter = _intersect(fps[i], fps[j])
            if inter.any():
                overlaps.append(j)
                if q.z > p.z:
                    covered |= inter
        cpx = int(covered.sum())
        ch = np.concatenate(g["chambers"], 0)
        cut = bool((ch[:, 0] < 0).any() or (ch[:, 0] > w - 1).any() or (ch[:, 1] < 0).any()
                   or (ch[:, 1] > h - 1).any())
        out.append(dict(x=float(g["large_c"][0]), y=float(g["large_c"][1]), angle_deg=ang,
                        layer="lower" if cpx >= COVER_MIN_PX else "upper", covered_px=cpx,
                        overlaps=overlaps, bend_deg=p.bend_deg, z=p.z, scale=p.scale, cut=cut,
                        scrap=abs(p.bend_deg) >= SCRAP_BEND_DEG))
    return out


# -- random scenes -----------------------------------------------------------------
def _chamber_mask(spec, w, h, design, ds=4):
    g = part_polygons(spec, design)
    m = np.zeros((h // ds, w // ds), np.uint8)
    cv2.fillPoly(m, [np.round(c / ds * 16).astype(np.int32) for c in g["chambers"]], 1, shift=4)
    return m.astype(bool)


def _size_ref(design: DripDesign) -> float:
    """Body length of a design relative to the default design's."""
    body = design.large_half_len_px - design.small_c_u + design.small_half_len_px
    return body / (72.0 + 190.0 + 46.0)


def random_drip_scene(rng: np.random.Generator, n_parts: int | None = None,
                      lighting: str = "medium", density: float | None = None,
                      noise_sigma: float | None = None, max_bend_deg: float | None = None,
                      scrap_bend_deg: float | None = None, design: DripDesign = DEFAULT_DESIGN,
                      max_cover: float = 0.3, cut_rate: float = 0.0,
                      scrap_rate: float = 0.0) -> DripScene:
    """Draw a random scene.

    Parameters
    ----------
    rng : numpy Generator (seeded by the caller).
    n_parts : 1-8; random when None.
    lighting : "low" | "medium" | "intense".
    density : 0..1, probability that a new part is dropped onto an existing one
        (overlap); random in [0.2, 0.8] when None.
    noise_sigma : sensor noise (grey levels); random in [1.5, 4] when None.
    max_bend_deg : the small bend between the chambers is drawn in +-this
        (default: the design's ``max_bend_deg``).
    scrap_bend_deg : when given, the first part gets this bend (a scrap part).
    design : the part design (:mod:`mocks.drip_part`); a design other than the default
        also varies each part's tubes (length, curvature, S-curves) by design.
    max_cover : a drop is rejected when a chamber would be more than this share
        hidden by another part's chambers (a part nobody could locate).
    cut_rate : probability that a part is dropped across the frame border.
    scrap_rate : probability that a part is bent at the neck by 15-25 deg (scrap).

    Placement keeps every grasp point and both chamber centres in the frame
    (except the parts dropped across the border).
    """
    if n_parts is None:
        n_parts = int(rng.integers(1, 9))
    if not 1 <= n_parts <= 30:
        raise ValueError("n_parts must be 1-30")
    if density is None:
        density = float(rng.uniform(0.2, 0.8))
    if max_bend_deg is None:
        max_bend_deg = design.max_bend_deg
    legacy = design == DEFAULT_DESIGN
    ref = _size_ref(design)
    w, h = WIDTH, HEIGHT
    parts: list[DripPartSpec] = []
    cmasks: list[np.ndarray] = []
    margin = 90 * ref
    tries = 0
    while len(parts) < n_parts and tries < 400:
        tries += 1
        across = cut_rate > 0 and rng.random() < cut_rate
        if across:
            side = int(rng.integers(4))
            t = float(rng.uniform(0.1, 0.9))
            e = float(rng.uniform(-0.6, 0.6)) * design.large_half_len_px
            x, y = [(e, t * h), (w - 1 - e, t * h), (t * w, e), (t * w, h - 1 - e)][side]
        elif parts and rng.random() < density:
            base = parts[int(rng.integers(len(parts)))]
            r = rng.uniform(90, 330) * ref
            t = rng.uniform(0, 2 * np.pi)
            x, y = base.x_px + r * math.cos(t), base.y_px + r * math.sin(t)
        else:
            x, y = rng.uniform(margin, w - margin), rng.uniform(margin, h - margin)
        if not across and not (margin <= x <= w - margin and margin <= y <= h - margin):
            continue
        spec = DripPartSpec(
            x_px=float(x), y_px=float(y), angle_deg=float(rng.uniform(-180, 180)),
            z=0, bend_deg=float(rng.uniform(-max_bend_deg, max_bend_deg)),
            end_bend_deg=(float(rng.uniform(-35, 35)), float(rng.uniform(-35, 35))),
            scale=float(rng.uniform(0.96, 1.04)))
        if not legacy:
            random_part_shape(rng, design, spec)
            spec.bend_deg = float(rng.uniform(-max_bend_deg, max_bend_deg))
        if scrap_bend_deg is not None and not parts:
            spec.bend_deg = float(scrap_bend_deg)
        if scrap_rate > 0 and rng.random() < scrap_rate:
            spec.bend_deg = float(rng.choice([-1, 1]) * rng.uniform(15.0, 25.0))
        cm = _chamber_mask(spec, w, h, design)
        area = cm.sum()
        ok = area > 0
        for om in cmasks:
            inter = (cm & om).sum()
            if inter > max_cover * area or inter > max_cover * om.sum():
                ok = False
                break
        g = part_polygons(spec, design)
        sc = g["small_c"]
        if not across and not (20 <= sc[0] <= w - 20 and 20 <= sc[1] <= h - 20):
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
                     seed=int(rng.integers(2**31)), exposure=float(rng.uniform(0.93, 1.05)),
                     design=design)


#: backlight and ambient levels (fractions of full scale) per lighting level of the
#: randomized family: the backlight ages and is set by the light sweep, the room varies
FAMILY_LIGHTING = {"low": dict(backlight=(0.55, 0.8), ambient=(0.0, 0.05)),
                   "medium": dict(backlight=(0.8, 0.97), ambient=(0.05, 0.12)),
                   "intense": dict(backlight=(0.95, 1.15), ambient=(0.12, 0.25))}


def random_lighting(rng: np.random.Generator, lighting: str) -> dict:
    """Backlight and ambient levels and colours for one scene of the randomized family
    (keyword arguments of :class:`DripScene`): intense ambient light lifts green and
    blue, a strong backlight may clip the red channel."""
    L = FAMILY_LIGHTING[lighting]
    leak = float(rng.uniform(0.05, 0.18))
    return dict(lighting=lighting, backlight=float(rng.uniform(*L["backlight"])),
                ambient=float(rng.uniform(*L["ambient"])),
                backlight_bgr=(leak * float(rng.uniform(0.6, 1.0)), leak, 0.93),
                ambient_bgr=(float(rng.uniform(0.8, 1.05)), 1.0, float(rng.uniform(0.75, 1.0))))


def family_scene(rng: np.random.Generator, design: DripDesign, lighting: str,
                 n_parts: int | None = None, cut_rate: float = 0.04,
                 scrap_rate: float = 0.03) -> DripScene:
    """One scene of the randomized family: parts of ``design`` (1-6 by default, up to
    half a chamber hidden under others, a few cut by the border or bent to scrap) under
    randomized lighting."""
    if n_parts is None:
        n_parts = int(rng.integers(1, 7))
    sc = random_drip_scene(rng, n_parts=n_parts, lighting=lighting, design=design,
                           max_cover=0.5, cut_rate=cut_rate, scrap_rate=scrap_rate)
    for k, v in random_lighting(rng, lighting).items():
        setattr(sc, k, v)
    return sc


def teach_scene(angle_deg: float = 0.0, lighting: str = "medium",
                design: DripDesign = DEFAULT_DESIGN, **scene_kw) -> DripScene:
    """A single straight, nominal part in the middle of the frame (a teach image);
    ``scene_kw`` override the other :class:`DripScene` fields (noise, levels)."""
    kw = dict(lighting=lighting, noise_sigma=1.5, seed=1, design=design)
    kw.update(scene_kw)
    return DripScene(parts=[DripPartSpec(WIDTH / 2, HEIGHT / 2, angle_deg)], **kw)


def scene_to_dict(scene: DripScene) -> dict:
    """JSON-able description (for logs and simulated-camera metadata)."""
    d = asdict(scene)
    d["design"] = design_to_dict(scene.design)
    return d


__all__ = ["AMBIENT_BGR", "BACKLIGHT_BGR", "COVER_MIN_PX", "DEFAULT_DESIGN", "FAMILY_LIGHTING",
           "HEIGHT", "LIGHTING", "SCRAP_BEND_DEG", "WIDTH", "DripDesign", "DripPartSpec",
           "DripScene", "family_scene", "footprint_full", "part_polygons", "random_design",
           "random_drip_scene", "random_lighting", "render_drip_scene", "scene_to_dict",
           "teach_scene", "truth"]
