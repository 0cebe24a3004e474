"""Picture of a taught drip template over its training image (``teach-drip --show``).

Drawn as the seed's Fig. 4 colours them: the two global contours in red and
purple, the four local contours (small chamber upper / lower, large chamber
upper / lower) in green, blue, light blue and yellow; inner edges grey; the
chambers' outlines white; the cut lines (Fig. 3 c-d) dashed; the traced tube
ends orange; the grasp point (centre of the larger chamber) a cross and the
axis (small chamber -> large chamber) an arrow.  Pure numpy/OpenCV, no I/O.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from vision.drip.model import (GLOBAL_LOWER, GLOBAL_UPPER, INNER, LARGE_LOWER, LARGE_UPPER,
                               SMALL_LOWER, SMALL_UPPER, DripModel)

#: BGR colour per contour label
COLOURS = {GLOBAL_UPPER: (40, 40, 235), GLOBAL_LOWER: (200, 40, 160), SMALL_UPPER: (40, 200, 40),
           SMALL_LOWER: (230, 80, 30), LARGE_UPPER: (235, 210, 60), LARGE_LOWER: (30, 230, 240),
           INNER: (170, 170, 170)}


def _to_img(model: DripModel, pts: np.ndarray) -> np.ndarray:
    gx, gy, a = model.teach_pose
    c, s = math.cos(math.radians(a)), math.sin(math.radians(a))
    pts = np.asarray(pts, np.float64)
    return np.stack([gx + c * pts[:, 0] - s * pts[:, 1], gy + s * pts[:, 0] + c * pts[:, 1]], 1)


def _poly(img, pts, colour, closed=True, thickness=1):
    cv2.polylines(img, [np.round(pts * 4).astype(np.int32)], closed, colour, thickness,
                  cv2.LINE_AA, shift=2)


def draw_model(model: DripModel, image: np.ndarray, crop: bool = True,
               margin_px: int = 40) -> np.ndarray:
    """The taught template drawn over its training image.

    Parameters
    ----------
    model : a taught DripModel (its ``teach_pose`` places it in ``image``).
    image : (H, W, 3) uint8 BGR or (H, W) uint8, the training image.
    crop : return only the part's surroundings (``margin_px`` around its outline).

    Returns
    -------
    (h, w, 3) uint8 BGR.
    """
    vis = image.copy() if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    vis = (vis.astype(np.float32) * 0.6 + 40).astype(np.uint8)     # dim: the drawing stands out
    L0 = model.levels[0]
    pts = _to_img(model, L0["pts"])
    for lab, col in COLOURS.items():
        for x, y in pts[L0["labels"] == lab]:
            cv2.circle(vis, (int(round(x)), int(round(y))), 1, col, -1, cv2.LINE_AA)
    for ch in model.chambers:
        _poly(vis, _to_img(model, ch), (255, 255, 255))
    for t in model.tubes:
        if t is not None and len(t.get("centre", ())) >= 2:
            _poly(vis, _to_img(model, t["centre"]), (0, 140, 255), closed=False, thickness=2)
    half_w = 0.5 * model.width_px + 10
    for u in model.cut:
        a, b = _to_img(model, np.array([[u, -half_w], [u, half_w]]))
        n = 8
        for k in range(0, n, 2):
            p = a + (b - a) * k / n
            q = a + (b - a) * (k + 1) / n
            cv2.line(vis, tuple(int(v) for v in p), tuple(int(v) for v in q), (255, 255, 255), 1,
                     cv2.LINE_AA)
    small = _to_img(model, model.small_c[None])[0]
    grasp = np.array(model.teach_pose[:2], np.float64)
    cv2.arrowedLine(vis, tuple(int(v) for v in small), tuple(int(v) for v in grasp), (255, 255, 255),
                    2, cv2.LINE_AA, tipLength=0.12)
    g = tuple(int(round(v)) for v in grasp)
    cv2.drawMarker(vis, g, (0, 0, 255), cv2.MARKER_CROSS, 24, 2, cv2.LINE_AA)
    cv2.circle(vis, tuple(int(v) for v in small), 4, (255, 255, 255), -1, cv2.LINE_AA)
    if not crop:
        return vis
    allp = [_to_img(model, model.footprint)]
    allp += [_to_img(model, t["centre"]) for t in model.tubes if t is not None and "centre" in t]
    allp = np.concatenate(allp)
    h, w = vis.shape[:2]
    x0, y0 = np.maximum(0, np.floor(allp.min(0)).astype(int) - margin_px)
    x1, y1 = np.minimum([w, h], np.ceil(allp.max(0)).astype(int) + margin_px)
    return np.ascontiguousarray(vis[y0:y1, x0:x1])
