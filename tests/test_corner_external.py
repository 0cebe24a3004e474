"""The matcher on a real image (shape_based_matching/case1) warped by known rigid transforms."""

import math

import cv2
import numpy as np
import pytest

from tests.conftest import EXTERNAL
from vision.corner import find_corner, teach_corner

CASE1 = EXTERNAL / "shape_based_matching" / "case1" / "train.png"


@pytest.mark.skipif(not CASE1.exists(), reason="external images not present")
@pytest.mark.parametrize("angle_deg, tx, ty", [(6.5, 17.3, -22.8), (-8.2, -31.0, 12.4), (0.0, 3.6, 4.1)])
def test_real_part_found_after_a_known_rigid_warp(angle_deg, tx, ty):
    img = cv2.imread(str(CASE1), cv2.IMREAD_UNCHANGED)  # colour: converted by the BGR rule
    ref = (263.0, 244.0)
    model = teach_corner(img, ref, (118, 106, 410, 382), (150, 30, 250, 90), lambda_=1.0,
                         polarity="use_polarity")
    M = cv2.getRotationMatrix2D(ref, -angle_deg, 1.0)  # cv2's positive angle turns +x toward -y
    M[:, 2] += (tx, ty)
    warped = cv2.warpAffine(img, M, (img.shape[1], img.shape[0]), flags=cv2.INTER_CUBIC,
                            borderMode=cv2.BORDER_REPLICATE)
    gx, gy = M @ np.array([ref[0], ref[1], 1.0])
    m = find_corner(model, warped, min_score=0)
    assert math.hypot(m.x - gx, m.y - gy) < 1.0
    assert abs(m.angle_deg - angle_deg) < 0.2
    assert m.score > 0.7
