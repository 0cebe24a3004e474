"""How far a corner's arms run on beyond the template: a plate's edges are long.

Image frame: x right, y down, pixels; a positive angle turns +x toward +y.

The plate of a TV backlight is far larger than a camera's view of its corner: its two
edges run on straight out of the view, and its inside is the plate.  A painted pad, a
label, a stamped feature or the corner of a small part has the same corner shape and can
be as flat inside, but its edges end a few hundred pixels on.  At teach time the arms are
followed beyond the shape ROI on the training image (at pyramid level 2, 4 px per pixel,
24 px segments, polarity free per segment) for as long as their edge is there; at find
time the same stretch, as far as the image shows it, must carry the edge too: its
segments' scores count into each arm's shape score with their length.  Where what lies
outside matches the plate's level the edge cannot be seen: such stretches are left out
(:func:`extension_scores`).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from vision.corner.image import gradients
from vision.gradient import magnitude

LEVEL = 2                 # pyramid level of the extension check (4 px per pixel)
SEG_PX = 24.0             # segment length along an arm
PRESENT = 0.5             # a segment scoring this much carries the edge
GAP_SEGMENTS = 4          # this many missing segments in a row end an edge
MAX_EXT_PX = 1200.0       # longest extension followed at teach time
BORDER_PX = 12.0          # the extension stops this far from the image border


def level_image(gray: np.ndarray) -> np.ndarray:
    """The image at :data:`LEVEL` (2x2 area averaging)."""
    g = gray
    for _ in range(LEVEL):
        h, w = (g.shape[0] // 2) * 2, (g.shape[1] // 2) * 2
        g = cv2.resize(g[:h, :w], (w // 2, h // 2), interpolation=cv2.INTER_AREA)
    return g


def unit_gradients(img_l: np.ndarray, thr: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit gradients of a level image (ridge-normalised as in the search; 0 below ``thr``)."""
    gx, gy = gradients(img_l.astype(np.float32), 1.0)
    mag = magnitude(gx, gy)
    lm = cv2.dilate(mag, np.ones((3, 3), np.uint8))
    with np.errstate(divide="ignore"):
        inv = 1.0 / lm
    np.copyto(inv, 0.0, where=mag < thr)   # as inv[mag < thr] = 0, without the gather
    return gx * inv, gy * inv


def _border_limit(p0, e, shape, margin: float) -> float:
    """Distance along ``e`` from ``p0`` (full-res pixels) to ``margin`` inside the image."""
    h, w = shape
    lim = math.inf
    for k, hi in ((0, w - 1 - margin), (1, h - 1 - margin)):
        if e[k] > 1e-9:
            lim = min(lim, (hi - p0[k]) / e[k])
        elif e[k] < -1e-9:
            lim = min(lim, (margin - p0[k]) / e[k])
    return max(lim, 0.0)


def segment_scores(ux, uy, p0, e, n, t0: float, t1: float) -> np.ndarray:
    """|mean cos| per SEG_PX segment of the line ``p0 + t e`` (full-res px), t in [t0, t1],
    the best of the line and its +-1 level pixel shifts along ``n`` (small bends, the lens)."""
    if t1 - t0 < SEG_PX:
        return np.zeros(0)
    f = 2.0 ** LEVEL
    step = f
    t = np.arange(t0, t1 - 1e-6, step)
    nseg = int(len(t) // (SEG_PX / step))
    if nseg == 0:
        return np.zeros(0)
    t = t[: int(nseg * SEG_PX / step)]
    h, w = ux.shape
    # the three lines (shifts -1, 0, +1 level pixel along n) at once: (3, T, 2)
    off = np.array([-1.0, 0.0, 1.0]) * f
    P = (p0[None, :] + t[:, None] * e[None, :])[None, :, :] + off[:, None, None] * n[None, None, :]
    xi = np.clip(np.rint((P[..., 0] + 0.5) / f - 0.5).astype(int), 0, w - 1)
    yi = np.clip(np.rint((P[..., 1] + 0.5) / f - 0.5).astype(int), 0, h - 1)
    flat = yi * w + xi               # one flat gather per map: cheaper than 2-D fancy indexing
    c = ux.ravel().take(flat) * n[0] + uy.ravel().take(flat) * n[1]
    return np.abs(c.reshape(3, nseg, -1).mean(2)).max(0)


def _arm_geometry(model, x, y, angle_deg):
    """Per arm: (start of the extension (image px), direction, normal, template length)."""
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    R = np.array([[c, -s], [s, c]])
    o, e1, e2, lens = model.arm_frame()
    O = np.array([x, y]) + R @ o
    out = []
    for e, ln in ((e1, lens[0]), (e2, lens[1])):
        E = R @ e
        out.append((O, E, np.array([-E[1], E[0]]), float(ln)))
    return out


def taught_extension(model, gray: np.ndarray) -> np.ndarray:
    """How far (px) each arm's edge runs on beyond the template in the training image."""
    img_l = level_image(gray)
    ux, uy = unit_gradients(img_l, model.min_contrast)
    x, y = model.reference_xy
    ext = []
    for O, E, N, ln in _arm_geometry(model, x, y, 0.0):
        lim = min(_border_limit(O, E, gray.shape, BORDER_PX), ln + MAX_EXT_PX)
        ext.append(_run(segment_scores(ux, uy, O, E, N, ln, lim)) * SEG_PX)
    return np.array(ext, np.float32)


def _run(sc) -> int:
    """Segments from the start until the edge ends: the first GAP_SEGMENTS missing in a row
    (a plate's edge fades where what lies outside it matches its level, or a texture beside
    it breaks it up for a segment or two; a pad's edge simply stops)."""
    run, missing = 0, 0
    for k, v in enumerate(sc):
        if v >= PRESENT:
            run, missing = k + 1, 0
        else:
            missing += 1
            if missing >= GAP_SEGMENTS:
                break
    return run


UNSEEN = 0.3             # an edge is unseen (not missing) where both sides differ by less than this share
SIDE_PX = 12.0           # of the arm's contrast and the inside keeps the arm's level; sides this far out


def _side_levels(img_l, p0, e, n, t0: float, t1: float, nseg: int):
    """Per SEG_PX segment: mean level SIDE_PX along +n and along -n of the line ``p0 + t e``."""
    f = 2.0 ** LEVEL
    t = np.arange(t0, t1 - 1e-6, f)[: int(nseg * SEG_PX / f)]
    h, w = img_l.shape
    P = (p0 + SIDE_PX * n)[None, :] + t[:, None] * e[None, :]
    P = np.concatenate([P, P - (2.0 * SIDE_PX) * n[None, :]])       # +n side, then -n side
    xi = np.clip(((P[:, 0] + 0.5) / f - 0.5).round().astype(np.intp), 0, w - 1)
    yi = np.clip(((P[:, 1] + 0.5) / f - 0.5).round().astype(np.intp), 0, h - 1)
    v = img_l.ravel().take(yi * w + xi).astype(np.float64).reshape(2, max(nseg, 1), -1).mean(2)
    return v[0], v[1]


def _run_seen(sc, unseen) -> tuple[int, int]:
    """:func:`_run` over the segments that can be judged: (judged segments from the start to
    the last one carrying the edge before it ends, judged segments in all).  Unseen segments
    neither carry nor break the edge."""
    judged = [v for v, u in zip(sc, unseen) if not u]
    return _run(judged), len(judged)


def extension_scores(model, ux, uy, shape, x, y, angle_deg, img_l=None):
    """How far each arm's edge runs on over its taught extension in this image.

    Parameters
    ----------
    model : CornerModel
        A two-arm model with ``arm_ext_px``.
    ux, uy : ndarray (h, w), float32
        Unit gradients of the image at :data:`LEVEL` (:func:`unit_gradients`).
    shape : (int, int)
        The full-resolution image's (H, W).
    x, y, angle_deg : float
        The pose (pixels, x right, y down; a positive angle turns +x toward +y).
    img_l : ndarray (h, w), optional
        The image at :data:`LEVEL`: segments where the edge is *unseen* (no edge, the two
        sides' levels SIDE_PX out within UNSEEN of the arm's own contrast of each other, the
        inside at the arm's inside level) are then left out -- what lies outside matches
        the plate's level there, which says nothing about where the plate ends; beyond a
        pad's end the inside is background, so that is not unseen.

    Returns
    -------
    list of (float, float)
        Per arm: the share of the judged segments over which the edge runs on from the arm
        (:func:`_run`: it ends at GAP_SEGMENTS missing in a row), and the judged length in
        px; (nan, 0) where nothing of it is in view or judged.
    """
    out = []
    ext = np.asarray(model.arm_ext_px, np.float64)
    geo = _arm_geometry(model, x, y, angle_deg)
    for k, ((O, E, N, ln), ek) in enumerate(zip(geo, ext)):
        lim = min(_border_limit(O, E, shape, BORDER_PX), ln + float(ek))
        sc = segment_scores(ux, uy, O, E, N, ln, lim)
        if img_l is None or not len(sc) or bool((sc >= PRESENT).all()):   # nothing unseen
            out.append((_run(sc) / len(sc) if len(sc) else math.nan, len(sc) * SEG_PX))
            continue
        # where what lies outside matches the plate's level the edge is not seen: that is
        # no evidence either way (a pad's end is: beyond it the inside is background, not
        # the level the arm had inside)
        Nin = N if N @ geo[1 - k][1] >= 0 else -N
        na = int(ln // SEG_PX)
        ia, oa = _side_levels(img_l, O, E, Nin, 0.0, na * SEG_PX, na) if na else (np.zeros(1), np.zeros(1))
        i_arm, c_arm = float(np.median(ia)), float(np.median(ia - oa))
        ie, oe = _side_levels(img_l, O, E, Nin, ln, lim, len(sc))
        unseen = ((sc < PRESENT) & (np.abs(ie - oe) < UNSEEN * abs(c_arm))
                  & (np.abs(ie - i_arm) < UNSEEN * abs(c_arm)))
        run, seen = _run_seen(sc, unseen)
        out.append((run / seen if seen else math.nan, seen * SEG_PX))
    return out
