"""How far the arms run on: a plate's edge may fade where what lies outside matches its level,
a pad's edge ends."""

import cv2
import numpy as np
import pytest

from vision.corner import find_corner, teach_corner

W, H = 1400, 1000
CORNER = (300.0, 300.0)


def _image(seed, plate=None, outside=None):
    """Background 60 gray, the plate's quadrant (x > 300, y > 300) at 120 limited to ``plate``
    (x1, y1) if given, and ``outside`` (x0, x1, level): a stretch above the top edge at a level
    of its own; blur 1.5 px, noise sigma 2."""
    img = np.full((H, W), 60.0, np.float32)
    x1, y1 = plate or (W, H)
    img[300:y1, 300:x1] = 120.0
    if outside is not None:
        a, b, level = outside
        img[:300, a:b] = level
    img = cv2.GaussianBlur(img, (0, 0), 1.5)
    img += np.random.default_rng(seed).normal(0.0, 2.0, img.shape).astype(np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def model():
    x, y = CORNER
    m = teach_corner(_image(1), CORNER, (x - 150, y - 150, x + 150, y + 150), (x + 20, y + 20, x + 130, y + 130))
    assert m.has_arms and min(m.arm_ext_px) > 500
    return m


def test_an_edge_unseen_where_the_outside_matches_the_plate_still_runs_on(model):
    # beyond the template the film above the top edge is as bright as the plate: no edge to
    # see there, and nothing that says the plate ends
    m = find_corner(model, _image(2, outside=(520, W, 120.0)), min_score=0)
    assert abs(m.x - CORNER[0]) < 1.0 and abs(m.y - CORNER[1]) < 1.0
    assert m.score > 0.9


def test_a_pads_edges_that_end_are_not_a_plates(model):
    # a flat pad of 300 x 300 px: beyond its far edges the inside is background again
    m = find_corner(model, _image(3, plate=(600, 600)), min_score=0)
    assert m is None or m.score < 0.7
