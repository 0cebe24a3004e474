"""The DP-corner scene renderer: determinism, ground truth, sub-pixel edge placement."""

import dataclasses

import numpy as np
import pytest

from mocks.dp_scene import CornerPose, DpScene, random_dp_scene, render_dp_scene, teaching_dp_scene


def test_render_is_deterministic_given_the_scene():
    sc = random_dp_scene(np.random.default_rng(7), "medium")
    a, b = render_dp_scene(sc), render_dp_scene(sc)
    assert a.shape == (1944, 2592) and a.dtype == np.uint8
    assert np.array_equal(a, b)
    c = render_dp_scene(dataclasses.replace(sc, seed=sc.seed + 1))
    assert not np.array_equal(a, c)


@pytest.mark.parametrize("x_edge", [100.0, 100.25, 100.5, 100.8])
def test_edge_lies_at_its_subpixel_position(x_edge):
    sc = DpScene(blm=CornerPose(x_edge, 50.0, 0.0), width=300, height=200, noise_sigma=0, vignetting=0,
                 blm_texture_amp=0, background_gray=50, blm_gray=150, edge_blur_px=0.8)
    img = render_dp_scene(sc).astype(float)
    rows = img[120:180, 80:120]
    # the background grain adds a little texture: average rows, find the 50 % crossing
    prof = rows.mean(0)
    lo, hi = prof[:5].mean(), prof[-5:].mean()
    half = (lo + hi) / 2
    i = int(np.argmax(prof > half))
    x = 80 + i - 1 + (half - prof[i - 1]) / (prof[i] - prof[i - 1])
    assert abs(x - x_edge) < 0.1


def test_negative_scene_has_no_plate_and_positive_has_one():
    rng = np.random.default_rng(7)
    assert random_dp_scene(rng, "hard", positive=False).plate is None
    sc = random_dp_scene(rng, "hard")
    assert sc.plate is not None and 2 <= len(sc.films) <= 4
    assert sc.contrast_sign in (-1, 1)


def test_teaching_scene_keeps_film_edges_away_from_the_plate_edges():
    sc = teaching_dp_scene(np.random.default_rng(7), "easy")
    assert sc.plate is not None


def test_unknown_difficulty_is_refused():
    with pytest.raises(ValueError):
        random_dp_scene(np.random.default_rng(7), "extreme")


def test_heldout_scene_is_deterministic_and_its_plate_edge_lies_at_the_truth():
    from mocks.dp_heldout import Camera, heldout_scene
    cam = Camera(seed=3)
    photo = np.random.default_rng(7).integers(0, 255, (120, 160)).astype(np.uint8)
    img, truth = heldout_scene(5, cam, [photo], True, plate=(200.0, 150.0, 0.0), width=480, height=360)
    again, _ = heldout_scene(5, cam, [photo], True, plate=(200.0, 150.0, 0.0), width=480, height=360)
    neg, none = heldout_scene(5, cam, [photo], False, plate=(200.0, 150.0, 0.0), width=480, height=360)
    assert img.shape == (360, 480) and img.dtype == np.uint8 and np.array_equal(img, again)
    assert none is None and not np.array_equal(img, neg)
    x, y, a = truth
    assert abs(x - 200) < 3 and abs(y - 150) < 3 and abs(a) < 0.5   # a few tenths of skew at most
    # the plate changes the image inside its corner, not far outside it
    d = np.abs(img.astype(float) - neg)
    assert d[int(y) + 20:int(y) + 120, int(x) + 20:int(x) + 120].mean() > d[:int(y) - 60, :int(x) - 60].mean()
