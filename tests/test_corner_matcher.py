"""The hybrid corner matcher on rendered DP scenes and bad input."""

import dataclasses
import math

import cv2
import numpy as np
import pytest

from cellctl.errors import ImageError
from mocks.dp_scene import CornerPose, DpScene, FilmLayer, render_dp_scene
from vision.corner import corner_rois, find_corner, find_corners, teach_corner
from vision.corner import surface as surf


def _scene(plate, film_tex="speckle", film_amp=24.0, plate_gray=172.0, seed=3):
    return DpScene(blm=CornerPose(500, 400, 0.0),
                   films=[FilmLayer(CornerPose(540, 430, 0.0), film_tex, 150, film_amp, 3.0, 1.0)],
                   plate=plate, plate_gray=plate_gray, noise_sigma=2.0, vignetting=0.05, seed=seed)


@pytest.fixture(scope="module")
def taught():
    sc = _scene(CornerPose(900.3, 700.6, 0.4))
    img = render_dp_scene(sc)
    p = sc.plate
    shape_roi, surface_roi = corner_rois((p.x_px, p.y_px), p.angle_deg, image_shape=img.shape)
    return sc, teach_corner(img, (p.x_px, p.y_px), shape_roi, surface_roi)


@pytest.mark.parametrize("d", [(2.3, -1.7, 0.0), (0.0, 0.0, 1.0), (5.5, 3.2, -2.0), (-40.2, 25.7, 6.5)])
def test_moved_plate_found_to_subpixel_and_fine_angle(taught, d):
    sc, model = taught
    p = sc.plate
    moved = dataclasses.replace(sc, seed=11, plate=CornerPose(p.x_px + d[0], p.y_px + d[1],
                                                             p.angle_deg + d[2]))
    m = find_corner(model, render_dp_scene(moved), min_score=0)
    assert math.hypot(m.x - moved.plate.x_px, m.y - moved.plate.y_px) < 0.5
    # the 24-gray speckle film right outside the plate's edges tilts the arms' line fits by up
    # to ~0.1 deg, differently in the teach and the find (the plate moves against the film)
    assert abs(m.angle_deg - d[2]) < 0.15
    assert 0.0 <= m.score <= 1.0


def test_full_circle_search_finds_a_rotated_plate(taught):
    sc, model = taught
    p = sc.plate
    moved = dataclasses.replace(sc, seed=12, plate=CornerPose(1300.0, 900.0, p.angle_deg + 137.0),
                                films=[])
    m = find_corner(model, render_dp_scene(moved), angle_range_deg=(-180, 180), min_score=0)
    assert math.hypot(m.x - 1300.0, m.y - 900.0) < 1.0
    assert abs(((m.angle_deg - 137.0) + 180) % 360 - 180) < 0.2


def test_inverted_plate_contrast_found_unless_polarity_is_used(taught):
    sc, model = taught
    dark = dataclasses.replace(sc, seed=13, plate_gray=128.0)
    img = render_dp_scene(dark)
    m = find_corner(model, img, min_score=0)
    assert math.hypot(m.x - sc.plate.x_px, m.y - sc.plate.y_px) < 1.0
    strict = find_corner(model, img, min_score=0, polarity="use_polarity")
    assert strict is None or math.hypot(strict.x - sc.plate.x_px, strict.y - sc.plate.y_px) > 5 \
        or strict.shape_score < 0.3


def test_distractor_corners_fool_shape_alone_but_not_the_hybrid(taught):
    sc, model = taught
    neg_img = render_dp_scene(dataclasses.replace(sc, plate=None, seed=14))
    shape_only = find_corner(model, neg_img, min_score=0, lambda_=1.0)
    distractors = [(540, 430), (500, 400)]  # the film's and the back plate's corners
    assert min(math.hypot(shape_only.x - x, shape_only.y - y) for x, y in distractors) < 3
    assert shape_only.score > 0.8  # shape alone would accept a textured corner
    neg = find_corner(model, neg_img, min_score=0)
    pos = find_corner(model, render_dp_scene(sc), min_score=0)
    assert neg.surface_score < 0.5 < 0.8 < pos.surface_score
    assert pos.score - neg.score > 0.2


def test_augmented_ncc_closed_form_matches_the_vectors():
    rng = np.random.default_rng(7)
    p = rng.normal(100, 3.0, 500)
    A = surf.augment_value(3.0, 500, 0.8)
    assert surf.augmented_ncc(rng.normal(100, 3.0, 500) * 0 + p, A) == pytest.approx(
        surf.t_global(float(p.std()), 3.0, 0.8), rel=1e-6)


@pytest.mark.parametrize("bad, what", [
    (np.zeros((100, 100), np.float32), "dtype"),
    (np.zeros((100, 100, 2), np.uint8), "channels"),
    (np.zeros((0, 0), np.uint8), "empty"),
    ("image.png", "numpy array"),
])
def test_bad_images_are_refused_by_name(taught, bad, what):
    _, model = taught
    with pytest.raises(ImageError, match=what):
        find_corners(model, bad)


def test_image_smaller_than_template_is_refused(taught):
    _, model = taught
    with pytest.raises(ImageError, match="smaller than the template"):
        find_corners(model, np.zeros((100, 100), np.uint8))


def test_roi_outside_image_is_refused():
    img = np.zeros((200, 200), np.uint8)
    with pytest.raises(ImageError, match="outside"):
        teach_corner(img, (50, 50), (40, 40, 260, 180))


def test_colour_input_uses_bgr_weights(taught):
    sc, model = taught
    gray = render_dp_scene(sc)
    bgr = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    a, b = find_corner(model, gray, min_score=0), find_corner(model, bgr, min_score=0)
    assert (a.x, a.y, a.angle_deg) == pytest.approx((b.x, b.y, b.angle_deg))


def test_default_threshold_accepts_the_plate_and_rejects_the_negative(taught):
    from vision.corner import DEFAULT_MIN_SCORE
    sc, model = taught
    moved = dataclasses.replace(sc, seed=21, plate=CornerPose(sc.plate.x_px + 12.0, sc.plate.y_px - 9.0,
                                                             sc.plate.angle_deg - 3.0))
    assert find_corner(model, render_dp_scene(moved)) is not None
    assert find_corner(model, render_dp_scene(dataclasses.replace(sc, plate=None, seed=22))) is None
    assert DEFAULT_MIN_SCORE > 0


def test_several_matches_respect_max_overlap_and_greediness_keeps_the_best(taught):
    from vision.corner.search import _overlap
    sc, model = taught
    img = render_dp_scene(dataclasses.replace(sc, seed=23))
    ms = find_corners(model, img, min_score=0, max_matches=3, max_overlap=0.3)
    assert 1 <= len(ms) <= 3
    assert all(_overlap(model, a, b) <= 0.3 for i, a in enumerate(ms) for b in ms[i + 1:])
    assert [m.score for m in ms] == sorted([m.score for m in ms], reverse=True)
    safe = find_corner(model, img, min_score=0.5, greediness=0.0)
    greedy = find_corner(model, img, min_score=0.5, greediness=1.0)
    assert math.hypot(safe.x - greedy.x, safe.y - greedy.y) < 0.05


def test_sensor_noise_estimate_ignores_edges_and_one_directional_texture():
    rng = np.random.default_rng(7)
    yy, xx = np.mgrid[0:600, 0:800].astype(np.float32)
    scene = 120 + 40 * (xx > 400) + 15 * np.cos(2 * np.pi * xx / 9.0)  # a step and prism lines
    img = np.clip(scene + rng.normal(0, 3.0, scene.shape), 0, 255).round().astype(np.uint8)
    assert surf.estimate_noise(img) == pytest.approx(3.0, rel=0.08)


def test_surface_std_is_taken_about_the_best_plane():
    yy, xx = np.mgrid[0:80, 0:100].astype(np.float32)
    ramp = 100 + 0.3 * xx - 0.2 * yy  # vignetting / shading: illumination, not texture
    std, _ = surf.patch_stats(ramp, 50)
    assert std < 0.05
    rng = np.random.default_rng(7)
    std_tex, _ = surf.patch_stats(ramp + rng.normal(0, 4.0, ramp.shape).astype(np.float32), 50)
    assert std_tex > 0.5
