"""Tube ends of a drip chamber: traced, not matched (they are flexible).

A tube leaves each chamber at its outer end and curves freely, with a length
that differs from part to part.  It is followed from its root step by step:
at each step the cross-section of the image across a few candidate headings
is compared (normalised correlation) with the tube's cross-section taught
from the training image; the best heading is taken, until the profile is lost
(the tube's end, the frame, or a part lying on it that blurs it).

Coordinates: image px, x right, y down; headings in radians, positive turns
+x toward +y.  Pure numpy/OpenCV, no I/O.
"""

from __future__ import annotations

import math

import numpy as np

from vision.drip.sharpness import sample, sample_any_outside

STEP_PX = 9.0
TURN_DEG = (-16.0, -8.0, 0.0, 8.0, 16.0)


def _offsets(hw: float) -> np.ndarray:
    r = hw + max(3.0, 0.35 * hw)
    n = int(2 * math.ceil(r)) + 1
    return np.linspace(-r, r, n)


def cross_sections(image, weights_rgb, pts: np.ndarray, headings: np.ndarray, hw: float,
                   along=(-2.0, 0.0, 2.0)) -> np.ndarray:
    """Mean cross-section (N, S) across each heading at each point (averaged over a few
    samples along the heading)."""
    off = _offsets(hw)
    c, s = np.cos(headings)[:, None, None], np.sin(headings)[:, None, None]
    a = np.asarray(along)[None, :, None]
    o = off[None, None, :]
    xs = pts[:, 0, None, None] + a * c - o * s
    ys = pts[:, 1, None, None] + a * s + o * c
    return np.nanmean(sample(image, weights_rgb, xs, ys), axis=1)


def _ncc(prof: np.ndarray, tmpl: np.ndarray) -> np.ndarray:
    p = prof - np.nanmean(prof, axis=-1, keepdims=True)
    nrm = np.sqrt(np.nansum(p * p, axis=-1)) + 1e-6
    return np.nansum(p * tmpl, axis=-1) / nrm


def normalise(profile: np.ndarray) -> np.ndarray:
    """Zero-mean, unit-norm copy of a cross-section."""
    p = np.asarray(profile, np.float64) - float(np.mean(profile))
    return p / (np.linalg.norm(p) + 1e-9)


def trace(image, weights_rgb, root, heading: float, hw: float, template: np.ndarray,
          max_len_px: float, min_ncc: float = 0.85, max_miss: int = 4):
    """Follow one tube from ``root`` (x, y) along ``heading`` (rad); see :func:`trace_many`.

    Returns centre (M, 2), ncc (M,), end ("tip", "frame" or "length").
    """
    return trace_many(image, weights_rgb, np.asarray(root, np.float64)[None], [heading], hw,
                      template, [max_len_px], min_ncc, max_miss)[0]


def trace_many(image, weights_rgb, roots: np.ndarray, headings, hw: float, template: np.ndarray,
               max_lens, min_ncc: float = 0.85, max_miss: int = 4):
    """Follow several tubes of one cross-section at once (one image sampling per step).

    Parameters
    ----------
    image : (H, W, 3) uint8 BGR or (H, W) uint8.
    roots : (T, 2) start points (x, y px); headings : (T,) start headings (rad).
    hw : tube half width (px).  template : normalised taught cross-section
        (:func:`normalise`, length of ``_offsets(hw)``).
    max_lens : (T,) stop after this length (px).  min_ncc : a step whose best
        correlation is lower is a miss; ``max_miss`` consecutive misses end the
        tube (they are dropped).

    Returns
    -------
    list of (centre (M, 2) float64 from the root, ncc (M,), end) with end "tip" (the
    profile was lost), "frame" (left the image) or "length".
    """
    h, w = image.shape[:2]
    T = len(roots)
    off = _offsets(hw)
    S = len(off)
    wide = np.r_[off[0] - np.arange(2, 0, -1), off, off[-1] + np.arange(1, 3)]   # +-2 px
    turns = np.radians(TURN_DEG)
    tm = template - template.mean()
    max_lens = np.asarray(max_lens, np.float64)
    n_steps = int(np.ceil(max_lens.max() / STEP_PX)) + 1 if T else 0
    track = np.full((T, n_steps + 1, 2), np.nan)
    ncc = np.full((T, n_steps + 1), -np.inf)
    track[:, 0] = roots
    ncc[:, 0] = 1.0
    count = np.ones(T, int)
    head = np.asarray(headings, np.float64).copy()
    pos = np.asarray(roots, np.float64).copy()
    miss = np.zeros(T, int)
    end = np.zeros(T, int)            # 0 length, 1 tip, 2 frame
    along = np.array([-1.5, 1.5])[None, None, :, None]
    o = wide[None, None, None, :]
    ct, st = np.cos(turns)[None, :], np.sin(turns)[None, :]
    shift_t = np.zeros((S + 4, 5))
    shift_1 = np.zeros((S + 4, 5))
    for k in range(5):
        shift_t[k:k + S, k] = tm
        shift_1[k:k + S, k] = 1.0
    penalty = (0.02 * np.abs(np.asarray(TURN_DEG)) / 18.0)[None, :, None]
    # the active tubes' state is kept compact (rows of the active tubes only) and written
    # back when a tube stops: the same arithmetic as indexing every array every step
    ids = np.arange(T)
    pos_a, head_a, miss_a, cnt_a, len_a = pos, head, miss, count.copy(), max_lens
    bounds = np.array([w, h], np.float64)
    rows = np.arange(T)
    step = 0
    while len(ids) and step < n_steps:
        step += 1
        n = len(ids)
        r = rows[:n]
        ch, sh = np.cos(head_a)[:, None], np.sin(head_a)[:, None]
        c = ch * ct - sh * st                                      # cos, sin of (t, A) headings
        s_ = sh * ct + ch * st
        cx = pos_a[:, 0, None] + STEP_PX * c
        cy = pos_a[:, 1, None] + STEP_PX * s_
        c4, s4 = c[..., None, None], s_[..., None, None]
        xs = cx[..., None, None] + along * c4 - o * s4
        ys = cy[..., None, None] + along * s4 + o * c4
        v, outside = sample_any_outside(image, weights_rgb, xs, ys)
        prof = (v[:, :, 0] + v[:, :, 1]) / 2                       # (t, A, S + 4): v.mean(2)
        if outside:
            bad = np.isnan(prof).any(-1)                           # off the image
            prof[bad] = 0.0
        # normalised correlation at lateral shifts -2..2 px (the template is zero-mean):
        # the five shifted windows as matrix products
        num = prof @ shift_t
        sq = (prof * prof) @ shift_1 - (prof @ shift_1) ** 2 / S
        sc = num / (np.sqrt(np.maximum(sq, 0.0)) + 1e-6)
        if outside:
            sc[bad] = -1.0
        sc -= penalty
        flat = sc.reshape(n, -1)
        k = np.argmax(flat, axis=1)
        ka, kl = np.divmod(k, 5)
        best_sc = flat[r, k]
        shift = (kl - 2).astype(np.float64)
        new = np.empty((n, 2))
        new[:, 0] = cx[r, ka] - shift * s_[r, ka]
        new[:, 1] = cy[r, ka] + shift * c[r, ka]
        track[ids, cnt_a] = new
        ncc[ids, cnt_a] = best_sc
        cnt_a = cnt_a + 1
        off_img = ((new < 0) | (new >= bounds)).any(1)
        if outside:
            off_img |= bad.all(1)
        good = best_sc >= min_ncc
        # a crossing dips the correlation a little for a few steps; a step with no
        # tube-like profile at all (past the tip) ends the tube sooner
        miss_a = np.where(good, 0, miss_a + np.where(best_sc < 0.4, max_miss,
                                                     np.where(best_sc < 0.65, 2, 1)))
        d = new - pos_a
        head_a = np.where(good, np.arctan2(d[:, 1], d[:, 0]), head_a)
        pos_a = new
        tip = ~off_img & (miss_a >= max_miss)
        stop = off_img | tip | ((cnt_a - 1) * STEP_PX >= len_a)
        if stop.any():
            end[ids[off_img]] = 2
            end[ids[tip]] = 1
            count[ids] = cnt_a
            keep = ~stop
            ids, pos_a, head_a, miss_a, cnt_a, len_a = (ids[keep], pos_a[keep], head_a[keep],
                                                        miss_a[keep], cnt_a[keep], len_a[keep])
    count[ids] = cnt_a
    out = []
    names = ("length", "tip", "frame")
    last = []
    for t in range(T):
        n = int(count[t])
        while n > 1 and ncc[t, n - 1] < min_ncc:
            n -= 1
        last.append(n)
    # the tip to within 3 px: sub-steps past the last good point of every tube that ended
    tips = [t for t in range(T) if end[t] == 1 and last[t] >= 2]
    extra = {}
    if tips:
        p1 = track[tips, [last[t] - 1 for t in tips]]
        p0 = track[tips, [last[t] - 2 for t in tips]]
        hd = np.arctan2(p1[:, 1] - p0[:, 1], p1[:, 0] - p0[:, 0])
        sub = np.array([STEP_PX / 3, 2 * STEP_PX / 3])
        c, s_ = np.cos(hd)[:, None], np.sin(hd)[:, None]
        cx, cy = p1[:, 0, None] + sub[None] * c, p1[:, 1, None] + sub[None] * s_
        c4, s4 = c[..., None, None], s_[..., None, None]
        xs = cx[..., None, None] + along * c4 - o * s4
        ys = cy[..., None, None] + along * s4 + o * c4
        prof = sample(image, weights_rgb, xs, ys).mean(2)           # (tips, 2, S + 4)
        ok = ~np.isnan(prof).any(-1)
        prof[~ok] = 0.0
        sq = (prof * prof) @ shift_1 - (prof @ shift_1) ** 2 / S
        sc = ((prof @ shift_t) / (np.sqrt(np.maximum(sq, 0.0)) + 1e-6)).max(-1)
        sc[~ok] = -1.0
        for q, t in enumerate(tips):
            good = np.flatnonzero(sc[q] >= min_ncc)
            if len(good) and good[0] == 0:
                k = 1 if (len(good) > 1 and good[1] == 1) else 0
                extra[t] = (np.array([cx[q, k], cy[q, k]]), float(sc[q, k]))
    for t in range(T):
        n = last[t]
        c_, v_ = track[t, :n].copy(), ncc[t, :n].copy()
        if t in extra:
            c_ = np.vstack([c_, extra[t][0]])
            v_ = np.r_[v_, extra[t][1]]
        out.append((c_, v_, names[end[t]]))
    return out


def _central_diff(c: np.ndarray) -> np.ndarray:
    """``np.gradient(c, axis=0)`` of (N >= 2, 2) points (unit spacing: central differences
    inside, one-sided at the ends), the same values without its generic overhead."""
    d = np.empty_like(c)
    d[1:-1] = (c[2:] - c[:-2]) / 2.0
    d[0] = c[1] - c[0]
    d[-1] = c[-1] - c[-2]
    return d


def tube_polygon(centre: np.ndarray, hw: float) -> np.ndarray:
    """Outline (P, 2) float32 of a tube of half width ``hw`` around a centre line."""
    if len(centre) < 2:
        c = centre[0] if len(centre) else np.zeros(2)
        return np.array([c + (-hw, -hw), c + (hw, -hw), c + (hw, hw), c + (-hw, hw)], np.float32)
    d = _central_diff(centre)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    nrm = np.stack([-d[:, 1], d[:, 0]], 1)
    left = centre + hw * nrm
    right = centre - hw * nrm
    return np.concatenate([left, right[::-1]], 0).astype(np.float32)


def tube_edges(centre: np.ndarray, hw: float, spacing_px: float = 3.0):
    """Edge points of a traced tube (both walls) with their outward normals.

    Returns pts (E, 2), dirs (E, 2) unit (pointing away from the tube's axis: the
    gradient direction of a dark tube on a bright backlight), t (E,) arc length.
    """
    if len(centre) < 2:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)
    seg = np.diff(centre, axis=0)
    seg = np.sqrt((seg * seg).sum(1))        # np.linalg.norm(.., axis=1), the same sums
    s = np.concatenate(([0.0], np.cumsum(seg)))
    t = np.arange(0.0, s[-1], spacing_px)
    cx = np.interp(t, s, centre[:, 0])
    cy = np.interp(t, s, centre[:, 1])
    c = np.stack([cx, cy], 1)
    d = _central_diff(c) if len(c) > 1 else np.array([[1.0, 0.0]])
    d /= np.maximum(np.sqrt((d * d).sum(1, keepdims=True)), 1e-9)
    nrm = np.stack([-d[:, 1], d[:, 0]], 1)
    pts = np.concatenate([c + hw * nrm, c - hw * nrm])
    dirs = np.concatenate([nrm, -nrm])
    return pts, dirs, np.concatenate([t, t])
