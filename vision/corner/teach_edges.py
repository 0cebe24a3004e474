"""Straight, unbiased edges for a taught corner template.

Image frame: x right, y down, pixels; a positive angle turns +x toward +y.
Template coordinates are relative to the reference point (the taught corner).

A plate's edges are straight.  The Canny points of a low-contrast, soft plate
edge wander with the texture and noise beside it, and their gradient peaks are
pulled by the texture of the films just outside the plate: a texture derivative
of the edge's own width moves a gradient peak by a large fraction of a pixel, and
when the texture's rows run almost parallel to the edge that shift drifts along
the arm (a tilt).  Every match inherits that bias (it was the largest part of the
position error: +0.8 px on the benchmark's easy scenes, spread only 0.2 px).

So each arm is re-measured on the gray values themselves: the points are first
put on the arm's robust straight line; then the gray profiles across the edge are
averaged per 24 px segment, and the edge is where the profile crosses half way
between the inside level (the diffused plate, a few edge widths in) and the
outside level (averaged over a band wide enough to average the film texture).
A level crossing depends on the texture's gray values only inside the transition
zone, not on their derivatives.  A robust line through the segments' crossings
gives the arm's final line; the template points are moved onto it and given its
normal.
"""

from __future__ import annotations

import logging
import math

import cv2
import numpy as np

log = logging.getLogger(__name__)

SEG_PX = 24.0     # points averaged per segment along an arm
HALF_PX = 16.0    # gray profile from -HALF_PX to +HALF_PX across the edge
STEP_PX = 0.5
OUT_BAND_PX = 8.0  # width of the outside band whose mean is the outside level
IN_BAND_PX = 6.0
MIN_ON_LINE = 12  # points on an arm's straight line needed to move that arm


def fit_line(p: np.ndarray, n0: np.ndarray, w0: np.ndarray | None = None, iters: int = 6,
             c_px: float = 0.75):
    """Robust line through points ``p`` (N, 2) with normal near ``n0``: Tukey-weighted
    orthogonal least squares (optional prior weights ``w0``).

    Returns
    -------
    n : ndarray (2,)  unit normal (same half-plane as ``n0``)
    d : float         offset, the line is ``n . p = d``
    r : ndarray (N,)  signed residuals ``n . p - d``
    """
    n = n0 / np.linalg.norm(n0)
    d = float(np.median(p @ n))
    w0 = np.ones(len(p)) if w0 is None else w0
    for _ in range(iters):
        r = p @ n - d
        s = max(1.4826 * float(np.median(np.abs(r))), c_px / 2)
        u = r / (4.685 * s)
        w = w0 * np.where(np.abs(u) < 1, (1 - u * u) ** 2, 0.0)
        if w.sum() <= 0 or np.count_nonzero(w) < 3:
            break
        c = (p * w[:, None]).sum(0) / w.sum()
        q = (p - c) * np.sqrt(w)[:, None]
        _, vec = np.linalg.eigh(q.T @ q)
        n = vec[:, 0] if vec[:, 0] @ n >= 0 else -vec[:, 0]
        d = float(c @ n)
    return n, d, p @ n - d


def _crossings(gray, ref, pts, n, inward, t):
    """Per segment along the arm: (t centre, crossing offset along n, number of points)."""
    s = np.arange(-HALF_PX, HALF_PX + 1e-6, STEP_PX, dtype=np.float32)
    P = pts + ref
    mx = (P[:, 0:1] + n[0] * s[None, :]).astype(np.float32)
    my = (P[:, 1:2] + n[1] * s[None, :]).astype(np.float32)
    prof = cv2.remap(gray, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
    prof = prof[:, ::-1] if inward < 0 else prof          # now +s points into the plate
    mean = prof.mean(0)
    d = np.gradient(mean, STEP_PX)
    c = np.abs(s) <= 3.0
    sg = 1.0 if d[c].sum() >= 0 else -1.0
    d = d * sg
    i = int(np.flatnonzero(c)[np.argmax(d[c])])
    pk = d[i]
    lo, hi = i, i
    while lo > 0 and d[lo - 1] > 0.5 * pk:
        lo -= 1
    while hi < len(d) - 1 and d[hi + 1] > 0.5 * pk:
        hi += 1
    sigma = max((hi - lo) * STEP_PX / 2.3548, 0.5)
    a_in = 3.0 * sigma
    if a_in + IN_BAND_PX > HALF_PX or a_in + OUT_BAND_PX > HALF_PX:
        return None, sigma
    inside = (s >= a_in) & (s <= a_in + IN_BAND_PX)
    outside = (s <= -a_in) & (s >= -a_in - OUT_BAND_PX)
    near = np.abs(s) <= 2.0 * sigma
    seg = np.floor((t - t.min()) / SEG_PX).astype(int)
    out = []
    for j in np.unique(seg):
        on = seg == j
        if on.sum() < 4:
            continue
        g = prof[on].mean(0)
        mid = 0.5 * (g[inside].mean() + g[outside].mean())
        if abs(g[inside].mean() - g[outside].mean()) < 1.0:
            continue
        idx = np.flatnonzero(near)
        v = (g[idx] - mid) * sg
        k = np.flatnonzero((v[:-1] < 0) & (v[1:] >= 0))
        if len(k) == 0:
            continue
        k = k[np.argmin(np.abs(s[idx][k]))]
        f = -v[k] / (v[k + 1] - v[k])
        e = s[idx][k] + f * STEP_PX
        out.append((float(t[on].mean()), float(e if inward >= 0 else -e), int(on.sum())))
    return out, sigma


def straighten(model, gray: np.ndarray, max_resid_px: float = 1.5) -> int:
    """Put each arm of a two-arm corner template on its measured straight edge (in place).

    Parameters
    ----------
    model : CornerModel
        Its ``reference_xy`` is the taught corner in ``gray``.
    gray : ndarray (H, W) uint8
        The training image.
    max_resid_px : float
        Points farther than this from the arm's first line fit (the rounded corner,
        stray edges) are left as taught.

    Returns
    -------
    int
        Number of template points moved (0 for a template that is not a two-arm corner).
    """
    axes = model.arm_axes()
    if axes is None:
        return 0
    lab = model.arms(dirs=model.dirs_xy)
    pts = model.points_xy.astype(np.float64)
    dirs = model.dirs_xy.astype(np.float64)
    ref = np.asarray(model.reference_xy, np.float64)
    sx0, sy0, sx1, sy1 = (float(v) for v in model.surface_rect)
    ctr = np.array([(sx0 + sx1) / 2, (sy0 + sy1) / 2])
    first = []
    for k, ax in enumerate(axes):
        n0 = np.array([math.cos(ax), math.sin(ax)])
        sel = np.flatnonzero((lab == k) & (np.abs(dirs @ n0) > math.cos(math.radians(20))))
        first.append((sel,) + fit_line(pts[sel], n0) if len(sel) >= 20 else None)
    corner = np.zeros(2)
    if first[0] is not None and first[1] is not None:
        A = np.array([first[0][1], first[1][1]])
        if abs(np.linalg.det(A)) > 0.5:  # arms at least 30 deg apart
            corner = np.linalg.solve(A, np.array([first[0][2], first[1][2]]))
    moved = 0
    for k, fk in enumerate(first):
        if fk is None:
            continue
        sel, n, d, r = fk
        ok = np.abs(r) <= max_resid_px
        if ok.sum() < MIN_ON_LINE:
            # the arm's points do not lie on one straight line (two parallel edges such as
            # a bevel and the plate's edge, a curved or broken edge): there is no line to
            # put them on, so they stay as taught
            log.info("arm %d: only %d of %d edge points within %.1f px of its straight line; "
                     "left as taught", k, int(ok.sum()), len(sel), max_resid_px)
            continue
        idx = sel[ok]
        on_line = pts[idx] - r[ok][:, None] * n[None, :]
        tdir = np.array([-n[1], n[0]])
        t = on_line @ tdir
        inward = 1.0 if (ctr - on_line.mean(0)) @ n >= 0 else -1.0
        # near the corner the profiles run into the other arm's edge: measure beyond it
        far = np.abs(t - corner @ tdir) > HALF_PX + 8.0
        cr, sigma = (None, 0.0) if far.sum() < 12 else _crossings(
            gray, ref, on_line[far].astype(np.float32), n, inward, t[far])
        n_new, shift = n, np.zeros(len(idx))
        if cr is not None and len(cr) >= 3:
            tc, ec, wc = (np.array(v, np.float64) for v in zip(*cr))
            # the crossings as points (t, e) in the arm's frame; robust line e = a + b t
            q = np.stack([tc, ec], 1)
            nl, dl, _ = fit_line(q, np.array([0.0, 1.0]), wc, c_px=0.3)
            if abs(nl[1]) > 0.99:
                b = -nl[0] / nl[1]
                a = dl / nl[1]
                shift = a + b * t
                n_new = n - b * tdir
                n_new /= np.linalg.norm(n_new)
                log.debug("arm %d: crossing line offset %+.2f px, tilt %+.3f deg (%d segments, "
                          "edge sigma %.2f px)", k, a, math.degrees(math.atan(b)), len(cr), sigma)
        pts[idx] = on_line + shift[:, None] * n[None, :]
        sg = np.sign(dirs[idx] @ n_new)
        dirs[idx] = sg[:, None] * n_new[None, :]
        moved += len(idx)
    model.points_xy = pts.astype(np.float32)
    model.dirs_xy = dirs.astype(np.float32)
    model._cache.clear()
    return moved
