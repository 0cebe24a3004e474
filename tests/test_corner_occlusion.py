"""Occlusion: the plate lies on top, so a sharp corner inside a candidate says it is not the plate."""

import math

import pytest

from mocks.dp_scene import CornerPose, DpScene, FilmLayer, render_dp_scene
from vision.corner import find_corners, teach_corner

TAUGHT = CornerPose(400.4, 300.7, 0.0)
PLATE = CornerPose(520.2, 410.9, 1.5)


def _scene(plate, film_corner=None, seed=3):
    """A plate over a speckle film; optionally a large, nearly flat film (faint mottle) whose
    corner has the plate's shape and lies wherever ``film_corner`` says."""
    films = [FilmLayer(CornerPose(80, 60, 0.0), "speckle", 110, 12.0, 3.0, 0.9)]
    if film_corner is not None:
        films.append(FilmLayer(film_corner, "mottle", 170, 3.0, 14.0, 0.95))
    return DpScene(blm=CornerPose(40, 30, 0.0), films=films, plate=plate, plate_contrast=-20.0,
                   plate_diffusion_px=40.0, noise_sigma=2.0, width=1000, height=800, seed=seed)


@pytest.fixture(scope="module")
def model():
    img = render_dp_scene(_scene(TAUGHT))
    x, y = TAUGHT.x_px, TAUGHT.y_px
    return teach_corner(img, (x, y), (x - 150, y - 150, x + 150, y + 150), (x + 20, y + 20, x + 130, y + 130))


def test_a_flat_films_corner_around_the_plates_is_not_taken_for_the_plate(model):
    # the film's corner 190 / 140 px outside the plate's: its inside is as flat as a plate's
    # and its edges run on as far, but the plate's sharp corner lies inside it
    film = CornerPose(PLATE.x_px - 190, PLATE.y_px - 140, 1.0)
    found = find_corners(model, render_dp_scene(_scene(PLATE, film, seed=5)), min_score=0,
                         max_matches=3, max_overlap=0.9)
    best = found[0]
    assert math.hypot(best.x - PLATE.x_px, best.y - PLATE.y_px) < 1.0 and best.score > 0.9
    at_film = [m for m in found if math.hypot(m.x - film.x_px, m.y - film.y_px) < 5.0]
    assert at_film and at_film[0].shape_score > 0.9 and at_film[0].score < 0.3


def test_a_films_corner_under_the_plate_does_not_hide_the_plate(model):
    # under the plate the film's corner is seen only diffused: no sharp corner inside the plate's
    film = CornerPose(PLATE.x_px + 160, PLATE.y_px + 120, 1.0)
    best = find_corners(model, render_dp_scene(_scene(PLATE, film, seed=6)), min_score=0)[0]
    assert math.hypot(best.x - PLATE.x_px, best.y - PLATE.y_px) < 1.0 and best.score > 0.9
