"""Locate drip chambers: Steps 1-4 of seed 000 Sec. 2.3.

Step 1-2 pre-processing and connected components (:mod:`.preprocess`), Step 3
template matching (:mod:`.match`), Step 4 correction by the minimum bounding
rectangles of the matched contours, merged.  Coordinates in full-resolution
image pixels, x right, y down, positive angle turns +x toward +y.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from vision.drip import match as M
from vision.drip.model import (DripModel, LARGE_LOWER, LARGE_UPPER, SMALL_LOWER, SMALL_UPPER)
from vision.drip.preprocess import (binarize, check_image, fill_holes, groups, image_flags,
                                    to_gray)

log = logging.getLogger(__name__)


@dataclass
class Match:
    """One located part (before the layer judge).

    x, y : grasp point (centre of the large chamber), px.  angle_deg : axis from
    the small chamber's centre to the large one's.  pose : (x, y, angle_deg) of
    the template origin after the global match.  score : global match score
    [0, 1].  bend_deg : turn of the small chamber relative to the large one.
    small_xy : centre of the small chamber.  rect : Step 4 corrected rectangle
    ((cx, cy), (length, width), angle_deg) as cv2.minAreaRect gives it.
    chamber_scores : (small, large) local scores.  scrap : deformation beyond limit.
    """

    x: float
    y: float
    angle_deg: float
    pose: tuple
    score: float
    bend_deg: float
    small_xy: tuple
    rect: tuple
    chamber_scores: tuple
    scrap: bool
    group: int = 0
    extra: dict = field(default_factory=dict)


def transform(pts: np.ndarray, pose) -> np.ndarray:
    """Template px -> image px for pose (x, y, angle_deg); x right, y down, positive
    angle turns +x toward +y.  pts (N, 2) -> (N, 2) float64."""
    c, s = M.rot(pose[2])
    return np.stack([pose[0] + c * pts[:, 0] - s * pts[:, 1],
                     pose[1] + s * pts[:, 0] + c * pts[:, 1]], 1)


def chamber_polys(model: DripModel, pose) -> list[np.ndarray]:
    return [transform(c.astype(np.float64), pose).astype(np.float32) for c in model.chambers]


def chamber_overlap(model: DripModel, pa, pb) -> float:
    """Overlap coefficient of two matches: intersection of their chamber regions
    divided by the chamber area of one part (HALCON's max_overlap analogue)."""
    A = chamber_polys(model, pa)
    B = chamber_polys(model, pb)
    area = sum(cv2.contourArea(a) for a in A)
    inter = 0.0
    for a in A:
        for b in B:
            r, _ = cv2.intersectConvexConvex(a, b)
            inter += max(0.0, float(r))
    return inter / max(area, 1e-6)


class Pyramid:
    """Grey images at full, 1/4 and 1/8 resolution (colour converted by Eq. 7 weights)."""

    def __init__(self, image: np.ndarray, weights_rgb):
        h, w = image.shape[:2]
        self.image = image
        self.weights = weights_rgb
        # 4x4 box mean in two steps: INTER_LINEAR at exactly 1/2 averages each 2x2
        # block (and reads the frame once, fast), then INTER_AREA 1/2 again; the
        # same as INTER_AREA at 1/4, at a third of the cost
        half = cv2.resize(image, (w // 2, h // 2), interpolation=cv2.INTER_LINEAR)
        small = cv2.resize(half, (w // 4, h // 4), interpolation=cv2.INTER_AREA)
        self.g2 = to_gray(small, weights_rgb)
        self.g3 = cv2.resize(self.g2, (w // 8, h // 8), interpolation=cv2.INTER_AREA)
        self.shape = (h, w)

    def patch(self, x0, y0, x1, y1) -> np.ndarray:
        h, w = self.shape
        x0, y0 = max(0, int(x0)), max(0, int(y0))
        x1, y1 = min(w, int(x1)), min(h, int(y1))
        return to_gray(self.image[y0:y1, x0:x1], self.weights), (x0, y0)


def locate_drip(model: DripModel, image: np.ndarray):
    """Find all parts (Steps 1-4).

    Parameters
    ----------
    model : DripModel.  image : (H, W, 3) uint8 BGR (grey when the model was taught grey).

    Returns
    -------
    matches : list of Match, best score first.
    flags : list of str ("no_backlight", "saturated", "empty", ...).
    pyr : the :class:`Pyramid` (reused by the layer judge).
    """
    image = check_image(image, expect_color=model.color)
    P = model.params
    pyr = Pyramid(image, model.weights_rgb)
    flags = image_flags(pyr.g3)
    if "no_backlight" in flags or "saturated" in flags:
        return [], flags, pyr
    L3 = model.levels[3]
    mag3 = L3["mag"]
    exy, eb = M.edge_pixels(pyr.g3, None, 0.15 * mag3, 0.3 * mag3)
    mask3, _ = binarize(pyr.g3, open_px=3, close_px=3)
    # parts whose interior matches the backlight (intense ambient light) still have
    # dark walls: their closed edge outlines join the mask
    em = np.zeros_like(mask3)
    em[exy[:, 1], exy[:, 0]] = 255
    em = cv2.morphologyEx(em, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5)))
    em = cv2.morphologyEx(em, cv2.MORPH_OPEN, np.ones((2, 2), np.uint8))
    mask3 = fill_holes(cv2.bitwise_or(mask3, em))
    fg_frac = float(np.mean(mask3 > 0))
    if fg_frac > 0.6:
        flags.append("no_contrast")
        return [], flags, pyr
    grp, labels = groups(mask3, model.area_px / 64.0)
    if not grp:
        flags.append("empty")
        return [], flags, pyr
    n_max = {g.label: g.max_matches for g in grp}
    keep = np.zeros(labels.max() + 1, np.uint8)
    keep[[g.label for g in grp]] = 255
    # a part's origin (its grasp point, >= 6 px at 1/8 inside its chamber wall) lies
    # on the part: the accumulator holds only the cells of the connected components,
    # grown by 7 px at 1/8 so a chamber whose interior the binarisation missed (a
    # dense pile shifts the local background estimate) still holds its centre.
    # Every edge votes (a backlit conveyor has few edges besides the parts'); the
    # groups also bound the matches (Eq. 8)
    fg = cv2.dilate(keep[labels], cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (15, 15)))
    table = model.cache.get("vote_table3")
    if table is None:
        table = model.cache["vote_table3"] = M.vote_table(L3["pts"], L3["dirs"],
                                                          P["angle_step_coarse_deg"])
    acc, fg_idx = M.hough_votes(exy, eb, table, fg)
    K3 = len(L3["pts"])
    cands = M.peaks(acc, fg_idx, fg.shape, table["angles"], min_votes=0.10 * K3, radius=3,
                    max_n=2 * sum(n_max.values()) + 8)
    L2 = model.levels[2]
    ux2, uy2, _ = M.gradients(pyr.g2, 1.0, 0.2 * L2["mag"])
    # stage A: every peak on a +-4.5 px / +-6 deg grid with a quarter of the points
    # (greediness pruning), all peaks in one call; only the best ones go on
    coarse = []
    pA, dA = L2["pts"][::4], L2["dirs"][::4]
    if cands:
        gridA = [M.grid(np.array([2 * x + 0.5, 2 * y + 0.5, a]),
                        [-4.5, -3, -1.5, 0, 1.5, 3, 4.5], [-6, -3, 0, 3, 6]) for x, y, a, _ in cands]
        nA = len(gridA[0])
        scA = M.score_poses(ux2, uy2, pA, dA, np.concatenate(gridA), greediness=P["greediness"],
                            min_score=P["min_score"] * 0.8).reshape(len(cands), nA)
        for (x, y, a, v), cand, sc in zip(cands, gridA, scA):
            k = int(np.argmax(sc))
            if sc[k] < 0.6 * P["min_score"]:
                log.debug("peak (%.0f, %.0f, %.0f) scores only %.2f at 1/4", 8 * x, 8 * y, a,
                          sc[k])
                continue
            coarse.append((float(sc[k]), cand[k], (x, y, a)))
    coarse.sort(key=lambda t: -t[0])
    coarse = coarse[:sum(n_max.values()) + 6]
    # stage B: refine the survivors, all in one call per step: +-0.75 px, +-1.5 deg at
    # scale 0.96 / 1.00 / 1.04 with a quarter of the points, then +-0.4 px, +-0.7 deg with half
    scored = []
    if coarse:
        scales = np.array([0.96, 1.0, 1.04])
        g1 = [M.grid(pose, [-0.75, 0, 0.75], [-1.5, 0, 1.5]) for _, pose, _ in coarse]
        n1 = len(g1[0])
        poses1 = np.concatenate([np.tile(g, (len(scales), 1)) for g in g1])
        scl1 = np.tile(np.repeat(scales, n1), len(coarse))
        sc1 = M.score_poses(ux2, uy2, L2["pts"][::4], L2["dirs"][::4], poses1,
                            scale=scl1).reshape(len(coarse), len(scales) * n1)
        k1 = np.argmax(sc1, axis=1)
        best1 = poses1.reshape(len(coarse), -1, 3)[np.arange(len(coarse)), k1]
        bscale = scales[k1 // n1]
        g2 = [M.grid(b, [-0.4, 0, 0.4], [-0.7, 0, 0.7]) for b in best1]
        n2 = len(g2[0])
        sc2 = M.score_poses(ux2, uy2, L2["pts"][::2], L2["dirs"][::2], np.concatenate(g2),
                            scale=np.repeat(bscale, n2)).reshape(len(coarse), n2)
        for i, (_, _, (x, y, a)) in enumerate(coarse):
            k = int(np.argmax(sc2[i]))
            best, s = g2[i][k], float(sc2[i][k])
            scored.append((s, best, float(bscale[i])))
            log.debug("peak (%.0f, %.0f, %.0f) -> %s score %.2f", 8 * x, 8 * y, a,
                      best.round(1), s)
    scored.sort(key=lambda t: -t[0])
    accepted: list[tuple[float, np.ndarray, int, float]] = []
    used = {}
    for s, p2, scl in scored:
        pose = np.array([p2[0] * 4 + 1.5, p2[1] * 4 + 1.5, p2[2]])
        gx3 = int(np.clip(pose[0] / 8, 0, labels.shape[1] - 1))
        gy3 = int(np.clip(pose[1] / 8, 0, labels.shape[0] - 1))
        lab = int(labels[gy3, gx3])
        if any(chamber_overlap(model, pose, q) > P["max_overlap"] for _, q, _, _ in accepted):
            log.debug("candidate %s (%.2f) overlaps an accepted match", pose.round(1), s)
            continue
        if lab in n_max and used.get(lab, 0) >= n_max[lab]:
            log.debug("candidate %s (%.2f): group %d has its N=%d matches", pose.round(1), s,
                      lab, n_max[lab])
            continue
        used[lab] = used.get(lab, 0) + 1
        accepted.append((s, pose, lab, scl))
    # a part alone in a component of one part's area has nothing on or under it:
    # its tube ends (used only by the layer judge) need no fit
    n_acc = {}
    for _, _, lab, _ in accepted:
        n_acc[lab] = n_acc.get(lab, 0) + 1
    area = {g.label: g.area_px for g in grp}
    unit3 = model.area_px / 64.0
    matches = []
    for s2, pose, lab, scl in accepted:
        alone = n_acc[lab] == 1 and area.get(lab, np.inf) <= 1.2 * unit3
        m = _refine_full(model, pyr, pose, lab, scl, tubes=not alone)
        if m is not None and m.score >= P["min_score"]:
            matches.append(m)
    matches.sort(key=lambda m: -m.score)
    return matches, flags, pyr


def _refine_full(model: DripModel, pyr: Pyramid, pose, group: int,
                 scale: float = 1.0, tubes: bool = True) -> Match | None:
    P = model.params
    L0 = model.levels[0]
    pts, dirs, labels = L0["pts"], L0["dirs"], L0["labels"]
    fp = transform(model.footprint.astype(np.float64) * scale, pose)
    x0, y0 = fp.min(0) - 24
    x1, y1 = fp.max(0) + 24
    gray, (ox, oy) = pyr.patch(x0, y0, x1, y1)
    if gray.shape[0] < 16 or gray.shape[1] < 16:
        return None
    ux, uy, mag = M.gradients(gray, 1.0, 0.2 * L0["mag"])
    off = (ox, oy)
    # point subsets: the searches need only a share of the 1400 points; the grasp
    # point's final fit (the large chamber's sub-pixel step) uses all of its own
    sel = np.arange(0, len(pts), 8)
    best, s = M.hill_climb(ux, uy, pts[sel], dirs[sel], pose,
                           [([-3, -1.5, 0, 1.5, 3], [-1.5, 0, 1.5])], offset=off, scale=scale)
    # scale -2 % / +2 % around the best pose, one call
    gs = M.grid(best, [-1, 0, 1], [-0.5, 0, 0.5])
    cand = np.concatenate([gs, gs])
    scl = np.repeat([scale - 0.02, scale + 0.02], len(gs))
    sc = M.score_poses(ux, uy, pts[sel], dirs[sel], cand, off, scale=scl)
    k = int(np.argmax(sc))
    if sc[k] > s:
        best, s, scale = cand[k], float(sc[k]), float(scl[k])
    sel = np.arange(0, len(pts), 4)
    best, s = M.hill_climb(ux, uy, pts[sel], dirs[sel], best,
                           [([-0.75, 0, 0.75], [-0.5, 0, 0.5])], offset=off, scale=scale)
    c, si = M.rot(best[2])
    R = np.array([[c, -si], [si, c]]) * scale
    Ru = R / scale
    # local part 1: the large chamber, rotating about the grasp point (bounded motion)
    isl = (labels == LARGE_UPPER) | (labels == LARGE_LOWER)
    pl = pts[isl] @ R.T
    dl = dirs[isl] @ Ru.T
    lp0 = np.array([best[0], best[1], 0.0])
    lp, ls = M.hill_climb(ux, uy, pl[::3], dl[::3], lp0,
                          [([-1.5, 0, 1.5], [-9, -6, -3, 0, 3, 6, 9])], offset=off)
    lp, ls = M.hill_climb(ux, uy, pl[::2], dl[::2], lp,
                          [([-0.5, 0, 0.5], [-1.5, 0, 1.5]), ([-0.5, 0, 0.5], [-0.6, 0, 0.6])],
                          offset=off)
    lp = M.subpixel(ux, uy, pl, dl, lp, 0.5, 0.5, off)
    lp[:2] = np.clip(lp[:2], lp0[:2] - 3, lp0[:2] + 3)
    lp[2] = float(np.clip(lp[2], -10, 10))
    ls = float(M.score_poses(ux, uy, pl, dl, lp[None], off)[0])
    # local part 2: the small chamber, turning about the neck by up to max_bend_deg
    iss = (labels == SMALL_UPPER) | (labels == SMALL_LOWER)
    hinge_img = R @ model.hinge + best[:2]
    ps = (pts[iss] - model.hinge) @ R.T
    ds = dirs[iss] @ Ru.T
    mb = P["max_bend_deg"]
    sp0 = np.array([hinge_img[0], hinge_img[1], 0.0])
    sp, ss = M.hill_climb(ux, uy, ps[::2], ds[::2], sp0,
                          [([0.0], np.arange(-mb, mb + 0.1, 1.5)), ([-2, 0, 2], [-1.5, 0, 1.5])],
                          offset=off)
    sp, ss = M.hill_climb(ux, uy, ps[::2], ds[::2], sp,
                          [([-1, 0, 1], [-0.75, 0, 0.75]), ([-0.5, 0, 0.5], [-0.4, 0, 0.4])],
                          offset=off)
    sp = M.subpixel(ux, uy, ps, ds, sp, 0.5, 0.5, off)
    ss = float(M.score_poses(ux, uy, ps, ds, sp[None], off)[0])
    cb, sb = M.rot(sp[2])
    rel = R @ (model.small_c - model.hinge)
    small_xy = sp[:2] + np.array([cb * rel[0] - sb * rel[1], sb * rel[0] + cb * rel[1]])
    gx, gy = lp[0], lp[1]
    ang = math.degrees(math.atan2(gy - small_xy[1], gx - small_xy[0]))
    taught = math.degrees(math.atan2(-model.small_c[1], -model.small_c[0]))
    ang = (ang - taught + 180.0) % 360.0 - 180.0   # the taught axis may differ from small->large line
    # fused global-local score: chambers at their local poses, the rest at the global pose
    rest = ~(isl | iss)
    sr = float(M.score_poses(ux, uy, pts[rest], dirs[rest], best[None], off, scale=scale)[0])
    n_l, n_s, n_r = int(isl.sum()), int(iss.sum()), int(rest.sum())
    fused = (ls * n_l + ss * n_s + sr * n_r) / max(1, n_l + n_s + n_r)
    # bend between the chambers: the small chamber's turn relative to the large one
    bend = float(sp[2] - lp[2])
    scrap = abs(bend) > P["scrap_bend_deg"] or min(ss, ls) < 0.3
    # every template point at its fused pose, with the edge strength found there
    # (max gradient magnitude within +-2 px along the edge normal): the layer judge
    # compares these (sharp on top, diffused underneath)
    img_pts = transform(pts.astype(np.float64) * scale, best)
    img_dir = dirs.astype(np.float64) @ Ru.T
    cl, sl_ = M.rot(lp[2])
    img_pts[isl] = lp[:2] + (pl @ np.array([[cl, -sl_], [sl_, cl]]).T)
    img_pts[iss] = sp[:2] + (ps @ np.array([[cb, -sb], [sb, cb]]).T)
    crisp = _edge_strength(ux, uy, mag, img_pts, img_dir, off)
    Tl = lambda q: lp[:2] + (q @ R.T) @ np.array([[cl, -sl_], [sl_, cl]]).T  # noqa: E731
    Ts = lambda q: sp[:2] + ((q - model.hinge) @ R.T) @ np.array([[cb, -sb], [sb, cb]]).T  # noqa: E731
    Rl = np.array([[cl, -sl_], [sl_, cl]]) @ Ru
    Rs = np.array([[cb, -sb], [sb, cb]]) @ Ru
    if tubes:
        t_pts, t_dir, t_crisp, polys, t_scores = _fit_tubes(model, ux, uy, mag, off, best,
                                                            scale, Ts, Tl, Rs, Rl)
        t_seg = model.tubes["seg"]
    else:
        t_pts, t_crisp = np.zeros((0, 2)), np.zeros(0, np.float32)
        polys = [transform(model.tubes["polys"][0].astype(np.float64) * scale, best)]
        t_scores, t_seg = [0.0] * 4, np.zeros(0, np.int8)
    allp = transform(pts.astype(np.float64) * scale, best)
    rects = [cv2.minAreaRect(allp[labels == k].astype(np.float32))
             for k in np.unique(labels) if (labels == k).sum() >= 3]
    merged = np.concatenate([cv2.boxPoints(r) for r in rects], 0)
    rect = cv2.minAreaRect(merged.astype(np.float32))
    return Match(x=float(gx), y=float(gy), angle_deg=float(ang), pose=tuple(map(float, best)),
                 score=float(fused), bend_deg=bend,
                 small_xy=(float(small_xy[0]), float(small_xy[1])), rect=rect,
                 chamber_scores=(ss, ls), scrap=bool(scrap), group=group,
                 extra={"scale": float(scale), "global_score": sr,
                        "pts": np.concatenate([img_pts, t_pts]),
                        "crisp": np.concatenate([crisp, t_crisp]),
                        "is_tube": np.r_[np.zeros(len(img_pts), bool), np.ones(len(t_pts), bool)],
                        "labels": labels, "fp_polys": polys, "tube_scores": t_scores,
                        "tube_seg": np.r_[np.zeros(len(img_pts), np.int8), t_seg]})


def _rot_about(q: np.ndarray, piv: np.ndarray, deg: float) -> np.ndarray:
    c, s = M.rot(deg)
    d = q - piv
    return piv + np.stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1]], 1)


def _fit_tubes(model, ux, uy, mag, off, pose, scale, Ts, Tl, Rs, Rl, max_deg=36.0):
    """Fit each tube end as a two-segment chain hinged at the cut line and at its middle.

    Returns the tube edge points (image px), their directions and edge strengths,
    the part's outline pieces [body, seg 0..3] in image px, and the segment scores.
    """
    tb = model.tubes
    tp, td, seg, piv = tb["pts"].astype(np.float64), tb["dirs"].astype(np.float64), tb["seg"], \
        tb["pivots"]
    out_p = np.zeros_like(tp)
    out_d = np.zeros_like(td)
    polys = [transform(tb["polys"][0].astype(np.float64) * scale, pose)]
    seg_polys = [None] * 4
    scores = [0.0] * 4
    grid1 = np.arange(-max_deg, max_deg + 0.1, 3.0)
    for side, (T, Rm) in ((0, (Ts, Rs)), (1, (Tl, Rl))):
        s_root, s_tip = 2 * side, 2 * side + 1
        root = T(piv[2 * side][None])[0]
        mid = T(piv[2 * side + 1][None])[0]
        r_sel, t_sel = seg == s_root, seg == s_tip
        pr, pt = T(tp[r_sel]), T(tp[t_sel])
        dr, dt = td[r_sel] @ Rm.T, td[t_sel] @ Rm.T
        b1 = 0.0
        if r_sel.sum() >= 5:
            cand = np.array([[root[0], root[1], a] for a in grid1])
            sc = M.score_poses(ux, uy, (pr - root).astype(np.float32), dr.astype(np.float32),
                               cand, off)
            k = int(np.argmax(sc))
            b1, scores[s_root] = float(grid1[k]), float(sc[k])
        mid1 = _rot_about(mid[None], root, b1)[0]
        pt1 = _rot_about(pt, root, b1)
        c1, s1 = M.rot(b1)
        R1 = np.array([[c1, -s1], [s1, c1]])
        dt1 = dt @ R1.T
        b2 = 0.0
        if t_sel.sum() >= 5:
            cand = np.array([[mid1[0], mid1[1], a] for a in grid1])
            sc = M.score_poses(ux, uy, (pt1 - mid1).astype(np.float32), dt1.astype(np.float32),
                               cand, off)
            k = int(np.argmax(sc))
            b2, scores[s_tip] = float(grid1[k]), float(sc[k])
        out_p[r_sel] = _rot_about(pr, root, b1)
        out_d[r_sel] = dr @ R1.T
        out_p[t_sel] = _rot_about(pt1, mid1, b2)
        c2, s2 = M.rot(b2)
        out_d[t_sel] = dt1 @ np.array([[c2, -s2], [s2, c2]]).T
        seg_polys[s_root] = _rot_about(T(tb["polys"][1 + s_root].astype(np.float64)), root, b1)
        seg_polys[s_tip] = _rot_about(_rot_about(T(tb["polys"][1 + s_tip].astype(np.float64)),
                                                 root, b1), mid1, b2)
    polys += seg_polys
    crisp = _edge_strength(ux, uy, mag, out_p, out_d, off)
    return out_p, out_d, crisp, polys, scores


def _edge_strength(ux, uy, mag, pts: np.ndarray, dirs: np.ndarray, off) -> np.ndarray:
    """Edge strength of each template point: the largest gradient component along
    the point's own edge normal (polarity kept) within +-2 px along that normal.

    Using the component, not the magnitude, keeps a sharp edge of *another* part
    crossing this one from counting as this part's edge.  NaN outside the patch
    and within 3 px of its border.
    """
    h, w = mag.shape
    best = np.full(len(pts), -1.0, np.float32)
    seen = np.zeros(len(pts), bool)
    for t in (-2, -1, 0, 1, 2):
        x = np.rint(pts[:, 0] + t * dirs[:, 0] - off[0]).astype(np.int64)
        y = np.rint(pts[:, 1] + t * dirs[:, 1] - off[1]).astype(np.int64)
        ok = (x >= 0) & (x < w) & (y >= 0) & (y < h)
        v = np.full(len(pts), -1.0, np.float32)
        xo, yo = x[ok], y[ok]
        v[ok] = np.maximum(0.0, mag[yo, xo] * (ux[yo, xo] * dirs[ok, 0] + uy[yo, xo] * dirs[ok, 1]))
        seen |= ok
        best = np.maximum(best, v)
    best[~seen] = np.nan
    # the gradient is not measured within 3 px of the patch border (zeroed there,
    # see match.gradients; the patch stops at the frame): unknown, not diffused
    x0 = pts[:, 0] - off[0]
    y0 = pts[:, 1] - off[1]
    best[(x0 < 3) | (x0 > w - 4) | (y0 < 3) | (y0 > h - 4)] = np.nan
    return best
