"""Drip-chamber teach and locator: what teach measures, location with error bounds on
parts of several designs (bent at the neck, scaled, tubes curved), no double or backward
matches, scrap reasons, bad input, model files (seeded scenes with known truth)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cellctl.errors import ImageError, ModelError
from mocks.drip_part import DripPartSpec
from mocks.drip_scene import DripScene, random_drip_scene, render_drip_scene, teach_scene, truth
from drip_fixtures import model, other  # noqa: F401 (shared fixtures)
from vision.drip import DripModel, judge_drip, max_matches, pick_order, teach_drip, to_gray
from vision.model_io import load_drip_model, save_drip_model


def _adiff(a, b):
    return abs((a - b + 180.0) % 360.0 - 180.0)


def _nearest(parts, t):
    return min(parts, key=lambda p: math.hypot(p.x - t["x"], p.y - t["y"]))


def test_teach_measures_the_chambers_neck_and_tubes_of_the_default_part(model):
    # renderer: chambers u = -236..-144 and -72..72 (widths 68, 100), neck 72 px, tubes 105 px
    m = model.measured
    assert model.small_c[0] == pytest.approx(-190, abs=4)
    assert m["large_length_px"] == pytest.approx(145, abs=6)
    assert m["small_length_px"] == pytest.approx(92, abs=8)
    assert m["large_width_px"] == pytest.approx(100, abs=6)
    assert m["neck_length_px"] == pytest.approx(72, abs=10)
    assert m["size_ratio"] == pytest.approx(1.5, abs=0.1)
    assert [t == pytest.approx(105, abs=15) for t in m["tube_length_px"]] == [True, True]
    assert m["S_unit_px"] == model.area_px > 20000
    assert model.cut[0] == pytest.approx(-236 - 10, abs=6)


def test_teach_measures_another_design_from_its_image(other):
    d, m = other
    meas = m.measured
    assert meas["large_length_px"] == pytest.approx(2 * d.large_half_len_px, rel=0.1)
    assert meas["small_width_px"] == pytest.approx(2 * d.small_half_wid_px, rel=0.15)
    assert meas["size_ratio"] == pytest.approx(d.size_ratio, rel=0.12)
    # the neck: where the part is narrower than both chambers (a bulb's tapering end counts)
    assert d.gap_px - 6 <= meas["neck_length_px"] <= d.gap_px + 30


def test_teach_at_an_angle_gives_the_same_template(model):
    ts = teach_scene(angle_deg=37.0)
    m2 = teach_drip(render_drip_scene(ts), (ts.parts[0].x_px, ts.parts[0].y_px), 37.0)
    assert m2.small_c[0] == pytest.approx(model.small_c[0], abs=3)
    assert m2.length_px == pytest.approx(model.length_px, abs=4)


@pytest.mark.parametrize("grasp, angle, words", [((None, None), 180.0, "smaller chamber"),
                                                 ((100.0, 100.0), 0.0, "no part")])
def test_teach_with_a_wrong_angle_or_off_the_part_is_an_error(grasp, angle, words):
    ts = teach_scene(angle_deg=0.0)
    g = (ts.parts[0].x_px, ts.parts[0].y_px) if grasp[0] is None else grasp
    with pytest.raises(ImageError, match=words):
        teach_drip(render_drip_scene(ts), g, angle)


def test_teach_on_a_part_cut_by_the_border_is_an_error():
    sc = DripScene(parts=[DripPartSpec(150, 900, 0.0)], seed=1)
    with pytest.raises(ImageError, match="border"):
        teach_drip(render_drip_scene(sc), (150, 900), 0.0)


def test_parameters_out_of_range_or_unknown_are_model_errors():
    ts = teach_scene(0.0)
    img = render_drip_scene(ts)
    with pytest.raises(ModelError, match="range"):
        teach_drip(img, (ts.parts[0].x_px, ts.parts[0].y_px), 0.0, min_score=1.5)
    with pytest.raises(ModelError, match="unknown"):
        teach_drip(img, (ts.parts[0].x_px, ts.parts[0].y_px), 0.0, colour="red")


@pytest.mark.parametrize("angle, bend, scale", [(0.0, 0.0, 1.0), (73.0, 4.0, 1.05),
                                                (181.5, -4.0, 0.95), (-97.0, 3.0, 1.0)])
def test_single_part_found_once_bent_at_the_neck_and_scaled(model, angle, bend, scale):
    sc = DripScene(parts=[DripPartSpec(1200, 900, angle, bend_deg=bend, end_bend_deg=(20, -25),
                                       scale=scale)], lighting="medium", seed=5)
    res = judge_drip(model, render_drip_scene(sc))
    t = truth(sc)[0]
    assert len(res.parts) == 1                       # never twice, never backwards as well
    p = res.parts[0]
    assert math.hypot(p.x - t["x"], p.y - t["y"]) < 2.0
    assert _adiff(p.angle_deg, t["angle_deg"]) < 1.0
    assert p.bend_deg == pytest.approx(bend, abs=2.0)
    assert p.layer == "upper" and not p.scrap and p.score > 0.7


def test_another_design_with_curved_tubes_is_found_under_every_lighting(other):
    d, m = other
    for k, light in enumerate(("low", "medium", "intense")):
        spec = DripPartSpec(1300, 950, 40.0 + 100 * k, bend_deg=3.0, end_bend_deg=(40, -30),
                            tube_len=(0.8, 1.25))
        sc = DripScene(parts=[spec], lighting=light, design=d, seed=k)
        res = judge_drip(m, render_drip_scene(sc))
        t = truth(sc)[0]
        assert len(res.parts) == 1
        p = res.parts[0]
        assert math.hypot(p.x - t["x"], p.y - t["y"]) < 2.5 and _adiff(p.angle_deg, t["angle_deg"]) < 1.0
        assert p.layer == "upper" and not p.scrap


@pytest.mark.parametrize("lighting", ["low", "intense"])
def test_random_scenes_located_within_bounds_and_never_twice(model, lighting):
    rng = np.random.default_rng(7)
    errs, angs, n, found = [], [], 0, 0
    for _ in range(2):
        sc = random_drip_scene(rng, lighting=lighting, density=0.4)
        res = judge_drip(model, render_drip_scene(sc))
        tr = truth(sc)
        for t in tr:
            n += 1
            p = _nearest(res.parts, t)
            d, a = math.hypot(p.x - t["x"], p.y - t["y"]), _adiff(p.angle_deg, t["angle_deg"])
            if d < 20 and a < 10:
                found += 1
                errs.append(d)
                angs.append(a)
        # one answer per part: as many answers as parts, each near a different part
        near = {min(range(len(tr)), key=lambda i: math.hypot(p.x - tr[i]["x"], p.y - tr[i]["y"]))
                for p in res.parts}
        assert len(near) == len(res.parts) <= len(tr)
    assert found >= 0.9 * n
    assert np.median(errs) < 2.0 and np.median(angs) < 1.0


def test_two_parts_with_grasp_points_16_px_apart_are_both_found(model):
    # two large chambers crossing at different angles (an independent generator's scene)
    sc = DripScene(parts=[DripPartSpec(1200, 900, -130.0, z=0), DripPartSpec(1194, 915, -20.0, z=1)],
                   seed=4)
    res = judge_drip(model, render_drip_scene(sc))
    for t in truth(sc):
        p = _nearest(res.parts, t)
        assert math.hypot(p.x - t["x"], p.y - t["y"]) < 5 and _adiff(p.angle_deg, t["angle_deg"]) < 3


def test_strongly_bent_part_is_scrap_bent_and_not_picked(model):
    sc = DripScene(parts=[DripPartSpec(900, 900, 30, bend_deg=18.0),
                          DripPartSpec(1800, 1000, -40, bend_deg=1.0)], seed=2)
    res = judge_drip(model, render_drip_scene(sc))
    assert len(res.parts) == 2
    bent = _nearest(res.parts, truth(sc)[0])
    good = _nearest(res.parts, truth(sc)[1])
    assert bent.scrap and bent.reason == "bent" and bent.bend_deg == pytest.approx(18, abs=3)
    assert not good.scrap and good.reason == ""
    assert pick_order(res) == [good]


def test_part_cut_by_the_border_is_reported_cut_not_dropped(model):
    # the large chamber leaves the frame on the left
    sc = DripScene(parts=[DripPartSpec(40, 900, 180.0), DripPartSpec(1500, 900, 10.0)], seed=6)
    assert truth(sc)[0]["cut"]
    res = judge_drip(model, render_drip_scene(sc))
    cut = [p for p in res.parts if p.reason == "cut_by_border"]
    assert len(cut) == 1 and cut[0].scrap and math.hypot(cut[0].x - 40, cut[0].y - 900) < 20
    assert [p.x for p in pick_order(res)] == [pytest.approx(1500, abs=3)]


def test_grey_image_for_a_colour_model_is_an_image_error(model):
    with pytest.raises(ImageError, match="colour"):
        judge_drip(model, to_gray(render_drip_scene(teach_scene(0.0))))


def test_colour_image_for_a_grey_model_is_an_image_error():
    ts = teach_scene(0.0)
    grey = to_gray(render_drip_scene(ts))
    m = teach_drip(grey, (ts.parts[0].x_px, ts.parts[0].y_px), 0.0)
    assert not m.color
    assert len(judge_drip(m, grey).parts) == 1
    with pytest.raises(ImageError):
        judge_drip(m, render_drip_scene(ts))


@pytest.mark.parametrize("bad", [np.zeros((10, 10, 3), np.uint8), np.zeros((100, 100, 3), float),
                                 "image.png"])
def test_unusable_arrays_are_image_errors(model, bad):
    with pytest.raises(ImageError):
        judge_drip(model, bad)


def test_dark_frame_gives_no_parts_and_a_flag(model):
    res = judge_drip(model, np.zeros((1944, 2592, 3), np.uint8))
    assert res.parts == [] and "no_backlight" in res.flags


def test_empty_conveyor_gives_no_parts(model):
    res = judge_drip(model, render_drip_scene(DripScene(parts=[], seed=3)))
    assert res.parts == [] and "empty" in res.flags


def test_unknown_judge_is_refused(model):
    with pytest.raises(ImageError, match="judge"):
        judge_drip(model, render_drip_scene(teach_scene(0.0)), judge="coin")


def test_max_matches_eq8():
    assert max_matches(100, 100) == 2
    assert max_matches(99, 100) == 1
    assert max_matches(250, 100) == 3


def test_model_round_trip_gives_identical_results(model, tmp_path):
    path = tmp_path / "drip.npz"
    save_drip_model(path, model)
    m2 = load_drip_model(path)
    assert isinstance(m2, DripModel) and m2.measured == model.measured
    sc = random_drip_scene(np.random.default_rng(7), n_parts=4)
    img = render_drip_scene(sc)
    a, b = judge_drip(model, img), judge_drip(m2, img)
    # equal to the last bits numpy's SIMD sums leave to the arrays' memory alignment
    assert [p.layer for p in a.parts] == [p.layer for p in b.parts]
    np.testing.assert_allclose([(p.x, p.y, p.angle_deg) for p in a.parts],
                               [(p.x, p.y, p.angle_deg) for p in b.parts], atol=1e-6)


def test_damaged_model_file_is_a_model_error(model, tmp_path):
    path = tmp_path / "drip.npz"
    save_drip_model(path, model)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelError):
        load_drip_model(path)


def test_model_of_another_version_says_teach_again(model, tmp_path):
    from vision.model_io import save_model
    arrays, meta = model.to_arrays()
    meta["version"] = 1                       # the files the first drip release wrote
    path = tmp_path / "old.npz"
    save_model(path, "drip", arrays, meta)
    with pytest.raises(ModelError, match="teach again") as e:
        load_drip_model(path)
    assert str(path) in str(e.value)
