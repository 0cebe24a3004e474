"""Teach on a part whose larger chamber is clear: only its neck-side third (a filter) and
its thin outline, open where the tube leaves it, are darker than the backlight, so the
binarised mask is hollow there and its pixel count per column is no chamber width."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import vision.drip.teach as T
from cellctl.errors import ImageError
from vision.drip import teach_drip


def _part_image(clear: bool) -> np.ndarray:
    img = np.full((900, 1400), 200, np.uint8)
    cy = 450
    cv2.rectangle(img, (300, cy - 12), (480, cy + 12), 120, -1)          # tube
    cv2.ellipse(img, (540, cy), (70, 45), 0, 0, 360, 120, -1)           # small chamber
    cv2.rectangle(img, (600, cy - 22), (700, cy + 22), 120, -1)         # neck
    inside = np.zeros_like(img)
    cv2.ellipse(inside, (790, cy), (100, 62), 0, 0, 360, 255, -1)       # large chamber
    if clear:
        filt = inside.copy()
        filt[:, 760:] = 0
        img[filt > 0] = 120
        cv2.ellipse(img, (790, cy), (100, 62), 0, 20, 340, 110, 3)
    else:
        img[inside > 0] = 120
    cv2.rectangle(img, (890, cy - 8), (1060, cy + 8), 120, -1)          # thin tube
    return cv2.GaussianBlur(img, (0, 0), 1.0)


def test_a_clear_chamber_is_as_wide_as_its_outline():
    solid = teach_drip(_part_image(False), (790.0, 450.0), 0.0).measured
    clear = teach_drip(_part_image(True), (790.0, 450.0), 0.0).measured
    for k in ("large_length_px", "large_width_px", "small_length_px", "small_width_px"):
        assert abs(clear[k] - solid[k]) <= 0.05 * solid[k], k
    assert clear["size_ratio"] == pytest.approx(solid["size_ratio"], abs=0.05)


def test_the_pixel_count_alone_puts_the_grasp_point_outside_a_chamber(monkeypatch):
    # what the teach did before the span profile (2 of 20 held-out designs)
    monkeypatch.setattr(T, "_width_profile", lambda part: part.sum(0).astype(float))
    with pytest.raises(ImageError, match="not inside a chamber"):
        teach_drip(_part_image(True), (790.0, 450.0), 0.0)
