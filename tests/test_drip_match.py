"""Drip shape-matching engine: coarse R-table votes, batched pose scoring, and the
frame-border rule of the layer judge (small synthetic inputs, seeded)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mocks.drip_scene import DripPartSpec, DripScene, render_drip_scene, teach_scene, truth
from vision.drip import judge_drip, teach_drip
from vision.drip import match as M


def _ellipse_template(n=90, a=20.0, b=9.0, tail=(-32.0, 0.0)):
    """An asymmetric outline (ellipse plus a tail point cloud): points and outward normals."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    pts = np.stack([a * np.cos(t), b * np.sin(t)], 1)
    nrm = np.stack([np.cos(t) / a, np.sin(t) / b], 1)
    tail_pts = np.stack([np.linspace(tail[0], -a, 12), np.full(12, 4.0)], 1)
    pts = np.concatenate([pts, tail_pts]).astype(np.float32)
    nrm = np.concatenate([nrm, np.tile([[0.0, 1.0]], (12, 1))])
    return pts, (nrm / np.linalg.norm(nrm, axis=1)[:, None]).astype(np.float32)


def test_coarse_votes_peak_at_the_pose_of_a_rotated_template():
    pts, dirs = _ellipse_template()
    table = M.vote_table(pts, dirs, 6.0)
    x0, y0, ang = 70.0, 55.0, 66.0
    c, s = math.cos(math.radians(ang)), math.sin(math.radians(ang))
    exy = np.rint(np.stack([x0 + c * pts[:, 0] - s * pts[:, 1],
                            y0 + s * pts[:, 0] + c * pts[:, 1]], 1)).astype(np.int64)
    d = np.stack([c * dirs[:, 0] - s * dirs[:, 1], s * dirs[:, 0] + c * dirs[:, 1]], 1)
    eb = (np.floor((np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 360) / 6.0)).astype(np.int64) % 60
    fg = np.zeros((120, 160), np.uint8)
    fg[30:80, 40:110] = 1
    acc, fg_idx = M.hough_votes(exy, eb, table, fg)
    assert acc.shape == (int(fg.sum()), 60)
    found = M.peaks(acc, fg_idx, fg.shape, table["angles"], min_votes=0.3 * len(pts),
                    radius=3, max_n=3)
    x, y, a, votes = found[0]
    assert abs(x - x0) <= 1 and abs(y - y0) <= 1
    assert abs((a - ang + 180) % 360 - 180) <= 4.0
    assert votes >= 0.5 * len(pts)


def test_votes_outside_the_foreground_cells_are_not_counted():
    pts, dirs = _ellipse_template()
    table = M.vote_table(pts, dirs, 6.0)
    exy = np.rint(pts + (70, 55)).astype(np.int64)
    eb = (np.floor((np.degrees(np.arctan2(dirs[:, 1], dirs[:, 0])) % 360) / 6.0)).astype(np.int64)
    fg = np.zeros((120, 160), np.uint8)
    fg[:10, :10] = 1                                   # far from the true origin
    acc, _ = M.hough_votes(exy, eb, table, fg)
    assert acc.max() < 0.2 * len(pts)


def test_batched_scores_with_per_pose_scale_equal_one_call_per_scale():
    rng = np.random.default_rng(7)
    g = rng.integers(0, 255, (200, 220)).astype(np.uint8)
    ux, uy, _ = M.gradients(g, 1.0, 4.0)
    pts, dirs = _ellipse_template()
    poses = M.grid((110.0, 100.0, 20.0), [-1, 0, 1], [-2, 0, 2])
    one = np.concatenate([M.score_poses(ux, uy, pts, dirs, poses, (3.0, 4.0), scale=k)
                          for k in (0.96, 1.04)])
    both = M.score_poses(ux, uy, pts, dirs, np.concatenate([poses, poses]), (3.0, 4.0),
                         scale=np.repeat([0.96, 1.04], len(poses)))
    np.testing.assert_allclose(both, one, atol=1e-6)
    greedy = M.score_poses(ux, uy, pts, dirs, poses, greediness=0.9, min_score=0.5)
    plain = M.score_poses(ux, uy, pts, dirs, poses)
    kept = greedy >= 0.5
    np.testing.assert_allclose(greedy[kept], plain[kept], atol=1e-6)
    assert np.all(greedy[~kept] < 0.5)


@pytest.fixture(scope="module")
def model():
    ts = teach_scene(angle_deg=0.0)
    return teach_drip(render_drip_scene(ts), (ts.parts[0].x_px, ts.parts[0].y_px), 0.0)


def test_part_cut_by_the_frame_edge_is_not_judged_covered(model):
    # near the top-right corner the small-side tube leaves the frame: its edges at the
    # frame border are unmeasured, not diffused (judged "lower" before the border rule)
    sc = DripScene(parts=[DripPartSpec(2408, 232, 101.0)], lighting="low", seed=3)
    res = judge_drip(model, render_drip_scene(sc))
    t = truth(sc)[0]
    assert len(res.parts) == 1
    p = res.parts[0]
    assert math.hypot(p.x - t["x"], p.y - t["y"]) < 2.0
    assert p.layer == "upper"


def test_gradient_magnitude_gives_the_same_bits_on_every_call():
    # cv2.magnitude on OpenCV's IPP path differed in the last bit between calls, which
    # moved judge_drip's answers between runs of one image
    rng = np.random.default_rng(7)
    dx = rng.normal(0, 40, (97, 131)).astype(np.float32)
    dy = rng.normal(0, 40, (97, 131)).astype(np.float32)
    first = M.magnitude(dx, dy)
    assert first.dtype == np.float32 and first.shape == dx.shape
    for _ in range(4):
        assert M.magnitude(dx, dy).tobytes() == first.tobytes()
    exact = np.hypot(dx.astype(np.float64), dy.astype(np.float64))
    np.testing.assert_allclose(first, exact, rtol=3e-7)


def test_judging_one_image_twice_gives_identical_answers(model):
    sc = DripScene(parts=[DripPartSpec(1000, 900, 10), DripPartSpec(1080, 1010, 80, z=1),
                          DripPartSpec(1700, 600, -40)], lighting="medium", seed=5)
    img = render_drip_scene(sc)
    runs = [judge_drip(model, img) for _ in range(3)]
    keys = [[(p.x, p.y, p.angle_deg, p.layer, p.score, p.overlap_score, p.scrap, p.reason)
             for p in r.parts] for r in runs]
    assert len(keys[0]) == 3
    assert keys[1] == keys[0] and keys[2] == keys[0]
