"""Teach the drip-chamber template from one image of one part (seed 000, Sec. 2.3 B).

From the image, the grasp point (centre of the larger chamber) and the axis
angle (from the smaller chamber to the larger one; x right, y down, positive
turns +x toward +y), :func:`teach_drip` measures the part and builds

* the two *global* contours: the outline's upper and lower side,
* the four *local* contours: upper and lower walls of each chamber,

between cut lines 10 px beyond the chambers (the irregular, bending tube ends
are removed, Fig. 3 c-d).  The two chambers are unequal, so the template is
asymmetric: a part cannot be matched backwards or twice.  Nothing about the
part is assumed: the chambers are where the part's width profile along the
axis is wider than ``chamber_width_frac`` of its width at the grasp point; the
neck is what lies between them; the tubes are traced beyond them.
"""

from __future__ import annotations

import logging
import math

import cv2
import numpy as np

from cellctl.errors import ImageError
from vision.drip import match as M
from vision.drip import sharpness as SH
from vision.drip import tubes as TB
from vision.drip.model import (GLOBAL_LOWER, GLOBAL_UPPER, INNER, LARGE_LOWER, LARGE_UPPER, LEVELS,
                               MAX_POINTS, SMALL_LOWER, SMALL_UPPER, DripModel, check_params)
from vision.drip.preprocess import BACKLIGHT_WEIGHTS_RGB, binarize, check_image, to_gray

log = logging.getLogger(__name__)

HU, HV = 720, 320   # half size of the teach window (template px): parts up to 1440 px long


def canonical(gray: np.ndarray, grasp_xy, angle_deg, half_u=HU, half_v=HV, border=None):
    """Warp the image so the template frame is axis-aligned: pixel (u+half_u, v+half_v)."""
    a = math.radians(angle_deg)
    c, s = math.cos(a), math.sin(a)
    gx, gy = grasp_xy
    M_ = np.array([[c, -s, gx - c * half_u + s * half_v],
                   [s, c, gy - s * half_u - c * half_v]], np.float64)
    bval = float(np.median(gray)) if border is None else border
    return cv2.warpAffine(gray, M_, (2 * half_u, 2 * half_v),
                          flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=bval)


def _runs(flags: np.ndarray):
    d = np.diff(np.r_[0, flags.astype(np.int8), 0])
    return list(zip(np.nonzero(d == 1)[0], np.nonzero(d == -1)[0] - 1))


def _extend_chambers(cols: np.ndarray, small, large):
    """Grow the chamber cores to the chambers' full extent: outward while wider than
    1.3 x the tube ends, inward while clearly wider than the neck."""
    nz = np.nonzero(cols)[0]
    outside = np.r_[cols[nz[0]:small[0]], cols[large[1] + 1:nz[-1] + 1]]
    outside = outside[outside > 0]
    thin = float(np.median(outside)) if len(outside) else 0.0
    neck = float(cols[small[1] + 1:large[0]].min()) if large[0] > small[1] + 1 else 0.0
    s0, s1 = small
    l0, l1 = large
    # inward: while clearly wider than the neck (a long neck a little wider than its
    # narrowest point must not join a chamber)
    gap = cols[small[1] + 1:large[0]]
    neck = float(np.median(gap)) if len(gap) else neck
    in_s = neck + max(3.0, 0.12 * (float(cols[s0:s1 + 1].max()) - neck))
    in_l = neck + max(3.0, 0.12 * (float(cols[l0:l1 + 1].max()) - neck))
    while s0 > 0 and cols[s0 - 1] > 1.3 * thin:
        s0 -= 1
    while s1 + 1 < l0 and cols[s1 + 1] > in_s:
        s1 += 1
    while l0 - 1 > s1 and cols[l0 - 1] > in_l:
        l0 -= 1
    while l1 + 1 < len(cols) and cols[l1 + 1] > 1.3 * thin:
        l1 += 1
    return (int(s0), int(s1)), (int(l0), int(l1))


def _width_profile(part: np.ndarray) -> np.ndarray:
    """(W,) float width of the part mask per teach-window column: the span from its first
    to its last row.  A clear chamber whose interior the binarisation leaves out (only
    its dotted or thin outline is darker than the backlight, the hole is not closed) is
    as wide as its outline; for a solid mask the span is the pixel count."""
    on = part > 0
    any_ = on.any(0)
    first = np.where(any_, np.argmax(on, 0), 0)
    last = np.where(any_, part.shape[0] - 1 - np.argmax(on[::-1], 0), -1)
    return np.where(any_, last - first + 1, 0).astype(float)


def _find_chambers(cols: np.ndarray, frac: float):
    """The two chambers from the width profile along the axis (teach-window columns).

    The neck is the deepest valley of the profile between the grasp point and a wider
    region behind it; each chamber is the run around its own widest column where the
    part is wider than neck + ``frac`` x (that width - neck), grown to its full extent
    (:func:`_extend_chambers`).  Returns ((s0, s1), (l0, l1)) column ranges."""
    c = np.convolve(cols, np.ones(5) / 5.0, mode="same")
    w0 = c[HU - 3:HU + 4].mean()
    if w0 < 8:
        raise ImageError("the grasp point is not on a chamber (the part is too thin there)")
    nz = np.nonzero(cols)[0]
    lo = int(nz[0])
    if HU - lo < 12:
        raise ImageError("no smaller chamber found behind the grasp point along -angle "
                         "(check --angle: it points from the smaller chamber to the larger)")
    seg = c[lo:HU + 1]
    behind = np.maximum.accumulate(seg)                      # widest so far from the far end
    ahead = np.maximum.accumulate(seg[::-1])[::-1]           # widest up to the grasp point
    depth = np.minimum(behind, ahead) - seg
    k = int(np.argmax(depth))
    if depth[k] < 0.1 * w0:
        raise ImageError("no smaller chamber found behind the grasp point along -angle "
                         "(check --angle: it points from the smaller chamber to the larger)")
    neck_u = lo + k
    neck_w = c[neck_u]
    hi = int(nz[-1])

    def run(lo_, hi_):
        peak = lo_ + int(np.argmax(c[lo_:hi_ + 1]))
        thr = neck_w + frac * (c[peak] - neck_w)
        a = b = peak
        while a > lo_ and c[a - 1] > thr:
            a -= 1
        while b < hi_ and c[b + 1] > thr:
            b += 1
        return a, b

    small = run(lo, neck_u)
    large = run(neck_u, hi)
    if not large[0] <= HU <= large[1]:
        raise ImageError("the grasp point is not inside a chamber")
    if small[1] - small[0] < 6:
        raise ImageError("no smaller chamber found behind the grasp point along -angle "
                         "(check --angle: it points from the smaller chamber to the larger)")
    small, large = _extend_chambers(cols, small, large)
    a_s = float(cols[small[0]:small[1] + 1].sum())
    a_l = float(cols[large[0]:large[1] + 1].sum())
    if a_s >= a_l:
        raise ImageError("the chamber at the grasp point is not the larger one "
                         f"(areas {a_l:.0f} vs {a_s:.0f} px behind it)")
    return small, large


def _part_mask(gray, grasp_xy, angle_deg, roi):
    """The taught part in the teach window: (canonical grey, part mask 0/1)."""
    h, w = gray.shape
    back = float(np.percentile(gray, 90))
    inside = np.full((h, w), 255, np.uint8)
    if roi is not None:
        x0, y0, x1, y1 = (int(round(v)) for v in roi)
        if not (0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h):
            raise ImageError(f"ROI {roi} is outside the {w}x{h} image")
        g2 = np.full_like(gray, int(back))
        g2[y0:y1, x0:x1] = gray[y0:y1, x0:x1]
        gray = g2
        inside[:] = 0
        inside[y0:y1, x0:x1] = 255
    can = canonical(gray, grasp_xy, angle_deg, border=back)
    seen = canonical(inside, grasp_xy, angle_deg, border=0)
    mask, _ = binarize(can, open_px=3, close_px=9, bg_px=255)
    n, lab = cv2.connectedComponents(mask)
    k = lab[HV, HU]
    if k == 0:
        ys, xs = np.nonzero(lab)
        if len(xs) == 0:
            raise ImageError("no part found in the teach image (is the backlight on?)")
        j = np.argmin((xs - HU) ** 2 + (ys - HV) ** 2)
        if (xs[j] - HU) ** 2 + (ys[j] - HV) ** 2 > 40 ** 2:
            raise ImageError("no part at the grasp point in the teach image")
        k = lab[ys[j], xs[j]]
    part = (lab == k).astype(np.uint8)
    edge = cv2.dilate(part, np.ones((5, 5), np.uint8)) & (seen < 128)
    if edge.any() or part[:, :2].any() or part[:, -2:].any() or part[:2].any() or part[-2:].any():
        raise ImageError("the taught part touches the image border or the ROI; teach on a part "
                         "that lies entirely in the image")
    return can, part


def _tube_side(can, part, dist, u_end, sign, P, rng):
    """Trace one tube end beyond the chamber edge at column ``u_end`` (sign -1: small side)."""
    cols = range(u_end + sign * 2, u_end + sign * 14, sign)
    cen = []
    for c in cols:
        if not 0 <= c < part.shape[1]:
            break
        idx = np.nonzero(part[:, c])[0]
        if len(idx):
            cen.append((c, float(np.median(idx))))
    if len(cen) < 4:
        return None
    cen = np.array(cen, float)
    hw = float(np.median([dist[int(round(y)), int(x)] for x, y in cen]))
    if hw < 1.0:
        return None
    d = cen[-1] - cen[0]
    heading = math.atan2(d[1], d[0])
    root = cen[0]
    tmpl = TB.normalise(-np.where(np.abs(TB._offsets(hw)) <= hw, 1.0, 0.0))
    max_len = 1.5 * HU
    for it in range(3):   # a bar first, then the tube's own cross-section and width
        centre, cc, _ = TB.trace(can, (1, 0, 0), root, heading, hw, tmpl, max_len, min_ncc=0.6)
        if len(centre) < 4:
            return None
        heads = np.arctan2(*np.gradient(centre, axis=0)[2:-1, ::-1].T)
        if it == 0:
            # the width where the tube is darker than halfway between the backlight beside
            # it and its darkest (the binarised mask widens thin dark lines)
            wide = TB.cross_sections(can, (1, 0, 0), centre[2:-1], heads, 2.5 * hw + 6)
            prof = np.nanmean(wide, 0)
            off = TB._offsets(2.5 * hw + 6)
            k0 = int(np.argmin(np.abs(off)))
            lo, bgv = float(np.nanmin(prof[max(0, k0 - 3):k0 + 4])), float(np.nanmax(prof))
            dark = prof < 0.5 * (lo + bgv)
            a = b = k0
            while a > 0 and dark[a - 1]:
                a -= 1
            while b < len(dark) - 1 and dark[b + 1]:
                b += 1
            spacing = off[1] - off[0]
            hw = float(np.clip(0.5 * (b - a + 1) * spacing, 1.0, hw))
        prof = TB.cross_sections(can, (1, 0, 0), centre[2:-1], heads, hw)
        tmpl = TB.normalise(np.nanmean(prof, 0))
    length = float(np.sum(np.linalg.norm(np.diff(centre, axis=0), axis=1)))
    return dict(root=root - (HU, HV), heading=heading, hw=hw, profile=tmpl, length_px=length,
                centre=(centre - (HU, HV)).astype(np.float32).astype(np.float64))


def teach_drip(image: np.ndarray, grasp_xy, angle_deg: float, roi=None,
               weights_rgb=BACKLIGHT_WEIGHTS_RGB, **params) -> DripModel:
    """Teach the template from one image holding one part alone.

    Parameters
    ----------
    image : (H, W, 3) uint8 BGR (or (H, W) uint8 grey: the model then expects grey).
    grasp_xy : (x, y) px, centre of the larger chamber.
    angle_deg : axis direction from the smaller chamber to the larger one;
        x right, y down, positive turns +x toward +y.
    roi : optional (x0, y0, x1, y1) px; pixels outside it are ignored.
    weights_rgb : Eq. 7 weights (R, G, B); default the backlight's red minus the
        ambient light (:data:`vision.drip.preprocess.BACKLIGHT_WEIGHTS_RGB`).
    **params : overrides of :data:`vision.drip.model.DEFAULT_PARAMS` (within their ranges).

    Raises
    ------
    ImageError when the image is unusable or no part lies at the grasp point;
    ModelError for an unknown or out-of-range parameter.
    """
    color = isinstance(image, np.ndarray) and image.ndim == 3 and image.shape[-1] == 3
    image = check_image(image, expect_color=color)
    P = check_params(params)
    gray = to_gray(image, weights_rgb)
    h, w = gray.shape
    gx, gy = float(grasp_xy[0]), float(grasp_xy[1])
    if not (0 <= gx < w and 0 <= gy < h) or not math.isfinite(angle_deg):
        raise ImageError(f"grasp point ({gx:.1f}, {gy:.1f}) is outside the {w}x{h} image")
    can, part = _part_mask(gray, (gx, gy), angle_deg, roi)
    cols = part.sum(0).astype(float)
    try:
        small, large = _find_chambers(cols, P["chamber_width_frac"])
    except ImageError as exc:
        if "not inside a chamber" not in str(exc):
            raise
        # a clear chamber whose interior the binarisation left out: its outline's span
        cols = _width_profile(part)
        small, large = _find_chambers(cols, P["chamber_width_frac"])
    su0, su1 = small[0] - HU, small[1] - HU
    lu0, lu1 = large[0] - HU, large[1] - HU
    ys, _ = np.nonzero(part[:, small[0]:small[1] + 1])
    small_c = np.array([(small[0] + small[1]) / 2 - HU, ys.mean() - HV])
    hinge_u = (small[1] + large[0]) / 2 - HU
    hv = part[:, int(hinge_u + HU)]
    hinge = np.array([hinge_u, (np.nonzero(hv)[0].mean() - HV) if hv.any() else 0.0])
    cut = (su0 - P["cut_px"], lu1 + P["cut_px"])
    area_px = float(part.sum())
    cnts, _ = cv2.findContours(part, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    fp = (max(cnts, key=cv2.contourArea)[:, 0, :] - (HU, HV)).astype(np.float32)
    chambers = []
    for r in (small, large):
        ys, xs = np.nonzero(part[:, r[0]:r[1] + 1])
        hull = cv2.convexHull(np.stack([xs + r[0], ys], 1).astype(np.float32))[:, 0, :]
        chambers.append(hull - np.array([HU, HV], np.float32))
    body = []
    for a, b in ((cut[0], hinge_u + 1), (hinge_u - 1, cut[1])):
        m = np.zeros_like(part)
        a, b = int(max(0, a + HU)), int(min(part.shape[1], b + HU + 1))
        m[:, a:b] = part[:, a:b]
        cs, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        body.append((max(cs, key=cv2.contourArea)[:, 0, :] - (HU, HV)).astype(np.float32))
    rng = np.random.default_rng(12345)
    levels = _levels(can, part, cut, (su0, su1), (lu0, lu1), small_c, rng)
    # each template point's edge strength on the training image: the layer judge's reference
    L0 = levels[0]
    levels[0]["sharp"] = SH.edge_strength(can, (1, 0, 0), L0["pts"].astype(np.float64) + (HU, HV),
                                          L0["dirs"])
    levels[0]["sharp"] = np.nan_to_num(levels[0]["sharp"],
                                       nan=float(np.nanmedian(levels[0]["sharp"])))
    dist = cv2.distanceTransform(part, cv2.DIST_L2, 3)
    tubes = [_tube_side(can, part, dist, small[0], -1, P, rng),
             _tube_side(can, part, dist, large[1], +1, P, rng)]
    for t in tubes:
        if t is not None:
            pts, dirs, _ = TB.tube_edges(t["centre"], t["hw"])
            e = SH.edge_strength(can, (1, 0, 0), pts + (HU, HV), dirs)
            t["edge"] = float(np.nanmedian(e)) if np.isfinite(e).any() else 0.0
    gap = cols[small[1] + 1:large[0]]
    measured = {
        "large_length_px": int(large[1] - large[0] + 1),
        "large_width_px": int(cols[large[0]:large[1] + 1].max()),
        "small_length_px": int(small[1] - small[0] + 1),
        "small_width_px": int(cols[small[0]:small[1] + 1].max()),
        "size_ratio": round(math.sqrt(cols[large[0]:large[1] + 1].sum()
                                      / cols[small[0]:small[1] + 1].sum()), 3),
        "neck_length_px": int(len(gap)), "neck_width_px": float(np.median(gap)) if len(gap) else 0.0,
        "tube_width_px": [round(2 * t["hw"], 1) if t else 0.0 for t in tubes],
        "tube_length_px": [round(t["length_px"], 1) if t else 0.0 for t in tubes],
        "S_unit_px": area_px, "points": [int(len(levels[lv]["pts"])) for lv in LEVELS],
        "small_centre_u_px": round(float(small_c[0]), 1),
        "backlight_grey": float(np.median(can[part == 0])),
    }
    if not len(gap):
        log.warning("teach: no neck found between the chambers")
    model = DripModel(levels=levels, footprint=fp, body=body, chambers=chambers, small_c=small_c,
                      hinge=hinge, cut=cut, length_px=float(cut[1] - cut[0]),
                      width_px=float(cols[int(HU + cut[0]):int(HU + cut[1]) + 1].max()),
                      area_px=area_px, tubes=tubes, measured=measured,
                      teach_pose=(gx, gy, float(angle_deg)), color=color,
                      weights_rgb=tuple(float(v) for v in weights_rgb), params=P)
    log.info("taught drip model: %s", measured)
    return model


def _levels(can, part, cut, srange, lrange, small_c, rng) -> dict:
    """Template edge points at the pyramid levels, with their contour labels."""
    su0, su1 = srange
    lu0, lu1 = lrange
    cut_mask = np.zeros_like(part)
    cut_mask[:, int(HU + cut[0]):int(HU + cut[1]) + 1] = 1
    body = cv2.dilate(part, np.ones((7, 7), np.uint8)) * cut_mask
    outer = cv2.morphologyEx(part, cv2.MORPH_GRADIENT, np.ones((5, 5), np.uint8))
    levels = {}
    for lv in LEVELS:
        f = 1 << lv
        g = can if f == 1 else cv2.resize(can, (can.shape[1] // f, can.shape[0] // f),
                                           interpolation=cv2.INTER_AREA)
        gs = cv2.GaussianBlur(g, (0, 0), 1.0)
        dx = cv2.Sobel(gs, cv2.CV_32F, 1, 0, ksize=3)
        dy = cv2.Sobel(gs, cv2.CV_32F, 0, 1, ksize=3)
        mag = M.magnitude(dx, dy)
        bm = cv2.resize(body, (g.shape[1], g.shape[0]), interpolation=cv2.INTER_NEAREST)
        om = cv2.resize(outer, (g.shape[1], g.shape[0]), interpolation=cv2.INTER_NEAREST)
        lo = float(np.percentile(mag[bm > 0], 70 if lv == 0 else 45))
        edges = cv2.Canny(dx.astype(np.int16), dy.astype(np.int16), 0.5 * lo, lo, L2gradient=True)
        ys, xs = np.nonzero((edges > 0) & (bm > 0))
        if len(xs) < 20:
            raise ImageError(f"too few edges on the part at pyramid level {lv}")
        if len(xs) > MAX_POINTS[lv]:
            sel = np.sort(rng.choice(len(xs), MAX_POINTS[lv], replace=False))
            ys, xs = ys[sel], xs[sel]
        d = np.stack([dx[ys, xs], dy[ys, xs]], 1)
        m = np.linalg.norm(d, axis=1)
        # level px such that full-res template px = f x level px (pixel i of level f is
        # centred on full-res f i + (f - 1) / 2): a level-f pose (t_f, angle) is then the
        # full-res pose (f t_f + (f - 1) / 2, angle) at any angle
        c = (f - 1) / 2.0
        pts = np.stack([xs + (c - HU) / f, ys + (c - HV) / f], 1).astype(np.float32)
        u, v = pts[:, 0] * f, pts[:, 1] * f
        labels = np.full(len(pts), INNER, np.int8)
        on_out = om[ys, xs] > 0
        labels[on_out & (v < 0)] = GLOBAL_UPPER
        labels[on_out & (v >= 0)] = GLOBAL_LOWER
        in_s = (u >= su0 - 2) & (u <= su1 + 2)
        in_l = (u >= lu0 - 2) & (u <= lu1 + 2)
        labels[in_s & (v < small_c[1])] = SMALL_UPPER
        labels[in_s & (v >= small_c[1])] = SMALL_LOWER
        labels[in_l & (v < 0)] = LARGE_UPPER
        labels[in_l & (v >= 0)] = LARGE_LOWER
        levels[lv] = dict(pts=pts, dirs=(d / m[:, None]).astype(np.float32), labels=labels,
                          mag=float(np.median(m)))
    return levels
