"""LINE-2D peer (cv2.linemod), run in the separate opencv-contrib venv by bench_corner.

Reads a JSON job on stdin: {"template": PNG, "mask": PNG, "ref_xy": [x, y], "scale": s,
"angles": [...], "images": [PNG, ...]} and prints one JSON line per image:
{"x", "y", "angle_deg", "score" (similarity / 100), "ms"}.  Images are downscaled by
``scale``, converted to 3 channels (linemod's colour-gradient modality finds nothing
on 1-channel input) and cropped to multiples of 80 (T = 5 at level 0 and 8 at level 1: sides divisible by 5 and 16).
"""

import json
import math
import sys
import time

import cv2
import numpy as np


def main() -> None:
    job = json.load(sys.stdin)
    s = float(job["scale"])
    tmpl = cv2.imread(job["template"], 0)
    mask = cv2.imread(job["mask"], 0)
    rx, ry = job["ref_xy"]
    # the default LINE (weak 10, strong 55) misses a plate's low-contrast edges; lower the
    # thresholds (same detector structure: T = {5, 8}, 63 features)
    grad = cv2.linemod.ColorGradient_create(float(job.get("weak", 5.0)), 63, float(job.get("strong", 20.0)))
    det = cv2.linemod.Detector([grad], [5, 8])
    offsets = {}
    h, w = tmpl.shape
    for a in job["angles"]:
        M = cv2.getRotationMatrix2D((rx, ry), -a, 1.0)
        t = cv2.warpAffine(tmpl, M, (w, h), borderMode=cv2.BORDER_REPLICATE)
        m = cv2.warpAffine(mask, M, (w, h), flags=cv2.INTER_NEAREST)
        t = cv2.resize(t, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
        m = cv2.resize(m, None, fx=s, fy=s, interpolation=cv2.INTER_NEAREST)
        res = det.addTemplate([cv2.cvtColor(t, cv2.COLOR_GRAY2BGR)], "corner", m)
        tid, bb = res if isinstance(res, tuple) else (res, None)  # OpenCV 5: (id, bounding box)
        if tid < 0 or bb is None:
            continue
        # a match's (x, y) is the top-left of the template's bounding box
        offsets[tid] = (a, rx * s - bb[0], ry * s - bb[1])
    for path in job["images"]:
        img = cv2.imread(path, 0)
        t0 = time.perf_counter()
        small = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
        H, W = (small.shape[0] // 80) * 80, (small.shape[1] // 80) * 80
        src = cv2.cvtColor(np.ascontiguousarray(small[:H, :W]), cv2.COLOR_GRAY2BGR)
        matches, _ = det.match([src], 30.0)
        matches = [q for q in matches if q.template_id in offsets]
        ms = (time.perf_counter() - t0) * 1000
        if matches:
            m = max(matches, key=lambda q: q.similarity)
            a, ox, oy = offsets.get(m.template_id, (0.0, math.nan, math.nan))
            out = {"x": (m.x + ox) / s, "y": (m.y + oy) / s, "angle_deg": a,
                   "score": m.similarity / 100.0, "ms": ms}
        else:
            out = {"x": math.nan, "y": math.nan, "angle_deg": 0.0, "score": 0.0, "ms": ms}
        sys.stdout.write(json.dumps(out) + "\n")


if __name__ == "__main__":
    main()
