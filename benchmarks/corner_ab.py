"""A/B of two versions of vision/corner on the same scenes, interleaved in one process.

    .venv/bin/python -m benchmarks.corner_ab [--ref HEAD] [--reps 2] [--random 24]
        [--heldout 0] [--old 0] [--validation-dir /work/shared/data/validation/dp]
        [--n-candidates-new N] [--profile]

The old version is ``git archive REF vision/corner vision/gradient.py``, unpacked into a
temporary folder as the package ``vision_old`` (its imports renamed); the new one is the
working tree's ``vision.corner``.  Both are taught on the same images (the families of
:mod:`benchmarks.corner_families`, as the benchmark teaches them) and search the same
scenes, alternating which goes first.  Prints the number of scenes whose answers (x, y,
angle, score, shape and surface score) differ in any bit, and the CPU ms (process time of
``find_corners``) of both, per family, with the load average.  CPU times on a shared
machine move by tens of % within minutes: only the paired comparison in one run means
anything.  ``--profile`` runs cProfile over the new version's finds and prints the top
entries.  Writes nothing to docs/.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import tempfile
import time
from pathlib import Path

import cv2

from benchmarks import ab, corner_families as cf



def old_package(ref: str, where: Path):
    """``vision_old.corner`` from ``git archive ref vision/corner vision/gradient.py``."""
    return ab.old_package(ref, where, ["vision/corner", "vision/gradient.py"],
                          ["corner", "gradient"], "corner")


def families(a):
    out = []
    if a.validation_dir is not None:
        out.append(cf.validation_family(a.validation_dir))
    if a.random:
        f = cf.random_family(300, 100)
        f.items = f.items[:a.random]
        out.append(f)
    if a.heldout:
        f = cf.heldout_family(160, 48)
        f.items = f.items[::max(1, len(f.items) // a.heldout)][:a.heldout]
        out.append(f)
    if a.old:
        for f in cf.old_families(200, 40):
            f.items = f.items[:a.old]
            out.append(f)
    return out


def answers(ms):
    return [(m.x, m.y, m.angle_deg, m.score, m.shape_score, m.surface_score) for m in ms]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ref", default="HEAD", help="git ref of the old version (HEAD)")
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--validation-dir", type=Path, default=None)
    ap.add_argument("--random", type=int, default=24, help="randomized scenes (first N)")
    ap.add_argument("--heldout", type=int, default=0, help="held-out scenes (spread over the family)")
    ap.add_argument("--old", type=int, default=0, help="scenes of each old difficulty (first N)")
    ap.add_argument("--n-candidates-new", type=int, default=None)
    ap.add_argument("--profile", action="store_true")
    a = ap.parse_args(argv)
    import vision.corner as new
    kw_new = {} if a.n_candidates_new is None else {"n_candidates": a.n_candidates_new}
    with tempfile.TemporaryDirectory() as tmp:
        old = old_package(a.ref, Path(tmp))
        fams = families(a)
        work = []
        for fam in fams:
            models = []
            for t in fam.teach:
                img = cv2.imread(t.path, cv2.IMREAD_UNCHANGED)
                models.append(tuple(m.teach_corner(img, t.corner_xy, t.shape_roi, t.surface_roi)
                                    for m in (old, new)))
            for path, truth, k in fam.items:
                work.append((fam.name, path, models[k]))
        print(f"load at start {Path('/proc/loadavg').read_text().split()[:3]}", flush=True)
        cpu = {"old": [], "new": []}
        names, differ = [], set()
        prof = cProfile.Profile() if a.profile else None
        for rep in range(a.reps):
            for i, (fam, path, (mo, mn)) in enumerate(work):
                img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
                runs = [("old", old, mo, {}), ("new", new, mn, kw_new)]
                if (i + rep) % 2:
                    runs.reverse()
                got = {}
                for name, mod, model, kw in runs:
                    if prof is not None and name == "new":
                        prof.enable()
                    c0 = time.process_time()
                    got[name] = mod.find_corners(model, img, min_score=0.0, **kw)
                    cpu[name].append((time.process_time() - c0) * 1000.0)
                    if prof is not None and name == "new":
                        prof.disable()
                names.append(fam)
                if answers(got["old"]) != answers(got["new"]):
                    differ.add(i)
                    if rep == 0:
                        print(f"  differs: {fam} {Path(path).name} old {answers(got['old'])} "
                              f"new {answers(got['new'])}", flush=True)
    ab.print_summary(cpu["old"], cpu["new"], names, len(work), a.reps, differ)
    print(f"load at end {Path('/proc/loadavg').read_text().split()[:3]}")
    if prof is not None:
        pstats.Stats(prof).sort_stats("tottime").print_stats(30)
        pstats.Stats(prof).sort_stats("cumulative").print_stats(40)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
