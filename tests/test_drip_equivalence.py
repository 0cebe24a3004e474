"""Speed rewrites of the drip pipeline that must give the same bits as the plain code they
replace: the one-pass patch gradients of the 1/2 polish, the histogram test of the
backlight flag, and Canny's thread independence (small synthetic inputs, seeded)."""

from __future__ import annotations

import cv2
import numpy as np

from vision.drip import match as M
from vision.drip import refine as RF
from vision.drip.preprocess import _percentile_below


class _Patches:
    """Stands in for the Pyramid: hands out the given grey patches in order."""

    def __init__(self, patches):
        self.patches = list(patches)

    def patch(self, *box, level=0):
        return self.patches.pop(0), (0, 0)


def _per_patch(g, floor_mag):
    gx, gy, gm = M.gradients(g, 1.0, 0.0)
    low = gm < M.noise_floor(gm, floor_mag)
    gx[low] = 0.0
    gy[low] = 0.0
    return gx, gy


def test_one_pass_mosaic_gradients_equal_each_patch_alone_to_the_bit():
    rng = np.random.default_rng(7)
    for _ in range(40):
        patches = []
        for _ in range(int(rng.integers(1, 6))):
            h, w = rng.integers(5, 90, 2)
            noise = (rng.random((h, w)) * 255).astype(np.uint8)
            patches.append(cv2.GaussianBlur(noise, (0, 0), float(rng.uniform(0.5, 3.0))))
        ux, uy, _ = RF._mosaic(_Patches(patches), [((0, 0), (1, 1))] * len(patches), 10.0)
        x = 0
        for g in patches:
            g = g if min(g.shape) >= 8 else np.zeros((8, 8), np.uint8)
            gx, gy = _per_patch(g, 10.0)
            h, w = g.shape
            # compared as bits: -0.0 and 0.0 count as different
            assert np.array_equal(ux[:h, x:x + w].view(np.uint32), gx.view(np.uint32))
            assert np.array_equal(uy[:h, x:x + w].view(np.uint32), gy.view(np.uint32))
            x += w + 2


def test_backlight_percentile_test_agrees_with_numpy_percentile():
    rng = np.random.default_rng(7)
    for k in range(3000):
        n = int(rng.integers(4, 300))
        if k % 3 == 0:
            g = rng.integers(0, 256, n)
        elif k % 3 == 1:
            g = rng.integers(18, 32, n)      # the level 25 between neighbouring values
        else:
            g = np.where(rng.random(n) < 0.9, rng.integers(0, 26, n), rng.integers(20, 256, n))
        g = g.astype(np.uint8).reshape(1, -1)
        for level in (24, 25, 26):
            assert _percentile_below(g, 95.0, level) == (float(np.percentile(g, 95)) < level)


def test_canny_runs_single_threaded_and_restores_the_thread_count():
    rng = np.random.default_rng(7)
    g = cv2.GaussianBlur((rng.random((300, 260)) * 255).astype(np.uint8), (0, 0), 2.0)
    dx = cv2.Sobel(g, cv2.CV_16S, 1, 0, ksize=3)
    dy = cv2.Sobel(g, cv2.CV_16S, 0, 1, ksize=3)
    before = cv2.getNumThreads()
    try:
        cv2.setNumThreads(1)
        one = cv2.Canny(dx, dy, 8.0, 16.0, L2gradient=True)
        for n in (1, 2, 4):
            cv2.setNumThreads(n)
            assert np.array_equal(M.canny_serial(dx, dy, 8.0, 16.0), one)
            assert cv2.getNumThreads() == n
    finally:
        cv2.setNumThreads(before)
