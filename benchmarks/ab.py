"""Shared parts of the A/B tools (``corner_ab``, ``bench_drip_ab``): two versions of a
vision package in one process, and the summary they print.

The old version is ``git archive REF <paths>`` unpacked into a temporary folder as the
package ``vision_old`` (its ``vision.<module>`` imports renamed), so that the old and the
working tree's code can be called alternately on the same scenes.
"""

from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def old_package(ref: str, where: Path, paths: list[str], modules: list[str], package: str):
    """Import ``vision_old.<package>`` from ``git archive ref <paths>`` unpacked in ``where``.

    ``paths`` are repository paths under ``vision/`` (folders or files); ``modules`` the
    names under ``vision`` whose imports are renamed to ``vision_old`` in the unpacked
    files (the others, e.g. ``vision.gradient`` when it is not archived, stay the working
    tree's)."""
    pkg = where / "vision_old"
    pkg.mkdir(parents=True)
    arc = subprocess.run(["git", "-C", str(ROOT), "archive", ref, *paths],
                         check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(pkg), "--strip-components=1"], input=arc, check=True)
    (pkg / "__init__.py").write_text("")
    for f in pkg.rglob("*.py"):
        t = f.read_text("utf-8")
        for m in modules:
            t = t.replace(f"vision.{m}", f"vision_old.{m}")
        f.write_text(t, "utf-8")
    sys.path.insert(0, str(where))
    return importlib.import_module(f"vision_old.{package}")


def print_summary(cpu_old: list, cpu_new: list, families: list, n_scenes: int, reps: int,
                  differ: set) -> None:
    """Print the A/B result: scenes whose answers differ in any bit, and the CPU ms
    (process time) of both versions, overall and per family, with the per-scene ratio."""
    o, n, f = np.array(cpu_old), np.array(cpu_new), np.array(families)
    print(f"{n_scenes} scenes x {reps}; scenes whose answers differ in any bit: "
          f"{len(differ)} {sorted(differ)}")
    print(f"CPU ms median old {np.median(o):.1f} new {np.median(n):.1f}; mean old {o.mean():.1f} "
          f"new {n.mean():.1f}; median of new/old per scene {np.median(n / o):.3f}")
    for fam in dict.fromkeys(families):
        s = f == fam
        print(f"  {fam}: old {np.median(o[s]):.1f} new {np.median(n[s]):.1f} ms "
              f"(new/old {np.median(n[s] / o[s]):.3f})")
