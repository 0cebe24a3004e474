"""Finding a taught corner: candidates by shape, the decision by the plate's surface.

Image frame: x right, y down, pixels; a positive angle turns +x toward +y.

1. HALCON-style pyramid search for the shape (:mod:`vision.corner.levels`): the coarsest
   level exhaustively over positions and angles, the best local maxima refined level by
   level, the finest with a sub-pixel least-squares fit of the arms' edge lines.
2. Each candidate gets the hybrid score ``U = F ** lambda * S ** (1 - lambda)``:
   ``F`` the shape score (for a two-arm corner the geometric mean of the two arms'
   scores, so that a corner needs both of its arms; each arm's score is the mean
   over its 24 px segments of |mean cosine|, polarity free per segment), ``S`` the plate
   score of the corner's interior (:func:`vision.corner.plate.plate_score`: energy at
   1-8 px scales against this image's own sensor noise).  Both are in [0, 1]; ``U`` is
   high only when both are, and ``lambda_ = 1`` gives the shape score alone.
3. Occlusion (:func:`vision.corner.occlusion.occluded`): the plate lies on top of everything, so a candidate with
   another candidate's sharp corner inside its interior is not the plate (a film's or the
   module's corner around the plate's).
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from cellctl.errors import ImageError
from vision.corner import extend, plate
from vision.corner import surface as surf
from vision.corner.image import to_gray
from vision.corner.levels import (_angles, _coarse, _from_level, _pyramid, _refine_level, _rot,
                                  _seg_matrix, _subpixel, _thin)
from vision.corner.model import POLARITIES, CornerModel
from vision.corner.occlusion import occluded
from vision.corner.surface import surface_at

log = logging.getLogger(__name__)

DEFAULT_MIN_SCORE = 0.7   # the documented default operating point (docs/CORNER_MATCHER.md)
N_CANDIDATES = 6          # candidates refined to full resolution
MAX_COARSE_LEVEL = 3      # 1/8 resolution at most: coarser, a weak plate edge and the films beside it merge
N_BESIDE = 2              # other angles' coarse maxima beside the best ones, refined too
N_TIGHT = 2               # the best coarse candidates refined a second time, without moving far
N_COARSE = 16             # coarse maxima ranked by the hybrid score at their coarse pose


@dataclass(frozen=True)
class CornerMatch:
    """One found corner (image frame: x right, y down; positive angle turns +x toward +y).

    Attributes
    ----------
    x, y : float
        The taught corner point in this image, sub-pixel.
    angle_deg : float
        Rotation of the template in the image relative to the training image.
    score : float
        Hybrid score U in [0, 1].
    shape_score : float
        F in [0, 1].
    surface_score : float
        S in [0, 1] (the plate score).
    t_global, t_local : float
        The plate score's parts: over the whole interior, and its worst block.
    """

    x: float
    y: float
    angle_deg: float
    score: float
    shape_score: float
    surface_score: float
    t_global: float = 0.0
    t_local: float = 0.0


def _arm_scores(model, roi, lev, x, y, a, polarity):
    """Each arm's shape score at pyramid level ``lev`` (pose in full-resolution pixels)."""
    pts, dirs = model.level(lev) if lev > 0 else _thin(model.points_xy, model.dirs_xy, 1500)
    key = ("arm_label", lev, len(pts))
    lab = model._cache.get(key)
    if lab is None:
        lab = model._cache.setdefault(key, model.arm_label(pts * 2.0 ** lev))
    xl = np.array([(x + 0.5) / 2 ** lev - 0.5], np.float32)
    yl = np.array([(y + 0.5) / 2 ** lev - 0.5], np.float32)
    out = []
    for k in (0, 1):
        akey = ("arm_pts", lev, len(pts), k)     # each arm's points: once per model
        arm = model._cache.get(akey)
        if arm is None:
            sel = lab == k
            arm = model._cache.setdefault(akey, (pts[sel], dirs[sel]) if sel.any() else None)
        if arm is None:
            out.append(0.0)
            continue
        p, d = arm
        out.append(max(0.0, float(roi.scores(p, d, xl, yl, [a], polarity,
                                             seg=_seg_matrix(model, p, lev))[0, 0])))
    return out


EDGE_Z = 3.0         # a segment whose edge contrast is this many noise sigmas is an edge
EDGE_SIDE_PX = 6.0   # the gradient this far to either side of an edge is its background
EXT_SHARE = 0.7      # this share of an arm's taught extension must carry its edge


@functools.lru_cache(maxsize=8)
def _segment_noise(sigma_px: float, seg_px: int = 24) -> float:
    """Std of the mean, over ``seg_px`` points along a line, of the gradient component across
    it (Gaussian ``sigma_px`` then Sobel) for unit white noise: the noise of an edge segment's
    mean (measured once on a simulated noise image)."""
    noise = np.random.default_rng(0).standard_normal((256, 256)).astype(np.float32)
    from vision.corner.image import gradients
    gx, _ = gradients(noise, sigma_px)
    m = gx[8:248, 8:8 + seg_px].mean(1)          # segments along y of the x-gradient
    return float(m.std())


def _arm_edge_z(model, roi, x, y, a, sigma_img, polarity, sharp=None):
    """Each arm's share of 24 px segments that carry an edge above this image's noise:
    per segment min(1, z / EDGE_Z), z = |mean gradient across the arm| over its noise (the
    sensor sigma through the gradient filter, averaged along the segment); polarity free
    per segment.  A weak but straight plate edge in heavy noise keeps its score (the unit
    gradients' cosines do not)."""
    pts, dirs = _thin(model.points_xy, model.dirs_xy, 1500)
    key = ("arm_label", 0, len(pts))
    lab = model._cache.get(key)
    if lab is None:
        lab = model._cache.setdefault(key, model.arm_label(pts))
    R = _rot(math.radians(a)).astype(np.float64)
    q = pts.astype(np.float64) @ R.T + [x, y]
    d = dirs.astype(np.float64) @ R.T
    # an edge is a peak of the gradient across the arm: what is as strong EDGE_SIDE_PX to
    # either side (a ramp, what the plate diffuses from under it, vignetting) does not count.
    # The three lines are sampled in one remap per gradient map: (3 N, 1) points
    p = np.concatenate([q + off * d for off in (0.0, EDGE_SIDE_PX, -EDGE_SIDE_PX)])
    px, py = p[:, 0:1].astype(np.float32), p[:, 1:2].astype(np.float32)
    gx = roi.sample(roi.gx, px, py)[:, 0].reshape(3, -1)
    gy = roi.sample(roi.gy, px, py)[:, 0].reshape(3, -1)
    c0, cp, cm = gx * d[:, 0] + gy * d[:, 1]
    sig_seg = max(sigma_img, 0.3) * _segment_noise(float(model.smooth_sigma))
    key = ("seg_ids", 0, len(pts))      # depends on the model only: once per model
    seg = model._cache.get(key)
    if seg is None:
        seg = model._cache.setdefault(key, model.segments(pts, 0))
    ids, n = seg
    out = []
    for k in (0, 1):
        sel = lab == k
        if not sel.any():
            out.append(0.0)
            if sharp is not None:
                sharp.append(0.0)
            continue
        cnt = np.bincount(ids[sel], minlength=n).astype(float)
        ok = cnt >= 6
        mean = [np.bincount(ids[sel], weights=v[sel], minlength=n)[ok] / cnt[ok] for v in (c0, cp, cm)]
        sg = np.ones(int(ok.sum())) if polarity == "use_polarity" else np.sign(mean[0])
        m = sg * mean[0] - 0.5 * (np.abs(mean[1]) + np.abs(mean[2]))
        # the difference of three segment means: its noise is about 1.2 times one's
        z = m / (1.2 * sig_seg * np.sqrt(24.0 / cnt[ok]))
        out.append(float(np.mean(np.clip(z / EDGE_Z, 0.0, 1.0))) if ok.any() else 0.0)
        if sharp is not None:
            # a sharp edge: above the noise, and most of its gradient a peak at the line
            # (a diffused step seen through a plate is a ramp: as strong 6 px beside it)
            pk = (z >= EDGE_Z) & (m >= SHARP_PEAK * np.abs(mean[0]))
            sharp.append(float(np.mean(pk)) if ok.any() else 0.0)
    return out


RESEAT_BELOW = 0.9    # candidates scoring below this try their arms moved inward
RESEAT_PX = 30        # how far inward (full-resolution pixels)
N_RESEAT = 2          # the candidates that try it


def _reseat(model, roi, x, y, a, polarity, max_alt: int = 2):
    """Poses with one or both arms moved inward (toward the corner's inside) onto the next
    parallel edge: for each arm its polarity-free score against the shift along its normal
    (0..RESEAT_PX px), the best local maxima beyond 3 px that reach half the arm's score."""
    o, e1, e2, _ = model.arm_frame()
    R = _rot(math.radians(a)).astype(np.float64)
    pts, dirs = _thin(model.points_xy, model.dirs_xy, 1500)
    key = ("arm_label", 0, len(pts))
    lab = model._cache.get(key)
    if lab is None:
        lab = model._cache.setdefault(key, model.arm_label(pts))
    shifts = np.arange(0.0, RESEAT_PX + 0.5, 1.0)
    per_arm = []
    normals = []
    for k, (e, other) in enumerate(((e1, e2), (e2, e1))):
        n = np.array([-e[1], e[0]])
        n = n if n @ other >= 0 else -n              # toward the inside
        N = R @ n
        normals.append(N)
        sel = lab == k
        p, d = pts[sel], dirs[sel]
        xs = (x + shifts * N[0]).astype(np.float32)
        ys = (y + shifts * N[1]).astype(np.float32)
        prof = roi.scores(p, d, xs, ys, [a], polarity, seg=_seg_matrix(model, p, 0))[0]
        peaks = [i for i in range(3, len(prof) - 1) if prof[i] >= prof[i - 1] and prof[i] >= prof[i + 1]
                 and prof[i] >= 0.5 * max(prof[0], 1e-6)]
        peaks.sort(key=lambda i: -prof[i])
        per_arm.append([0.0] + [float(shifts[i]) for i in peaks[:max_alt]])
    A = np.array(normals)
    out = []
    for d1 in per_arm[0]:
        for d2 in per_arm[1]:
            if d1 == 0.0 and d2 == 0.0:
                continue
            c = np.linalg.solve(A, np.array([d1, d2]))   # the corner's shift
            out.append((float(x + c[0]), float(y + c[1])))
    return out


SHARP_PEAK = 0.5          # an edge segment is sharp when this share of its gradient is a peak at the line
N_SUBPIXEL = 6            # candidates beyond the answers that may get the sub-pixel fit


def _shape_score(model, roi, x, y, a, polarity, ext=None, roi1=None, sigma_img=None, parts=None) -> float:
    """F at a pose: the two arms' geometric mean for a corner, the mean over all points else.

    Each arm scores the better of full resolution and pyramid level 1 (``roi1``): at level 1
    the noise is halved and a soft edge twice as sharp, so a weak but straight edge keeps
    its orientation there.  ``ext``: (unit gradients at the extension level, image shape):
    each arm's score then also covers its taught extension as far as the image shows it
    (weighted by length).  ``parts``: a dict that receives ``edge``, the geometric mean of
    the two arms' shares of sharp segments (an edge above the noise whose gradient peaks at
    the line: a sharp corner, not one diffused through a plate; 0 without ``sigma_img``)."""
    pts, dirs = _thin(model.points_xy, model.dirs_xy, 1500)
    xs, ys = np.array([x], np.float32), np.array([y], np.float32)
    if not model.has_arms:
        return max(0.0, float(roi.scores(pts, dirs, xs, ys, [a], polarity,
                                         seg=_seg_matrix(model, pts, 0))[0, 0]))
    f = []
    ext_sc = extend.extension_scores(model, ext[0][0], ext[0][1], ext[1], x, y, a, ext[2]) \
        if ext is not None else [(math.nan, 0.0)] * 2
    f0 = _arm_scores(model, roi, 0, x, y, a, polarity)
    f1 = _arm_scores(model, roi1, 1, x, y, a, polarity) if roi1 is not None else [0.0, 0.0]
    sh = [] if (parts is not None and sigma_img) else None
    fz = _arm_edge_z(model, roi, x, y, a, sigma_img, polarity, sh) if sigma_img else [0.0, 0.0]
    if parts is not None:
        parts["edge"] = math.sqrt(sh[0] * sh[1]) if sh else 0.0
    for k in (0, 1):
        fk = max(f0[k], f1[k], fz[k])
        fe, le = ext_sc[k]
        # a plate's edge runs on as far as the teach saw it (as far as this image shows);
        # a pad's, a label's or a small part's ends: the arm's score is scaled down by how
        # much of its edge is missing there
        if le >= extend.SEG_PX and math.isfinite(fe):
            fk *= min(1.0, fe / EXT_SHARE)
        f.append(fk)
    return math.sqrt(f[0] * f[1])


def _surface(model, gray, ppyr, x, y, a, sn, near=None, first_level=0):
    """(S, S_global, S_local): the plate score, or the first release's surface score for a
    model taught without arms and without the plate reference."""
    if not model.has_arms and len(model.plate_ref) == 0:
        s, tg, tl = surface_at(model, gray, x, y, a, sn)
        return s, tg, tl
    s, sg, sl, _ = plate.plate_score(model, ppyr, x, y, a, sn, near_px=near, first_level=first_level)
    return s, sg, sl


def _hybrid(f: float, s: float, lam: float) -> float:
    """U = F ** min(1, 2 lambda) * S ** min(1, 2 (1 - lambda)): the product at lambda = 0.5
    (a plate corner needs its arms *and* its flat inside), the shape score alone at 1."""
    return (max(f, 0.0) ** min(1.0, 2.0 * lam)) * (max(s, 0.0) ** min(1.0, 2.0 * (1.0 - lam)))


def _overlap(model, m1, m2) -> float:
    x0, y0, x1, y1 = model.bbox
    c = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    rects = []
    for m in (m1, m2):
        ctr = np.array([m.x, m.y]) + _rot(math.radians(m.angle_deg)).astype(float) @ c
        rects.append(((float(ctr[0]), float(ctr[1])), (x1 - x0, y1 - y0), m.angle_deg))
    ret, pts = cv2.rotatedRectangleIntersection(rects[0], rects[1])
    if ret == cv2.INTERSECT_NONE or pts is None:
        return 0.0
    inter = cv2.contourArea(cv2.convexHull(pts))
    return float(inter / max((x1 - x0) * (y1 - y0), 1e-9))


def find_corners(model: CornerModel, image, angle_range_deg=(-10.0, 10.0),
                 min_score: float = DEFAULT_MIN_SCORE, max_matches: int = 1, max_overlap: float = 0.5,
                 greediness: float = 0.8, polarity: str | None = None, num_levels: int | None = None,
                 lambda_: float | None = None, subpixel: bool = True,
                 n_candidates: int = N_CANDIDATES) -> list[CornerMatch]:
    """Find the taught corner in an image.

    Parameters
    ----------
    model : CornerModel
    image : ndarray (H, W) uint8/uint16 or BGR/BGRA colour
    angle_range_deg : (float, float)
        Rotations searched, degrees (x right, y down, positive turns +x toward +y);
        a span of 360 or more searches the full circle.
    min_score : float
        Threshold on the hybrid score U in [0, 1]; 0 always returns the best candidate.
        It only filters the answers: the search is the same for every threshold.
    max_matches : int
        Most matches returned, best first.
    max_overlap : float
        Largest allowed overlap (of the template's rotated bounding boxes,
        relative to its area) between two returned matches.
    greediness : float
        Kept for callers of the first release (the search no longer prunes on the
        threshold, so that a match does not depend on it).
    polarity : str, optional
        Overrides the model's polarity mode.
    num_levels : int, optional
        Pyramid levels above the base; default from the model.
    lambda_ : float, optional
        Overrides the model's shape weight (1 = shape score alone).
    subpixel : bool
        Least-squares edge fit for sub-pixel position and fine angle.
    n_candidates : int
        Candidates refined to full resolution.

    Returns
    -------
    list of CornerMatch
        Sorted by score, at most ``max_matches``; empty when none reaches ``min_score``.

    Raises
    ------
    ImageError
        Bad image, or one smaller than the template.
    """
    gray = to_gray(image)
    polarity = polarity or model.polarity
    if polarity not in POLARITIES:
        raise ImageError(f"polarity must be one of {POLARITIES}, got {polarity!r}")
    lam = model.lambda_ if lambda_ is None else float(lambda_)
    a0, a1 = (float(v) for v in angle_range_deg)
    if not (math.isfinite(a0) and math.isfinite(a1)) or a1 < a0:
        raise ImageError(f"angle range must be A0,A1 with A0 <= A1, got {angle_range_deg!r}")
    H, W = gray.shape
    bx0, by0, bx1, by1 = model.bbox
    if W < bx1 - bx0 or H < by1 - by0:
        raise ImageError(f"image {W}x{H} is smaller than the template "
                         f"({bx1 - bx0:.0f}x{by1 - by0:.0f} px)")
    full = a1 - a0 >= 360.0 - 1e-9
    # the coarsest level keeps a radius of >= 20 px (10 for the full circle): film corners
    # close to the plate's may merge there into one peak; the plate score and the finer
    # levels tell them apart
    L = (min(model.auto_levels(gray.shape, min_radius_px=10.0 if full else 20.0), MAX_COARSE_LEVEL)
         if num_levels is None else max(0, int(num_levels)))
    pyr = _pyramid(gray, L)
    sn = surf.estimate_noise(gray) if lam < 1 else 0.0  # the image's sensor noise, once
    ppyr = plate.pyramid(gray) if lam < 1 else None      # the plate score's float levels
    r0 = model.radius_px

    step_L = math.degrees(1.5 / max(r0 / 2 ** L, 1.0)) if L > 0 else math.degrees(1.0 / r0)
    cands, beside = _coarse(model, pyr[L], L, _angles(a0, a1, step_L), polarity, N_COARSE, 0.0)
    # rank the coarse maxima by the hybrid score already: the plate score is cheap at a few
    # poses, and it is what tells the plate from film corners and half-matches, which crowd
    # the shape-only ranking.  At the coarse pose the interior is looked at from further in
    # (the pose may be 2**L px and a step of angle off).  The other angles' maxima beside the
    # best ones are ranked on their own and add N_BESIDE candidates
    def coarse_rank(cs, n):
        if lam >= 1 or len(cs) <= n:
            return cs[:n]
        slack = 1.5 * 2 ** L + math.radians(step_L) * model.interior_px[1]
        near = model.interior_px[0] + slack if model.has_arms else None
        ranked = []
        for (x, y, a, f) in cs:
            # U <= F (S <= 1): a maximum whose shape score is below the n-th best hybrid
            # score so far cannot enter the n best; its plate score is not needed
            if len(ranked) >= n and _hybrid(f, 1.0, lam) < sorted(r[0] for r in ranked)[-n]:
                continue
            xf, yf = _from_level(x, L), _from_level(y, L)
            s = _surface(model, gray, ppyr, xf, yf, a, sn, near, first_level=1)[0]
            ranked.append((_hybrid(f, s, lam), x, y, a, f))
        ranked.sort(key=lambda r: -r[0])
        return [(x, y, a, f) for _, x, y, a, f in ranked[:n]]

    cands = coarse_rank(cands, n_candidates) + coarse_rank(beside, N_BESIDE)
    def refine(x, y, a, wins):
        roi1 = None
        for lev in range(L - 1, 0, -1):
            step = math.degrees(1.0 / max(r0 / 2 ** lev, 1.0))
            x, y = 2 * x + 0.5, 2 * y + 0.5
            x, y, a, _, roi1 = _refine_level(model, pyr[lev], lev, x, y, a, step, polarity, 1.0,
                                             win=wins[0] if lev == L - 1 else wins[1])
        x0f, y0f = (_from_level(x, 1), _from_level(y, 1)) if L > 0 else (x, y)
        return x0f, y0f, a, roi1

    refined = []
    for i, (x, y, a, f) in enumerate(cands):
        r = refine(x, y, a, (3, 2))
        refined.append(r)
        # a sharp film edge a few pixels beside a weak plate edge pulls the refinement onto
        # itself: the best coarse candidates are also refined without moving far
        if i < N_TIGHT and L > 1:
            t = refine(x, y, a, (1, 1))
            if math.hypot(t[0] - r[0], t[1] - r[1]) > 3.0:
                refined.append(t)

    ext = None
    if model.has_arms and float(np.sum(model.arm_ext_px)) > 0:
        img_e = pyr[extend.LEVEL] if L >= extend.LEVEL else extend.level_image(gray)
        ext = (extend.unit_gradients(img_e, model.min_contrast), gray.shape, img_e)
    step0 = math.degrees(1.0 / r0)

    surf_memo = {}   # pose -> plate score: candidates refined from different starts meet
    edge_of = {}     # pose -> the arms' sharp-edge share (for the occlusion test)

    def score(x, y, a, roi, roi1, surface=None):
        parts = {}
        F = _shape_score(model, roi, x, y, a, polarity, ext, roi1, sn if lam < 1 else None, parts)
        edge_of[(x, y, a)] = parts.get("edge", 0.0)
        if surface is not None:          # a sub-pixel step does not change what is inside
            s, tg, tl = surface
        elif lam < 1:
            if (x, y, a) not in surf_memo:
                near = plate.near_margin(plate.edge_sigma(model, gray, x, y, a)) if model.has_arms else None
                surf_memo[(x, y, a)] = _surface(model, gray, ppyr, x, y, a, sn, near)
            s, tg, tl = surf_memo[(x, y, a)]
        else:
            s, tg, tl = 0.0, 0.0, 0.0
        return CornerMatch(x, y, a, float(np.clip(_hybrid(F, s, lam), 0, 1)), F, s, tg, tl)

    # every candidate scored at its full-resolution pose; the sub-pixel fit (and the score
    # again) only for those that may be answers
    ranked_0 = []
    for x, y, a, roi1 in refined:
        x, y, a, _, roi = _refine_level(model, gray, 0, x, y, a, step0, polarity, model.smooth_sigma)
        ranked_0.append((score(x, y, a, roi, roi1), roi, roi1))
    ranked_0.sort(key=lambda t: -t[0].score)
    # a film corner a few pixels outside the plate's: the refinement sat on the film's sharper
    # edges and the plate's own lie inside its arms; the best candidates that do not score
    # well try their arms moved inward onto the next edge
    if lam < 1 and model.has_arms and ranked_0 and ranked_0[0][0].score < RESEAT_BELOW:
        for m0, roi, roi1 in list(ranked_0[:N_RESEAT]):
            for xs, ys in _reseat(model, roi, m0.x, m0.y, m0.angle_deg, polarity, max_alt=1):
                xs, ys, a2, _, roi2 = _refine_level(model, gray, 0, xs, ys, m0.angle_deg, step0,
                                                    polarity, model.smooth_sigma, win=1)
                ranked_0.append((score(xs, ys, a2, roi2, roi1), roi2, roi1))
        ranked_0.sort(key=lambda t: -t[0].score)
    matches: list[CornerMatch] = []
    for i, (m, roi, roi1) in enumerate(ranked_0):
        # the sub-pixel fit changes F, not S: beyond the first few, a candidate that could
        # not beat the answers already fitted even with F = 1 is not fitted
        best = sorted((q.score for q in matches), reverse=True)
        hopeless = (i >= max_matches + 2 and len(best) >= max_matches
                    and _hybrid(1.0, m.surface_score, lam) <= best[max_matches - 1])
        if subpixel and i < max_matches + N_SUBPIXEL and not hopeless:
            sign = 1.0
            if polarity == "ignore_global_polarity":
                pts, dirs = _thin(model.points_xy, model.dirs_xy, 400)
                raw = roi.scores(pts, dirs, np.array([m.x], np.float32), np.array([m.y], np.float32),
                                 [m.angle_deg], "use_polarity")
                sign = 1.0 if raw[0, 0] >= 0 else -1.0
            m = score(*_subpixel(model, roi, m.x, m.y, m.angle_deg, polarity, sign), roi, roi1,
                      (m.surface_score, m.t_global, m.t_local))
        matches.append(m)
    matches.sort(key=lambda m: -m.score)
    if lam < 1 and model.has_arms:
        matches = occluded(model, matches, edge_of,
                           lambda m, s: float(np.clip(_hybrid(m.shape_score, s, lam), 0, 1)))
        matches.sort(key=lambda m: -m.score)
    matches = [replace(m, angle_deg=(m.angle_deg + 180.0) % 360.0 - 180.0) for m in matches]
    out: list[CornerMatch] = []
    for m in matches:
        if m.score < min_score and not (min_score <= 0):
            continue
        if any(_overlap(model, m, o) > max_overlap for o in out):
            continue
        out.append(m)
        if len(out) >= max_matches:
            break
    return out


def find_corner(model: CornerModel, image, **kw) -> CornerMatch | None:
    """The best match of :func:`find_corners`, or None (same keyword arguments)."""
    kw["max_matches"] = 1
    res = find_corners(model, image, **kw)
    return res[0] if res else None
