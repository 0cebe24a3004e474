"""One drip chamber for the scene renderer: its design, outline and transmission.

A drip chamber (seed 000) is a translucent, flexible part: two unequal bubble
chambers joined by a short neck, and a flexible tube end on each side.  A
:class:`DripDesign` holds everything about one supplier's part (chamber
outlines and sizes, neck, collar, tubes, wall darkness, translucency, inner
structure); a :class:`DripPartSpec` places one part of that design in a scene
with its own pose, neck bend, tube curvature and length, and scale.

Part frame: pixels at scale 1, u along the axis from the small chamber to the
large one, v = u turned +90 deg (image x right, y down: a positive angle turns
+x toward +y).  Origin = centre of the large chamber (the grasp point).

:data:`DEFAULT_DESIGN` is the renderer's original part (superellipse chambers,
long neck, wide tubes); the simulated cell and the per-lighting benchmark use
it.  :func:`random_design` draws other suppliers' parts (the randomized family
of the benchmark).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

#: chamber outline kinds: superellipse exponent, or the egg-shaped bulb
SHAPES = {"ellipse": 2.0, "superellipse": 2.6, "rounded_rect": 4.0, "bulb": 2.0}


@dataclass(frozen=True)
class DripDesign:
    """One part design (px at scale 1; see the module docstring for the frame).

    large_*, small_* : chamber outline kind (:data:`SHAPES`), half length along u,
        half width along v; ``bulb_k`` widens a bulb toward its +u end (negative:
        toward -u).
    gap_px : free neck length between the chambers; neck_hw_px its half width;
        collar_px : length of a collar ring on the neck at the small chamber
        (0: none); the small chamber turns about the neck's middle (the hinge).
    tube_hw_px : (small side, large side) tube half widths; tube_len_px their
        nominal lengths; tube_len_spread : per-part length factor 1 +- this;
        tube_max_bend_deg : per-part total curvature of each tube within +-this;
        tube_s_curve : probability that a tube bends one way then the other.
    max_bend_deg : the per-part bend at the neck is drawn within +-this.
    Transmission: interior_loss (1 - interior transmission), wall_px /
        wall_dark (the outer rim), chamber_wall_px / chamber_wall_dark (the
        chambers' thicker rim), chamber_dark (extra loss inside the chambers),
        core_gain (a brighter lens-like core in each chamber, 0: none),
        tip_dark (a dark drip tip inside the small chamber at the neck, 0: none),
        reflection (specular highlights under ambient light, 0: none),
        edge_blur_px (own edges: sharp but not ideal).
    blur_below_px, dim_below : what lies beneath the part is seen through it
        blurred by this sigma and dimmed by this factor.
    """

    large_shape: str = "superellipse"
    large_half_len_px: float = 72.0
    large_half_wid_px: float = 50.0
    small_shape: str = "superellipse"
    small_half_len_px: float = 46.0
    small_half_wid_px: float = 34.0
    bulb_k: float = 0.0
    gap_px: float = 72.0
    neck_hw_px: float = 19.0
    collar_px: float = 0.0
    tube_hw_px: tuple = (9.0, 11.0)
    tube_len_px: tuple = (105.0, 105.0)
    tube_len_spread: float = 0.0
    tube_max_bend_deg: float = 35.0
    tube_s_curve: float = 0.0
    max_bend_deg: float = 4.0
    interior_loss: float = 0.20
    wall_px: float = 5.0
    wall_dark: float = 0.62
    chamber_wall_px: float = 8.0
    chamber_wall_dark: float = 0.45
    chamber_dark: float = 0.06
    core_gain: float = 0.0
    tip_dark: float = 0.0
    reflection: float = 0.0
    edge_blur_px: float = 0.8
    blur_below_px: float = 5.0
    dim_below: float = 0.88

    @property
    def small_c_u(self) -> float:
        """u of the small chamber's centre."""
        return -(self.large_half_len_px + self.gap_px + self.small_half_len_px)

    @property
    def hinge_u(self) -> float:
        """u of the neck's pivot (middle of the free neck)."""
        return -self.large_half_len_px - 0.5 * self.gap_px + 2.0

    @property
    def size_ratio(self) -> float:
        """Large / small chamber size: the square root of their outlines' area ratio."""
        return math.sqrt(_area(chamber_outline(self.large_shape, 0.0, self.large_half_len_px,
                                               self.large_half_wid_px, self.bulb_k))
                         / _area(chamber_outline(self.small_shape, 0.0, self.small_half_len_px,
                                                 self.small_half_wid_px, self.bulb_k)))


DEFAULT_DESIGN = DripDesign()


@dataclass
class DripPartSpec:
    """One part of a scene.

    x_px, y_px : grasp point (centre of the large chamber) in the image.
    angle_deg : direction of the large-chamber half of the axis (x right, y down,
        positive turns +x toward +y).  With ``bend_deg`` != 0 the truth angle
        (small -> large chamber centre) differs slightly; see ``drip_scene.truth``.
    z : stacking order, higher is on top.
    bend_deg : turn of the small chamber about the neck.
    end_bend_deg : (small-side tube, large-side tube) total bend of each end.
    scale : size factor (1.0 = nominal).
    tube_len : (small side, large side) length factors of the tubes.
    s_curve : (small side, large side) the tube bends back by its second half.
    """

    x_px: float
    y_px: float
    angle_deg: float
    z: int = 0
    bend_deg: float = 0.0
    end_bend_deg: tuple[float, float] = (0.0, 0.0)
    scale: float = 1.0
    tube_len: tuple[float, float] = (1.0, 1.0)
    s_curve: tuple[bool, bool] = (False, False)


# -- outlines --------------------------------------------------------------------
def chamber_outline(shape: str, c: float, a: float, b: float, bulb_k: float = 0.0,
                    n: int = 72) -> np.ndarray:
    """(n, 2) outline of a chamber centred at u = c, half length a, half width b."""
    if shape not in SHAPES:
        raise ValueError(f"chamber shape must be one of {sorted(SHAPES)}, got {shape!r}")
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ct, st = np.cos(t), np.sin(t)
    p = SHAPES[shape]
    u = c + a * np.sign(ct) * np.abs(ct) ** (2 / p)
    v = b * np.sign(st) * np.abs(st) ** (2 / p)
    if shape == "bulb":
        v = v * (1.0 + bulb_k * ct) / (1.0 + abs(bulb_k))
    return np.stack([u, v], 1)


def _area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1))))


def _tube(u0: float, length: float, hw: float, bend_deg: float, sign: float,
          s_curve: bool = False) -> np.ndarray:
    """Polygon of a tube leaving the chamber at u0 along sign*u, bending progressively
    (an arc; ``s_curve``: the second half bends back)."""
    n = 16 if not s_curve else 24
    s = np.linspace(0, length, n)
    k = math.radians(bend_deg) / length
    th = k * s if not s_curve else np.where(s < length / 2, 2 * k * s, 2 * k * (length - s))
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


def _rect(u0, u1, hw):
    return np.array([[u0, -hw], [u1, -hw], [u1, hw], [u0, hw]], float)


def part_polygons(spec: DripPartSpec, design: DripDesign = DEFAULT_DESIGN) -> dict:
    """Polygons of one part in image pixels.

    Returns
    -------
    dict with ``"shapes"`` (list of (N, 2) float arrays: filled regions, their union
    is the footprint), ``"chambers"`` (the two chamber outlines), ``"small_c"``,
    ``"large_c"`` (chamber centres, (2,) float, image px), ``"cores"`` (two core
    outlines), ``"tip"`` (drip-tip polygon), ``"collar"`` (collar polygon or None),
    ``"tubes"`` ([small side, large side] tube polygons).
    """
    d = design
    aL, bL, aS, bS = d.large_half_len_px, d.large_half_wid_px, d.small_half_len_px, \
        d.small_half_wid_px
    cS = d.small_c_u
    large = chamber_outline(d.large_shape, 0.0, aL, bL, d.bulb_k)
    small = chamber_outline(d.small_shape, cS, aS, bS, d.bulb_k)
    hinge_u = d.hinge_u
    # the neck reaches a little into both chambers (no gap at the joints)
    n0, n1 = cS + aS * (1.0 - 6.0 / 46.0), -aL * (1.0 - 1.0 / 6.0)
    neck_l = _rect(n0, hinge_u, d.neck_hw_px)
    neck_r = _rect(hinge_u - 4, n1, d.neck_hw_px)
    tl = d.tube_len_px
    tube_l = _tube(aL - 6.0, tl[1] * spec.tube_len[1], d.tube_hw_px[1], spec.end_bend_deg[1], +1,
                   spec.s_curve[1])
    tube_s = _tube(cS - aS + 6.0, tl[0] * spec.tube_len[0], d.tube_hw_px[0], spec.end_bend_deg[0],
                   -1, spec.s_curve[0])
    hinge = (hinge_u, 0.0)
    collar = None
    if d.collar_px > 0:
        u0 = cS + aS - 2.0
        collar = _rect(u0, u0 + d.collar_px, d.neck_hw_px * 1.2)
    tip = np.array([[cS + aS - 2, -0.22 * d.neck_hw_px - 2], [cS + 0.35 * aS, -1.5],
                    [cS + 0.35 * aS, 1.5], [cS + aS - 2, 0.22 * d.neck_hw_px + 2]], float)
    cores = [chamber_outline(d.small_shape, cS - 0.08 * aS, 0.55 * aS, 0.45 * bS, d.bulb_k, 48),
             chamber_outline(d.large_shape, 0.05 * aL, 0.6 * aL, 0.45 * bL, d.bulb_k, 48)]
    small_side = [_rot(p, spec.bend_deg, hinge) for p in (small, neck_l, tube_s)]
    small_c = _rot(np.array([[cS, 0.0]]), spec.bend_deg, hinge)[0]
    extra = [_rot(p, spec.bend_deg, hinge) for p in
             ([collar] if collar is not None else []) + [tip, cores[0]]]
    shapes_pf = small_side + [neck_r, large, tube_l] + (extra[:1] if collar is not None else [])
    a = math.radians(spec.angle_deg)
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]) * spec.scale
    t = np.array([spec.x_px, spec.y_px])

    def to_img(p):
        return p @ R.T + t

    return {"shapes": [to_img(p) for p in shapes_pf],
            "chambers": [to_img(small_side[0]), to_img(large)],
            "small_c": to_img(small_c[None])[0], "large_c": t.copy(),
            "cores": [to_img(extra[-1]), to_img(cores[1])], "tip": to_img(extra[-2]),
            "collar": to_img(extra[0]) if collar is not None else None,
            "tubes": [to_img(small_side[2]), to_img(tube_l)]}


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


def _rim(mask8: np.ndarray, px: float) -> np.ndarray:
    k = max(3, int(round(px)) | 1)
    return cv2.subtract(mask8, cv2.erode(mask8, cv2.getStructuringElement(cv2.MORPH_ELLIPSE,
                                                                            (k, k))))


def part_maps(spec: DripPartSpec, w: int, h: int, design: DripDesign = DEFAULT_DESIGN):
    """Footprint (0..1), transmission and reflection maps of one part in its bounding box.

    Returns (x0, y0, x1, y1), footprint float32 (h', w'), transmission float32,
    highlight float32 (specular reflection, 0 without ``design.reflection``), or
    (box, None, None, None) for a part outside the frame.
    """
    d = design
    g = part_polygons(spec, d)
    box = _bbox(g["shapes"], 3 * d.blur_below_px + 4, w, h)
    x0, y0, x1, y1 = box
    shape = (y1 - y0, x1 - x0)
    if shape[0] <= 0 or shape[1] <= 0:
        return box, None, None, None
    off = np.array([x0, y0], float)
    fp8 = _fill(g["shapes"], shape, off)
    ch8 = _fill(g["chambers"], shape, off)
    wall = _rim(fp8, d.wall_px * spec.scale)
    chwall = _rim(ch8, d.chamber_wall_px * spec.scale)
    fp = fp8.astype(np.float32) / 255.0
    T = 1.0 - d.interior_loss * fp
    T *= 1.0 - d.wall_dark * wall.astype(np.float32) / 255.0
    T *= 1.0 - d.chamber_wall_dark * chwall.astype(np.float32) / 255.0
    T *= 1.0 - d.chamber_dark * ch8.astype(np.float32) / 255.0
    if d.collar_px > 0 and g["collar"] is not None:
        col = _rim(_fill([g["collar"]], shape, off), 3.0 * spec.scale)
        T *= 1.0 - 0.5 * d.wall_dark * col.astype(np.float32) / 255.0
    if d.core_gain > 0:
        core = cv2.GaussianBlur(_fill(g["cores"], shape, off).astype(np.float32) / 255.0,
                                (0, 0), 2.0 * spec.scale)
        T *= 1.0 + d.core_gain * core
    if d.tip_dark > 0:
        T *= 1.0 - d.tip_dark * _fill([g["tip"]], shape, off).astype(np.float32) / 255.0
    np.minimum(T, 1.0, out=T)
    T = cv2.GaussianBlur(T, (0, 0), d.edge_blur_px)  # the part's own edges: sharp but not ideal
    hi = np.zeros_like(T)
    if d.reflection > 0:
        # glints on the chambers' upper-left shoulders (light from one side of the room)
        for ch in g["chambers"]:
            c = ch.mean(0)
            q = c + 0.55 * (ch[np.argmin(ch[:, 0] + ch[:, 1])] - c)
            r = max(3.0, 0.12 * np.ptp(ch[:, 0]))
            cv2.circle(hi, tuple(int(v) for v in np.round(q - off)), int(r), 1.0, -1,
                       cv2.LINE_AA)
        hi = cv2.GaussianBlur(hi, (0, 0), 2.5) * d.reflection
    return box, fp, T, hi


# -- random designs --------------------------------------------------------------------
def random_design(rng: np.random.Generator) -> DripDesign:
    """Draw another supplier's part: chamber shapes (ellipse, superellipse, rounded
    rectangle, bulb) and sizes with a large/small size ratio of 1.1-1.5, neck length and
    width, collar, tube width, length and curvature, wall darkness, translucency,
    inner structure (brighter core, drip tip, reflections), blur of what lies beneath."""
    shapes = ("ellipse", "superellipse", "rounded_rect", "bulb")
    ls = shapes[int(rng.integers(len(shapes)))]
    ss = ls if rng.random() < 0.7 else shapes[int(rng.integers(len(shapes)))]
    aL = float(rng.uniform(55, 85))
    bL = aL * float(rng.uniform(0.6, 0.8))
    ratio = float(rng.uniform(1.1, 1.5))
    aS = aL / ratio * float(rng.uniform(0.92, 1.08))
    bS = min(bL / ratio * float(rng.uniform(0.92, 1.08)), aS * 0.95)
    # the ratio holds for the outlines' areas (chamber shapes differ in fill)
    kb = float(rng.choice([-1, 1]) * rng.uniform(0.15, 0.35))
    f = ratio / math.sqrt(_area(chamber_outline(ls, 0.0, aL, bL, kb))
                          / _area(chamber_outline(ss, 0.0, aS, bS, kb)))
    aS, bS = aS / f, bS / f
    neck_hw = float(rng.uniform(0.25, 0.5)) * bS
    tube_hw_l = float(rng.uniform(2.0, 11.0))
    tube_hw_s = tube_hw_l * float(rng.uniform(0.7, 1.0))
    wall_px = float(rng.uniform(3.0, 6.0))
    return DripDesign(
        large_shape=ls, large_half_len_px=aL, large_half_wid_px=bL, small_shape=ss,
        small_half_len_px=aS, small_half_wid_px=bS,
        bulb_k=kb,
        gap_px=float(rng.uniform(22, 80)), neck_hw_px=neck_hw,
        collar_px=float(rng.uniform(6, 16)) if rng.random() < 0.5 else 0.0,
        tube_hw_px=(max(2.0, tube_hw_s), tube_hw_l),
        tube_len_px=(float(rng.uniform(50, 170)), float(rng.uniform(50, 170))),
        tube_len_spread=float(rng.uniform(0.0, 0.35)),
        tube_max_bend_deg=float(rng.uniform(15, 70)),
        tube_s_curve=float(rng.uniform(0, 0.4)),
        max_bend_deg=float(rng.uniform(1.0, 5.0)),
        interior_loss=float(rng.uniform(0.1, 0.35)),
        wall_px=wall_px, wall_dark=float(rng.uniform(0.4, 0.72)),
        chamber_wall_px=wall_px + float(rng.uniform(0.0, 4.0)),
        chamber_wall_dark=float(rng.uniform(0.25, 0.55)),
        chamber_dark=float(rng.uniform(0.0, 0.12)),
        core_gain=float(rng.uniform(0.05, 0.25)) if rng.random() < 0.5 else 0.0,
        tip_dark=float(rng.uniform(0.3, 0.6)) if rng.random() < 0.5 else 0.0,
        reflection=float(rng.uniform(0.3, 1.0)) if rng.random() < 0.5 else 0.0,
        edge_blur_px=float(rng.uniform(0.6, 1.3)),
        blur_below_px=float(rng.uniform(3.0, 7.0)),
        dim_below=float(rng.uniform(0.8, 0.95)))


def random_part_shape(rng: np.random.Generator, design: DripDesign, spec: DripPartSpec) -> None:
    """Per-part variation of a design, drawn into ``spec`` in place: tube curvature and
    length, S-curved tubes, neck bend, scale."""
    spec.end_bend_deg = (float(rng.uniform(-1, 1) * design.tube_max_bend_deg),
                         float(rng.uniform(-1, 1) * design.tube_max_bend_deg))
    sp = design.tube_len_spread
    spec.tube_len = (float(rng.uniform(1 - sp, 1 + sp)), float(rng.uniform(1 - sp, 1 + sp)))
    spec.s_curve = (bool(rng.random() < design.tube_s_curve),
                    bool(rng.random() < design.tube_s_curve))
    spec.bend_deg = float(rng.uniform(-design.max_bend_deg, design.max_bend_deg))
    spec.scale = float(rng.uniform(0.97, 1.03))


def design_to_dict(design: DripDesign) -> dict:
    """JSON-able description of a design."""
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(design).items()}


__all__ = ["DEFAULT_DESIGN", "SHAPES", "DripDesign", "DripPartSpec", "chamber_outline",
           "design_to_dict", "part_maps", "part_polygons", "random_design",
           "random_part_shape", "replace", "field"]
