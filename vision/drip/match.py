"""Shape matching of the drip template (seed 000, Sec. 2.3, Step 3).

Self-contained engine (the corner matcher's package was not available when this
was written): gradient-orientation cosine score over template edge points, as
in HALCON's shape-based matching, with polarity (parts are always darker than
the backlight).

* Coarse search at 1/8 resolution by a generalised Hough transform over
  (x, y, angle): each image edge votes for the poses whose template points of
  matching orientation would sit on it; all 360 deg are searched.
* Candidate scoring and refinement at 1/4 resolution with HALCON's greediness
  pruning (score checked on point blocks, candidates that cannot reach
  ``min_score`` dropped early).
* Final refinement at full resolution on small patches: the global pose, then
  the two chambers as local parts with bounded relative motion (the large
  chamber may move +-3 px / +-3 deg; the small chamber turns about the neck by
  up to ``max_bend_deg``), which is how the template tolerates the bend
  between the chambers.

Poses are (x, y, angle_deg) of the template origin (the grasp point) in image
pixels; x right, y down, positive angle turns +x toward +y.
"""

from __future__ import annotations

import logging
import threading

import cv2
import numpy as np

from vision.gradient import magnitude

log = logging.getLogger(__name__)

N_BINS = 60  # orientation bins (6 deg), = coarse angle step


def gradients(gray: np.ndarray, sigma: float = 1.0, mag_min: float = 4.0):
    """Unit gradient directions and magnitude.

    Returns ux, uy (H, W) float32 (zero where the magnitude < ``mag_min``) and mag.
    """
    g = cv2.GaussianBlur(gray, (0, 0), sigma) if sigma > 0 else gray
    dx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)
    dy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    mag = magnitude(dx, dy)
    _, keep = cv2.threshold(mag, float(mag_min) - 1e-4, 1.0, cv2.THRESH_BINARY)
    inv = cv2.divide(keep, cv2.max(mag, 1e-6))
    # a zero border: points outside the image (clipped onto it) score nothing
    inv[0, :] = inv[-1, :] = 0.0
    inv[:, 0] = inv[:, -1] = 0.0
    return cv2.multiply(dx, inv), cv2.multiply(dy, inv), mag


def noise_floor(mag: np.ndarray, teach_mag: float, k_noise: float = 3.0,
                k_teach: float = 0.08) -> float:
    """Gradient magnitude below which a pixel's direction is noise: ``k_noise`` x the
    patch's median magnitude (most of a patch is backlight: its median is the noise's
    level), but at least ``k_teach`` x the taught edges' median magnitude.  Low enough
    that an edge blurred under another part still votes with its direction."""
    return max(k_noise * float(np.median(mag[::3, ::3])), k_teach * float(teach_mag))


def edge_strength(ux, uy, mag, pts: np.ndarray, dirs: np.ndarray, off) -> np.ndarray:
    """Edge strength of each template point: the largest gradient component along
    the point's own edge normal (polarity kept) within +-2 px along that normal.

    Using the component, not the magnitude, keeps a sharp edge of *another* part
    crossing this one from counting as this part's edge.  ``ux``, ``uy`` unit
    directions (any threshold), ``mag`` magnitude; ``off`` (x0, y0) of the patch.
    NaN outside the patch and within 3 px of its border (unknown, not weak).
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
    x0 = pts[:, 0] - off[0]
    y0 = pts[:, 1] - off[1]
    best[(x0 < 3) | (x0 > w - 4) | (y0 < 3) | (y0 > h - 4)] = np.nan
    return best


def rot(deg):
    a = np.radians(deg)
    return np.cos(a), np.sin(a)


def score_poses(ux, uy, pts, dirs, poses, offset=(0.0, 0.0), greediness=0.0, min_score=0.0,
                pivot=None, scale=1.0):
    """Mean signed cosine between template and image gradient directions.

    Parameters
    ----------
    ux, uy : unit gradient images (H, W) float32.
    pts, dirs : (K, 2) template points (level px) and unit directions.
    poses : (P, 3) x, y (level px, in the coordinates of the full image at this
        level), angle_deg (x right, y down, positive turns +x toward +y).  With ``pivot`` (2,) the rotation is about that
        template point instead of the origin.
    offset : (x0, y0) of the patch ``ux`` within the level image.
    greediness, min_score : HALCON-style pruning on 4 blocks of points.
    scale : isotropic scale of the template points: one float, or (P,) one per pose
        (many candidates scored in one call).

    Returns
    -------
    (P,) float32 scores (pruned candidates get their partial estimate, < min_score).
    """
    poses = np.asarray(poses, np.float64).reshape(-1, 3)
    h, w = ux.shape
    P = len(poses)
    K = len(pts)
    rad = np.radians(poses[:, 2])
    c = np.cos(rad).astype(np.float32)
    s = np.sin(rad).astype(np.float32)
    sc = np.broadcast_to(np.asarray(scale, np.float32), (P,))
    base = pts.astype(np.float32, copy=False)
    if pivot is not None:
        base = base - np.asarray(pivot, np.float32)
    dirs = dirs.astype(np.float32, copy=False)
    ox = (poses[:, 0] - offset[0] + (pivot[0] if pivot is not None else 0.0)).astype(np.float32)
    oy = (poses[:, 1] - offset[1] + (pivot[1] if pivot is not None else 0.0)).astype(np.float32)
    uxf = np.asarray(ux, np.float32)
    uyf = np.asarray(uy, np.float32)
    total = np.zeros(P, np.float64)
    greedy = greediness > 0 and min_score > 0
    if not greedy:
        total += _block_sums(uxf, uyf, w, h, base, dirs, c, s, sc, ox, oy)
        return np.maximum((total / K).astype(np.float32), 0.0)
    alive = np.arange(P)
    f = (1 - greediness * min_score) / (1 - min_score) if min_score < 1 else 1.0
    done = 0
    for blk in np.array_split(np.arange(K), 4):
        if len(alive) == 0:
            break
        total[alive] += _block_sums(uxf, uyf, w, h, base[blk], dirs[blk], c[alive], s[alive],
                                    sc[alive], ox[alive], oy[alive])
        done += len(blk)
        if done < K:
            j = done / K
            need = min(min_score - 1 + f * j, min_score * j)
            alive = alive[total[alive] / K >= need]
    out = (total / K).astype(np.float32)
    mask = np.ones(P, bool)
    mask[alive] = False
    if mask.any():
        out[mask] = np.minimum(out[mask], min_score - 1e-3)
    return np.maximum(out, 0.0)


def _block_sums(ux, uy, w, h, base, dirs, c, s, sc, ox, oy):
    """Sum over template points of <image gradient direction, rotated template direction>
    for every pose.

    The points are gathered by ``cv2.remap`` (nearest pixel; outside the image 0, the
    direction of the border pixels, see ``gradients``) and the rotation is applied
    after the sums: <g, R d> = c (gx dx + gy dy) + s (gy dx - gx dy), so per pose
    four dot products over the points (matrix-vector products, float64) and two
    multiplies."""
    cs = (c * sc)[:, None]
    ss = (s * sc)[:, None]
    bx, by = base[:, 0], base[:, 1]
    X = cs * bx
    X -= ss * by
    X += ox[:, None]
    Y = ss * bx
    Y += cs * by
    Y += oy[:, None]
    if X.shape[0] < 32000 and X.shape[1] < 32000:
        gx = cv2.remap(ux, X, Y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                       borderValue=0)
        gy = cv2.remap(uy, X, Y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                       borderValue=0)
    else:   # beyond remap's map size
        np.rint(X, out=X)
        np.rint(Y, out=Y)
        np.clip(X, 0, w - 1, out=X)
        np.clip(Y, 0, h - 1, out=Y)
        Y *= w
        Y += X
        idx = Y.astype(np.int32)
        gx = np.take(ux.ravel(), idx)
        gy = np.take(uy.ravel(), idx)
    # in float64: float32 products summed by BLAS differ in the last bits with the arrays'
    # memory alignment (a loaded model's points would move a result by ~1e-5 deg)
    gx = gx.astype(np.float64)
    gy = gy.astype(np.float64)
    dx = dirs[:, 0].astype(np.float64)
    dy = dirs[:, 1].astype(np.float64)
    a = gx @ dx
    a += gy @ dy
    b = gy @ dx
    b -= gx @ dy
    return c.astype(np.float64) * a + s.astype(np.float64) * b


def grid(center, dxy, dth):
    """All poses center + (dx, dy, dth) for dx, dy in ``dxy`` and dth in ``dth``; (P, 3),
    x outermost, angle innermost.  Angles in degrees, x right, y down, positive turns
    +x toward +y."""
    cx, cy, ct = center
    d = np.asarray(dxy, float)
    t = np.asarray(dth, float)
    n, m = len(d), len(t)
    out = np.empty((n, n, m, 3))
    out[..., 0] = (cx + d)[:, None, None]
    out[..., 1] = (cy + d)[None, :, None]
    out[..., 2] = (ct + t)[None, None, :]
    return out.reshape(-1, 3)


def hill_climb(ux, uy, pts, dirs, pose, stages, offset=(0.0, 0.0), pivot=None, scale=1.0):
    """Refine a pose (x, y, angle_deg; x right, y down, positive turns +x toward +y)
    over a sequence of (dxy list, dth list) grids; keep the best."""
    best = np.asarray(pose, float)
    if stages and 0 in stages[0][0] and 0 in stages[0][1]:
        best_s = -1.0   # the first grid holds the start pose itself
    else:
        best_s = float(score_poses(ux, uy, pts, dirs, best[None], offset, pivot=pivot,
                                   scale=scale)[0])
    for dxy, dth in stages:
        cand = grid(best, dxy, dth)
        sc = score_poses(ux, uy, pts, dirs, cand, offset, pivot=pivot, scale=scale)
        k = int(np.argmax(sc))
        if sc[k] > best_s:
            best, best_s = cand[k], float(sc[k])
    return best, best_s


def subpixel(ux, uy, pts, dirs, pose, step_xy, step_th, offset=(0.0, 0.0), pivot=None,
             scale=1.0):
    """Parabolic interpolation of the score along x, y and angle around ``pose``."""
    pose = np.asarray(pose, float).copy()
    deltas = (np.array([step_xy, 0, 0]), np.array([0, step_xy, 0]), np.array([0, 0, step_th]))
    cand = np.array([pose] + [pose + d for d in deltas] + [pose - d for d in deltas])
    sc = score_poses(ux, uy, pts, dirs, cand, offset, pivot=pivot, scale=scale).astype(float)
    s0 = sc[0]
    out = pose.copy()
    for i, d in enumerate(deltas):
        sp, sm = sc[1 + i], sc[4 + i]
        den = sp - 2 * s0 + sm
        if den < -1e-9:
            t = 0.5 * (sm - sp) / den
            if abs(t) <= 1.0:
                out = out + t * d
    return out


def edge_pixels(gray: np.ndarray, mask: np.ndarray | None, lo: float, hi: float):
    """Canny edge pixels (x, y) and their orientation bins."""
    gs = cv2.GaussianBlur(gray, (0, 0), 1.0)
    dx = cv2.Sobel(gs, cv2.CV_16S, 1, 0, ksize=3)
    dy = cv2.Sobel(gs, cv2.CV_16S, 0, 1, ksize=3)
    e = canny_serial(dx, dy, lo, hi)
    if mask is not None:
        e &= mask
    ys, xs = np.nonzero(e)
    ang = np.degrees(np.arctan2(dy[ys, xs].astype(np.float32), dx[ys, xs].astype(np.float32))) % 360
    b = (np.floor(ang / (360 / N_BINS)).astype(np.int64)) % N_BINS
    return np.stack([xs, ys], 1), b


_CV_THREADS = threading.Lock()


def canny_serial(dx: np.ndarray, dy: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """``cv2.Canny(dx, dy, lo, hi, L2gradient=True)`` run with one OpenCV thread.

    OpenCV's Canny splits the image into one stripe per thread and its hysteresis gives
    other edge pixels with another number of stripes (measured: 30 of 4389 edge pixels
    of a 1440x640 teach crop differ between 1 and 2 threads), so an answer would depend
    on the machine's core count.  Used by the judge (:func:`edge_pixels`); teach's own
    Canny is not changed yet (it would change taught models: see docs/DRIP.md, Known
    limits, Threads).  Every other OpenCV call of the drip pipeline gives the same bits
    with 1, 2, 3 and 8 threads
    (``benchmarks/bench_drip_ab.py --check-cv-threads N``).  The thread count is set
    back afterwards; a lock keeps two such calls from interleaving.  One thread costs
    nothing here (the serial call took less CPU time than the two-stripe one on a 1/8
    frame).  dx, dy : (H, W) int16 derivatives.  Returns (H, W) uint8 {0, 255}.
    """
    with _CV_THREADS:
        n = cv2.getNumThreads()
        if n == 1:
            return cv2.Canny(dx, dy, lo, hi, L2gradient=True)
        cv2.setNumThreads(1)
        try:
            return cv2.Canny(dx, dy, lo, hi, L2gradient=True)
        finally:
            cv2.setNumThreads(n)


def vote_table(pts, dirs, angle_step_deg):
    """Generalised-Hough R-table of a template at one level, by image edge orientation.

    For every image orientation bin B (N_BINS of 6 deg) the (angle index, dx, dy)
    of the template points that an edge of orientation B can be, at every
    searched angle (the template point's own bin rotated by that angle, +-1 bin
    of quantisation tolerance).  An edge at (x, y) of bin B votes for the
    template origin at (x - dx, y - dy) and that angle.

    Parameters
    ----------
    pts, dirs : (K, 2) template points (level px) and unit gradient directions.
    angle_step_deg : must equal 360 / N_BINS.

    Returns
    -------
    dict(t=list of (n_B,) int64, dx=list of (n_B,) float32, dy=..., angles=(T,) deg);
    angles x right, y down, positive turns +x toward +y.
    """
    T = int(round(360.0 / angle_step_deg))
    angles = np.arange(T) * angle_step_deg
    tb = (np.floor((np.degrees(np.arctan2(dirs[:, 1], dirs[:, 0])) % 360) / (360 / N_BINS))
          .astype(np.int64) % N_BINS)
    c, s = np.cos(np.radians(angles)), np.sin(np.radians(angles))
    rx = c[:, None] * pts[None, :, 0] - s[:, None] * pts[None, :, 1]  # (T, K)
    ry = s[:, None] * pts[None, :, 0] + c[:, None] * pts[None, :, 1]
    shift = np.rint(angles / (360 / N_BINS)).astype(np.int64)
    ti, ki = np.meshgrid(np.arange(T), np.arange(len(pts)), indexing="ij")
    ti, ki = ti.ravel(), ki.ravel()
    B0 = (tb[ki] + shift[ti]) % N_BINS
    out = dict(t=[], dx=[], dy=[], angles=angles)
    for B in range(N_BINS):
        sel = (B0 == B) | ((B0 + 1) % N_BINS == B) | ((B0 - 1) % N_BINS == B)
        out["t"].append(ti[sel].astype(np.int32))
        # integer offsets: an edge pixel is an integer, so rounding here is rounding the vote
        out["dx"].append(np.rint(rx[ti[sel], ki[sel]]).astype(np.int32))
        out["dy"].append(np.rint(ry[ti[sel], ki[sel]]).astype(np.int32))
    out["reach"] = int(np.ceil(np.abs(pts).max())) + 1
    return out


def hough_votes(edge_xy, edge_bin, table, fg):
    """Generalised Hough accumulator over (angle, position), positions restricted to ``fg``.

    A part's template origin (its grasp point) lies on the part, so only the
    pixels of the foreground mask (the connected components, dilated) hold
    accumulator cells: far fewer than the frame.

    Parameters
    ----------
    edge_xy : (I, 2) int image edge pixels (x, y); edge_bin : (I,) orientation bin.
    table : :func:`vote_table` of the template at this level.
    fg : (H, W) bool or uint8 mask of the admissible origins.

    Returns
    -------
    acc (F, T) float32 vote counts (cell, angle); fg_idx (F,) flat indices (y * W + x) of
    the cells.
    """
    h, w = fg.shape
    fg_idx = np.flatnonzero(fg)
    T = len(table["angles"])
    F = len(fg_idx)
    if F == 0 or len(edge_xy) == 0:
        return np.zeros((F, T), np.float32), fg_idx
    # cell index of every origin, on a frame padded by the template's reach so no
    # vote needs a bounds check; positions off the foreground point at a dump row F
    # (counted and dropped: cheaper than masking every vote).  Cells are laid out
    # (F + 1, T); int32 indices (half the memory traffic of int64; a count does not
    # depend on the order of its votes, so the accumulator is the same to the bit).
    R = table["reach"]
    W = w + 2 * R
    idt = np.int32 if max((h + 2 * R) * W, (F + 1) * T) < 2 ** 31 - 1 else np.int64
    lut = np.full((h + 2 * R) * W, F * T, idt)
    ys, xs = np.divmod(fg_idx, w)
    lut[(ys + R) * W + xs + R] = np.arange(0, F * T, T, dtype=idt)
    base = (edge_xy[:, 1].astype(idt) + R) * W + (edge_xy[:, 0].astype(idt) + R)
    order = np.argsort(edge_bin, kind="stable")
    counts = np.bincount(edge_bin, minlength=N_BINS)
    starts = np.r_[0, np.cumsum(counts)]
    offs = table.get(("off", W, idt))     # per bin, the offsets in the padded frame
    if offs is None:
        offs = table[("off", W, idt)] = [
            table["dy"][B].astype(idt) * W + table["dx"][B].astype(idt) for B in range(N_BINS)]
    parts = []
    for B in range(N_BINS):
        if counts[B] == 0 or len(table["t"][B]) == 0:
            continue
        cell = lut[base[order[starts[B]:starts[B + 1]], None] - offs[B][None, :]]
        cell += table["t"][B].astype(idt, copy=False)[None, :]
        parts.append(cell.ravel())
    if not parts:
        return np.zeros((F, T), np.float32), fg_idx
    acc = np.bincount(np.concatenate(parts), minlength=(F + 1) * T)[:F * T].astype(np.float32)
    return acc.reshape(F, T), fg_idx


def peaks(acc: np.ndarray, fg_idx: np.ndarray, shape, angles: np.ndarray, min_votes: float,
          radius: int, max_n: int):
    """Local maxima of the accumulator: list of (x, y, angle_deg, votes), best first.

    Positions come from the maximum over angles (smoothed in x, y); the angle of
    each from the votes of its 3x3 neighbourhood, smoothed over neighbouring
    angles and interpolated.  For each place the best pose turned by >= 60 deg
    is added too (a part matched backwards can win the vote, never the score).
    """
    T = acc.shape[1]
    h, w = shape
    mx = np.zeros((h, w), np.float32)
    if acc.shape[0]:
        mx.flat[fg_idx] = acc.max(1)
    mx = cv2.GaussianBlur(mx, (0, 0), 0.8)
    k = 2 * radius + 1
    dil = cv2.dilate(mx, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    ys, xs = np.nonzero((mx >= dil) & (mx >= min_votes))
    order = np.argsort(-mx[ys, xs])[:max_n]
    if len(order) == 0:
        return []
    ys, xs = ys[order], xs[order]
    # the 3x3 neighbourhood's votes per angle, all peaks at once (cells off the foreground
    # count nothing)
    lut = np.full(h * w + 1, len(fg_idx), np.int64)
    lut[fg_idx] = np.arange(len(fg_idx))
    accp = np.vstack([acc, np.zeros((1, T), acc.dtype)])
    nb = []
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            yy, xx = ys + dy, xs + dx
            ok = (yy >= 0) & (yy < h) & (xx >= 0) & (xx < w)
            nb.append(np.where(ok, lut[np.clip(yy, 0, h - 1) * w + np.clip(xx, 0, w - 1)],
                               len(fg_idx)))
    col = accp[np.stack(nb, 1)].sum(1) / 3.0                       # (N, T)
    col = col + 0.5 * np.roll(col, 1, axis=1) + 0.5 * np.roll(col, -1, axis=1)
    step = angles[1] - angles[0] if len(angles) > 1 else 360.0
    r = np.arange(len(ys))
    t = np.argmax(col, axis=1)
    vm, v0, vp = col[r, (t - 1) % T], col[r, t], col[r, (t + 1) % T]
    den = vm - 2 * v0 + vp
    with np.errstate(divide="ignore", invalid="ignore"):
        dt = np.where(den < 0, 0.5 * (vm - vp) / den, 0.0)
    far = np.abs((np.arange(T)[None, :] - t[:, None] + T / 2) % T - T / 2) * step >= 60
    t2 = np.argmax(np.where(far, col, -1), axis=1)
    c2 = col[r, t2]
    out = []
    for i in range(len(ys)):
        x, y, m_ = float(xs[i]), float(ys[i]), float(mx[ys[i], xs[i]])
        out.append((x, y, float(angles[t[i]] + dt[i] * step), m_))
        if v0[i] > 0 and far[i].any() and c2[i] >= 0.5 * v0[i]:
            out.append((x, y, float(angles[t2[i]]), m_ * float(c2[i] / v0[i])))
    return out
