"""Refine one located part as two rigid chambers joined at the neck (Step 3, local part).

Seed 000's global-local template: the global contours fix the part's pose, the
local contours of each chamber are then fitted as rigid pieces with bounded
relative motion, which is what makes the template deformation-tolerant: the
large chamber may move +-4 px and turn +-12 deg about its centre (the grasp
point); the small chamber turns about the neck by up to ``max_bend_deg`` and may
shift +-2 px.  Done at 1/2 resolution on a patch around the part (the grasp
accuracy needed is a few px; sub-pixel steps keep it well below 1 px).

Coordinates: full-resolution image px, x right, y down, positive angle turns +x
toward +y; level-1 (1/2) px are (x - 0.5) / 2.
"""

from __future__ import annotations

import logging
import math

import cv2
import numpy as np

from vision.drip import match as M
from vision.drip.locate import Match, Pyramid, transform
from vision.drip.model import LARGE_LOWER, LARGE_UPPER, SMALL_LOWER, SMALL_UPPER, DripModel

log = logging.getLogger(__name__)

#: a part with less of its template inside the frame is not reported; one with less than
#: all of a chamber inside is reported "cut_by_border" (never offered for picking)
MIN_VISIBLE = 0.3


def _to_level(p, f):
    c = (f - 1) / 2.0
    return ((p[0] - c) / f, (p[1] - c) / f, p[2])


def _from_level(x, y, f):
    c = (f - 1) / 2.0
    return f * x + c, f * y + c


def _rotm(deg):
    c, s = M.rot(deg)
    return np.array([[c, -s], [s, c]])


class PieceFrame:
    """Where a template point lies in the image: the small-chamber side (u below the
    hinge) follows the small chamber's fitted pose, the rest the large chamber's."""

    def __init__(self, model: DripModel, pose_l, pose_s, scale: float):
        self.hinge = np.asarray(model.hinge, np.float64)
        self.scale = scale
        self.Rl = _rotm(pose_l[2]) * scale            # template -> image, large side
        self.tl = np.asarray(pose_l[:2], np.float64)
        self.Rs = _rotm(pose_s[2]) * scale            # about the hinge, small side
        self.ts = np.asarray(pose_s[:2], np.float64)  # image position of the hinge

    def small_side(self, pts: np.ndarray) -> np.ndarray:
        return pts[:, 0] < self.hinge[0]

    def points(self, pts: np.ndarray, side: np.ndarray | None = None) -> np.ndarray:
        pts = np.asarray(pts, np.float64)
        side = self.small_side(pts) if side is None else side
        out = pts @ self.Rl.T + self.tl
        if side.any():
            out[side] = (pts[side] - self.hinge) @ self.Rs.T + self.ts
        return out

    def dirs(self, dirs: np.ndarray, side: np.ndarray) -> np.ndarray:
        out = np.asarray(dirs, np.float64) @ (self.Rl / self.scale).T
        if side.any():
            out[side] = np.asarray(dirs, np.float64)[side] @ (self.Rs / self.scale).T
        return out

    def angle(self, small: bool) -> float:
        R = self.Rs if small else self.Rl
        return math.atan2(R[1, 0], R[0, 0])


def _climb(ux, uy, pts, dirs, poses, scales, stages, pivot=None, best=None):
    """Batched hill climb: for every part c, poses[c] (x, y, angle_deg) over each stage's
    grid (dxy list, dth list), keeping the best.  One scoring call per stage for all parts
    (they share the template points and the gradient images)."""
    C = len(poses)
    poses = np.array(poses, np.float64)
    best = np.full(C, -1.0) if best is None else np.array(best, np.float64)
    for dxy, dth in stages:
        cand = poses[:, None, :] + M.grid((0.0, 0.0, 0.0), dxy, dth)[None]   # (C, G, 3)
        G = cand.shape[1]
        sc = M.score_poses(ux, uy, pts, dirs, cand.reshape(-1, 3), pivot=pivot,
                           scale=np.repeat(scales, G)).reshape(C, G)
        k = np.argmax(sc, axis=1)
        val = sc[np.arange(C), k]
        up = val > best
        poses[up] = cand[np.arange(C), k][up]
        best[up] = val[up]
    return poses, best


def _subpixel(ux, uy, pts, dirs, poses, scales, step_xy, step_th, pivot=None):
    """Batched parabolic interpolation along x, y and angle around each pose."""
    C = len(poses)
    d = np.array([[step_xy, 0, 0], [0, step_xy, 0], [0, 0, step_th]], np.float64)
    cand = np.concatenate([poses[:, None, :], poses[:, None, :] + d, poses[:, None, :] - d], 1)
    sc = M.score_poses(ux, uy, pts, dirs, cand.reshape(-1, 3), pivot=pivot,
                       scale=np.repeat(scales, 7)).reshape(C, 7).astype(np.float64)
    out = poses.copy()
    for i in range(3):
        sp, s0, sm = sc[:, 1 + i], sc[:, 0], sc[:, 4 + i]
        den = sp - 2 * s0 + sm
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(den < -1e-9, 0.5 * (sm - sp) / den, 0.0)
        t = np.where(np.abs(t) <= 1.0, t, 0.0)
        out += t[:, None] * d[i][None, :]
    return out, sc[:, 0]


#: reach (px) of :func:`match.gradients` at sigma 1: the 7-tap Gaussian and the 3-tap Sobel
_GRAD_REACH = 4


def _mosaic(pyr: Pyramid, boxes, floor_mag: float):
    """Gradient patches of the 1/2 level side by side (zero between them); per patch the
    shift (level-1 px) from image to mosaic coordinates.

    Each patch's gradients are those of :func:`match.gradients` on the patch alone (its
    own reflected border, zero border directions, its own noise floor), computed for all
    patches in one pass: every patch is padded by its reflect-101 border as wide as the
    filters reach, so the blur and the derivatives inside it see what they would see on
    the patch alone."""
    R = _GRAD_REACH
    grey, shifts, xs, x = [], [], [], 0
    for lo, hi in boxes:
        g, (ox, oy) = pyr.patch(2 * lo[0], 2 * lo[1], 2 * hi[0] + 2, 2 * hi[1] + 2, level=1)
        if g.shape[0] < 8 or g.shape[1] < 8:
            g = np.zeros((8, 8), np.uint8)
        grey.append(g)
        shifts.append((x - ox, -oy))
        xs.append(x)
        x += g.shape[1] + 2
    # the padded patches side by side (their pads touch; each interior sees only its own)
    px0 = np.cumsum([0] + [g.shape[1] + 2 * R for g in grey])
    big = np.zeros((max(g.shape[0] for g in grey) + 2 * R, int(px0[-1])), np.uint8)
    for g, a in zip(grey, px0):
        big[:g.shape[0] + 2 * R, a:a + g.shape[1] + 2 * R] = cv2.copyMakeBorder(
            g, R, R, R, R, cv2.BORDER_REFLECT_101)
    b = cv2.GaussianBlur(big, (0, 0), 1.0)
    dx = cv2.Sobel(b, cv2.CV_32F, 1, 0, ksize=3)
    dy = cv2.Sobel(b, cv2.CV_32F, 0, 1, ksize=3)
    mag = M.magnitude(dx, dy)
    _, keep = cv2.threshold(mag, -1e-4, 1.0, cv2.THRESH_BINARY)
    inv = cv2.divide(keep, cv2.max(mag, 1e-6))
    for g, a in zip(grey, px0):     # each patch's zero border (see match.gradients)
        h, w = g.shape
        inv[R, a + R:a + R + w] = inv[R + h - 1, a + R:a + R + w] = 0.0
        inv[R:R + h, a + R] = inv[R:R + h, a + R + w - 1] = 0.0
    ux, uy = cv2.multiply(dx, inv), cv2.multiply(dy, inv)
    H = max(g.shape[0] for g in grey)
    UX = np.zeros((H, x), np.float32)
    UY = np.zeros((H, x), np.float32)
    for g, a, x0 in zip(grey, px0, xs):
        h, w = g.shape
        win = (slice(R, R + h), slice(a + R, a + R + w))
        gm = mag[win]
        fl = M.noise_floor(gm, floor_mag)
        gx, gy = ux[win].copy(), uy[win].copy()
        low = gm < fl
        gx[low] = 0.0
        gy[low] = 0.0
        UX[:h, x0:x0 + w] = gx
        UY[:h, x0:x0 + w] = gy
    return UX, UY, np.array(shifts, np.float64)


def refine_parts(model: DripModel, pyr: Pyramid, grads, cands, level: int = 2) -> list:
    """Fit every candidate part, all parts together stage by stage.

    cands : [(pose (x, y, angle_deg) full-res, scale, group)].  grads : (ux, uy) unit
    gradient images of the whole frame at ``level`` (noise floor applied).  Returns a
    list of Match or None (fused score below min_score on the part of the template that
    lies in the image, or less than :data:`MIN_VISIBLE` of it in the image).
    """
    if not cands:
        return []
    P = model.params
    f = 1 << level
    Lv = model.levels[level]
    pts, dirs, labels = Lv["pts"], Lv["dirs"], Lv["labels"]
    ux, uy = grads
    hl, wl = ux.shape
    C = len(cands)
    p0 = np.array([_to_level(c[0], f) for c in cands], np.float64)
    scales = np.array([c[1] for c in cands], np.float64)
    vis = np.empty(C)
    for c in range(C):
        ip = transform(pts.astype(np.float64), p0[c], scales[c])
        vis[c] = float(((ip[:, 0] >= 1) & (ip[:, 0] < wl - 1) & (ip[:, 1] >= 1)
                        & (ip[:, 1] < hl - 1)).mean())
    # global pose, then scale (the candidate is within ~1 px full and ~1.5 % of scale)
    half = slice(None, None, 2)
    best, s = _climb(ux, uy, pts[half], dirs[half], p0, scales, [([-0.4, 0, 0.4], [-1.0, 0, 1.0])])
    sc2 = []
    for ds in (-0.015, 0.015):
        q, v = _climb(ux, uy, pts[half], dirs[half], best, scales + ds, [([-0.25, 0, 0.25], [0.0])])
        sc2.append((q, v, ds))
    for q, v, ds in sc2:
        up = v > s
        best[up], s[up], scales[up] = q[up], v[up], scales[up] + ds
    # local piece 1: the large chamber, turning about the grasp point (the template origin)
    isl = (labels == LARGE_UPPER) | (labels == LARGE_LOWER)
    pl, dl = pts[isl], dirs[isl]
    lp, _ = _climb(ux, uy, pl[::2], dl[::2], best, scales,
                   [([-0.5, 0, 0.5], [-8, -4, 0, 4, 8]), ([-0.25, 0, 0.25], [-2, 0, 2])])
    lp, ls = _climb(ux, uy, pl, dl, lp, scales, [([-0.15, 0, 0.15], [-0.8, 0, 0.8])])
    lp, ls = _subpixel(ux, uy, pl, dl, lp, scales, 0.15, 0.5)
    lp[:, :2] = np.clip(lp[:, :2], best[:, :2] - 4.0 / f, best[:, :2] + 4.0 / f)
    lp[:, 2] = np.clip(lp[:, 2], best[:, 2] - 12, best[:, 2] + 12)
    # local piece 2: the small chamber, turning about the neck where the large one puts it
    iss = (labels == SMALL_UPPER) | (labels == SMALL_LOWER)
    hv = model.hinge / f
    ps, ds_ = (pts[iss] - hv).astype(np.float32), dirs[iss]   # about the hinge
    sp0 = np.empty_like(lp)
    for c in range(C):
        sp0[c, :2] = _rotm(lp[c, 2]) @ hv * scales[c] + lp[c, :2]
        sp0[c, 2] = lp[c, 2]
    mb = P["max_bend_deg"]
    sp, _ = _climb(ux, uy, ps[::2], ds_[::2], sp0, scales,
                   [([-0.5, 0, 0.5], np.arange(-mb, mb + 0.1, 2.5)), ([-0.25, 0, 0.25], [-1.2, 0, 1.2])])
    sp, ss = _climb(ux, uy, ps, ds_, sp, scales, [([-0.15, 0, 0.15], [-0.5, 0, 0.5])])
    sp, ss = _subpixel(ux, uy, ps, ds_, sp, scales, 0.15, 0.4)
    rest = ~(isl | iss)
    sr = M.score_poses(ux, uy, pts[rest], dirs[rest], best, scale=scales).astype(np.float64)
    # polish each chamber at 1/2 resolution (the grasp point and the axis come from them)
    if level > 1:
        L1 = model.levels[1]
        for labs, q, piv in (((LARGE_UPPER, LARGE_LOWER), lp, None),
                             ((SMALL_UPPER, SMALL_LOWER), sp, model.hinge / 2.0)):
            sel1 = np.isin(L1["labels"], labs)
            if sel1.sum() < 10:
                continue
            pp1 = (L1["pts"][sel1] - (0.0 if piv is None else piv)).astype(np.float32)
            q1 = np.empty_like(q)
            for c in range(C):
                x1, y1 = _from_level(q[c, 0], q[c, 1], f)
                q1[c] = ((x1 - 0.5) / 2, (y1 - 0.5) / 2, q[c, 2])
            boxes = []
            for c in range(C):
                ip = transform(pp1.astype(np.float64), q1[c], scales[c])
                boxes.append((ip.min(0) - 6, ip.max(0) + 6))
            UX, UY, sh = _mosaic(pyr, boxes, L1["mag"])
            qm = q1.copy()
            qm[:, :2] += sh
            qm2, _ = _climb(UX, UY, pp1, L1["dirs"][sel1], qm, scales,
                            [([-0.5, 0, 0.5], [-1.0, 0, 1.0]), ([-0.25, 0, 0.25], [-0.4, 0, 0.4])])
            qm2, _ = _subpixel(UX, UY, pp1, L1["dirs"][sel1], qm2, scales, 0.25, 0.4)
            qm2[:, :2] -= sh
            qm2[:, :2] = np.clip(qm2[:, :2], q1[:, :2] - 1.5, q1[:, :2] + 1.5)
            for c in range(C):
                x0, y0 = _from_level(qm2[c, 0], qm2[c, 1], 2)
                back = _to_level((x0, y0, 0.0), f)
                q[c] = (back[0], back[1], float(np.clip(qm2[c, 2], q[c, 2] - 2.0, q[c, 2] + 2.0)))
    n_l, n_s, n_r = int(isl.sum()), int(iss.sum()), int(rest.sum())
    fused = (ls * n_l + ss * n_s + sr * n_r) / max(1, n_l + n_s + n_r)
    out = []
    for c in range(C):
        if vis[c] < MIN_VISIBLE:
            out.append(None)
            continue
        fv = min(1.0, fused[c] / vis[c])
        if fv < P["min_score"]:
            if log.isEnabledFor(logging.DEBUG):
                log.debug("part at %s: fused score %.2f (%.0f %% in the frame) < %.2f",
                          np.round(cands[c][0], 1), fused[c], 100 * vis[c], P["min_score"])
            out.append(None)
            continue
        out.append(_match(model, pyr, lp[c], sp[c], scales[c], f, float(fv), float(ls[c]),
                          float(ss[c]), float(sr[c]), float(vis[c]), cands[c][2]))
    return out


def _match(model, pyr, lp, sp, scale, f, fused, ls, ss, sr, vis, group) -> Match:
    """The Match of one refined part (full-res frame of its two pieces, axis, bend, scrap)."""
    P = model.params
    gxy = _from_level(lp[0], lp[1], f)
    pose_l = (gxy[0], gxy[1], float(lp[2]))
    hxy = _from_level(sp[0], sp[1], f)
    pose_s = (hxy[0], hxy[1], float(sp[2]))
    frame = PieceFrame(model, pose_l, pose_s, scale)
    small_xy = frame.points(model.small_c[None], np.array([True]))[0]
    ang = math.degrees(math.atan2(gxy[1] - small_xy[1], gxy[0] - small_xy[0]))
    taught = math.degrees(math.atan2(-model.small_c[1], -model.small_c[0]))
    ang = (ang - taught + 180.0) % 360.0 - 180.0   # the taught axis may differ from small->large
    bend = float((sp[2] - lp[2] + 180.0) % 360.0 - 180.0)
    reason = ""
    h, w = pyr.shape
    ch = np.concatenate([frame.points(model.chambers[0], np.ones(len(model.chambers[0]), bool)),
                         frame.points(model.chambers[1], np.zeros(len(model.chambers[1]), bool))])
    if (ch[:, 0] < 0).any() or (ch[:, 1] < 0).any() or (ch[:, 0] > w - 1).any() \
            or (ch[:, 1] > h - 1).any():
        reason = "cut_by_border"
    elif abs(bend) > P["scrap_bend_deg"]:
        reason = "bent"
    elif min(ss, ls) < 0.3 * vis:
        reason = "deformed"
    body = [frame.points(model.body[0], np.ones(len(model.body[0]), bool)).astype(np.float32),
            frame.points(model.body[1], np.zeros(len(model.body[1]), bool)).astype(np.float32)]
    return Match(x=float(gxy[0]), y=float(gxy[1]), angle_deg=float(ang), pose=pose_l,
                 score=fused, bend_deg=bend, small_xy=(float(small_xy[0]), float(small_xy[1])),
                 rect=None, chamber_scores=(ss, ls), scrap=bool(reason), group=group,
                 reason=reason, extra={"scale": float(scale), "frame": frame, "body": body,
                                       "visible": vis, "global_score": sr})


def template_points(model: DripModel, m: Match):
    """(pts, dirs) of the full-resolution template points at the part's fitted pieces
    (made on first use, kept in ``m.extra``)."""
    if "pts" not in m.extra:
        L0 = model.levels[0]
        fr = m.extra["frame"]
        side0 = fr.small_side(L0["pts"])
        m.extra["pts"] = fr.points(L0["pts"], side0)
        m.extra["dirs"] = fr.dirs(L0["dirs"], side0)
    return m.extra["pts"], m.extra["dirs"]


def step4_rect(model: DripModel, m: Match):
    """Step 4 correction: the minimum-area rectangle of each matched contour, merged, and
    the minimum-area rectangle of the union (cv2.RotatedRect), made on first use."""
    if m.rect is None:
        pts, _ = template_points(model, m)
        lab0 = model.levels[0]["labels"]
        rects = [cv2.minAreaRect(pts[lab0 == k].astype(np.float32))
                 for k in np.unique(lab0) if (lab0 == k).sum() >= 3]
        m.rect = cv2.minAreaRect(np.concatenate([cv2.boxPoints(r) for r in rects], 0))
    return m.rect


def drop_duplicates(matches: list[Match], max_px: float = 12.0, max_deg: float = 12.0):
    """Keep the better of two matches at the same place and axis (refinement can bring two
    candidates of one part together)."""
    out: list[Match] = []
    for m in sorted(matches, key=lambda m: -m.score):
        if any(math.hypot(m.x - q.x, m.y - q.y) <= max_px
               and abs((m.angle_deg - q.angle_deg + 180) % 360 - 180) <= max_deg for q in out):
            continue
        out.append(m)
    return out
