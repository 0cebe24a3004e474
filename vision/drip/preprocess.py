"""Pre-processing of drip-chamber images (seed 000, Sec. 2.3 A, Steps 1-2).

Weighted grey conversion (Eq. 7), binarisation with inversion (parts are darker
than the red backlight), morphological denoising, connected components that
give single parts or overlapping groups, and the maximum number of matches per
group (Eq. 8).  Pure numpy/OpenCV, no I/O.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from cellctl.errors import ImageError

log = logging.getLogger(__name__)

#: Eq. 7 weights (R, G, B) as the paper fitted them by maximum entropy.
PAPER_WEIGHTS_RGB = (0.299, 0.587, 0.114)
#: Eq. 7 weights used by default: the red backlight's signal minus the ambient light's.
#: The 650 nm backlight reaches the camera in R; room light reflected by the parts is
#: whitish and adds to R, G and B alike, so R - (G + B) / 2 keeps the transmission and
#: cancels the reflection (under intense ambient light the parts are *brighter* than the
#: backlight in the paper's luma grey, darker in this one).
BACKLIGHT_WEIGHTS_RGB = (1.0, -0.5, -0.5)


def check_image(image: np.ndarray, *, expect_color: bool = True) -> np.ndarray:
    """Validate an input image.

    Parameters
    ----------
    image : ndarray (H, W, 3) uint8 BGR (or (H, W) uint8 grey when
        ``expect_color`` is False).
    expect_color : a grey image where colour is expected is an ImageError
        (the weighted conversion of Eq. 7 needs the three channels), and the
        reverse.

    Returns
    -------
    The same array (C-contiguous).
    """
    if not isinstance(image, np.ndarray):
        raise ImageError(f"image must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise ImageError(f"image must be uint8, got {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if expect_color:
        if image.ndim != 3 or image.shape[2] != 3:
            raise ImageError(f"a BGR colour image (H, W, 3) is expected, got shape {image.shape} "
                             "(grey input: the drip model was taught in colour)")
    else:
        if image.ndim != 2:
            raise ImageError(f"a grey image (H, W) is expected, got shape {image.shape} "
                             "(the drip model was taught on grey images)")
    if image.shape[0] < 64 or image.shape[1] < 64:
        raise ImageError(f"image too small: {image.shape[1]}x{image.shape[0]} px")
    return np.ascontiguousarray(image)


def to_gray(image: np.ndarray, weights_rgb=PAPER_WEIGHTS_RGB) -> np.ndarray:
    """Weighted grey conversion of Eq. 7: gray = a1 R + b1 G + c1 B.

    Parameters
    ----------
    image : (H, W, 3) uint8 BGR, or (H, W) uint8 (returned unchanged).
    weights_rgb : (a1, b1, c1) for R, G, B; should sum to about 1.

    Returns
    -------
    (H, W) uint8.
    """
    if image.ndim == 2:
        return image
    a, b, c = (float(w) for w in weights_rgb)
    m = np.array([[c, b, a]], np.float32)  # BGR order
    g = cv2.transform(image, m)
    return g if g.ndim == 2 else g[:, :, 0]


def image_flags(gray_small: np.ndarray) -> list[str]:
    """Flags for frames that cannot hold a usable backlit image.

    ``"no_backlight"`` when the brightest part of the frame is dark (light off
    or cover on); ``"saturated"`` when more than half the frame is clipped at
    255 (no part contrast left).
    """
    flags = []
    if _percentile_below(gray_small, 95.0, 25):
        flags.append("no_backlight")
    if float(np.mean(gray_small >= 250)) > 0.5:
        flags.append("saturated")
    return flags


def _percentile_below(gray: np.ndarray, q: float, level: float) -> bool:
    """``np.percentile(gray, q) < level`` for uint8 ``gray``, from its histogram: the
    percentile lies between two neighbouring order statistics, so the order statistics
    one place either side of them decide unless ``level`` falls between them (then
    np.percentile itself)."""
    if gray.dtype != np.uint8 or gray.size < 4:
        return float(np.percentile(gray, q)) < level
    cum = np.cumsum(np.bincount(gray.ravel(), minlength=256))
    n = gray.size
    i = int(q / 100.0 * (n - 1))
    lo_k, hi_k = max(0, i - 1), min(n - 1, i + 2)
    lo = int(np.searchsorted(cum, lo_k, side="right"))     # value of order statistic k
    hi = int(np.searchsorted(cum, hi_k, side="right"))
    if hi < level:
        return True
    if lo >= level:
        return False
    return float(np.percentile(gray, q)) < level


def binarize(gray: np.ndarray, open_px: int = 3, close_px: int = 5,
             bg_px: int | None = None) -> tuple[np.ndarray, float]:
    """Binarise with inversion (parts -> 255 on the backlight -> 0) and denoise.

    The backlight is estimated by a median filter wider than a part; the
    deviation ``|gray - background|`` is thresholded by Otsu's method (at least
    4 grey levels).  Parts are darker than the backlight at low ambient light,
    but under intense ambient light their reflection can make their interior
    *brighter* than the backlight in the Eq. 7 grey image, so both signs count
    (the paper's fixed inversion fails there).  Then an opening (removes noise
    specks), a closing, and hole filling (the translucent interiors).

    Parameters
    ----------
    gray : (H, W) uint8.  bg_px : median filter size (default H/6, odd).

    Returns
    -------
    mask : (H, W) uint8 in {0, 255}; threshold : float (grey levels of deviation).
    """
    if bg_px is None:
        bg_px = max(9, (gray.shape[0] // 6) | 1)
    bg_px |= 1
    g = cv2.GaussianBlur(gray, (0, 0), 1.0)
    if bg_px > 255:
        bg = np.full_like(g, int(np.median(g)))
    elif bg_px >= 21:
        # the backlight varies slowly (vignetting): its median on a 4x coarser grid,
        # brought back up, is the same estimate at 1/16 of the cost
        h, w = g.shape
        q = cv2.resize(g, (max(1, w // 4), max(1, h // 4)), interpolation=cv2.INTER_AREA)
        bg = cv2.resize(cv2.medianBlur(q, max(3, (bg_px // 4) | 1)), (w, h),
                        interpolation=cv2.INTER_LINEAR)
    else:
        bg = cv2.medianBlur(g, bg_px)
    dev = cv2.absdiff(g, bg)
    thr, _ = cv2.threshold(dev, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    thr = max(float(thr), 4.0)
    _, m = cv2.threshold(dev, thr, 255, cv2.THRESH_BINARY)
    if open_px > 1:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN,
                             cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (open_px, open_px)))
    if close_px > 1:
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE,
                             cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (close_px, close_px)))
    return fill_holes(m), float(thr)


def fill_holes(mask: np.ndarray) -> np.ndarray:
    """Fill the enclosed background regions of a {0, 255} mask."""
    h, w = mask.shape
    pad = np.zeros((h + 2, w + 2), np.uint8)
    pad[1:-1, 1:-1] = mask
    ff = pad.copy()
    cv2.floodFill(ff, np.zeros((h + 4, w + 4), np.uint8), (0, 0), 255)
    holes = cv2.bitwise_not(ff)[1:-1, 1:-1]
    return cv2.bitwise_or(mask, holes)


@dataclass
class Group:
    """One connected component: a single part or an overlapping group.

    bbox : (x0, y0, x1, y1) in the pixels of the mask it came from.
    area_px : S_roi of Eq. 8.  max_matches : N of Eq. 8.  label : component id.
    """

    label: int
    bbox: tuple[int, int, int, int]
    area_px: int
    max_matches: int


def max_matches(area_roi: float, area_unit: float) -> int:
    """Eq. 8: N = S_roi / S_unit + 1 (integer part of the ratio, plus one)."""
    if area_unit <= 0:
        raise ValueError("area_unit must be positive")
    return int(area_roi // area_unit) + 1


def groups(mask: np.ndarray, area_unit_px: float, min_area_frac: float = 0.25):
    """Connected components of ``mask`` as :class:`Group` objects (Step 2).

    Components smaller than ``min_area_frac`` of one part are noise or parts
    cut by the frame edge and are dropped.

    Returns
    -------
    list of Group, labels (H, W) int32.
    """
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    out = []
    for k in range(1, n):
        x, y, w, h, a = (int(v) for v in stats[k])
        if a < min_area_frac * area_unit_px:
            continue
        out.append(Group(k, (x, y, x + w, y + h), a, max_matches(a, area_unit_px)))
    return out, labels
