"""Camera frames as small JPEGs for the screen (OpenCV), and the binary frame message.

A frame is downscaled (INTER_AREA) to at most ``width`` px and JPEG-encoded once per
new frame, whoever watches (the cell does the same work with no screen open as with
ten).  Overlays are not drawn into the image: the page draws them on a canvas from the
overlay data (:mod:`controller.cell.observer`), crisp at any zoom, in the large view
and over the live image, and the same data serves an OPC UA server; the JPEG stays the
camera's image.
"""

from __future__ import annotations

import json
import struct

import cv2
import numpy as np

JPEG_QUALITY = 80


def encode_jpeg(image: np.ndarray, width: int, quality: int = JPEG_QUALITY) -> tuple[bytes, float]:
    """``(jpeg bytes, scale)``: ``image`` ((H, W) or (H, W, 3) BGR uint8) at most ``width``
    px wide; ``scale`` = JPEG px per image px."""
    h, w = image.shape[:2]
    scale = min(1.0, float(width) / float(w))
    if scale < 1.0:
        image = cv2.resize(image, (max(1, round(w * scale)), max(1, round(h * scale))),
                           interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(image),
                           [int(cv2.IMWRITE_JPEG_QUALITY), int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes(), scale


def frame_scale(frame) -> float:
    """Frame px per inspection px (a preview may be downscaled: its ``meta["scale"]``)."""
    try:
        return float((frame.meta or {}).get("scale", 1.0))
    except (TypeError, ValueError):
        return 1.0


def frame_message(header: dict, jpeg: bytes) -> bytes:
    """One binary WebSocket message: 4-byte big-endian header length, JSON, JPEG."""
    h = json.dumps(header, separators=(",", ":")).encode("utf-8")
    return struct.pack(">I", len(h)) + h + jpeg
