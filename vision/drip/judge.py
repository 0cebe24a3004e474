"""Layer judges for overlapping drip chambers (seed 000 Sec. 2.3, Eqs. 9-13).

Physics: the backlight shines up through the parts; a translucent part
scatters the light that enters it from below, so a part lying *under* another
is seen through a diffuser: its edges there are blurred and dimmed, while the
upper part's edges stay sharp.

Two judges, both per overlapping pair:

``"paper"``  the seed's model.  The overlap ROI of Eq. 9 around the Step 4
    rectangle (H1 80 %, W1 95 %, H2 20 %, W2 5 %), Sobel edges in it,
    Sharpness (Eq. 10), Entropy (Eq. 11), OverlapScore (Eq. 12), rule Eq. 13
    (the higher score is upper).  Eq. 10 printed as ``100 - std`` would rank a
    blurred ROI sharper (contrary to the paper's own Fig. 9); it is read here
    as the standard deviation of the Sobel magnitude, clipped into [0, 100]
    (higher = sharper).  Eq. 11 is printed without its minus sign; the
    Shannon entropy (bits) is used.  alpha = 0.5, beta = 0.5 / 8 (both terms
    in [0, 0.5]; the paper gives no values).
``"intersection"``  ours.  It looks only where the two parts overlap: the
    template edge points of part *i* that fall inside part *j*'s footprint are
    compared with *i*'s own edges elsewhere (ratio of edge strength).  Under
    *j* they are diffused (ratio ~0.2-0.4); on top of *j* they stay sharp
    (ratio ~0.8-1).  Whichever part has its edges diffused in the overlap is
    the lower one; when only one part has edges there, that one decides both.
    Being a ratio of each part to itself, it does not depend on the lighting
    level or the part's own contrast.  When both parts stay sharp (median
    ratio >= ``sharp_ratio``, almost no diffused points) on a small shared area,
    neither is under the other: their fitted outlines merely touch.  A second
    check catches a part covered by something that was not matched (a part
    mostly outside the frame, a bent tube end): a cluster of its own edge points,
    away from every matched neighbour, diffused to below ``self_ratio`` of its
    median makes it "lower".  Edge strength at the frame border is unknown, not
    zero.
"""

from __future__ import annotations

import logging

import cv2
import numpy as np

from vision.drip.locate import Match, Pyramid, transform
from vision.drip.model import (LARGE_LOWER, LARGE_UPPER, SMALL_LOWER, SMALL_UPPER,
                               DripModel)

log = logging.getLogger(__name__)

ROI_H1, ROI_W1, ROI_H2, ROI_W2 = 0.80, 0.95, 0.20, 0.05
PAPER_ALPHA, PAPER_BETA = 0.5, 0.5 / 8.0
JUDGES = ("intersection", "paper")


# -- shared geometry ------------------------------------------------------------
def footprint_polys(model: DripModel, m: Match) -> list[np.ndarray]:
    """The part's outline pieces in image px: the body between the cut lines and
    the four fitted tube segments (see :func:`vision.drip.locate._fit_tubes`)."""
    polys = m.extra.get("fp_polys")
    if polys:
        return polys
    return [transform(model.footprint.astype(np.float64) * m.extra.get("scale", 1.0), m.pose)]


def _polys_mask(polys, x0: int, y0: int, w: int, h: int, grow_px: int = 0) -> np.ndarray:
    mask = np.zeros((h, w), np.uint8)
    cv2.fillPoly(mask, [np.round((p - (x0, y0)) * 4).astype(np.int32) for p in polys], 255,
                 shift=2)
    if grow_px > 0:
        k = 2 * grow_px + 1
        mask = cv2.dilate(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    return mask


def _bounds(polys):
    allp = np.concatenate(polys, 0)
    return allp.min(0), allp.max(0)


def overlapping_pairs(model: DripModel, matches: list[Match], grow_px: int = 3,
                      min_px: int = 60) -> list[tuple[int, int, int]]:
    """Pairs (i, j, intersection px) whose footprints (grown by ``grow_px``) intersect."""
    polys = [footprint_polys(model, m) for m in matches]
    boxes = [(lo - grow_px, hi + grow_px) for lo, hi in map(_bounds, polys)]
    out = []
    for i in range(len(matches)):
        for j in range(i + 1, len(matches)):
            lo = np.maximum(boxes[i][0], boxes[j][0])
            hi = np.minimum(boxes[i][1], boxes[j][1])
            if np.any(hi <= lo):
                continue
            x0, y0 = int(lo[0]), int(lo[1])
            w, h = int(hi[0] - x0) + 1, int(hi[1] - y0) + 1
            a = _polys_mask(polys[i], x0, y0, w, h, grow_px)
            b = _polys_mask(polys[j], x0, y0, w, h, grow_px)
            n = int(cv2.countNonZero(cv2.bitwise_and(a, b)))
            if n >= min_px:
                out.append((i, j, n))
    return out


def _inside(polys, pts: np.ndarray, margin_px: float) -> np.ndarray:
    """Points inside the union of ``polys`` by at least ``margin_px`` (negative:
    within ``-margin_px`` outside it), by rasterising the union on its bounding box."""
    lo, hi = _bounds(polys)
    m = int(abs(margin_px)) + 2
    x0, y0 = int(np.floor(lo[0])) - m, int(np.floor(lo[1])) - m
    w, h = int(np.ceil(hi[0])) + m - x0 + 1, int(np.ceil(hi[1])) + m - y0 + 1
    mask = _polys_mask(polys, x0, y0, w, h)
    r = int(round(abs(margin_px)))
    if r > 0:
        ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        mask = cv2.erode(mask, ker) if margin_px > 0 else cv2.dilate(mask, ker)
    xi = np.rint(pts[:, 0] - x0).astype(np.int64)
    yi = np.rint(pts[:, 1] - y0).astype(np.int64)
    ok = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h) & np.isfinite(pts).all(1)
    out = np.zeros(len(pts), bool)
    out[ok] = mask[yi[ok], xi[ok]] > 0
    return out


# -- ours: the intersection judge ----------------------------------------------------
def judge_intersection(model: DripModel, matches: list[Match], min_points: int = 8,
                       lower_ratio: float = 0.55, self_ratio: float = 0.42,
                       min_cover_px: int = 150, sharp_ratio: float = 0.9):
    """Layer per match by the intersection judge.

    A pair whose fitted outlines share fewer than ``min_cover_px`` pixels (a tube
    tip resting on a tube tip) leaves both parts pickable: the same definition
    as the scene renderer's ground truth (mocks.drip_scene.COVER_MIN_PX).

    Returns
    -------
    layers : list of "upper" | "lower"; scores : list of float in [0, 1]
    (1 = certainly on top; 0.5 = undecided); details : list of dict.
    """
    n = len(matches)
    polys = [footprint_polys(model, m) for m in matches]
    pairs = overlapping_pairs(model, matches)
    real = {(i, j): n_px for i, j, n_px in overlapping_pairs(model, matches, grow_px=0,
                                                             min_px=min_cover_px)}
    neighbours = {i: set() for i in range(n)}
    for i, j, _ in pairs:
        neighbours[i].add(j)
        neighbours[j].add(i)
    # per part: which of its points lie under each neighbour's footprint; the
    # reference edge strength is the part's own, away from every neighbour,
    # separately for the body and the (thinner-walled) tube ends
    base = []
    under = {}
    near_matched = []
    for i, m in enumerate(matches):
        pts, crisp = m.extra["pts"], m.extra["crisp"]
        tube = m.extra.get("is_tube", np.zeros(len(pts), bool))
        valid = np.isfinite(crisp)
        covered_any = np.zeros(len(pts), bool)
        for j in neighbours[i]:
            under[(i, j)] = valid & _inside(polys[j], pts, 3.0)
            covered_any |= _inside(polys[j], pts, -8.0)
        free = valid & ~covered_any
        near_matched.append(covered_any)
        ref = np.full(len(pts), np.nan)
        for grp in (~tube, tube):
            r = crisp[free & grp]
            if len(r) < 15:
                r = crisp[valid & grp]
            if len(r) < 15:
                r = crisp[valid]
            if len(r):
                ref[grp] = float(np.median(r))
        base.append(ref)
    lower = [False] * n
    score = [1.0] * n
    details = [dict(pairs=[], self_blur=False) for _ in range(n)]

    def ratio(i, j):
        """(median edge-strength ratio, share diffused below self_ratio) of i's
        points under j, or None when too few points lie there."""
        sel = under[(i, j)] & np.isfinite(base[i]) & (base[i] > 0)
        if sel.sum() < min_points:
            return None
        r = matches[i].extra["crisp"][sel] / base[i][sel]
        return float(np.median(r)), float(np.mean(r < self_ratio))

    for i, j, npx in pairs:
        ei, ej = ratio(i, j), ratio(j, i)
        ri, rj = (ei[0] if ei else None), (ej[0] if ej else None)
        if ei is not None and ej is not None:
            (ri, fi), (rj, fj) = ei, ej
            if max(fi, fj) >= 0.25 and abs(fi - fj) >= 0.15:
                # one part shows diffused edges where the other lies: it is under
                # (robust when a bent tube's outline is only roughly known)
                i_low = fi > fj
                conf = abs(fi - fj)
            elif min(ri, rj) >= lower_ratio and real.get((i, j), 0) >= 4 * min_cover_px:
                # neither shows diffusion: inconclusive; neither is offered for picking
                lower[i] = lower[j] = True
                score[i] = min(score[i], 0.5)
                score[j] = min(score[j], 0.5)
                details[i]["pairs"].append((j, "inconclusive", ri, rj))
                details[j]["pairs"].append((i, "inconclusive", rj, ri))
                continue
            elif min(ri, rj) >= sharp_ratio and max(fi, fj) < 0.1:
                # a small shared area where both parts' edges stay sharp: neither lies
                # under the other there (a cover always diffuses what is beneath it);
                # the fitted outlines merely touch
                details[i]["pairs"].append((j, "touching", ri, rj))
                details[j]["pairs"].append((i, "touching", rj, ri))
                continue
            else:
                i_low = ri < rj
                conf = abs(ri - rj) / max(ri + rj, 1e-6)
        elif ei is not None:
            ri, fi = ei
            i_low = ri < lower_ratio or fi >= 0.25
            conf = max(abs(ri - lower_ratio) / lower_ratio, fi if i_low else 0.0)
        elif ej is not None:
            rj, fj = ej
            i_low = not (rj < lower_ratio or fj >= 0.25)
            conf = max(abs(rj - lower_ratio) / lower_ratio, 0.0 if i_low else fj)
        else:
            details[i]["pairs"].append((j, None))
            details[j]["pairs"].append((i, None))
            continue
        lo, hi = (i, j) if i_low else (j, i)
        if (i, j) not in real:
            details[i]["pairs"].append((j, "touching", ri, rj))
            details[j]["pairs"].append((i, "touching", rj, ri))
            continue
        lower[lo] = True
        s_hi = 0.5 + 0.5 * min(1.0, conf)
        score[hi] = min(score[hi], s_hi)
        score[lo] = min(score[lo], 1.0 - s_hi)
        details[i]["pairs"].append((j, "lower" if i_low else "upper", ri, rj))
        details[j]["pairs"].append((i, "upper" if i_low else "lower", rj, ri))
    # self check: diffused clusters of a part's own edges (covered by something unmatched)
    for i, m in enumerate(matches):
        if lower[i]:
            continue
        # only points whose position is trusted: the chambers (fitted locally) and
        # tube segments fitted well; the neck follows the global pose and is off
        # when the part bends
        tube = m.extra.get("is_tube", np.zeros(len(base[i]), bool))
        lab = np.full(len(base[i]), -1)
        lab[:len(m.extra["labels"])] = m.extra["labels"]
        trust = ~tube & np.isin(lab, (SMALL_UPPER, SMALL_LOWER, LARGE_UPPER, LARGE_LOWER))
        if "tube_seg" in m.extra:
            ts = np.asarray(m.extra["tube_scores"])
            trust = trust | (m.extra["is_tube"] & (ts[m.extra["tube_seg"]] >= 0.6))
        # points on or near a matched neighbour are the pair rule's evidence (an upper
        # wall crossing a lower part's dark wall loses contrast there); this check is
        # for covers that were not matched
        b = np.where(trust & ~near_matched[i], base[i], np.nan)
        blurred = _diffused_cluster(m.extra["pts"], m.extra["crisp"], b, self_ratio)
        if blurred:
            lower[i] = True
            score[i] = min(score[i], 0.25)
            details[i]["self_blur"] = True
    return ["lower" if lw else "upper" for lw in lower], score, details


def _diffused_cluster(pts, crisp, base, self_ratio, cell_px=28, min_pts=10, frac=0.7) -> bool:
    valid = np.isfinite(crisp) & np.isfinite(base) & (base > 0)
    if valid.sum() < 50:
        return False
    p = pts[valid]
    r = crisp[valid] / base[valid]
    key = np.floor(p / cell_px).astype(np.int64)
    k = key[:, 0] * 100003 + key[:, 1]
    uniq, inv = np.unique(k, return_inverse=True)
    tot = np.bincount(inv)
    bad = np.bincount(inv, weights=(r < self_ratio).astype(float))
    return bool(np.any((bad >= min_pts) & (bad >= frac * tot)))


# -- the paper's judge ------------------------------------------------------------------
def overlap_roi(m: Match) -> tuple:
    """Eq. 9: the overlap ROI around the Step 4 rectangle, as a cv2 RotatedRect.

    Length_ROI = Length' (1 + H2) / H1, Width_ROI = Width' (1 + W2) / W1, same centre
    and angle (the Row/Column relations of Eq. 9 keep the centre fixed).  The
    scale factor of Eq. 9 is already in the matched rectangle.
    """
    (cx, cy), (a, b), ang = m.rect
    if a >= b:
        L, W, ang_l = a, b, ang
    else:
        L, W, ang_l = b, a, ang + 90.0
    return ((cx, cy), (L * (1 + ROI_H2) / ROI_H1, W * (1 + ROI_W2) / ROI_W1), ang_l)


def entropy_bits(gray: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Shannon entropy (bits) of the 256-bin grey histogram (Eqs. 2, 11)."""
    hist = cv2.calcHist([gray], [0], mask, [256], [0, 256]).ravel()
    tot = hist.sum()
    if tot <= 0:
        return 0.0
    p = hist[hist > 0] / tot
    return float(-(p * np.log2(p)).sum())


def paper_overlap_score(pyr: Pyramid, m: Match) -> tuple[float, float, float]:
    """(OverlapScore, Sharpness, Entropy) of one part in its ROI (Eqs. 10-12)."""
    roi = overlap_roi(m)
    box = cv2.boxPoints(roi)
    x0, y0 = np.floor(box.min(0)).astype(int)
    x1, y1 = np.ceil(box.max(0)).astype(int) + 1
    gray, (ox, oy) = pyr.patch(x0, y0, x1, y1)
    if gray.size == 0:
        return 0.0, 0.0, 0.0
    mask = np.zeros(gray.shape, np.uint8)
    cv2.fillPoly(mask, [np.round(box - (ox, oy)).astype(np.int32)], 255)
    dx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3)
    dy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3)
    sob = cv2.magnitude(dx, dy)[mask > 0]
    sharp = float(min(100.0, sob.std())) if sob.size else 0.0
    ent = entropy_bits(gray, mask)
    return PAPER_ALPHA * sharp / 100.0 + PAPER_BETA * ent, sharp, ent


def judge_paper(model: DripModel, matches: list[Match], pyr: Pyramid):
    """Layer per match by the paper's rule (Eq. 13) on every overlapping pair."""
    scores = [paper_overlap_score(pyr, m) for m in matches]
    lower = [False] * len(matches)
    for i, j, _ in overlapping_pairs(model, matches):
        if scores[i][0] > scores[j][0]:
            lower[j] = True
        else:
            lower[i] = True
    return (["lower" if lw else "upper" for lw in lower], [s[0] for s in scores],
            [dict(sharpness=s[1], entropy=s[2]) for s in scores])
