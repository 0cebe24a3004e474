"""Layer judges on overlapping parts with known stacking (both judges, two designs):
a part touching nothing is upper, chamber over chamber, tube over chamber, a tube going
under a chamber, three-layer stack; Eq. 9 ROI, Eq. 12 pieces, pick order."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mocks.drip_part import DripPartSpec
from mocks.drip_scene import DripScene, render_drip_scene, truth
from drip_fixtures import model, other  # noqa: F401 (shared fixtures)
from vision.drip import DripPart, DripResult, judge_drip, pick_order
from vision.drip.api import rejudge
from vision.drip.judge import PAPER_ALPHA, PAPER_BETA, entropy_bits, overlap_roi
from vision.drip.locate import Match, Pyramid


# (lower part, upper part): chamber over chamber, tube over chamber, crossing bodies
PAIRS = [
    (DripPartSpec(1000, 900, 10), DripPartSpec(1080, 1010, 80)),
    (DripPartSpec(1200, 900, 0, end_bend_deg=(0, 10)), DripPartSpec(1330, 760, 100, end_bend_deg=(20, -15))),
    (DripPartSpec(1300, 1000, -30, bend_deg=3), DripPartSpec(1250, 880, 45, bend_deg=-2)),
    (DripPartSpec(900, 1100, 170, end_bend_deg=(25, 0)), DripPartSpec(820, 1000, -120)),
]


def _scene(pair, lighting, flip_z=False, design=None):
    lo, hi = (DripPartSpec(**vars(p)) for p in pair)
    lo.z, hi.z = (1, 0) if flip_z else (0, 1)
    kw = {} if design is None else {"design": design}
    return DripScene(parts=[lo, hi], lighting=lighting, seed=11, **kw)


def _layers(res, sc):
    out = []
    for t in truth(sc):
        p = min(res.parts, key=lambda q: math.hypot(q.x - t["x"], q.y - t["y"]))
        assert math.hypot(p.x - t["x"], p.y - t["y"]) < 5
        out.append((t["layer"], p.layer))
    return out


@pytest.mark.parametrize("lighting", ["low", "medium", "intense"])
def test_intersection_judge_gets_every_pair_right_both_ways(model, lighting):
    for pair in PAIRS:
        for flip in (False, True):
            sc = _scene(pair, lighting, flip)
            assert sorted(t["layer"] for t in truth(sc)) == ["lower", "upper"]
            res = judge_drip(model, render_drip_scene(sc), judge="intersection")
            assert len(res.parts) == 2
            for actual, predicted in _layers(res, sc):
                assert predicted == actual
            up = [p for p in res.parts if p.layer == "upper"][0]
            lo = [p for p in res.parts if p.layer == "lower"][0]
            assert up.overlap_score > 0.5 > lo.overlap_score


def test_intersection_judge_on_another_design_both_ways(other):
    d, m = other
    a = d.large_half_len_px
    pair = (DripPartSpec(1200, 900, 20.0), DripPartSpec(1200 + 1.2 * a, 900 + 0.4 * a, 110.0))
    for flip in (False, True):
        sc = _scene(pair, "medium", flip, design=d)
        res = judge_drip(m, render_drip_scene(sc))
        assert [p for _, p in _layers(res, sc)] == [a_ for a_, _ in _layers(res, sc)]


def test_paper_judge_labels_exactly_one_of_each_overlapping_pair_lower(model):
    right = 0
    for pair in PAIRS:
        for flip in (False, True):
            sc = _scene(pair, "medium", flip)
            res = judge_drip(model, render_drip_scene(sc), judge="paper")
            layers = _layers(res, sc)
            assert sorted(p for _, p in layers) == ["lower", "upper"]
            right += all(a == p for a, p in layers)
    # the baseline is weaker (whole-part ROI, Eq. 13); it must beat a coin only loosely
    assert right >= 3


def test_parts_touching_nothing_are_upper_for_both_judges(model, other):
    for m, d in ((model, None), (other[1], other[0])):
        kw = {} if d is None else {"design": d}
        sc = DripScene(parts=[DripPartSpec(700, 700, 0), DripPartSpec(1800, 1200, 90),
                              DripPartSpec(700, 1500, -150, bend_deg=3)], seed=4, **kw)
        res = judge_drip(m, render_drip_scene(sc))
        assert [p.layer for p in res.parts] == ["upper"] * 3
        assert all(p.overlap_score == 1.0 for p in res.parts)
        assert [p.layer for p in rejudge(m, res, "paper").parts] == ["upper"] * 3


def test_a_tube_lying_over_a_chamber_makes_that_part_lower(model):
    # the upper part's large-side tube crosses the lower part's small chamber
    lo = DripPartSpec(1100, 900, 0.0, z=0)
    hi = DripPartSpec(910, 760, 90.0, z=1, end_bend_deg=(0.0, 0.0))
    sc = DripScene(parts=[lo, hi], seed=2)
    tr = truth(sc)
    assert [t["layer"] for t in tr] == ["lower", "upper"]
    res = judge_drip(model, render_drip_scene(sc))
    assert [p for _, p in _layers(res, sc)] == ["lower", "upper"]


def test_a_tube_going_under_a_chamber_makes_its_part_lower(model):
    # the lower part's large-side tube runs under the upper part's large chamber
    lo = DripPartSpec(1000, 900, 0.0, z=0)
    hi = DripPartSpec(1160, 990, 80.0, z=1)
    sc = DripScene(parts=[lo, hi], seed=3)
    assert [t["layer"] for t in truth(sc)] == ["lower", "upper"]
    res = judge_drip(model, render_drip_scene(sc))
    assert [p for _, p in _layers(res, sc)] == ["lower", "upper"]


def test_three_layer_stack_middle_part_is_lower(model):
    sc = DripScene(parts=[DripPartSpec(1000, 900, 0, z=0), DripPartSpec(1090, 1000, 70, z=1),
                          DripPartSpec(1250, 1060, -20, z=2)], lighting="medium", seed=9)
    res = judge_drip(model, render_drip_scene(sc))
    layers = _layers(res, sc)
    assert [a for a, _ in layers] == ["lower", "lower", "upper"]
    assert all(a == p for a, p in layers)


def test_rejudge_keeps_the_located_parts(model):
    sc = _scene(PAIRS[0], "medium")
    res = judge_drip(model, render_drip_scene(sc))
    pap = rejudge(model, res, "paper")
    assert [(p.x, p.y) for p in pap.parts] == [(p.x, p.y) for p in res.parts]
    assert pap.judge == "paper" and res.judge == "intersection"


def _match_with_rect(rect):
    return Match(x=0, y=0, angle_deg=0, pose=(0, 0, 0), score=1, bend_deg=0, small_xy=(0, 0),
                 rect=rect, chamber_scores=(1, 1), scrap=False)


def test_overlap_roi_follows_eq9():
    roi = overlap_roi(_match_with_rect(((100.0, 50.0), (300.0, 100.0), 12.0)))
    (cx, cy), (L, W), ang = roi
    assert (cx, cy) == (100.0, 50.0) and ang == 12.0
    assert L == pytest.approx(300 * 1.20 / 0.80)
    assert W == pytest.approx(100 * 1.05 / 0.95)
    # a rectangle reported with width > height gives the same ROI turned by 90 deg
    (_, (L2, W2), ang2) = overlap_roi(_match_with_rect(((100.0, 50.0), (100.0, 300.0), 12.0)))
    assert (L2, W2, ang2) == pytest.approx((L, W, 102.0))


def test_entropy_bits_of_region():
    img = np.zeros((10, 10), np.uint8)
    img[:, 5:] = 9
    assert entropy_bits(img) == pytest.approx(1.0)
    mask = np.zeros((10, 10), np.uint8)
    mask[:, :5] = 1
    assert entropy_bits(img, mask) == pytest.approx(0.0)
    assert PAPER_ALPHA + 8 * PAPER_BETA == pytest.approx(1.0)   # Eq. 12 in [0, 1]


def test_pick_order_upper_first_best_first_and_no_lower_or_scrap():
    parts = [DripPart(0, 0, 0, "lower", 0.99, 0.1, False),
             DripPart(1, 0, 0, "upper", 0.70, 0.9, False),
             DripPart(2, 0, 0, "upper", 0.95, 0.9, False),
             DripPart(3, 0, 0, "upper", 0.99, 1.0, True, reason="bent")]
    order = pick_order(DripResult(parts=parts))
    assert [p.x for p in order] == [2, 1]
    assert [p.x for p in pick_order(DripResult(parts=parts), include_lower=True)] == [2, 1, 3, 0]


def test_pyramid_levels_have_the_expected_sizes():
    img = np.zeros((1944, 2592, 3), np.uint8)
    pyr = Pyramid(img, (0.299, 0.587, 0.114))
    assert pyr.g1.shape == (972, 1296) and pyr.g2.shape == (486, 648) and pyr.g3.shape == (243, 324)


def test_another_parts_edge_excludes_only_points_running_along_it():
    from vision.drip.footprint import Footprint
    # a part whose footprint is a box with one horizontal wall along y = 100 (its edge
    # direction points along +y)
    box = np.array([[50, 60], [250, 60], [250, 140], [50, 140]], np.float32)
    fp = Footprint([box])
    wall = np.stack([np.arange(60.0, 240.0, 2.0), np.full(90, 100.0)], 1)
    fp.add_edges(wall, dirs=np.tile([[0.0, 1.0]], (len(wall), 1)))
    at = np.array([[150.0, 100.0], [150.0, 101.0], [150.0, 100.0], [150.0, 100.0]])
    along = np.array([[0.0, 1.0], [0.0, -1.0], [0.26, 0.97], [1.0, 0.0]])
    # parallel (either polarity, 15 deg off) is excluded; a crossing edge is measured
    assert fp.parallel(at, along).tolist() == [True, True, True, False]
    # far from the wall nothing is excluded, whatever the direction
    assert not fp.parallel(np.array([[150.0, 125.0]]), np.array([[0.0, 1.0]]))[0]
    # without orientations every point near the wall is excluded (the first release)
    fp2 = Footprint([box])
    fp2.add_edges(wall)
    assert fp2.parallel(at, along).all()
