"""Input checks and conversions shared by teaching and finding.

Colour rule: a 3-channel image is taken as BGR (the order cv2.imread gives) and
converted with ``cv2.cvtColor(..., COLOR_BGR2GRAY)``, i.e. Y = 0.299 R +
0.587 G + 0.114 B (ITU-R BT.601); 4 channels are BGRA (alpha ignored); a
single-channel (H, W, 1) array is squeezed.  uint16 input is scaled to 8 bit
(value / 257) so that contrast thresholds keep their meaning.
"""

from __future__ import annotations

import cv2
import numpy as np

from cellctl.errors import ImageError


def to_gray(image, what: str = "image") -> np.ndarray:
    """Validate an image and return it as gray uint8.

    Parameters
    ----------
    image : ndarray of shape (H, W), (H, W, 1), (H, W, 3) BGR or (H, W, 4) BGRA; uint8 or uint16

    Returns
    -------
    ndarray of shape (H, W), uint8

    Raises
    ------
    ImageError
        Not an array, empty, wrong dtype or number of channels.
    """
    if not isinstance(image, np.ndarray):
        raise ImageError(f"{what} must be a numpy array, got {type(image).__name__}")
    if image.size == 0 or image.ndim < 2 or min(image.shape[:2]) == 0:
        raise ImageError(f"{what} is empty (shape {image.shape})")
    if image.dtype not in (np.uint8, np.uint16):
        raise ImageError(f"{what} must be uint8 or uint16, got dtype {image.dtype}")
    if image.ndim == 3:
        ch = image.shape[2]
        if ch == 1:
            image = image[:, :, 0]
        elif ch == 3:
            image = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_BGR2GRAY)
        elif ch == 4:
            image = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_BGRA2GRAY)
        else:
            raise ImageError(f"{what} must have 1, 3 (BGR) or 4 (BGRA) channels, got {ch}")
    elif image.ndim != 2:
        raise ImageError(f"{what} must be 2-D (H, W) or 3-D (H, W, C), got {image.ndim}-D")
    if image.dtype == np.uint16:
        image = (image.astype(np.float32) / 257.0 + 0.5).astype(np.uint8)
    return np.ascontiguousarray(image)


def check_roi(roi, shape, what: str) -> tuple[int, int, int, int]:
    """Validate ``(x0, y0, x1, y1)`` (pixels, x1/y1 exclusive) inside an image of ``shape``."""
    try:
        x0, y0, x1, y1 = (float(v) for v in roi)
    except (TypeError, ValueError):
        raise ImageError(f"{what} must be 4 numbers X0,Y0,X1,Y1, got {roi!r}") from None
    if not all(np.isfinite([x0, y0, x1, y1])):
        raise ImageError(f"{what} must be finite, got {roi!r}")
    h, w = shape[:2]
    xi0, yi0, xi1, yi1 = int(round(x0)), int(round(y0)), int(round(x1)), int(round(y1))
    if xi1 - xi0 < 4 or yi1 - yi0 < 4:
        raise ImageError(f"{what} {roi!r} is empty or smaller than 4x4 px (need X0 < X1, Y0 < Y1)")
    if xi0 < 0 or yi0 < 0 or xi1 > w or yi1 > h:
        raise ImageError(f"{what} {roi!r} lies outside the {w}x{h} image")
    return xi0, yi0, xi1, yi1


def gradients(gray_f32: np.ndarray, smooth_sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Sobel 3x3 gradients (gx along +x, gy along +y) after an optional Gaussian, float32."""
    g = gray_f32
    if smooth_sigma > 0:
        g = cv2.GaussianBlur(g, (0, 0), smooth_sigma, borderType=cv2.BORDER_REPLICATE)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE)
    return gx, gy

