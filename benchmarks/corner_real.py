"""Real-image parts of the corner benchmark (images from a folder named on the command line).

* shape_based_matching/case1 train.png (a machined part, not a corner: taught as all its
  edges, shape score) warped by 20 known rigid transforms;
* fastest_image_pattern_matching/Src6.jpg: the top-left corner of one bright window of a
  lead frame (a real rectangular corner with a flat inside), taught with the defaults and
  found in 20 known rigid warps.
"""

from __future__ import annotations

import math
import time

import cv2
import numpy as np

from vision.corner import corner_rois, find_corner, teach_corner

RIGHT_PX = 30.0


def known_warps(img, ref, n: int = 20, seed: int = 3):
    """Yield ``(warped, angle_deg, x, y)``: ``img`` turned by a random angle in +-10 deg about
    ``ref`` and shifted +-40 px, with where ``ref`` lands (x right, y down, positive angle
    turns +x toward +y)."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        a = float(rng.uniform(-10, 10))
        tx, ty = rng.uniform(-40, 40, 2)
        M = cv2.getRotationMatrix2D(ref, -a, 1.0)
        M[:, 2] += (tx, ty)
        warped = cv2.warpAffine(img, M, (img.shape[1], img.shape[0]), flags=cv2.INTER_CUBIC,
                                borderMode=cv2.BORDER_REPLICATE)
        gx, gy = M @ np.array([ref[0], ref[1], 1.0])
        yield warped, a, float(gx), float(gy)


def run_external(folder):
    """case1 warped by known rotations/translations, matched with shape alone."""
    img = cv2.imread(str(folder / "shape_based_matching" / "case1" / "train.png"), 0)
    if img is None:
        return None
    ref = (263.0, 244.0)
    model = teach_corner(img, ref, (118, 106, 410, 382), (150, 30, 250, 90), lambda_=1.0,
                         polarity="use_polarity")
    errs, das, ms = [], [], []
    for warped, a, gx, gy in known_warps(img, ref):
        t0 = time.perf_counter()
        m = find_corner(model, warped, min_score=0, lambda_=1.0)
        ms.append((time.perf_counter() - t0) * 1000)
        errs.append(math.hypot(m.x - gx, m.y - gy))
        das.append(abs(m.angle_deg - a))
    return errs, das, ms


def run_external_corner(folder):
    """The lead frame's window corner, taught with the defaults, in 20 known rigid warps."""
    img = cv2.imread(str(folder / "fastest_image_pattern_matching" / "Src6.jpg"), cv2.IMREAD_GRAYSCALE)
    if img is None:
        return None
    img = img[450:850, 700:1150]
    ref = (210.5, 169.5)
    sh, su = corner_rois(ref, 0.0, arm_px=70, image_shape=img.shape)
    model = teach_corner(img, ref, sh, su)
    errs, das, ms, scores = [], [], [], []
    for warped, a, gx, gy in known_warps(img, ref):
        t0 = time.perf_counter()
        m = find_corner(model, warped, min_score=0)
        ms.append((time.perf_counter() - t0) * 1000)
        errs.append(math.hypot(m.x - gx, m.y - gy) if m else math.inf)
        das.append(abs(m.angle_deg - a) if m else math.inf)
        scores.append(m.score if m else 0.0)
    return errs, das, ms, scores, model.arm_axes() is not None


def external_md(ext, ext2):
    lines = []
    if ext is None and ext2 is None:
        return ["### Real images: not found (give --external-dir)"]
    if ext is not None:
        e, a, ms = ext
        lines += ["### Real image: shape_based_matching/case1 train.png warped by 20 known "
                  "rigid transforms (+-10 deg, +-40 px), shape score", "",
                  f"mean error {np.mean(e):.3f} px, max {np.max(e):.3f} px, median angle error "
                  f"{np.median(a):.4f} deg, median {np.median(ms):.0f} ms (600x473)"]
    if ext2 is not None:
        e, a, ms, sc, arms = ext2
        e = np.array(e)
        ok = e <= RIGHT_PX
        lines += ["", "### Real rectangular corner: lead frame (fastest_image_pattern_matching/Src6.jpg), "
                  "top-left corner of one bright window (450x400 crop), hybrid with the defaults, "
                  "20 known rigid warps (+-10 deg, +-40 px)", "",
                  f"taught as two straight arms: {'yes' if arms else 'no'}; found (within 30 px) "
                  f"{int(ok.sum())}/20, mean error {np.mean(e[ok]):.3f} px, max {np.max(e[ok]):.3f} px, "
                  f"median angle error {np.median(np.array(a)[ok]):.4f} deg, lowest score "
                  f"{np.min(sc):.2f}, median {np.median(ms):.0f} ms (450x400)."]
    return lines
