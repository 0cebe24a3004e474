"""Drip-chamber example: teach from one part, judge a cluttered scene, draw the result.

    .venv/bin/python examples/drip_example.py [-o OUT.png]

Renders a teach image and a scene with overlapping parts (mocks/drip_scene.py),
teaches the template, locates every part, judges the layers and draws: green =
upper (pick order number at the grasp point), red = lower, orange = scrap; an
arrow shows the axis (small -> large chamber).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from mocks.drip_scene import (DripPartSpec, DripScene, render_drip_scene,  # noqa: E402
                              teach_scene, truth)
from vision.drip import judge_drip, pick_order, teach_drip  # noqa: E402


def draw(image: np.ndarray, result) -> np.ndarray:
    out = image.copy()
    order = {id(p): k for k, p in enumerate(pick_order(result), 1)}
    for p in result.parts:
        col = (0, 165, 255) if p.scrap else ((0, 220, 0) if p.layer == "upper" else (0, 0, 255))
        a = math.radians(p.angle_deg)
        tip = (int(p.x + 90 * math.cos(a)), int(p.y + 90 * math.sin(a)))
        cv2.arrowedLine(out, (int(p.small_x), int(p.small_y)), tip, col, 4, tipLength=0.15)
        cv2.circle(out, (int(p.x), int(p.y)), 10, col, -1)
        label = f"{order[id(p)]}" if id(p) in order else p.layer
        cv2.putText(out, f"{label} {p.score:.2f}", (int(p.x) + 14, int(p.y) - 14),
                    cv2.FONT_HERSHEY_SIMPLEX, 1.2, col, 3)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default="drip_example.png")
    args = ap.parse_args(argv)
    ts = teach_scene(angle_deg=0.0)
    model = teach_drip(render_drip_scene(ts), (ts.parts[0].x_px, ts.parts[0].y_px), 0.0)
    scene = DripScene(parts=[
        DripPartSpec(900, 800, 20, z=0, bend_deg=2, end_bend_deg=(15, -20)),
        DripPartSpec(1000, 950, -60, z=1, bend_deg=-3, end_bend_deg=(-10, 25)),
        DripPartSpec(1800, 1100, 170, z=0, end_bend_deg=(30, 5), scale=1.03),
        DripPartSpec(1700, 600, 95, z=0, bend_deg=18, end_bend_deg=(0, 0)),  # scrap: bent
    ], lighting="medium", seed=3)
    image = render_drip_scene(scene)
    result = judge_drip(model, image)
    for t in truth(scene):
        print(f"truth  ({t['x']:7.1f}, {t['y']:7.1f}) {t['angle_deg']:7.2f} deg  {t['layer']}")
    for p in result.parts:
        print(f"found  ({p.x:7.1f}, {p.y:7.1f}) {p.angle_deg:7.2f} deg  {p.layer:5s} "
              f"score {p.score:.3f} overlap {p.overlap_score:.2f}"
              + (f"  scrap ({p.reason})" if p.scrap else ""))
    first = pick_order(result)
    m = model.measured
    print(f"taught: chambers {m['large_length_px']} x {m['large_width_px']} and "
          f"{m['small_length_px']} x {m['small_width_px']} px, size ratio {m['size_ratio']:.2f}")
    print(f"{len(result.parts)} parts in {result.ms:.0f} ms; pick first: "
          + (f"({first[0].x:.1f}, {first[0].y:.1f})" if first else "none"))
    cv2.imwrite(args.output, cv2.resize(draw(image, result), None, fx=0.5, fy=0.5))
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
