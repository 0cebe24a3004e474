"""Grey samples and edge strength at chosen points of a full-resolution image.

The layer judge needs the sharpness of a part's own edges only where another
part lies over or under it: a few hundred points, not a whole image.  So the
image is sampled (bilinear) along each point's edge normal, and the edge
strength is the largest derivative along that normal within +-2 px, polarity
kept (a dark wall on the backlight: grey rises along the gradient direction),
relative to the light level there.  The same function measures the taught
reference on the training image.

Coordinates: image px, x right, y down.  Pure numpy/OpenCV, no I/O.
"""

from __future__ import annotations

import cv2
import numpy as np

ALONG_PX = (-1.0, 0.0, 1.0)     # samples along the edge, averaged (noise)
ACROSS_PX = np.arange(-3.0, 3.5, 1.0)


def sample(image: np.ndarray, weights_rgb, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Bilinear grey samples at (xs, ys) (any equal shapes, float px) of a BGR or grey
    image; the Eq. 7 weights turn colour into grey.  Outside the image: NaN."""
    return sample_any_outside(image, weights_rgb, xs, ys)[0]


def sample_any_outside(image: np.ndarray, weights_rgb, xs: np.ndarray, ys: np.ndarray):
    """:func:`sample` and whether any point lies outside the image (False: no NaN)."""
    shp = np.shape(xs)
    n = int(np.prod(shp))
    maps = np.empty((2, n), np.float32)     # x and y maps in one array: one min, one max
    maps[0] = np.reshape(xs, -1)
    maps[1] = np.reshape(ys, -1)
    mx, my = maps[0:1], maps[1:2]
    h, w = image.shape[:2]
    if n <= 30000:
        v = cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    else:   # cv2.remap maps are limited to 32767 columns
        v = np.concatenate([cv2.remap(image, mx[:, a:a + 30000], my[:, a:a + 30000],
                                      cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
                            for a in range(0, n, 30000)], 1)
    if image.ndim == 3:
        wv = _bgr_weights(weights_rgb)
        v = v.reshape(-1, 3).astype(np.float32) @ wv
    else:
        v = v.reshape(-1).astype(np.float32)
    v = v.reshape(shp)
    lo, hi = maps.min(axis=1), maps.max(axis=1)
    outside = bool(lo[0] < 0 or lo[1] < 0 or hi[0] > w - 1 or hi[1] > h - 1)
    if outside:
        bad = (mx < 0) | (my < 0) | (mx > w - 1) | (my > h - 1)
        v = np.where(bad.reshape(shp), np.nan, v)
    return v, outside


_WEIGHTS: dict = {}


def _bgr_weights(weights_rgb) -> np.ndarray:
    """(3,) float32 B, G, R weights (made once per weights tuple)."""
    try:
        wv = _WEIGHTS.get(weights_rgb)
    except TypeError:       # not hashable (a list or an array)
        return np.array([weights_rgb[2], weights_rgb[1], weights_rgb[0]], np.float32)
    if wv is None:
        wv = np.array([weights_rgb[2], weights_rgb[1], weights_rgb[0]], np.float32)
        wv.setflags(write=False)
        if len(_WEIGHTS) < 64:
            _WEIGHTS[weights_rgb] = wv
    return wv


def edge_strength(image: np.ndarray, weights_rgb, pts: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """(N,) float32 relative edge strength of each point along its unit direction (the
    gradient direction the template expects): the largest derivative along that
    direction within +-2 px, divided by the light level on the edge's bright side.

    Transmissions multiply: a part's edge lying on another part is dimmed with its
    surroundings and keeps its relative contrast; the same edge seen *through* another
    part is blurred (sigma 3-7 px) and loses most of it.  NaN where the profile leaves
    the image or the level is not positive.
    """
    pts = np.asarray(pts, np.float64)
    dirs = np.asarray(dirs, np.float64)
    if len(pts) == 0:
        return np.zeros(0, np.float32)
    tx, ty = -dirs[:, 1], dirs[:, 0]
    a = np.asarray(ALONG_PX)[None, :, None]
    t = ACROSS_PX[None, None, :]
    xs = pts[:, 0, None, None] + t * dirs[:, 0, None, None] + a * tx[:, None, None]
    ys = pts[:, 1, None, None] + t * dirs[:, 1, None, None] + a * ty[:, None, None]
    prof = sample(image, weights_rgb, xs, ys).mean(1)          # (N, len(ACROSS))
    der = (prof[:, 2:] - prof[:, :-2]) / 2.0                    # at t = -2 .. 2
    level = np.max(prof, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(level > 1.0, np.max(der, axis=1) / level, np.nan)
    return out.astype(np.float32)
