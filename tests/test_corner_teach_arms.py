"""Teaching a corner as its two straight arms: background dropped, masks, the picture, the CLI report."""

import json
import math

import cv2
import numpy as np
import pytest

from cellctl.errors import ImageError
from controller.cli import main
from mocks.dp_scene import CornerPose, DpScene, FilmLayer, StampedFeature, render_dp_scene
from vision.corner import find_corner, teach_corner
from vision.model_io import load_corner_model, save_corner_model

PLATE = CornerPose(400.4, 300.7, 0.6)


def _scene(plate=PLATE, seed=3, **kw):
    """A plate corner over a dot film and a speckle film, with stamped pads around it."""
    films = [FilmLayer(CornerPose(330, 240, 0.3), "dots", 120, 30.0, 9.0, 0.9),
             FilmLayer(CornerPose(520, 200, -0.4), "speckle", 160, 20.0, 3.0, 0.9)]
    pads = [StampedFeature(40, 150, 40, 30, -40, "hole"), StampedFeature(250, 60, 50, 20, 30, "rib")]
    args = dict(blm=CornerPose(250, 150, 0.0), films=films, features=pads, plate=plate,
                plate_contrast=25.0, plate_diffusion_px=30.0, noise_sigma=2.0, width=900, height=700,
                seed=seed)
    args.update(kw)
    return DpScene(**args)


def _square_rois(x, y):
    return (x - 150, y - 150, x + 150, y + 150), (x + 20, y + 20, x + 130, y + 130)


@pytest.fixture(scope="module")
def taught():
    img = render_dp_scene(_scene())
    shape_roi, surface_roi = _square_rois(PLATE.x_px, PLATE.y_px)
    return img, teach_corner(img, (PLATE.x_px, PLATE.y_px), shape_roi, surface_roi)


def test_a_square_roi_centred_on_the_corner_keeps_the_two_arms_and_drops_the_background(taught):
    _, model = taught
    info = model.teach_info
    assert info["kind"] == "arms" and model.has_arms
    a1, a2 = info["arms_deg"]
    assert abs(a1 - PLATE.angle_deg) < 0.15 and abs(a2 - (PLATE.angle_deg + 90.0)) < 0.15
    assert min(info["arm_px"]) > 100                      # the ROI reaches 150 px out
    assert info["dropped"] > info["kept"]                  # the dot film's edges were most of the ROI
    assert any("mostly background" in w for w in info["warnings"])
    # every template point lies on one of the two arms' lines
    o, e1, e2, _ = model.arm_frame()
    d = model.points_xy.astype(float) - o
    off = np.minimum(np.abs(d @ np.array([-e1[1], e1[0]])), np.abs(d @ np.array([-e2[1], e2[0]])))
    assert off.max() < 0.5


def test_the_taught_arms_find_the_plate_over_a_background_it_has_not_seen(taught):
    _, model = taught
    other = _scene(plate=CornerPose(430.2, 330.9, -2.4), seed=9,
                   films=[FilmLayer(CornerPose(380, 280, 0.1), "prism", 90, 25.0, 7.0, 0.9, 30.0)])
    m = find_corner(model, render_dp_scene(other), min_score=0)
    assert math.hypot(m.x - 430.2, m.y - 330.9) < 1.0
    assert abs(m.angle_deg - (-2.4 - PLATE.angle_deg)) < 0.15


def test_excluding_one_arm_leaves_no_corner_and_says_so():
    img = render_dp_scene(_scene())
    shape_roi, surface_roi = _square_rois(PLATE.x_px, PLATE.y_px)
    # the vertical arm lies within x 398..403 below the corner
    model = teach_corner(img, (PLATE.x_px, PLATE.y_px), shape_roi, surface_roi,
                         exclude=[(390, 300, 412, 451)])
    assert model.teach_info["kind"] == "edges" and not model.has_arms
    assert any("no two straight arms" in w for w in model.teach_info["warnings"])


def test_teach_corner_refuses_a_corner_without_two_arms_unless_every_edge_is_asked(tmp_path, capsys):
    train, out = tmp_path / "train.png", tmp_path / "m.npz"
    cv2.imwrite(str(train), render_dp_scene(_scene()))
    shape_roi, surface_roi = _square_rois(PLATE.x_px, PLATE.y_px)
    argv = ["vision", "teach-corner", str(train), "--corner", f"{PLATE.x_px},{PLATE.y_px}",
            "--shape-roi", ",".join(map(str, shape_roi)), "--surface-roi", ",".join(map(str, surface_roi)),
            "--exclude", "390,300,412,451", "-o", str(out)]
    assert main(argv) != 0
    err = capsys.readouterr().err
    assert "no two straight arms" in err and "--mask" in err and "--every-edge" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not out.exists()
    assert main(argv + ["--every-edge", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rep["kind"] == "edges" and not rep["warnings"]
    assert not load_corner_model(out).has_arms


def test_a_mask_keeps_only_what_it_covers():
    img = render_dp_scene(_scene())
    shape_roi, surface_roi = _square_rois(PLATE.x_px, PLATE.y_px)
    mask = np.zeros(img.shape, np.uint8)
    cv2.rectangle(mask, (390, 290), (550, 300 + 150), 255, -1)   # the corner and its two arms
    model = teach_corner(img, (PLATE.x_px, PLATE.y_px), shape_roi, surface_roi, mask=mask)
    free = teach_corner(img, (PLATE.x_px, PLATE.y_px), shape_roi, surface_roi)
    assert model.teach_info["kind"] == "arms"
    assert model.teach_info["edge_points"] < free.teach_info["edge_points"]
    with pytest.raises(ImageError, match="mask"):
        teach_corner(img, (PLATE.x_px, PLATE.y_px), shape_roi, surface_roi, mask=np.ones((10, 10)))


def test_the_arms_and_the_plate_reference_survive_a_model_file(taught, tmp_path):
    _, model = taught
    save_corner_model(tmp_path / "m.npz", model)
    back = load_corner_model(tmp_path / "m.npz")
    assert back.has_arms and np.allclose(back.arm_lines, model.arm_lines)
    assert np.allclose(back.plate_ref, model.plate_ref) and np.allclose(back.arm_ext_px, model.arm_ext_px)
    assert back.interior_px == pytest.approx(model.interior_px)


def test_teach_corner_cli_reports_the_arms_and_writes_the_picture(tmp_path, capsys):
    img_path, show = tmp_path / "train.png", tmp_path / "show.png"
    cv2.imwrite(str(img_path), render_dp_scene(_scene()))
    shape_roi, surface_roi = _square_rois(PLATE.x_px, PLATE.y_px)
    rc = main(["vision", "teach-corner", str(img_path), "--corner", f"{PLATE.x_px},{PLATE.y_px}",
               "--shape-roi", ",".join(map(str, shape_roi)), "--surface-roi", ",".join(map(str, surface_roi)),
               "--exclude", "600,500,700,600", "--show", str(show), "-o", str(tmp_path / "m.npz"), "--json"])
    assert rc == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["kind"] == "arms" and len(info["arm_px"]) == 2 and info["kept"] > 0
    pic = cv2.imread(str(show))
    assert pic is not None and pic.ndim == 3 and min(pic.shape[:2]) > 100
    rc = main(["vision", "teach-corner", str(img_path), "--corner", f"{PLATE.x_px},{PLATE.y_px}",
               "--shape-roi", ",".join(map(str, shape_roi)), "--exclude", "1,2,3",
               "-o", str(tmp_path / "m2.npz")])
    assert rc == 2 and "--exclude" in capsys.readouterr().err


def test_a_plate_whose_edge_runs_beside_a_sharp_film_edge_is_found_not_the_film():
    # the plate moved so that a film's straight edge runs 15 px outside its left arm and the
    # film's corner sits just above: the film's sharper edges pull a shape-only refinement
    img = render_dp_scene(_scene())
    shape_roi, surface_roi = _square_rois(PLATE.x_px, PLATE.y_px)
    model = teach_corner(img, (PLATE.x_px, PLATE.y_px), shape_roi, surface_roi)
    film = FilmLayer(CornerPose(PLATE.x_px - 95, PLATE.y_px - 40, 2.0), "speckle", 160, 12.0, 3.0, 0.95)
    moved = CornerPose(PLATE.x_px - 80, PLATE.y_px + 30, PLATE.angle_deg)
    scene = _scene(plate=moved, seed=5, films=[film])
    m = find_corner(model, render_dp_scene(scene), angle_range_deg=(-5, 5), min_score=0)
    assert math.hypot(m.x - moved.x_px, m.y - moved.y_px) < 1.0
    assert m.score >= 0.7


def test_arm_without_a_straight_line_is_left_as_taught_without_a_warning():
    """An arm whose edge points lie on two parallel lines (a bevel beside the edge) has no
    point near its one robust line: it is left alone, with no 'Mean of empty slice'."""
    import warnings

    from vision.corner.teach_edges import straighten
    sc = DpScene(blm=CornerPose(500, 400, 0.0), plate=CornerPose(900.3, 700.6, 0.4), noise_sigma=2.0, seed=3)
    img = render_dp_scene(sc)
    model = teach_corner(img, (900.3, 700.6), (700, 500, 1100, 900), (920, 720, 1080, 880), straight_edges=False)
    lab = model.arms(dirs=model.dirs_xy)
    ax = model.arm_axes()[0]
    n0 = np.array([math.cos(ax), math.sin(ax)], np.float32)
    sel = np.flatnonzero(lab == 0)
    pts = model.points_xy.copy()
    pts[sel] += np.where(np.arange(len(sel)) % 2 == 0, 4.0, -4.0).astype(np.float32)[:, None] * n0
    model.points_xy = pts
    model._cache.clear()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        straighten(model, img)
    assert np.array_equal(model.points_xy[sel], pts[sel])
