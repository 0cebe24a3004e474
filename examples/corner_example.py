"""Teach a diffuser-plate corner from one rendered image, find it in another, draw it.

    .venv/bin/python examples/corner_example.py [-o out.png]

Image frame: x right, y down, pixels; a positive angle turns +x toward +y.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import cv2
import numpy as np

from mocks.dp_scene import random_dp_scene, render_dp_scene, teaching_dp_scene
from vision.corner import corner_rois, find_corner, teach_corner


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("-o", "--output", default="corner_example.png")
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)

    # 1. teach from one image (here rendered, with its plate corner known)
    train_scene = teaching_dp_scene(rng, "easy")
    train = render_dp_scene(train_scene)
    p = train_scene.plate
    shape_roi, surface_roi = corner_rois((p.x_px, p.y_px), p.angle_deg, image_shape=train.shape)
    model = teach_corner(train, (p.x_px, p.y_px), shape_roi, surface_roi)

    # 2. find it in a new scene (new films, lighting, noise; plate moved and turned)
    scene = random_dp_scene(rng, "easy")
    img = render_dp_scene(scene)
    t0 = time.perf_counter()
    m = find_corner(model, img, angle_range_deg=(-10, 10), min_score=0)
    ms = (time.perf_counter() - t0) * 1000
    g = scene.plate
    err = math.hypot(m.x - g.x_px, m.y - g.y_px)
    print(f"found x={m.x:.2f} y={m.y:.2f} angle={m.angle_deg:.3f} deg score={m.score:.3f} "
          f"(shape {m.shape_score:.3f}, surface {m.surface_score:.3f}) in {ms:.0f} ms; "
          f"truth x={g.x_px:.2f} y={g.y_px:.2f}: error {err:.2f} px")

    # 3. draw the match: the two edges from the corner, in the template's rotation
    out = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    a = math.radians(m.angle_deg + train_scene.plate.angle_deg)
    for d in (a, a + math.pi / 2):
        end = (int(m.x + 300 * math.cos(d)), int(m.y + 300 * math.sin(d)))
        cv2.line(out, (int(m.x), int(m.y)), end, (0, 255, 0), 3)
    cv2.drawMarker(out, (int(round(g.x_px)), int(round(g.y_px))), (0, 0, 255), cv2.MARKER_CROSS, 40, 2)
    cv2.imwrite(args.output, out)
    return 0 if err < 30 else 1


if __name__ == "__main__":
    sys.exit(main())
