"""Gradient maths shared by the corner matcher and the drip pipeline.

Image frame: x right, y down, pixels.
"""

from __future__ import annotations

import numpy as np


def magnitude(dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """Gradient magnitude ``sqrt(dx**2 + dy**2)``, float32, bit-identical from call to call.

    Parameters
    ----------
    dx, dy : ndarray of shape (H, W), float32
        Derivatives along +x (right) and +y (down).

    Returns
    -------
    ndarray of shape (H, W), float32

    Notes
    -----
    ``cv2.magnitude`` on OpenCV's IPP path (opencv-python on x86) returns different last
    bits on repeated calls with the same input (measured: 14 of 30 calls on one 2592x1944
    pair); an argmax between poses scoring within a float32 ulp then moved find-corner's
    and judge-drip's answers between runs of one image.  numpy's float32 multiply, add and
    sqrt are correctly rounded IEEE operations, element by element: the same input gives
    the same bits on every call and in every process (and it is as fast here).
    """
    m = np.multiply(dx, dx, dtype=np.float32)
    m += np.multiply(dy, dy, dtype=np.float32)
    return np.sqrt(m, out=m)
