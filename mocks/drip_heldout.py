"""A second, independently designed drip-scene generator: the held-out family (issue 15).

Nothing here is shared with :mod:`mocks.drip_part` / :mod:`mocks.drip_scene` (the
renderer the locator and the judge were developed on).  It models another
supplier's part and another camera with other physics choices, so that the
benchmark's figures on it estimate performance on parts never seen here.  It was
written before any score on it was looked at, and nothing in ``vision/`` was tuned
on it.

The part: a **swept body** along a centre line, not a union of polygons.  A radius
profile ``r(s)`` along the arc length ``s`` gives, from the small-side tube tip to
the large-side tube tip: tube, small chamber, neck (the centre line turns by the
part's bend here, spread over the neck), large chamber, tube.  Chamber outlines
are profiles: ``spindle`` (sin^p), ``capsule`` (a cylinder with conical
shoulders), ``teardrop`` (asymmetric, widest off-centre).  Tubes have a stiffness:
their centre line's curvature is a random walk whose spread is the inverse of the
stiffness, so a soft tube curls and a stiff one stays nearly straight.

Optics, per pixel, linear light, then a camera:

* **Transmission through a hollow thin-walled cylinder.**  At normalised lateral
  offset ``q = d / r`` (0 on the axis, 1 at the outline) the ray crosses the wall
  twice over a path that grows as ``1 / sqrt(1 - q^2)``; absorption
  ``exp(-mu * path)`` and a Fresnel / refraction loss that rises as ``q^k`` toward
  the outline (light is bent out of the lens there).  ``q`` comes from the
  distance to the outline and the local radius (distance transform and its local
  maximum), so the profile follows the real outline, tapers included.
* **Inner structure by design**: a drip spike (a thin rod from the neck into the
  small chamber), a filter disk (a mottled, darker band across the large
  chamber), a liquid meniscus line, a printed ring on the neck.
* **What lies beneath** a part is seen through two plastic walls: a mixture of a
  refracted, slightly displaced sharp copy (``clear`` share) and a scattered,
  blurred copy (haze sigma by design), dimmed by the upper part's transmission.
  Absorption multiplies, so overlaps are darker.
* **Backlight**: non-uniform (smooth field +-8-20 %), aged (periodic LED-strip
  bands, a dim corner), its red leaking into green and blue by 5-20 %.
* **Ambient light**: cool room light (blue > green > red) reflected by the parts
  (more at grazing walls, a specular streak by design) and by the conveyor.
* **Camera**: defocus as a pillbox (not a Gaussian) of radius 0-2.2 px, photon and
  read noise in linear light, a Bayer mosaic demosaiced by OpenCV, a gamma of
  1-1/1.8, JPEG compression at quality 55-92.
* **Scenes**: 1-6 parts; parts dropped onto others; a few cut by the frame border.

Coordinates: pixels, x right, y down; an angle is positive when it turns +x toward
+y.  A part's grasp point is the centre of its large chamber (the middle of its
arc-length range on the centre line); its angle is the direction from the small
chamber's centre to the large one's.  Truth layer as the validation README counts
it: ``lower`` when parts above cover at least :data:`COVER_MIN_PX` of its footprint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

WIDTH, HEIGHT = 2592, 1944
COVER_MIN_PX = 150
SCRAP_BEND_DEG = 12.0
PROFILES = ("spindle", "capsule", "teardrop")
#: ambient (fraction of full scale) and backlight ranges per lighting label
LEVELS = {"low": dict(ambient=(0.0, 0.05), backlight=(0.55, 0.8)),
          "medium": dict(ambient=(0.05, 0.13), backlight=(0.78, 0.98)),
          "intense": dict(ambient=(0.13, 0.28), backlight=(0.92, 1.12))}


@dataclass(frozen=True)
class HeldoutDesign:
    """Another supplier's part (px).  See the module docstring."""

    large_profile: str
    large_len: float
    large_r: float
    small_profile: str
    small_len: float
    small_r: float
    neck_len: float
    neck_r: float
    tube_r: float
    tube_len: tuple
    tube_stiffness: float      # 1: soft (curls), 10: stiff
    wall_mu: float             # absorption of one wall crossing at the axis
    fresnel_k: float           # exponent of the edge loss
    fresnel_max: float         # loss at the outline
    spike: float               # drip spike length / small chamber length (0: none)
    filter_band: float         # share of the large chamber with a filter disk (0: none)
    meniscus: bool
    ring: bool
    streak: float              # specular streak strength (0: none)
    haze_px: float             # blur of what lies beneath, sigma
    clear: float               # share of what lies beneath seen sharp (refracted)
    max_bend_deg: float


@dataclass
class HeldoutPart:
    x_px: float
    y_px: float
    angle_deg: float
    z: int = 0
    bend_deg: float = 0.0
    scale: float = 1.0
    tube_len: tuple = (1.0, 1.0)
    tube_seed: int = 0


@dataclass
class HeldoutScene:
    design: HeldoutDesign
    parts: list = field(default_factory=list)
    lighting: str = "medium"
    seed: int = 0
    width: int = WIDTH
    height: int = HEIGHT
    backlight: float = 0.9
    ambient: float = 0.08
    leak_g: float = 0.1
    leak_b: float = 0.06
    nonuniform: float = 0.12
    bands: float = 0.03
    defocus_px: float = 0.8
    gamma: float = 1.0
    jpeg_quality: int = 85
    read_noise: float = 1.5


def random_heldout_design(rng: np.random.Generator) -> HeldoutDesign:
    """Draw a design of the held-out supplier."""
    large_r = float(rng.uniform(36, 56))
    ratio = float(rng.uniform(1.12, 1.55))             # large / small, by area's sqrt
    large_len = float(rng.uniform(2.4, 3.6)) * large_r
    small_len = float(rng.uniform(2.0, 3.2)) * large_r / ratio
    small_r = large_r * large_len / ratio ** 2 / small_len
    small_r = float(np.clip(small_r, 0.55 * large_r, 0.95 * large_r))
    neck_r = float(rng.uniform(0.28, 0.55)) * small_r
    tube_r = float(rng.uniform(0.45, 0.85)) * neck_r
    return HeldoutDesign(
        large_profile=str(rng.choice(PROFILES)), large_len=large_len, large_r=large_r,
        small_profile=str(rng.choice(PROFILES)), small_len=small_len, small_r=small_r,
        neck_len=float(rng.uniform(0.5, 1.8)) * small_r, neck_r=neck_r,
        tube_r=max(4.5, tube_r),
        tube_len=(float(rng.uniform(60, 220)), float(rng.uniform(60, 220))),
        tube_stiffness=float(rng.uniform(1.0, 10.0)),
        wall_mu=float(rng.uniform(0.05, 0.3)), fresnel_k=float(rng.uniform(4, 14)),
        fresnel_max=float(rng.uniform(0.55, 0.9)),
        spike=float(rng.uniform(0.3, 0.8)) if rng.random() < 0.6 else 0.0,
        filter_band=float(rng.uniform(0.15, 0.4)) if rng.random() < 0.4 else 0.0,
        meniscus=bool(rng.random() < 0.3), ring=bool(rng.random() < 0.4),
        streak=float(rng.uniform(0.1, 0.5)) if rng.random() < 0.5 else 0.0,
        haze_px=float(rng.uniform(2.0, 9.0)), clear=float(rng.uniform(0.0, 0.45)),
        max_bend_deg=float(rng.uniform(2.0, 7.0)))


def _profile(kind: str, t: np.ndarray) -> np.ndarray:
    """Radius share (0-1) over t in [0, 1] along a chamber."""
    t = np.clip(t, 0.0, 1.0)
    if kind == "spindle":
        return np.sin(np.pi * t) ** 0.45
    if kind == "capsule":
        return np.clip(np.minimum(t, 1 - t) / 0.18, 0.0, 1.0) ** 0.7
    # teardrop: widest at 65 % of the length
    u = np.where(t < 0.65, t / 0.65, (1 - t) / 0.35)
    return np.clip(u, 0, 1) ** 0.5


def _centreline(d: HeldoutDesign, p: HeldoutPart, step: float = 1.5):
    """Points (n, 2) px, radius (n,), arc-length marks of the chambers, in the image."""
    sc = p.scale
    rng = np.random.default_rng(p.tube_seed)
    tl = [d.tube_len[0] * p.tube_len[0], d.tube_len[1] * p.tube_len[1]]
    seg = [tl[0], d.small_len, d.neck_len, d.large_len, tl[1]]
    edges = np.cumsum([0.0] + seg) * sc
    s = np.arange(0.0, edges[-1], step)
    r = np.empty_like(s)
    k = np.zeros_like(s)                       # curvature (rad / px)
    for i, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
        m = (s >= a) & (s < b)
        t = (s[m] - a) / max(b - a, 1e-6)
        if i in (0, 4):
            r[m] = d.tube_r * sc
            n = int(m.sum())
            walk = np.cumsum(rng.normal(0, 1, n)) / math.sqrt(max(n, 1))
            k[m] = walk * (0.012 / d.tube_stiffness) + rng.normal(0, 0.004 / d.tube_stiffness)
        elif i == 1:
            r[m] = np.maximum(d.small_r * sc * _profile(d.small_profile, t[::-1]
                                                         if d.small_profile == "teardrop" else t),
                              np.where(t < 0.5, d.tube_r, d.neck_r) * sc)
        elif i == 2:
            r[m] = d.neck_r * sc
            k[m] = math.radians(-p.bend_deg) / max(b - a, 1e-6)
        else:
            r[m] = np.maximum(d.large_r * sc * _profile(d.large_profile, t),
                              np.where(t < 0.5, d.neck_r, d.tube_r) * sc)
    r = cv2.GaussianBlur(r.reshape(1, -1).astype(np.float32), (0, 0), 2.0).ravel()
    # integrate heading from the large chamber's centre both ways (the part's frame)
    s_mid = 0.5 * (edges[3] + edges[4])
    i0 = int(np.argmin(np.abs(s - s_mid)))
    head = np.zeros_like(s)
    head[i0:] = np.cumsum(np.r_[0.0, k[i0:-1]]) * step
    head[:i0 + 1] = -np.cumsum(np.r_[0.0, k[i0:0:-1]])[::-1] * step
    th = head + math.radians(p.angle_deg)
    dx, dy = np.cos(th) * step, np.sin(th) * step
    x = np.empty_like(s)
    y = np.empty_like(s)
    x[i0:] = np.cumsum(np.r_[0.0, dx[i0:-1]])
    y[i0:] = np.cumsum(np.r_[0.0, dy[i0:-1]])
    x[:i0 + 1] = -np.cumsum(np.r_[0.0, dx[i0:0:-1]])[::-1]
    y[:i0 + 1] = -np.cumsum(np.r_[0.0, dy[i0:0:-1]])[::-1]
    pts = np.stack([x + p.x_px, y + p.y_px], 1)
    marks = dict(small=(edges[1], edges[2]), neck=(edges[2], edges[3]),
                 large=(edges[3], edges[4]))
    return s, pts, r, th, marks


def _outline(pts, r, th):
    nrm = np.stack([-np.sin(th), np.cos(th)], 1)
    left = pts + nrm * r[:, None]
    right = pts - nrm * r[:, None]
    return np.concatenate([left, right[::-1]], 0)


def _at(s, pts, v):
    return np.array([np.interp(v, s, pts[:, 0]), np.interp(v, s, pts[:, 1])])


def part_geometry(d: HeldoutDesign, p: HeldoutPart) -> dict:
    """Outline polygon, chamber polygons, grasp point and axis angle of a part."""
    s, pts, r, th, mk = _centreline(d, p)
    out = dict(outline=_outline(pts, r, th), s=s, pts=pts, r=r, th=th, marks=mk)
    for name in ("small", "large"):
        a, b = mk[name]
        m = (s >= a) & (s <= b)
        out[name + "_poly"] = _outline(pts[m], r[m], th[m])
        out[name + "_c"] = _at(s, pts, 0.5 * (a + b))
    v = out["large_c"] - out["small_c"]
    out["angle_deg"] = math.degrees(math.atan2(v[1], v[0]))
    return out


def _box(poly, w, h, margin=12):
    x0, y0 = np.floor(poly.min(0)).astype(int) - margin
    x1, y1 = np.ceil(poly.max(0)).astype(int) + margin
    return max(0, x0), max(0, y0), min(w, x1), min(h, y1)


def _mask(poly, box):
    x0, y0, x1, y1 = box
    m = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.fillPoly(m, [np.round((poly - (x0, y0)) * 16).astype(np.int32)], 1, cv2.LINE_AA, 4)
    return m


def _part_optics(d: HeldoutDesign, g: dict, box, rng):
    """(footprint 0-1, transmission, reflection share) of one part in its box."""
    x0, y0, x1, y1 = box
    hw = (y1 - y0, x1 - x0)
    m8 = _mask(g["outline"], box)
    hi = np.zeros(hw, np.uint8)
    cv2.fillPoly(hi, [np.round((g["outline"] - (x0, y0)) * 4).astype(np.int32)], 255,
                 cv2.LINE_AA, 2)
    fp = hi.astype(np.float32) / 255.0
    # lateral offset q = d / r: the distance to the nearest centre-line sample and that
    # sample's radius (distance transform with labels of the centre-line pixels)
    src = np.full(hw, 255, np.uint8)
    cl = np.round(g["pts"] - (x0, y0)).astype(np.int64)
    okc = (cl[:, 0] >= 0) & (cl[:, 0] < hw[1]) & (cl[:, 1] >= 0) & (cl[:, 1] < hw[0])
    src[cl[okc, 1], cl[okc, 0]] = 0
    dcen, lab = cv2.distanceTransformWithLabels(src, cv2.DIST_L2, 5,
                                                labelType=cv2.DIST_LABEL_PIXEL)
    # label k (1-based) is the k-th zero pixel in row-major order
    zy, zx = np.nonzero(src == 0)
    rmap = np.zeros(hw, np.float32)
    rad_img = np.zeros(hw, np.float32)
    rad_img[cl[okc, 1], cl[okc, 0]] = g["r"][okc]
    rad_of_label = np.r_[1.0, rad_img[zy, zx]]
    rmap = rad_of_label[lab].astype(np.float32)
    q = np.clip(dcen / np.maximum(rmap, 1.0), 0.0, 0.999)
    dist = cv2.distanceTransform((hi > 127).astype(np.uint8), cv2.DIST_L2, 5)
    path = 1.0 / np.sqrt(1.0 - q * q)
    T = np.exp(-d.wall_mu * np.minimum(path, 6.0)) * (1.0 - d.fresnel_max * q ** d.fresnel_k)
    T = T.astype(np.float32)
    refl = (0.15 + 0.7 * q ** 4).astype(np.float32)
    s, pts = g["s"], g["pts"]

    def line_at(v, width, dark, half=None):
        c = _at(s, pts, v)
        j = int(np.argmin(np.abs(s - v)))
        t = np.array([math.cos(g["th"][j]), math.sin(g["th"][j])])
        n = np.array([-t[1], t[0]]) * (g["r"][j] if half is None else half)
        lm = np.zeros(hw, np.uint8)
        a, b = c + n - (x0, y0), c - n - (x0, y0)
        cv2.line(lm, tuple(np.round(a * 16).astype(int)), tuple(np.round(b * 16).astype(int)),
                 255, max(1, int(round(width))), cv2.LINE_AA, 4)
        T[:] *= 1.0 - dark * (lm.astype(np.float32) / 255.0)

    mk = g["marks"]
    if d.spike > 0:                            # drip spike from the neck into the small chamber
        a, b = mk["small"]
        v0, v1 = b, b - d.spike * (b - a)
        sel = (s <= v0) & (s >= v1)
        sp = np.zeros(hw, np.uint8)
        cv2.polylines(sp, [np.round((pts[sel] - (x0, y0)) * 16).astype(np.int32)], False, 255,
                      max(2, int(0.12 * d.neck_r * 2)), cv2.LINE_AA, 4)
        T *= 1.0 - 0.45 * cv2.GaussianBlur(sp.astype(np.float32) / 255.0, (0, 0), 0.8)
    if d.filter_band > 0:                      # a mottled filter disk across the large chamber
        a, b = mk["large"]
        fm = np.zeros(hw, np.uint8)
        sel = (s >= a + 0.1 * (b - a)) & (s <= a + (0.1 + d.filter_band) * (b - a))
        if sel.sum() > 2:
            cv2.fillPoly(fm, [np.round((_outline(pts[sel], g["r"][sel] * 0.92, g["th"][sel])
                                        - (x0, y0)) * 16).astype(np.int32)], 255, cv2.LINE_AA, 4)
            tex = rng.normal(0, 1, hw).astype(np.float32)
            tex = cv2.GaussianBlur(tex, (0, 0), 1.5)
            T *= 1.0 - (fm.astype(np.float32) / 255.0) * np.clip(0.22 + 0.5 * tex, 0, 0.6)
    if d.meniscus:
        a, b = mk["large"]
        line_at(a + 0.7 * (b - a), 2, 0.35)
    if d.ring:
        a, b = mk["neck"]
        line_at(0.5 * (a + b), max(3, 0.4 * d.neck_r), 0.3, half=d.neck_r * 1.05)
    if d.streak > 0:                           # a specular streak along one side
        refl += d.streak * np.exp(-((q - 0.55) / 0.08) ** 2).astype(np.float32) * (
            dist > 0).astype(np.float32)
    T = fp * T + (1.0 - fp)
    return fp, T, refl * fp, m8


def _pillbox(img, radius):
    if radius < 0.3:
        return img
    k = int(math.ceil(radius)) * 2 + 1
    ker = np.zeros((k * 4, k * 4), np.uint8)
    cv2.circle(ker, (k * 2, k * 2), int(round(radius * 4)), 255, -1, cv2.LINE_AA)
    ker = cv2.resize(ker.astype(np.float32), (k, k), interpolation=cv2.INTER_AREA)
    return cv2.filter2D(img, -1, ker / ker.sum())


def render_heldout(sc: HeldoutScene) -> np.ndarray:
    """Render a scene: (height, width, 3) uint8 BGR."""
    w, h, d = sc.width, sc.height, sc.design
    rng = np.random.default_rng(sc.seed)
    acc = np.ones((h, w), np.float32)           # transmitted backlight share
    amb = np.zeros((h, w), np.float32)          # reflected room light share
    for p in sorted(sc.parts, key=lambda q: q.z):
        g = part_geometry(d, p)
        box = _box(g["outline"], w, h, margin=int(4 * d.haze_px) + 6)
        x0, y0, x1, y1 = box
        if x1 <= x0 or y1 <= y0:
            continue
        fp, T, refl, _ = _part_optics(d, g, box, rng)
        sub = acc[y0:y1, x0:x1]
        dx, dy = rng.normal(0, 1.5, 2)
        shifted = cv2.warpAffine(sub, np.float32([[1, 0, dx], [0, 1, dy]]), (x1 - x0, y1 - y0),
                                 borderMode=cv2.BORDER_REPLICATE)
        hazed = cv2.GaussianBlur(sub, (0, 0), d.haze_px)
        below = d.clear * shifted + (1 - d.clear) * hazed
        acc[y0:y1, x0:x1] = (sub * (1 - fp) + below * fp) * T
        asub = amb[y0:y1, x0:x1]
        amb[y0:y1, x0:x1] = (asub * (1 - fp) + cv2.GaussianBlur(asub, (0, 0), d.haze_px)
                             * fp) * T + refl
    # backlight: smooth non-uniformity, aged LED-strip bands, a dim corner
    yy, xx = np.mgrid[0:h:8, 0:w:8].astype(np.float32)
    field_ = np.ones_like(xx)
    for _ in range(3):
        fx, fy, ph = rng.uniform(0.3, 1.5), rng.uniform(0.3, 1.5), rng.uniform(0, 6.3)
        field_ += sc.nonuniform / 3 * np.cos(2 * np.pi * (fx * xx / w + fy * yy / h) + ph)
    period = rng.uniform(80, 220)
    field_ *= 1.0 - sc.bands * (0.5 + 0.5 * np.cos(2 * np.pi * xx / period))
    cx, cy = rng.choice([0, w]), rng.choice([0, h])
    field_ *= 1.0 - 0.12 * np.exp(-(((xx - cx) ** 2 + (yy - cy) ** 2) / (0.35 * w) ** 2))
    field_ = cv2.resize(field_, (w, h), interpolation=cv2.INTER_LINEAR)
    back = acc * field_ * sc.backlight
    room = amb + 0.3                             # the conveyor reflects room light too
    lin = np.empty((h, w, 3), np.float32)
    amb_bgr = (1.0, 0.92, 0.7)                   # cool room light: blue > green > red
    for c, leak in enumerate((sc.leak_b, sc.leak_g, 1.0)):
        lin[:, :, c] = back * leak + room * sc.ambient * amb_bgr[c]
    lin = _pillbox(lin, sc.defocus_px)
    # photon + read noise in linear light (full well ~ 8000 e-)
    noise = np.empty_like(lin)
    cv2.setRNGSeed(int(rng.integers(2**31)))
    cv2.randn(noise, (0.0,) * 3, (1.0,) * 3)
    var = cv2.max(lin, 0.0) * (1.0 / 8000.0) + (sc.read_noise / 255.0) ** 2
    lin += noise * cv2.sqrt(var)
    np.clip(lin, 0.0, 1.0, out=lin)
    # Bayer mosaic (BGGR) and demosaicing
    raw = np.empty((h, w), np.float32)
    raw[0::2, 0::2] = lin[0::2, 0::2, 0]
    raw[0::2, 1::2] = lin[0::2, 1::2, 1]
    raw[1::2, 0::2] = lin[1::2, 0::2, 1]
    raw[1::2, 1::2] = lin[1::2, 1::2, 2]
    if sc.gamma != 1.0:
        raw = cv2.pow(raw, sc.gamma)
    raw8 = cv2.convertScaleAbs(raw, alpha=255.0)
    img = cv2.cvtColor(raw8, cv2.COLOR_BayerRG2BGR)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(sc.jpeg_quality)])
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)


def heldout_truth(sc: HeldoutScene) -> list[dict]:
    """Per part: x, y, angle_deg, layer, covered_px, cut, scrap (as drip_scene.truth)."""
    w, h, d = sc.width, sc.height, sc.design
    geo = [part_geometry(d, p) for p in sc.parts]
    full = []
    for g in geo:
        m = np.zeros((h, w), np.uint8)
        cv2.fillPoly(m, [np.round(g["outline"] * 16).astype(np.int32)], 1, cv2.LINE_8, 4)
        full.append(m.astype(bool))
    out = []
    for i, (p, g) in enumerate(zip(sc.parts, geo)):
        cov = np.zeros((h, w), bool)
        for j, q in enumerate(sc.parts):
            if j != i and q.z > p.z:
                cov |= full[j]
        cpx = int((cov & full[i]).sum())
        ch = np.concatenate([g["small_poly"], g["large_poly"]], 0)
        cut = bool((ch[:, 0] < 0).any() or (ch[:, 0] > w - 1).any() or (ch[:, 1] < 0).any()
                   or (ch[:, 1] > h - 1).any())
        out.append(dict(x=float(g["large_c"][0]), y=float(g["large_c"][1]),
                        angle_deg=g["angle_deg"], layer="lower" if cpx >= COVER_MIN_PX else "upper",
                        covered_px=cpx, cut=cut, scrap=abs(p.bend_deg) >= SCRAP_BEND_DEG, z=p.z))
    return out


def _random_part(rng, d, x, y):
    return HeldoutPart(x_px=float(x), y_px=float(y), angle_deg=float(rng.uniform(-180, 180)),
                       bend_deg=float(rng.uniform(-d.max_bend_deg, d.max_bend_deg)),
                       scale=float(rng.uniform(0.96, 1.05)),
                       tube_len=(float(rng.uniform(0.7, 1.3)), float(rng.uniform(0.7, 1.3))),
                       tube_seed=int(rng.integers(2**31)))


def _lighting(rng, sc: HeldoutScene):
    L = LEVELS[sc.lighting]
    sc.backlight = float(rng.uniform(*L["backlight"]))
    sc.ambient = float(rng.uniform(*L["ambient"]))
    sc.leak_g = float(rng.uniform(0.06, 0.2))
    sc.leak_b = float(rng.uniform(0.03, 0.12))
    sc.nonuniform = float(rng.uniform(0.08, 0.2))
    sc.bands = float(rng.uniform(0.0, 0.06))
    sc.defocus_px = float(rng.uniform(0.0, 2.2))
    sc.gamma = float(rng.choice([1.0, 1 / 1.8, 1 / 1.4]))
    sc.jpeg_quality = int(rng.integers(55, 93))
    sc.read_noise = float(rng.uniform(0.8, 3.0))


def heldout_teach_scene(rng: np.random.Generator, d: HeldoutDesign) -> HeldoutScene:
    """One part of ``d`` alone, nearly straight, under medium light."""
    sc = HeldoutScene(design=d, lighting="medium", seed=int(rng.integers(2**31)))
    _lighting(rng, sc)
    sc.defocus_px = min(sc.defocus_px, 1.0)
    p = _random_part(rng, d, WIDTH / 2 + rng.uniform(-200, 200), HEIGHT / 2 + rng.uniform(-150, 150))
    p.bend_deg = float(rng.uniform(-1.5, 1.5))
    p.scale, p.tube_len = 1.0, (1.0, 1.0)
    sc.parts = [p]
    return sc


def heldout_scene(rng: np.random.Generator, d: HeldoutDesign, lighting: str,
                  n_parts: int | None = None, cut_rate: float = 0.06) -> HeldoutScene:
    """1-6 parts of ``d``: dropped at random or onto another part (overlap), a few
    across the frame border; chambers at most 40 % hidden by another's chambers."""
    if n_parts is None:
        n_parts = int(rng.integers(1, 7))
    sc = HeldoutScene(design=d, lighting=lighting, seed=int(rng.integers(2**31)))
    _lighting(rng, sc)
    body = d.large_len + d.neck_len + d.small_len
    margin = 0.6 * body
    parts, masks = [], []
    tries = 0
    while len(parts) < n_parts and tries < 300:
        tries += 1
        across = rng.random() < cut_rate
        if across:
            side = int(rng.integers(4))
            t = float(rng.uniform(0.15, 0.85))
            e = float(rng.uniform(-0.3, 0.3)) * d.large_len
            x, y = [(e, t * HEIGHT), (WIDTH - 1 - e, t * HEIGHT), (t * WIDTH, e),
                    (t * WIDTH, HEIGHT - 1 - e)][side]
        elif parts and rng.random() < 0.45:
            b = parts[int(rng.integers(len(parts)))]
            rr, t = rng.uniform(0.35, 1.2) * body, rng.uniform(0, 2 * np.pi)
            x, y = b.x_px + rr * math.cos(t), b.y_px + rr * math.sin(t)
            if not (margin <= x <= WIDTH - margin and margin <= y <= HEIGHT - margin):
                continue
        else:
            x, y = rng.uniform(margin, WIDTH - margin), rng.uniform(margin, HEIGHT - margin)
        p = _random_part(rng, d, x, y)
        g = part_geometry(d, p)
        if not across and not (10 <= g["small_c"][0] <= WIDTH - 10
                               and 10 <= g["small_c"][1] <= HEIGHT - 10):
            continue
        cm = np.zeros((HEIGHT // 4, WIDTH // 4), np.uint8)
        for poly in (g["small_poly"], g["large_poly"]):
            cv2.fillPoly(cm, [np.round(poly / 4 * 16).astype(np.int32)], 1, cv2.LINE_8, 4)
        cm = cm.astype(bool)
        a = cm.sum()
        if a == 0 or any((cm & o).sum() > 0.4 * min(a, o.sum()) for o in masks):
            continue
        parts.append(p)
        masks.append(cm)
    for p, z in zip(parts, rng.permutation(len(parts))):
        p.z = int(z)
    sc.parts = parts
    return sc


__all__ = ["COVER_MIN_PX", "HeldoutDesign", "HeldoutPart", "HeldoutScene", "heldout_scene",
           "heldout_teach_scene", "heldout_truth", "part_geometry", "random_heldout_design",
           "render_heldout"]
