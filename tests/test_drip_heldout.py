"""The held-out drip generator (mocks/drip_heldout.py): its truth, and a part of its
other supplier taught and found through the CLI's teach/judge path."""

from __future__ import annotations

import math

import numpy as np

from mocks.drip_heldout import (HeldoutPart, HeldoutScene, heldout_teach_scene, heldout_truth,
                                random_heldout_design, render_heldout)
from vision.drip import judge_drip, teach_drip


def _design(seed=7):
    return random_heldout_design(np.random.default_rng(seed))


def test_truth_marks_the_covered_part_lower_and_the_one_on_it_upper():
    d = _design()
    a = HeldoutPart(1200.0, 900.0, 0.0, z=0, tube_seed=1)
    b = HeldoutPart(1210.0, 910.0, 70.0, z=1, tube_seed=2)
    tr = heldout_truth(HeldoutScene(design=d, parts=[a, b]))
    assert tr[0]["layer"] == "lower" and tr[0]["covered_px"] >= 150
    assert tr[1]["layer"] == "upper" and tr[1]["covered_px"] == 0


def test_render_is_a_colour_frame_darker_where_the_part_lies():
    d = _design()
    sc = HeldoutScene(design=d, parts=[HeldoutPart(1296.0, 972.0, 30.0, tube_seed=3)], seed=5)
    img = render_heldout(sc)
    assert img.shape == (1944, 2592, 3) and img.dtype == np.uint8
    t = heldout_truth(sc)[0]
    on = img[int(t["y"]) - 3:int(t["y"]) + 4, int(t["x"]) - 3:int(t["x"]) + 4, 2].mean()
    off = img[100:110, 100:110, 2].mean()
    assert on < off            # the part absorbs the red backlight


def test_a_part_of_the_other_supplier_is_taught_and_found_at_another_pose():
    rng = np.random.default_rng(11)
    d = random_heldout_design(rng)
    ts = heldout_teach_scene(rng, d)
    t = heldout_truth(ts)[0]
    model = teach_drip(render_heldout(ts), (t["x"], t["y"]), t["angle_deg"])
    sc = HeldoutScene(design=d, parts=[HeldoutPart(900.0, 1100.0, -120.0, bend_deg=2.0,
                                                   tube_seed=4)], seed=9)
    truth = heldout_truth(sc)[0]
    res = judge_drip(model, render_heldout(sc))
    near = [p for p in res.parts if math.hypot(p.x - truth["x"], p.y - truth["y"]) <= 20]
    assert len(near) == 1
    err = abs((near[0].angle_deg - truth["angle_deg"] + 180) % 360 - 180)
    assert err <= 10 and near[0].layer == "upper" and not near[0].scrap


def test_a_second_judge_call_finds_the_same_tubes_beneath_other_parts():
    # the paper's judge runs after ours on the same located parts (rejudge): it must see
    # the same intersecting pairs, the tubes found beneath another part included
    from mocks.drip_scene import random_drip_scene, render_drip_scene, teach_scene
    from vision.drip.judge import find_pairs
    ts = teach_scene(0.0)
    model = teach_drip(render_drip_scene(ts), (ts.parts[0].x_px, ts.parts[0].y_px), 0.0)
    sc = random_drip_scene(np.random.default_rng(0), n_parts=6, density=0.9)
    img = render_drip_scene(sc)
    res = judge_drip(model, img)
    pairs1, _, _, dives1 = find_pairs(model, res.matches, img)
    pairs2, _, _, dives2 = find_pairs(model, res.matches, img)
    assert dives1, "the scene should hold a tube beneath another part"
    assert sorted(dives1) == sorted(dives2)
    assert sorted(pairs1) == sorted(pairs2)
