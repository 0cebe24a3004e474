"""The corner example runs (teach, find, draw) and finds the plate."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_corner_example_teaches_finds_and_draws(tmp_path):
    out = tmp_path / "c.png"
    res = subprocess.run([sys.executable, str(ROOT / "examples" / "corner_example.py"), "-o", str(out)],
                         cwd=ROOT, capture_output=True, text=True, timeout=110,
                         env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert res.returncode == 0, res.stdout + res.stderr
    assert "found x=" in res.stdout and out.stat().st_size > 10000
