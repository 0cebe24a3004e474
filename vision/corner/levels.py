"""Pyramid search machinery: coarse exhaustive shape score, level refinement, sub-pixel fit.

Image frame: x right, y down, pixels; a positive angle turns +x toward +y.

1. Pyramid by 2x2 area averaging.
2. The coarsest level, exhaustive over positions and angles: the shape score is the mean
   cosine of orientation differences, computed as a shifted sum of orientation-bin
   response maps (16 bins over 360 deg, or 8 over 180 deg when local polarity is
   ignored): each image point's unit gradient gives ``R_b = cos(theta - b)``; each
   template point adds its bin's map shifted by its offset.  Local maxima are the
   candidates.
3. Each candidate is refined level by level in a +-2 px, +-2 angle-step window with the
   exact cosine (vectorised gather of unit gradients; the paper's LUT over 4-degree bins
   is an approximation of the same number), HALCON-style greedy early termination at
   the finest level.
4. Sub-pixel: each template point looks along its normal for the gradient peak
   (parabola); a robust point-to-line least squares solves (dx, dy, dtheta) -- for a
   corner, the least-squares fit of its two edge lines.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from vision.corner.image import gradients
from vision.gradient import magnitude

SUBPIX_RANGE = 3.0  # px searched along each template normal in the sub-pixel fit
COARSE_POINTS = 80  # template points used at the coarsest level (evenly thinned)


def _rot(a_rad: float) -> np.ndarray:
    c, s = math.cos(a_rad), math.sin(a_rad)
    return np.array([[c, -s], [s, c]], np.float32)


_RIDGE = np.ones((3, 3), np.uint8)


def _unit(gx, gy, thr):
    """Gradients divided by the largest magnitude in their 3x3 neighbourhood.

    On an edge's ridge this is the unit gradient (the cosine of the orientation
    difference, contrast-invariant as in SBM); beside the ridge it falls off with
    the edge profile, so the score peaks sharply at the edge instead of forming
    a plateau as wide as the blurred edge.  Below ``thr`` a point has no orientation.
    """
    mag = magnitude(gx, gy)
    lm = cv2.dilate(mag, _RIDGE)
    with np.errstate(divide="ignore"):
        inv = 1.0 / lm                      # a plain division and a mask: faster than where=
    np.copyto(inv, 0.0, where=mag < thr)   # as inv[mag < thr] = 0, without the gather
    return gx * inv, gy * inv


def _combine(c: np.ndarray, polarity: str, axis: int, seg=None) -> np.ndarray:
    """Shape score from per-point cosines ``c`` (P, N) along ``axis`` = 1.

    ``seg`` = (one-hot (N, C) float32 matrix of edge segments) for
    ``ignore_local_polarity``: the sign may differ between segments, not within one
    (sum over segments of |sum of the segment's cosines|, over N)."""
    if polarity == "ignore_local_polarity":
        if seg is None:
            return np.abs(c).mean(axis)
        return np.abs(c @ seg).sum(axis) / c.shape[axis]
    s = c.mean(axis)
    return np.abs(s) if polarity == "ignore_global_polarity" else s


def _seg_matrix(model, pts, lev):
    """One-hot (N, C) float32 matrix of the points' edge segments (see CornerModel.segments),
    cached on the model per point set."""
    key = ("segmat", lev, len(pts), float(pts[0, 0]) if len(pts) else 0.0, float(pts[-1, 1]) if len(pts) else 0.0)
    m = model._cache.get(key)
    if m is None:
        ids, n = model.segments(pts, lev)
        m = np.zeros((len(ids), max(n, 1)), np.float32)
        m[np.arange(len(ids)), ids] = 1.0
        model._cache[key] = m
    return m


def _pyramid(gray: np.ndarray, levels: int) -> list[np.ndarray]:
    pyr = [gray]
    for _ in range(levels):
        g = pyr[-1]
        h, w = (g.shape[0] // 2) * 2, (g.shape[1] // 2) * 2
        pyr.append(cv2.resize(g[:h, :w], (w // 2, h // 2), interpolation=cv2.INTER_AREA))
    return pyr


def _to_level(x0: float, lev: int) -> float:
    return (x0 + 0.5) / 2 ** lev - 0.5


def _from_level(xl: float, lev: int) -> float:
    return (xl + 0.5) * 2 ** lev - 0.5


def _angles(a0: float, a1: float, step: float) -> np.ndarray:
    if a1 - a0 >= 360.0 - 1e-9:
        n = max(1, int(math.ceil(360.0 / step)))
        return np.arange(n) * (360.0 / n) - 180.0
    n = max(1, int(math.ceil((a1 - a0) / step)))
    return np.linspace(a0, a1, n + 1) if a1 > a0 else np.array([a0])


# -- coarse level ---------------------------------------------------------------
def _coarse(model, img_l, lev, angles_deg, polarity, n_cand, thr):
    g = img_l.astype(np.float32)
    gx, gy = gradients(g, 1.0)
    ux, uy = _unit(gx, gy, model.min_contrast)
    nb = 8 if polarity == "ignore_local_polarity" else 16
    period = math.pi if nb == 8 else 2 * math.pi
    pts, dirs = _thin(*model.level(lev), COARSE_POINTS)
    P = int(math.ceil(float(np.sqrt((pts.astype(np.float64) ** 2).sum(1)).max()))) + 2
    H, W = g.shape
    maps = np.zeros((nb, H + 2 * P, W + 2 * P), np.float32)
    for b in range(nb):
        a = b * period / nb
        r = math.cos(a) * ux + math.sin(a) * uy
        maps[b, P:P + H, P:P + W] = np.abs(r) if nb == 8 else r
    phi = np.arctan2(dirs[:, 1], dirs[:, 0])
    best = np.full((H, W), -np.inf, np.float32)
    best_k = np.zeros((H, W), np.int16)
    acc = np.empty((H, W), np.float32)
    per_angle = []
    for k, a_deg in enumerate(angles_deg):
        a = math.radians(a_deg)
        q = np.rint(pts @ _rot(a).T).astype(np.int32)
        bins = np.rint((phi + a) / period * nb).astype(np.int32) % nb
        # the distinct (bin, dy, dx) in lexicographic order (as np.unique(..., axis=0) gives
        # them, ten times faster): one int64 code per point, |dx|, |dy| < P
        span = 2 * P + 1
        code = np.unique((bins.astype(np.int64) * span + (q[:, 1] + P)) * span + (q[:, 0] + P))
        key = np.stack([code // (span * span), code // span % span - P, code % span - P], 1)
        acc.fill(0.0)
        for b, dy, dx in key.tolist():     # plain ints: numpy scalars make slicing slow
            np.add(acc, maps[b, P + dy:P + dy + H, P + dx:P + dx + W], out=acc)
        if polarity == "ignore_global_polarity":
            np.abs(acc, out=acc)
        acc *= np.float32(1.0 / len(key))
        better = acc > best
        np.maximum(best, acc, out=best)        # = acc where better (no NaN here)
        np.copyto(best_k, k, where=better)
        # each angle's own maxima too: a film corner a few pixels from the plate's, turned a
        # few degrees from it, would otherwise hide the plate's maximum under its own
        pk = (acc >= cv2.dilate(acc, np.ones((3, 3), np.uint8))) & (acc >= thr)
        idx = np.flatnonzero(pk)           # row-major, as np.nonzero; flat gathers are cheaper
        if len(idx):
            vals = acc.ravel().take(idx)
            if len(vals) > 4 * n_cand:   # the n_cand best without sorting them all
                part = np.argpartition(-vals, n_cand - 1)[:n_cand]
                top = part[np.argsort(-vals[part])]
            else:
                top = np.argsort(-vals)[:n_cand]
            per_angle += [(float(vals[i]), int(idx[i] % W), int(idx[i] // W), k) for i in top]
    peaks = (best >= cv2.dilate(best, np.ones((3, 3), np.uint8))) & (best >= thr)
    ys, xs = np.nonzero(peaks)
    order = np.argsort(-best[ys, xs])[:n_cand]
    out = [(float(xs[i]), float(ys[i]), float(angles_deg[best_k[ys[i], xs[i]]]),
            float(best[ys[i], xs[i]])) for i in order]
    # beside each of the best, the other angles' maxima within 4 pixels (a plate corner next
    # to a film corner turned a few degrees): not already there, nor one step and pixel away
    ang = np.asarray(angles_deg)
    seen = {(int(x), int(y), int(np.argmin(np.abs(ang - a)))) for x, y, a, _ in out}
    anchors = [(int(x), int(y)) for x, y, _, _ in out[:max(1, n_cand // 3)]]
    per_angle.sort(key=lambda t: -t[0])
    extra = []
    for sc, x, y, k in per_angle:
        if not any(abs(x - ax) <= 4 and abs(y - ay) <= 4 for ax, ay in anchors):
            continue
        if any((x + dx, y + dy, k + dk) in seen for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dk in (-1, 0, 1)):
            continue
        seen.add((x, y, k))
        extra.append((float(x), float(y), float(angles_deg[k]), sc))
        if len(extra) >= n_cand // 3:
            break
    return out, extra


# -- local evaluation ---------------------------------------------------------------
class _Roi:
    """Unit gradients of a window of one pyramid level around a pose."""

    def __init__(self, img_l, x, y, pts, a_deg, margin, sigma, thr):
        """Window = bounding box of the template points rotated by ``a_deg`` about (x, y),
        plus ``margin`` px (the search window, the angle slack and the filters)."""
        H, W = img_l.shape
        q = pts @ _rot(math.radians(a_deg)).T
        lo, hi = q.min(0), q.max(0)
        m = margin + int(math.ceil(4 * sigma)) + 2
        self.x0, self.y0 = max(0, int(math.floor(x + lo[0])) - m), max(0, int(math.floor(y + lo[1])) - m)
        x1 = min(W, int(math.ceil(x + hi[0])) + m + 1)
        y1 = min(H, int(math.ceil(y + hi[1])) + m + 1)
        if x1 - self.x0 < 4 or y1 - self.y0 < 4:  # pose far outside the image
            self.x0, self.y0, x1, y1 = 0, 0, min(W, 4), min(H, 4)
        g = img_l[self.y0:y1, self.x0:x1].astype(np.float32)
        self.gx, self.gy = gradients(g, sigma)
        self.ux, self.uy = _unit(self.gx, self.gy, thr)
        self.ux_flat, self.uy_flat = self.ux.ravel(), self.uy.ravel()
        self.h, self.w = g.shape

    def scores(self, pts, dirs, xs, ys, angles_deg, polarity, greedy=None, seg=None):
        """Shape scores of poses (every angle x every (x, y)), shape (A, P); ``seg``: the
        points' segment matrix for ``ignore_local_polarity`` (see :func:`_combine`)."""
        out = np.empty((len(angles_deg), len(xs)), np.float32)
        if greedy is None:
            return self._scores_all(pts, dirs, xs, ys, angles_deg, polarity, seg, out)
        for k, a_deg in enumerate(angles_deg):
            R = _rot(math.radians(a_deg))
            q = pts @ R.T
            d = dirs @ R.T
            px = np.rint(q[:, 0][None, :] + (xs - self.x0)[:, None]).astype(np.int32)
            py = np.rint(q[:, 1][None, :] + (ys - self.y0)[:, None]).astype(np.int32)
            # 0 <= p < size as one unsigned comparison (a negative int32 is a large uint32)
            inside = (px.view(np.uint32) < self.w) & (py.view(np.uint32) < self.h)
            flat = py * self.w + px  # one flat gather per map is cheaper than 2-D fancy indexing
            outside = None if inside.all() else ~inside
            if outside is not None:
                flat[outside] = 0    # read anything; the cosine is zeroed below
            if greedy is None:
                c = np.take(self.ux_flat, flat) * d[:, 0] + np.take(self.uy_flat, flat) * d[:, 1]
                if outside is not None:
                    c[outside] = 0.0
                out[k] = _combine(c, polarity, 1, seg)
            else:
                out[k] = self._greedy(flat, inside, d, polarity, seg, *greedy)
        return out

    def _scores_all(self, pts, dirs, xs, ys, angles_deg, polarity, seg, out):
        """:meth:`scores` without early termination, every angle in one vectorized pass
        (A, P, N); the same element-wise arithmetic as one angle at a time."""
        rs = [_rot(math.radians(a_deg)) for a_deg in angles_deg]
        q = np.stack([pts @ R.T for R in rs])            # (A, N, 2)
        d = np.stack([dirs @ R.T for R in rs])
        if len(xs) > 4:
            # a refinement's grid has few distinct x and y: each point rounded once per
            # distinct offset (the same float32 sums as per pose), then spread over the grid
            ux_, ix = np.unique(xs - self.x0, return_inverse=True)
            uy_, iy = np.unique(ys - self.y0, return_inverse=True)
            px = np.rint(q[:, None, :, 0] + ux_[None, :, None]).astype(np.int32)[:, ix.ravel()]
            py = np.rint(q[:, None, :, 1] + uy_[None, :, None]).astype(np.int32)[:, iy.ravel()]
        else:
            px = np.rint(q[:, None, :, 0] + (xs - self.x0)[None, :, None]).astype(np.int32)
            py = np.rint(q[:, None, :, 1] + (ys - self.y0)[None, :, None]).astype(np.int32)
        # 0 <= p < size as one unsigned comparison (a negative int32 is a large uint32)
        inside = (px.view(np.uint32) < self.w) & (py.view(np.uint32) < self.h)
        flat = py * self.w + px  # one flat gather per map is cheaper than 2-D fancy indexing
        outside = None if inside.all() else ~inside
        if outside is not None:
            flat[outside] = 0    # read anything; the cosine is zeroed below
        c = np.take(self.ux_flat, flat) * d[:, None, :, 0] + np.take(self.uy_flat, flat) * d[:, None, :, 1]
        if outside is not None:
            c[outside] = 0.0
        for k in range(len(rs)):
            out[k] = _combine(c[k], polarity, 1, seg)
        return out

    def _greedy(self, flat, inside, d, polarity, seg, s_min, g):
        """HALCON-style early termination on the point-wise sums (with segments, the sum of
        |cos| bounds the segment score from above, so pruning on it is safe)."""
        n = flat.shape[1]
        seg_tot = None if seg is None else np.zeros((flat.shape[0], seg.shape[1]), np.float64)
        f = (1.0 - g * s_min) / (1.0 - s_min) if s_min < 1 else 1.0
        alive = np.ones(flat.shape[0], bool)
        total = np.zeros(flat.shape[0], np.float64)
        chunks = np.array_split(np.arange(n), 4)
        j = 0
        for ch in chunks:
            idx = np.flatnonzero(alive)
            if len(idx) == 0:
                break
            fl = flat[np.ix_(idx, ch)]
            c = np.take(self.ux_flat, fl) * d[ch, 0] + np.take(self.uy_flat, fl) * d[ch, 1]
            c[~inside[np.ix_(idx, ch)]] = 0.0
            if seg_tot is not None and polarity == "ignore_local_polarity":
                seg_tot[idx] += c @ seg[ch]
            if polarity == "ignore_local_polarity":
                c = np.abs(c)
            total[idx] += c.sum(1)
            j += len(ch)
            part = np.abs(total[idx]) if polarity == "ignore_global_polarity" else total[idx]
            bound = min(s_min - 1.0 + f * j / n, s_min * j / n) * n
            alive[idx[part < bound]] = False
        res = np.abs(total) / n if polarity == "ignore_global_polarity" else total / n
        if seg_tot is not None and polarity == "ignore_local_polarity":
            res = np.abs(seg_tot).sum(1) / n
        res[~alive] = -1.0
        return res

    def sample(self, img, xs, ys):
        return cv2.remap(img, (xs - self.x0).astype(np.float32), (ys - self.y0).astype(np.float32),
                         cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def _thin(pts, dirs, n_max):
    if len(pts) <= n_max:
        return pts, dirs
    sel = np.linspace(0, len(pts) - 1, n_max).astype(int)
    return pts[sel], dirs[sel]


def _refine_level(model, img_l, lev, x, y, a_deg, step_deg, polarity, sigma, greedy=None,
                  n_max=400, win=2):
    pts, dirs = _thin(*model.level(lev), n_max)
    # angle slack: +-2 steps turn the farthest point by ~2 px at this level
    roi = _Roi(img_l, x, y, pts, a_deg, win + 3 + int(math.ceil(math.radians(2 * step_deg)
                                                               * float(np.abs(pts).max()))),
               sigma, model.min_contrast)
    off = np.arange(-win, win + 1)
    # the (2 win + 1)**2 grid, row by row (as np.meshgrid(...).ravel() would give it)
    xs = np.tile(off + round(x), len(off)).astype(np.float32)
    ys = np.repeat(off + round(y), len(off)).astype(np.float32)
    angs = a_deg + np.arange(-2, 3) * step_deg
    sc = roi.scores(pts, dirs, xs, ys, angs, polarity, greedy, _seg_matrix(model, pts, lev))
    k, p = np.unravel_index(int(np.argmax(sc)), sc.shape)
    # parabolic interpolation of the angle
    a_best = float(angs[k])
    if 0 < k < len(angs) - 1:
        s0, s1, s2 = sc[k - 1, p], sc[k, p], sc[k + 1, p]
        den = s0 - 2 * s1 + s2
        if den < 0:
            a_best += float(np.clip(0.5 * (s0 - s2) / den, -0.5, 0.5)) * step_deg
    return float(xs[p]), float(ys[p]), a_best, float(sc[k, p]), roi


# -- sub-pixel --------------------------------------------------------------------------
def _subpixel(model, roi, x, y, a_deg, polarity, sign, iters=8, n_max=400):
    pts, dirs = _thin(model.points_xy, model.dirs_xy, n_max)
    s = np.arange(-SUBPIX_RANGE, SUBPIX_RANGE + 0.01, 0.5, dtype=np.float32)
    cx, cy, a = x, y, math.radians(a_deg)
    for _ in range(iters):
        R = _rot(a)
        q = pts @ R.T
        nrm = dirs @ R.T
        P = q + np.array([cx, cy], np.float32)
        sx = P[:, 0:1] + nrm[:, 0:1] * s[None, :]
        sy = P[:, 1:2] + nrm[:, 1:2] * s[None, :]
        gxs = roi.sample(roi.gx, sx, sy)
        gys = roi.sample(roi.gy, sx, sy)
        prof = gxs * nrm[:, 0:1] + gys * nrm[:, 1:2]
        if polarity == "ignore_local_polarity":
            prof = np.abs(prof)
        elif polarity == "ignore_global_polarity":
            prof = prof * sign
        k = np.argmax(prof, 1)
        rows = np.arange(len(k))
        ok = (k > 0) & (k < len(s) - 1) & (prof[rows, k] >= model.min_contrast)
        if ok.sum() < 6:
            break
        k1 = k[ok]
        r = rows[ok]
        p0, p1, p2 = prof[r, k1 - 1], prof[r, k1], prof[r, k1 + 1]
        den = p0 - 2 * p1 + p2
        frac = np.where(den < 0, 0.5 * (p0 - p2) / np.where(den < 0, den, -1), 0.0)
        delta = s[k1] + (s[1] - s[0]) * frac
        n_ = nrm[ok].astype(np.float64)
        v = (q[ok]).astype(np.float64)
        J = n_[:, 1] * v[:, 0] * 1.0 - n_[:, 0] * v[:, 1]   # n . (rot90 v) = -n_x v_y + n_y v_x
        A = np.stack([n_[:, 0], n_[:, 1], J], 1)
        w = np.ones(len(delta))
        for _ in range(3):  # Huber-weighted least squares
            Aw = A * w[:, None]
            try:
                sol = np.linalg.solve(Aw.T @ A, Aw.T @ delta)
            except np.linalg.LinAlgError:  # degenerate (e.g. one straight edge): keep the pose
                sol = np.zeros(3)
            res = np.abs(A @ sol - delta)
            w = np.where(res < 0.5, 1.0, 0.5 / np.maximum(res, 1e-9))
        cx += float(sol[0])
        cy += float(sol[1])
        a += float(sol[2])
        if abs(sol[0]) + abs(sol[1]) < 1e-3 and abs(sol[2]) < 1e-5:
            break
    return cx, cy, math.degrees(a)
