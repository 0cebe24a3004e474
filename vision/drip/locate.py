"""Locate drip chambers: Steps 1-4 of seed 000 Sec. 2.3.

Step 1-2 pre-processing and connected components (:mod:`.preprocess`); Step 3
template matching: candidates from a generalised Hough transform at 1/8
resolution (all 360 deg), scored and refined at 1/4 over position, angle and
scale (:mod:`.match`), accepted one by one while they explain edges no
accepted part explains; then each part is refined at 1/2 resolution as two
rigid chambers joined at the neck (:mod:`.refine`).  Step 4 correction by the
minimum bounding rectangles of the matched contours, merged.  Coordinates in
full-resolution image pixels, x right, y down, positive angle turns +x toward +y.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from vision.drip import match as M
from vision.drip.model import DripModel
from vision.drip.preprocess import (binarize, check_image, fill_holes, groups, image_flags,
                                    to_gray)

log = logging.getLogger(__name__)


@dataclass
class Match:
    """One located part (before the layer judge).

    x, y : grasp point (centre of the large chamber), px.  angle_deg : axis from
    the small chamber's centre to the large one's.  pose : (x, y, angle_deg) of
    the template origin after the global match.  score : fused global-local
    score [0, 1].  bend_deg : turn of the small chamber relative to the large one.
    small_xy : centre of the small chamber.  rect : Step 4 corrected rectangle
    ((cx, cy), (length, width), angle_deg) as cv2.minAreaRect gives it.
    chamber_scores : (small, large) local scores.  scrap : not to be picked
    (``reason`` says why: "bent", "deformed", "cut_by_border").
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
    reason: str = ""
    extra: dict = field(default_factory=dict)


def transform(pts: np.ndarray, pose, scale: float = 1.0) -> np.ndarray:
    """Template px -> image px for pose (x, y, angle_deg); x right, y down, positive
    angle turns +x toward +y.  pts (N, 2) -> (N, 2) float64."""
    c, s = M.rot(pose[2])
    c, s = c * scale, s * scale
    return np.stack([pose[0] + c * pts[:, 0] - s * pts[:, 1],
                     pose[1] + s * pts[:, 0] + c * pts[:, 1]], 1)


class Pyramid:
    """Grey images at 1/2, 1/4 and 1/8 resolution (colour converted by the Eq. 7
    weights); full-resolution grey only on demand, per patch."""

    def __init__(self, image: np.ndarray, weights_rgb):
        h, w = image.shape[:2]
        self.image = image
        self.weights = weights_rgb
        # 2x2 box mean (INTER_LINEAR at exactly 1/2), then INTER_AREA 1/2 again: the
        # 4x4 box mean of INTER_AREA at 1/4, at a third of the cost
        half = cv2.resize(image, (w // 2, h // 2), interpolation=cv2.INTER_LINEAR)
        small = cv2.resize(half, (w // 4, h // 4), interpolation=cv2.INTER_AREA)
        self._half = half
        self._g1 = None
        self.g2 = to_gray(small, weights_rgb)
        self.g3 = cv2.resize(self.g2, (w // 8, h // 8), interpolation=cv2.INTER_AREA)
        self.shape = (h, w)

    @property
    def g1(self) -> np.ndarray:
        """Grey at 1/2 resolution (made on first use)."""
        if self._g1 is None:
            self._g1 = to_gray(self._half, self.weights)
        return self._g1

    def patch(self, x0, y0, x1, y1, level: int = 0):
        """Grey patch of the box (full-res px) at a level, and its origin (level px)."""
        f = 1 << level
        src = self.image if level == 0 else (self._half if self._g1 is None else self._g1)
        h, w = src.shape[:2]
        x0, y0 = max(0, int(math.floor(x0 / f))), max(0, int(math.floor(y0 / f)))
        x1, y1 = min(w, int(math.ceil(x1 / f))), min(h, int(math.ceil(y1 / f)))
        p = src[y0:y1, x0:x1]
        return (to_gray(p, self.weights) if p.ndim == 3 else p), (x0, y0)


def _mask3(model: DripModel, pyr: Pyramid, exy):
    """Binarised 1/8 image: the deviation from the backlight OR the closed edge outlines."""
    mask3, _ = binarize(pyr.g3, open_px=3, close_px=3)
    em = np.zeros_like(mask3)
    em[exy[:, 1], exy[:, 0]] = 255
    em = cv2.morphologyEx(em, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5)))
    em = cv2.morphologyEx(em, cv2.MORPH_OPEN, np.ones((2, 2), np.uint8))
    return fill_holes(cv2.bitwise_or(mask3, em))


def candidates(model: DripModel, pyr: Pyramid):
    """Steps 1-3 up to the 1/4 level: accepted poses and the frame's flags.

    Returns
    -------
    poses : list of (score, pose (x, y, angle_deg) full-res px, scale, group label);
    flags : list of str; labels : (H/8, W/8) int32 components; grp : list of Group;
    grads : (ux, uy) unit gradient images at 1/4 with the noise floor applied (or None).
    """
    P = model.params
    flags = image_flags(pyr.g3)
    if "no_backlight" in flags or "saturated" in flags:
        return [], flags, None, [], None
    L3 = model.levels[3]
    mag3 = L3["mag"]
    exy, eb = M.edge_pixels(pyr.g3, None, 0.15 * mag3, 0.3 * mag3)
    mask3 = _mask3(model, pyr, exy)
    if float(np.mean(mask3 > 0)) > 0.6:
        flags.append("no_contrast")
        return [], flags, None, [], None
    grp, labels = groups(mask3, model.area_px / 64.0)
    if not grp:
        flags.append("empty")
        return [], flags, labels, [], None
    keep = np.zeros(labels.max() + 1, np.uint8)
    keep[[g.label for g in grp]] = 255
    # a part's origin (its grasp point) lies on the part: accumulator cells only on the
    # components, grown by 7 px at 1/8 (a chamber whose interior the binarisation missed)
    fg = cv2.dilate(keep[labels], cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (15, 15)))
    table = model.cache.get("vote_table3")
    if table is None:
        table = model.cache["vote_table3"] = M.vote_table(L3["pts"], L3["dirs"],
                                                          P["angle_step_coarse_deg"])
    acc, fg_idx = M.hough_votes(exy, eb, table, fg)
    K3 = len(L3["pts"])
    n_max = sum(g.max_matches for g in grp)
    peaks = M.peaks(acc, fg_idx, fg.shape, table["angles"], min_votes=0.08 * K3, radius=3,
                    max_n=2 * n_max + 6)
    L2 = model.levels[2]
    ux2, uy2, mag2 = M.gradients(pyr.g2, 1.0, 0.0)
    floor2 = M.noise_floor(mag2, L2["mag"])
    low = mag2 < floor2
    ux2[low] = 0.0
    uy2[low] = 0.0
    scored = _score_quarter(model, ux2, uy2, peaks, n_max + 3)
    return _accept(model, ux2, uy2, scored, labels, grp), flags, labels, grp, (ux2, uy2)


def _score_quarter(model, ux2, uy2, peaks, max_cand: int = 20):
    """Stage A: every peak on a +-4.5 px / +-6 deg grid (1/4 px, a quarter of the points,
    greediness pruning); stage B: the survivors at scales 1 +- scale_range, then finer."""
    P = model.params
    L2 = model.levels[2]
    if not peaks:
        return []
    pA, dA = L2["pts"][::6], L2["dirs"][::6]
    gridA = [M.grid(np.array([2 * x + 0.5, 2 * y + 0.5, a]), [-3, -1.5, 0, 1.5, 3], [-4, 0, 4])
             for x, y, a, _ in peaks]
    nA = len(gridA[0])
    sr = P["scale_range"]
    # two scales: a part 6-8 % larger than taught scores its best at 1/4 shifted by
    # several px at scale 1 (the stages after it search only +-1 px)
    sA = np.array([1.0 - 0.6 * sr, 1.0 + 0.6 * sr]) if sr > 0 else np.array([1.0])
    poses = np.concatenate(gridA)
    scA = np.max([M.score_poses(ux2, uy2, pA, dA, poses, greediness=P["greediness"],
                                min_score=P["min_score"] * 0.6, scale=s).reshape(len(peaks), nA)
                  for s in sA], axis=0)
    coarse = []
    for (x, y, a, v), cand, sc in zip(peaks, gridA, scA):
        k = int(np.argmax(sc))
        if sc[k] < 0.5 * P["min_score"]:
            continue
        coarse.append((float(sc[k]), cand[k]))
    coarse.sort(key=lambda t: -t[0])
    coarse = coarse[:max_cand]
    if not coarse:
        return []
    C = len(coarse)
    # scale: 1 +- scale_range in steps of ~3 %, at +-0.75 px; then pose and scale finer
    n_s = max(1, int(round(sr / 0.03)))
    scales = 1.0 + np.linspace(-sr, sr, 2 * n_s + 1) if sr > 0 else np.array([1.0])
    g1 = [M.grid(pose, [-0.75, 0, 0.75], [0.0]) for _, pose in coarse]
    n1 = len(g1[0])
    poses1 = np.concatenate([np.tile(g, (len(scales), 1)) for g in g1])
    scl1 = np.tile(np.repeat(scales, n1), C)
    sc1 = M.score_poses(ux2, uy2, L2["pts"][::3], L2["dirs"][::3], poses1,
                        scale=scl1).reshape(C, len(scales) * n1)
    k1 = np.argmax(sc1, axis=1)
    best1 = poses1.reshape(C, -1, 3)[np.arange(C), k1]
    bscale = scales[k1 // n1]
    g2 = [M.grid(b, [-0.5, 0, 0.5], [-1.0, 0, 1.0]) for b in best1]
    n2 = len(g2[0])
    dss = (0.0,)
    poses2 = np.concatenate([np.tile(g, (len(dss), 1)) for g in g2])
    scl2 = np.concatenate([np.repeat(bscale[i] + np.array(dss), n2) for i in range(C)])
    sc2 = M.score_poses(ux2, uy2, L2["pts"][::2], L2["dirs"][::2], poses2,
                        scale=scl2).reshape(C, len(dss) * n2)
    k2 = np.argmax(sc2, axis=1)
    res = [(float(sc2[i, k2[i]]), poses2.reshape(C, -1, 3)[i, k2[i]],
            float(scl2.reshape(C, -1)[i, k2[i]])) for i in range(C)]
    res.sort(key=lambda t: -t[0])
    return res


def _claim(model, ux2, uy2, pose2, scale):
    """Zero the 1/4 gradient where an accepted part's template edges lie (grown by 1 px)."""
    L2 = model.levels[2]
    p = np.rint(transform(L2["pts"].astype(np.float64), pose2, scale)).astype(np.int64)
    h, w = ux2.shape
    d = np.array([-1, 0, 1])
    x = np.clip(p[:, 0, None] + d, 0, w - 1)[:, :, None]     # all 9 neighbours at once
    y = np.clip(p[:, 1, None] + d, 0, h - 1)[:, None, :]
    flat = (y * w + x).ravel()
    np.put(ux2, flat, 0.0)
    np.put(uy2, flat, 0.0)


def _accept(model, ux2, uy2, scored, labels, grp):
    """Accept candidates best first while at least half of a candidate's score comes from
    edges that no accepted part explains (a second match of a part, a backward or shifted
    one, finds its edges taken; a different part crossing it loses only the crossing).
    The paper's Eq. 8 bound N per component caps the weaker matches only."""
    P = model.params
    L2 = model.levels[2]
    ux, uy = ux2.copy(), uy2.copy()
    n_max = {g.label: g.max_matches for g in grp}
    used: dict[int, int] = {}
    accepted = []
    for s, p2, scl in scored:
        if s < 0.6 * P["min_score"]:
            break
        rest = float(M.score_poses(ux, uy, L2["pts"][::2], L2["dirs"][::2], p2[None],
                                   scale=scl)[0])
        pose = (p2[0] * 4 + 1.5, p2[1] * 4 + 1.5, p2[2])
        if rest < 0.5 * s or rest < 0.45 * P["min_score"]:
            if log.isEnabledFor(logging.DEBUG):
                log.debug("candidate %s (%.2f): only %.2f of its own", np.round(pose, 1), s, rest)
            continue
        gx3 = int(np.clip(pose[0] / 8, 0, labels.shape[1] - 1))
        gy3 = int(np.clip(pose[1] / 8, 0, labels.shape[0] - 1))
        lab = int(labels[gy3, gx3])
        if lab in n_max and used.get(lab, 0) >= n_max[lab] and s < 0.75:
            if log.isEnabledFor(logging.DEBUG):
                log.debug("candidate %s (%.2f): group %d has its N=%d matches",
                          np.round(pose, 1), s, lab, n_max[lab])
            continue
        used[lab] = used.get(lab, 0) + 1
        accepted.append((s, pose, scl, lab))
        _claim(model, ux, uy, p2, scl)
    return accepted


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
    from vision.drip.refine import drop_duplicates, refine_parts
    image = check_image(image, expect_color=model.color)
    pyr = Pyramid(image, model.weights_rgb)
    accepted, flags, labels, grp, grads = candidates(model, pyr)
    fitted = refine_parts(model, pyr, grads, [(pose, scl, lab) for _, pose, scl, lab in accepted])
    matches = [m for m in fitted if m is not None]
    matches = drop_duplicates(matches)
    matches.sort(key=lambda m: -m.score)
    return matches, flags, pyr
