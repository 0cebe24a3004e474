"""Peers of the corner benchmark: NCC (cv2.matchTemplate) and LINE-2D (cv2.linemod).

Both are taught from the same teaching image and shape ROI as the hybrid matcher (what
a user of HALCON's NCC or of LINE-2D would give them); both search +-10 deg.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import cv2
import numpy as np

from benchmarks.report import ROOT

LINEMOD_PY = ROOT / "benchmarks" / "out" / "linemod-venv" / "bin" / "python"


class NccPeer:
    """cv2.matchTemplate (TM_CCOEFF_NORMED) with a rotation search, coarse at 1/4 then full-res.

    Score: the normalized cross-correlation in [0, 1] (negative clipped)."""

    def __init__(self, img, ref_xy, roi, angles):
        x0, y0, x1, y1 = (int(round(v)) for v in roi)
        h_img, w_img = img.shape[:2]
        x0, y0, x1, y1 = max(0, x0), max(0, y0), min(w_img, x1), min(h_img, y1)
        self.patch = img[y0:y1, x0:x1]
        self.ref = (ref_xy[0] - x0, ref_xy[1] - y0)
        self.angles = angles
        h, w = self.patch.shape
        self.rot = []
        for a in angles:
            M = cv2.getRotationMatrix2D(self.ref, -a, 1.0)  # cv2's positive angle turns +x toward -y
            self.rot.append(cv2.warpAffine(self.patch, M, (w, h), borderMode=cv2.BORDER_REPLICATE))
        self.small = [cv2.resize(t, None, fx=0.25, fy=0.25, interpolation=cv2.INTER_AREA) for t in self.rot]

    def find(self, img):
        """(x, y, angle_deg, score) of the best match."""
        small = cv2.resize(img, None, fx=0.25, fy=0.25, interpolation=cv2.INTER_AREA)
        best = (-2.0, 0, 0, 0)
        for k, t in enumerate(self.small):
            r = cv2.matchTemplate(small, t, cv2.TM_CCOEFF_NORMED)
            _, v, _, loc = cv2.minMaxLoc(r)
            if v > best[0]:
                best = (v, loc[0] * 4, loc[1] * 4, k)
        _, x, y, k = best
        t = self.rot[k]
        h, w = t.shape
        X0, Y0 = max(0, x - 8), max(0, y - 8)
        win = img[Y0:min(img.shape[0], y + h + 8), X0:min(img.shape[1], x + w + 8)]
        if win.shape[0] < h or win.shape[1] < w:
            return x + self.ref[0], y + self.ref[1], self.angles[k], max(0.0, best[0])
        r = cv2.matchTemplate(win, t, cv2.TM_CCOEFF_NORMED)
        _, v, _, loc = cv2.minMaxLoc(r)
        return X0 + loc[0] + self.ref[0], Y0 + loc[1] + self.ref[1], self.angles[k], max(0.0, v)


def ensure_linemod_venv() -> bool:
    """Build benchmarks/out/linemod-venv (opencv-contrib-python-headless + numpy) if missing:
    cv2.linemod is only in the contrib wheel, which cannot share our venv."""
    if LINEMOD_PY.exists():
        return True
    venv = LINEMOD_PY.parents[1]
    try:
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
        subprocess.run([str(LINEMOD_PY), "-m", "pip", "install", "-q", "opencv-contrib-python-headless",
                        "numpy"], check=True, timeout=1200)
    except (subprocess.SubprocessError, OSError) as exc:
        print(f"LINE-2D peer unavailable: could not build {venv}: {exc}", file=sys.stderr)
        return False
    return LINEMOD_PY.exists()


def linemod(train, ref, roi, angles, paths, tmpdir):
    """LINE-2D results per image (dicts x, y, angle_deg, score, ms), or None when unavailable."""
    if not ensure_linemod_venv():
        return None
    h_img, w_img = train.shape[:2]
    x0, y0, x1, y1 = (int(round(v)) for v in roi)
    x0, y0, x1, y1 = max(0, x0), max(0, y0), min(w_img, x1), min(h_img, y1)
    tpath, mpath = os.path.join(tmpdir, "lm_t.png"), os.path.join(tmpdir, "lm_m.png")
    cv2.imwrite(tpath, train[y0:y1, x0:x1])
    mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
    mask[2:-2, 2:-2] = 255
    cv2.imwrite(mpath, mask)
    job = {"template": tpath, "mask": mpath, "ref_xy": [ref[0] - x0, ref[1] - y0], "scale": 0.25,
           "angles": list(angles), "images": list(paths)}
    res = subprocess.run([str(LINEMOD_PY), str(ROOT / "benchmarks" / "linemod_peer.py")],
                         input=json.dumps(job), capture_output=True, text=True, timeout=3600)
    if res.returncode != 0:
        print("linemod peer failed:", res.stderr[-500:], file=sys.stderr)
        return None
    return [json.loads(x) for x in res.stdout.strip().splitlines()]
