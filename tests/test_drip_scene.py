"""The drip-scene renderer: size, truth, physics of what lies beneath."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mocks.drip_part import DEFAULT_DESIGN, SHAPES, random_design
from mocks.drip_scene import (COVER_MIN_PX, DripPartSpec, DripScene, family_scene, part_polygons,
                              random_drip_scene, render_drip_scene, teach_scene, truth)


def test_render_size_type_and_red_backlight():
    img = render_drip_scene(DripScene(parts=[DripPartSpec(1296, 972, 30)], seed=1))
    assert img.shape == (1944, 2592, 3) and img.dtype == np.uint8
    b, g, r = img[50, 50]
    assert r > 150 and r > 3 * g and r > 3 * b


def test_truth_grasp_is_large_chamber_and_angle_points_small_to_large():
    sc = DripScene(parts=[DripPartSpec(1000, 800, 40, bend_deg=0)])
    t = truth(sc)[0]
    assert (t["x"], t["y"]) == (1000, 800)
    assert t["angle_deg"] == pytest.approx(40)
    g = part_polygons(sc.parts[0])
    d = g["large_c"] - g["small_c"]
    assert math.degrees(math.atan2(d[1], d[0])) == pytest.approx(40)


def test_bend_turns_the_truth_axis():
    t = truth(DripScene(parts=[DripPartSpec(1000, 800, 0, bend_deg=10)]))[0]
    assert 2 < t["angle_deg"] < 10


def test_covered_part_is_lower_and_seen_blurred():
    # the upper part stands vertically with its neck (plain interior) over the lower
    # part's large-chamber wall at x = 1272
    lo, hi = DripPartSpec(1200, 900, 0, z=0), DripPartSpec(1272, 1005, 90, z=1)
    sc = DripScene(parts=[lo, hi], noise_sigma=0, seed=1)
    t = truth(sc)
    assert t[0]["layer"] == "lower" and t[1]["layer"] == "upper"
    assert t[0]["covered_px"] >= COVER_MIN_PX
    img = render_drip_scene(sc)[:, :, 2].astype(float)
    alone = render_drip_scene(DripScene(parts=[lo], noise_sigma=0, seed=1))[:, :, 2].astype(float)
    # the lower part's wall at its large chamber's far end (u = +72), inside the upper part:
    # sharp alone, diffused and dimmed under the upper part
    row = slice(895, 905)
    prof_alone = np.abs(np.diff(alone[row, 1262:1282].mean(0)))
    prof_under = np.abs(np.diff(img[row, 1262:1282].mean(0)))
    assert prof_under.max() < 0.5 * prof_alone.max()


def test_lighting_levels_lower_contrast():
    spec = [DripPartSpec(1296, 972, 0)]
    contrast = []
    for light in ("low", "medium", "intense"):
        img = render_drip_scene(DripScene(parts=spec, lighting=light, noise_sigma=0))
        r = img[:, :, 2].astype(float)
        contrast.append(r[100, 100] - r[972, 1296])
    assert contrast[0] > contrast[1] > contrast[2] > 0


def test_random_scenes_are_seeded_and_vary():
    a = random_drip_scene(np.random.default_rng(7))
    b = random_drip_scene(np.random.default_rng(7))
    assert a == b
    rng = np.random.default_rng(7)
    ns = [len(random_drip_scene(rng).parts) for _ in range(20)]
    assert min(ns) >= 1 and max(ns) <= 8 and len(set(ns)) > 3


def test_bad_lighting_is_refused():
    with pytest.raises(ValueError):
        render_drip_scene(DripScene(parts=[], lighting="disco"))


def test_default_design_keeps_the_original_part_geometry():
    # the simulated cell's part: chambers centred at u = 0 and -190, hinge at -106
    d = DEFAULT_DESIGN
    assert d.small_c_u == -190.0 and d.hinge_u == -106.0
    g = part_polygons(DripPartSpec(0.0, 0.0, 0.0))
    assert np.ptp(g["chambers"][1][:, 0]) == pytest.approx(144, abs=1)
    assert np.ptp(g["chambers"][0][:, 0]) == pytest.approx(92, abs=1)


def test_random_designs_vary_shape_ratio_and_tubes_and_are_seeded():
    a = [random_design(np.random.default_rng(k)) for k in range(30)]
    assert a[0] == random_design(np.random.default_rng(0))
    assert {d.large_shape for d in a} == set(SHAPES)
    ratios = [d.size_ratio for d in a]
    assert min(ratios) > 1.0 and max(ratios) < 1.7 and np.ptp(ratios) > 0.25
    assert min(d.tube_hw_px[1] for d in a) < 4 < 8 < max(d.tube_hw_px[1] for d in a)
    assert any(d.core_gain > 0 for d in a) and any(d.core_gain == 0 for d in a)


def test_a_design_renders_its_inner_structure():
    d = random_design(np.random.default_rng(5))
    d = type(d)(**{**vars(d), "core_gain": 0.25, "tip_dark": 0.5})
    plain = type(d)(**{**vars(d), "core_gain": 0.0, "tip_dark": 0.0})
    imgs = [render_drip_scene(teach_scene(0.0, design=x, noise_sigma=0)).astype(float)
            for x in (d, plain)]
    g = part_polygons(DripPartSpec(1296, 972, 0.0), d)
    cx, cy = np.round(g["cores"][1].mean(0)).astype(int)
    assert imgs[0][cy, cx, 2] > imgs[1][cy, cx, 2] + 5          # the brighter core
    tx, ty = np.round(g["tip"].mean(0)).astype(int)
    assert imgs[0][ty, tx, 2] < imgs[1][ty, tx, 2] - 10         # the dark drip tip


def test_family_scene_varies_lighting_and_marks_cut_and_scrap_parts():
    rng = np.random.default_rng(11)
    d = random_design(rng)
    scs = [family_scene(rng, d, "intense", n_parts=6, cut_rate=0.3, scrap_rate=0.3)
           for _ in range(4)]
    assert len({round(s.backlight, 3) for s in scs}) == 4 and all(s.ambient >= 0.12 for s in scs)
    trs = [t for s in scs for t in truth(s)]
    assert any(t["cut"] for t in trs) and any(t["scrap"] for t in trs)
    assert all(abs(t["bend_deg"]) >= 15 for t in trs if t["scrap"])
    img = render_drip_scene(scs[0])
    assert img.dtype == np.uint8 and int(img[:, :, 2].max()) == 255     # red may clip


def test_truth_cover_counts_only_what_lies_in_the_frame():
    lo = DripPartSpec(60, 900, 180.0, z=0)
    assert truth(DripScene(parts=[lo]))[0]["cut"]
    assert not truth(DripScene(parts=[DripPartSpec(1296, 972, 0.0)]))[0]["cut"]
