"""The plate score: a texture-less inside against this image's own noise, blind to gray level,
gain and polarity; films' textures (periodic, low-frequency, sharp things seen through) fail it."""

import cv2
import numpy as np
import pytest

from vision.corner import plate, teach_corner
from vision.corner import surface as surf

CORNER = (150.3, 120.6)


def _corner_image(rng, inside=170.0, outside=110.0, noise=2.0, gain=1.0, texture=None, size=(600, 800)):
    """A plate corner (interior toward +x, +y) with soft edges; ``texture``: added inside."""
    h, w = size
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    cov = np.clip((xx - CORNER[0]) / 2.0 + 0.5, 0, 1) * np.clip((yy - CORNER[1]) / 2.0 + 0.5, 0, 1)
    cov = cv2.GaussianBlur(cov, (0, 0), 1.5)
    img = outside + (inside - outside) * cov
    if texture is not None:
        img = img + texture(xx, yy) * cov
    img = gain * img + rng.normal(0, noise, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def model():
    img = _corner_image(np.random.default_rng(7))
    x, y = CORNER
    return teach_corner(img, CORNER, (x - 100, y - 100, x + 300, y + 300), (x + 20, y + 20, x + 180, y + 180))


def _score(model, img):
    sn = surf.estimate_noise(img)
    near = plate.near_margin(plate.edge_sigma(model, img, *CORNER, 0.0))
    return plate.plate_score(model, plate.pyramid(img), *CORNER, 0.0, sn, near_px=near)[0]


@pytest.mark.parametrize("inside, outside, noise, gain", [(170, 110, 2.0, 1.0), (60, 140, 2.0, 1.0),
                                                          (200, 185, 1.0, 1.2), (90, 80, 3.0, 0.8)])
def test_a_flat_inside_scores_one_at_any_level_contrast_sign_noise_and_gain(model, inside, outside, noise, gain):
    rng = np.random.default_rng(11)
    assert _score(model, _corner_image(rng, inside, outside, noise, gain)) > 0.95


def test_a_faint_periodic_film_texture_fails_even_below_the_noise(model):
    rng = np.random.default_rng(12)
    prism = lambda x, y: 1.5 * np.cos(2 * np.pi * (0.94 * x + 0.34 * y) / 14.0)   # 3 gray peak to peak
    assert _score(model, _corner_image(rng, noise=2.0, texture=prism)) < 0.3


def test_a_faint_low_frequency_mottle_fails(model):
    rng = np.random.default_rng(13)
    field = cv2.resize(rng.normal(0, 1, (40, 54)).astype(np.float32), (800, 600), interpolation=cv2.INTER_CUBIC)
    mottle = lambda x, y: 2.5 * field / field.std()         # grain ~15 px, 10 gray peak to peak
    assert _score(model, _corner_image(rng, noise=2.0, texture=mottle)) < 0.3


def test_a_sharp_edge_seen_through_a_thin_film_fails(model):
    rng = np.random.default_rng(14)
    step = lambda x, y: 8.0 * (x > CORNER[0] + 90)          # what lies under a film shows sharply
    assert _score(model, _corner_image(rng, noise=2.0, texture=step)) < 0.6   # fails the default 0.7


def test_what_lies_under_a_plate_diffused_far_does_not_count(model):
    rng = np.random.default_rng(15)
    under = lambda x, y: 12.0 / (1 + np.exp(-(x - CORNER[0] - 200) / 30.0))   # a very soft ramp
    assert _score(model, _corner_image(rng, noise=2.0, texture=under)) > 0.9


def test_white_noise_band_ratios_are_one_at_every_level():
    rng = np.random.default_rng(16)
    img = np.clip(np.rint(120 + rng.normal(0, 2.0, (900, 900))), 0, 255).astype(np.uint8)
    e1, e2 = np.array([np.cos(0.05), np.sin(0.05)]), np.array([-np.sin(0.05), np.cos(0.05)])
    fine = plate.region_energy(plate.pyramid(img), np.array([100.0, 100.0]), e1, e2, 10, 330,
                               plate.FINE + plate.COARSE, want_sigma=True)
    sig = fine["sigma_local"]
    assert sig == pytest.approx(2.0, rel=0.05)
    for k, e in fine["energy"].items():
        assert e / (20.0 * (sig / 2 ** k) ** 2) == pytest.approx(1.0, abs=0.12)
