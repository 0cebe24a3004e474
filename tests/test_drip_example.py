"""examples/drip_example.py runs, finds the four parts and writes a picture."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2

ROOT = Path(__file__).resolve().parents[1]


def test_drip_example_runs(tmp_path):
    out = tmp_path / "ex.png"
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "drip_example.py"), "-o", str(out)],
                       capture_output=True, text=True, timeout=110, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("found ") == 4
    assert "scrap" in r.stdout                      # the strongly bent part
    img = cv2.imread(str(out))
    assert img is not None and img.shape == (972, 1296, 3)
