"""The matcher on a real image (shape_based_matching/case1) warped by known rigid transforms."""

import math

import cv2
import numpy as np
import pytest

from tests.conftest import EXTERNAL
from vision.corner import corner_rois, find_corner, teach_corner

CASE1 = EXTERNAL / "shape_based_matching" / "case1" / "train.png"
SRC6 = EXTERNAL / "fastest_image_pattern_matching" / "Src6.jpg"


def _rigid_warp(img, ref, angle_deg, tx, ty):
    """``img`` turned by ``angle_deg`` about ``ref`` (x right, y down, positive turns +x
    toward +y) and shifted by (tx, ty) px; returns the image and where ``ref`` lands."""
    M = cv2.getRotationMatrix2D(ref, -angle_deg, 1.0)  # cv2's positive angle turns +x toward -y
    M[:, 2] += (tx, ty)
    warped = cv2.warpAffine(img, M, (img.shape[1], img.shape[0]), flags=cv2.INTER_CUBIC,
                            borderMode=cv2.BORDER_REPLICATE)
    gx, gy = M @ np.array([ref[0], ref[1], 1.0])
    return warped, float(gx), float(gy)


@pytest.mark.skipif(not CASE1.exists(), reason="external images not present")
@pytest.mark.parametrize("angle_deg, tx, ty", [(6.5, 17.3, -22.8), (-8.2, -31.0, 12.4), (0.0, 3.6, 4.1)])
def test_real_part_found_after_a_known_rigid_warp(angle_deg, tx, ty):
    img = cv2.imread(str(CASE1), cv2.IMREAD_UNCHANGED)  # colour: converted by the BGR rule
    ref = (263.0, 244.0)
    model = teach_corner(img, ref, (118, 106, 410, 382), (150, 30, 250, 90), lambda_=1.0,
                         polarity="use_polarity")
    warped, gx, gy = _rigid_warp(img, ref, angle_deg, tx, ty)
    m = find_corner(model, warped, min_score=0)
    assert math.hypot(m.x - gx, m.y - gy) < 1.0
    assert abs(m.angle_deg - angle_deg) < 0.2
    assert m.score > 0.7


@pytest.mark.skipif(not SRC6.exists(), reason="external images not present")
def test_real_rectangular_corner_is_taught_as_two_straight_arms_and_found_after_warps():
    # lead frame: the top-left corner of one bright window (flat inside, like a plate's corner)
    img = cv2.imread(str(SRC6), cv2.IMREAD_GRAYSCALE)[450:850, 700:1150]
    ref = (210.5, 169.5)
    shape_roi, surface_roi = corner_rois(ref, 0.0, arm_px=70, image_shape=img.shape)
    model = teach_corner(img, ref, shape_roi, surface_roi)
    assert model.arm_axes() is not None  # the straight-edge teaching applies to this corner
    for angle_deg, tx, ty in [(-8.3, 12.0, -20.5), (4.4, -31.2, 17.9), (0.6, 5.3, 3.1)]:
        warped, gx, gy = _rigid_warp(img, ref, angle_deg, tx, ty)
        m = find_corner(model, warped, min_score=0)
        assert math.hypot(m.x - gx, m.y - gy) < 0.3
        assert abs(m.angle_deg - angle_deg) < 0.1
