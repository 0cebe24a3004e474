"""A picture of a taught corner model over its training image (as HALCON's inspect_shape_model).

Image frame: x right, y down, pixels; a positive angle turns +x toward +y.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from vision.corner.image import to_gray
from vision.corner.plate import _polygon

KEPT, DROPPED, SURFACE, CORNER, EXTENSION = (0, 220, 0), (0, 0, 230), (0, 220, 255), (255, 80, 255), (255, 200, 0)


def draw_model(model, image, margin_px: int = 40, max_side_px: int = 640) -> np.ndarray:
    """The training image around the model with what was taught drawn over it.

    Green: the template's points (the arms); red: edge points of the shape ROI that were
    dropped (background); cyan: where the arms were seen running on beyond the ROI;
    yellow: the interior region of the plate score; magenta: the reference point.

    Parameters
    ----------
    model : CornerModel
        Freshly taught (its ``teach_info`` holds the dropped points; a loaded model
        shows its template only).
    image : ndarray (H, W) or colour, uint8/uint16
        The training image.
    margin_px : int
        Border around the model's extent, pixels.
    max_side_px : int
        The picture is scaled down to at most this many pixels on its longer side.

    Returns
    -------
    ndarray (h, w, 3) uint8, BGR
    """
    gray = to_gray(image, "training image")
    cx, cy = (float(v) for v in model.reference_xy)
    pts = model.points_xy.astype(np.float64) + [cx, cy]
    quad = _polygon(model, cx, cy, 0.0, *model.interior_px)[0] if model.has_arms or \
        len(model.surface_rect) == 4 else np.zeros((0, 2))
    ext = []
    if model.has_arms:
        o, e1, e2, lens = model.arm_frame()
        for e, ln, ek in zip((e1, e2), lens, model.arm_ext_px):
            if ek > 0:
                ext.append((o + ln * e + [cx, cy], o + (ln + float(ek)) * e + [cx, cy]))
    info = model.teach_info or {}
    edges = info.get("_edges_xy", np.zeros((0, 2)))
    allp = np.vstack([pts, quad, [[cx, cy]], edges])   # the shape ROI; the extensions run off it
    h, w = gray.shape
    x0 = int(max(0, math.floor(allp[:, 0].min()) - margin_px))
    y0 = int(max(0, math.floor(allp[:, 1].min()) - margin_px))
    x1 = int(min(w, math.ceil(allp[:, 0].max()) + margin_px))
    y1 = int(min(h, math.ceil(allp[:, 1].max()) + margin_px))
    scale = min(2.0, max_side_px / max(x1 - x0, y1 - y0, 1))
    crop = cv2.resize(gray[y0:y1, x0:x1], None, fx=scale, fy=scale,
                      interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_NEAREST)
    lo, hi = np.percentile(crop, 1), np.percentile(crop, 99)
    crop = np.clip((crop.astype(np.float32) - lo) * (200.0 / max(hi - lo, 1.0)) + 20, 0, 255).astype(np.uint8)
    out = cv2.cvtColor(crop, cv2.COLOR_GRAY2BGR)

    def at(p):
        return (int(round((p[0] - x0) * scale)), int(round((p[1] - y0) * scale)))

    if "_edges_xy" in info:
        for p, on in zip(info["_edges_xy"], info["_edges_on"]):
            if not on:
                cv2.circle(out, at(p), 0, DROPPED, -1)
    for a, b in ext:
        cv2.line(out, at(a), at(b), EXTENSION, 1, cv2.LINE_AA)
    if len(quad):
        cv2.polylines(out, [np.array([at(p) for p in quad], np.int32)], True, SURFACE, 1, cv2.LINE_AA)
    for p in pts:
        cv2.circle(out, at(p), 1 if scale >= 0.75 else 0, KEPT, -1)
    cv2.drawMarker(out, at((cx, cy)), CORNER, cv2.MARKER_CROSS, 16, 1, cv2.LINE_AA)
    lines = []
    if info.get("kind") == "arms":
        lines.append(f"arms {info['arm_px'][0]:.0f} / {info['arm_px'][1]:.0f} px, "
                     f"{info['arm_angle_deg']:.2f} deg apart")
        lines.append(f"edge points kept {info['kept']}, dropped {info['dropped']}")
    elif info:
        lines.append(f"every edge: {len(pts)} points (no two arms found)")
    for i, t in enumerate(lines):
        cv2.putText(out, t, (6, 18 + 18 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return out
