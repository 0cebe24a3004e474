"""The two straight arms of a taught corner: found on the training image's edges.

Image frame: x right, y down, pixels; a positive angle turns +x toward +y.  Coordinates
of the result are relative to the taught reference point (the given corner).

A plate corner is where two long straight edges *end*.  Every edge point of the shape
ROI votes for the ray that starts at the corner and runs along its edge (its gradient
gives the edge's direction, the side of the corner the ray's direction; polarity is not
used, so the plate may be brighter than the films along one arm and darker along the
other), at the small offset of its edge line from the given corner (a click a few pixels
off still works).  A ray is an arm when many points support it and few support its
continuation beyond the corner (a film edge that merely passes through the corner
supports both).  The two best rays at 30 to 150 deg to each other, with the interior
(the surface ROI) between them, are the arms; their points are fitted by robust
(Tukey) lines, and the arm ends where its edge stops (a gap of 48 px) or the ROI does.
Everything else in the ROI -- film edges, dots, holes -- is background and dropped.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from vision.corner.teach_edges import fit_line

log = logging.getLogger(__name__)

MAX_OFFSET_PX = 4.0    # largest distance of an arm's line from the given corner (the click)
CLICK_SIGMA_PX = 1.5   # how far the given corner may be off, about
MIN_ARM_PX = 24.0      # an arm shorter than this is not one
GAP_PX = 48.0          # an arm ends where its edge has a gap this long
START_PX = 4.0         # arm points start this far from the corner (the corner's blur)


@dataclass
class Arm:
    """One straight arm, relative to the reference point.

    Attributes
    ----------
    dir_xy : ndarray (2,)
        Unit direction of the ray from the corner along the arm.
    normal_xy : ndarray (2,)
        Unit normal, turned +90 deg from ``dir_xy`` (toward +y for an arm along +x).
    offset_px : float
        The line is ``normal . p = offset_px``.
    length_px : float
        From the arms' intersection to where the edge ends.
    support : int
        Edge points on the arm.
    """

    dir_xy: np.ndarray
    normal_xy: np.ndarray
    offset_px: float
    length_px: float
    support: int

    @property
    def angle_deg(self) -> float:
        return math.degrees(math.atan2(self.dir_xy[1], self.dir_xy[0]))


def _between(a1: float, a2: float, a: float) -> bool:
    """Whether direction ``a`` lies inside the smaller cone between rays ``a1`` and ``a2``."""
    d12 = (a2 - a1 + math.pi) % (2 * math.pi) - math.pi
    d1a = (a - a1 + math.pi) % (2 * math.pi) - math.pi
    return (0 < d1a < d12) if d12 > 0 else (d12 < d1a < 0)


def _rays(d, n, r, alpha):
    """Candidate rays from the corner: peaks of the histogram of the points' directions seen
    from the corner (the edge's own orientation agrees within 20 deg), each refined by a
    robust line fit.  Returns [(support, ray angle, unit normal, offset, inlier mask)]."""
    e_pt = d / np.maximum(r, 1e-9)[:, None]
    along_ok = np.abs((n * e_pt).sum(1)) <= math.sin(math.radians(20))   # edge runs radially
    use = along_ok & (r >= 10.0)
    nb = 720
    hist = np.bincount((alpha[use] / (2 * math.pi) * nb).astype(int) % nb, minlength=nb).astype(float)
    sm = hist + np.roll(hist, 1) + np.roll(hist, -1)
    order = np.argsort(-sm)
    rays, taken = [], []
    for i in order[:200]:
        if sm[i] < MIN_ARM_PX / 2:
            break
        if any(min(abs(i - t), nb - abs(i - t)) < 8 for t in taken):
            continue
        taken.append(int(i))
        a0 = (i + 0.5) * 2 * math.pi / nb
        e0 = np.array([math.cos(a0), math.sin(a0)])
        nr0 = np.array([-e0[1], e0[0]])
        t = d @ e0
        # points near the ray: within 1 deg of its direction, or within MAX_OFFSET + 2 px of it
        near = use & (t > 0) & (np.abs(d @ nr0) <= np.maximum(MAX_OFFSET_PX + 2.0, 0.0175 * t))
        if near.sum() < MIN_ARM_PX / 2:
            continue
        nf, off, _ = fit_line(d[near], nr0)
        if nf @ nr0 < 0:
            nf, off = -nf, -off
        e = np.array([nf[1], -nf[0]])
        inl = use & (np.abs(d @ nf - off) <= 1.5) & ((d @ e) > 0)
        ang = math.atan2(e[1], e[0]) % (2 * math.pi)
        rays.append((int(inl.sum()), ang, nf, float(off), inl))
        if len(rays) >= 10:
            break
    return rays


def find_arms(pts_xy: np.ndarray, normals_xy: np.ndarray, interior_xy=None, roi_rel=None):
    """The two arms of a corner from its edge points.

    Parameters
    ----------
    pts_xy : ndarray (N, 2), float
        Edge points relative to the given corner, pixels.
    normals_xy : ndarray (N, 2), float
        Their unit gradient directions (sign free).
    interior_xy : (float, float), optional
        A point inside the corner (e.g. the surface ROI's centre), relative to the corner.
    roi_rel : (x0, y0, x1, y1), optional
        The shape ROI relative to the corner (an arm that reaches it is cut there).

    Returns
    -------
    (Arm, Arm, ndarray (2,), ndarray (N,) bool) or None
        The arms (the second turned positively from the first, so that the interior lies
        on the +normal side of the first), their intersection relative to the corner, and
        which points lie on them; None when no two arms are found.
    """
    d = np.asarray(pts_xy, np.float64)
    n = np.asarray(normals_xy, np.float64)
    if len(d) < 2 * MIN_ARM_PX:
        return None
    r = np.hypot(d[:, 0], d[:, 1])
    alpha = np.mod(np.arctan2(d[:, 1], d[:, 0]), 2 * math.pi)
    rays = _rays(d, n, r, alpha)
    scored = []
    for sup, ang, nf, off, inl in rays:
        if abs(off) > MAX_OFFSET_PX:
            continue
        # an arm ends at the corner: points on the same line beyond it count against it
        beyond = (np.abs(d @ nf - off) <= 1.5) & ((d @ np.array([nf[1], -nf[0]])) < -6.0) \
            & (np.abs(n @ nf) >= math.cos(math.radians(20)))
        # of two parallel edges near the corner (a film's beside the plate's) the one
        # through the given corner wins: the click is trusted to a pixel or two
        w = math.exp(-0.5 * (off / CLICK_SIGMA_PX) ** 2)
        scored.append(((sup - int(beyond.sum())) * w, ang, nf, off))
    best = None
    hint = None if interior_xy is None else math.atan2(interior_xy[1], interior_xy[0])
    for a in range(len(scored)):
        for b in range(a + 1, len(scored)):
            s1, a1 = scored[a][:2]
            s2, a2 = scored[b][:2]
            if min(s1, s2) < MIN_ARM_PX:
                continue
            sep = abs((a2 - a1 + math.pi) % (2 * math.pi) - math.pi)
            if not (math.radians(30) <= sep <= math.radians(150)):
                continue
            if hint is not None and not _between(a1, a2, hint):
                continue
            if best is None or s1 + s2 > best[0]:
                best = (s1 + s2, scored[a], scored[b])
    if best is None:
        return None
    _, r1, r2 = best
    if (r2[1] - r1[1] + math.pi) % (2 * math.pi) - math.pi < 0:   # second arm turned positively
        r1, r2 = r2, r1
    A = np.array([r1[2], r2[2]])
    if abs(np.linalg.det(A)) < 0.5:
        return None
    corner = np.linalg.solve(A, np.array([r1[3], r2[3]]))
    # refit each line on its own straight part: where an arm runs into a rounded corner at
    # its far end, the points leave the line and are cut off (1 px band, gap rule)
    lines = []
    for _, ak, nf, off in (r1, r2):
        e = np.array([math.cos(ak), math.sin(ak)])
        nrm = np.array([-e[1], e[0]])
        for band in (1.5, 1.0):
            res = d @ nrm - float(nrm @ corner)
            t = (d - corner) @ e
            inl = (np.abs(res) <= band) & (np.abs(n @ nrm) >= math.cos(math.radians(20))) & (t >= -2.0)
            length = _extent(t[inl], e, corner, roi_rel)
            inl &= t <= length + 2.0
            if inl.sum() < MIN_ARM_PX or length < MIN_ARM_PX:
                return None
            nf2, off2, _ = fit_line(d[inl], nrm, c_px=0.5)
            if nf2 @ nrm < 0:
                nf2, off2 = -nf2, -off2
            nrm = nf2
            e = np.array([nrm[1], -nrm[0]])
            if e @ np.array([math.cos(ak), math.sin(ak)]) < 0:
                e = -e
            nrm = np.array([-e[1], e[0]])
            off_line = off2 if nf2 @ nrm > 0 else -off2
        lines.append((e, nrm, off_line, inl, length))
    A = np.array([lines[0][1], lines[1][1]])
    if abs(np.linalg.det(A)) < 0.5:
        return None
    corner = np.linalg.solve(A, np.array([lines[0][2], lines[1][2]]))
    arms, on = [], np.zeros(len(d), bool)
    for e, nrm, off_line, inl, length in lines:
        on |= inl
        arms.append(Arm(e, nrm, float(nrm @ corner), float(length), int(inl.sum())))
    return arms[0], arms[1], corner, on


def _extent(t: np.ndarray, e: np.ndarray, corner: np.ndarray, roi_rel) -> float:
    """Where the arm's edge ends: the last point before a gap of GAP_PX (or the ROI's border)."""
    if len(t) == 0:
        return 0.0
    ts = np.sort(t[t >= 0])
    if len(ts) == 0:
        return 0.0
    gaps = np.flatnonzero(np.diff(np.concatenate([[0.0], ts])) > GAP_PX)
    end = float(ts[gaps[0] - 1]) if len(gaps) and gaps[0] > 0 else float(ts[-1])
    if roi_rel is not None:
        x0, y0, x1, y1 = roi_rel
        lim = []
        for k, (lo, hi) in enumerate(((x0, x1), (y0, y1))):
            if abs(e[k]) > 1e-9:
                lim += [(b - corner[k]) / e[k] for b in (lo, hi) if (b - corner[k]) / e[k] > 0]
        if lim:
            end = min(end, min(lim) - 2.0)
    return end


def arm_points(arms, corner, step_px: float = 1.0, start_px: float = START_PX):
    """Points and unit normals sampled evenly along both arms (relative to the reference).

    Returns
    -------
    pts : ndarray (M, 2) float32
    normals : ndarray (M, 2) float32
        Each arm's ``normal_xy`` (the sign is set from the image later).
    label : ndarray (M,) int8
        0 for the first arm, 1 for the second.
    """
    pts, nrm, lab = [], [], []
    for k, arm in enumerate(arms):
        t = np.arange(start_px, arm.length_px + 1e-6, step_px)
        pts.append(corner[None, :] + t[:, None] * arm.dir_xy[None, :])
        nrm.append(np.repeat(arm.normal_xy[None, :], len(t), 0))
        lab.append(np.full(len(t), k, np.int8))
    return (np.concatenate(pts).astype(np.float32), np.concatenate(nrm).astype(np.float32),
            np.concatenate(lab))
