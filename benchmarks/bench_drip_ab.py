"""A/B of two versions of vision/drip on the same six-part scenes, interleaved in one process.

    .venv/bin/python -m benchmarks.bench_drip_ab [--ref HEAD] [--reps 2]
        [--validation-dir /work/shared/data/validation/drip] [--new-cv-threads N]
        [--check-cv-threads N]

The old version is ``git archive REF vision/drip``, unpacked into a temporary folder
as the package ``vision_old.drip`` (its imports renamed); the new one is the working
tree's ``vision.drip``.  Both are taught on the same images and judge the same scenes
(10 of the lighting family, 4 random designs x 3, 3 held-out designs x 3, all with 6
parts, seeds 11-13, plus the validation folder's scenes when named), alternating which
goes first.  Prints the number of scenes whose answers (x, y, angle, layer, score,
overlap score, scrap, reason, bend) differ in any bit, and the CPU ms (process time of
``judge_drip``) of both, per family, with the load average.  CPU times on a shared
machine move by tens of % within minutes: only the paired comparison in one run means
anything.  Writes nothing to docs/.

The thread question: ``--new-cv-threads N`` runs the new version with
``cv2.setNumThreads(N)`` (the old one with OpenCV's default), so the answers of two
thread policies are compared scene by scene; ``--check-cv-threads N`` runs every
OpenCV call of both versions twice, with 1 and with N threads, on copies of the same
arguments, and lists the functions whose outputs differ in any bit (slow; CPU times
meaningless then; the scene renderer's in-place ``add``/``max`` (dst aliased to a source)
and ``randn`` (the generator advances) are flagged by the double call itself).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks import ab
from benchmarks.bench_drip import LIGHTS, design_teach_scene, load_validation, read_image
from mocks.drip_heldout import (heldout_scene, heldout_teach_scene, heldout_truth,
                                random_heldout_design, render_heldout)
from mocks.drip_part import random_design
from mocks.drip_scene import family_scene, random_drip_scene, render_drip_scene, teach_scene



def scenes(validation_dir: Path | None):
    """teaches {key: (image, grasp, angle_deg)}, scenes [(family, key, image)]."""
    teaches, out = {}, []
    rng = np.random.default_rng(11)
    ts = teach_scene(0.0)
    teaches["lighting"] = (render_drip_scene(ts), (ts.parts[0].x_px, ts.parts[0].y_px), 0.0)
    for i in range(10):
        out.append(("lighting", "lighting",
                    render_drip_scene(random_drip_scene(rng, n_parts=6, lighting=LIGHTS[i % 3]))))
    rng = np.random.default_rng(12)
    for k in range(4):
        design = random_design(rng)
        tsd, t = design_teach_scene(rng, design)
        teaches[f"random{k}"] = (render_drip_scene(tsd), (t["x"], t["y"]), t["angle_deg"])
        for s in range(3):
            out.append(("random", f"random{k}",
                        render_drip_scene(family_scene(rng, design, LIGHTS[s % 3], n_parts=6))))
    rng = np.random.default_rng(13)
    for k in range(3):
        d = random_heldout_design(rng)
        tsh = heldout_teach_scene(rng, d)
        t = heldout_truth(tsh)[0]
        teaches[f"heldout{k}"] = (render_heldout(tsh), (t["x"], t["y"]), t["angle_deg"])
        for s in range(3):
            out.append(("heldout", f"heldout{k}",
                        render_heldout(heldout_scene(rng, d, LIGHTS[s % 3], n_parts=6))))
    if validation_dir is not None:
        train, vs = load_validation(validation_dir)
        teaches["validation"] = (read_image(validation_dir / train["image"]),
                                 tuple(train["grasp"]), float(train["angle_deg"]))
        out += [("validation", "validation", read_image(validation_dir / n)) for n, _, _ in vs]
    return teaches, out


def old_package(ref: str, where: Path):
    """``vision_old.drip`` from ``git archive ref vision/drip``."""
    return ab.old_package(ref, where, ["vision/drip"], ["drip"], "drip")


def answers(res):
    return [(p.x, p.y, p.angle_deg, p.layer, p.score, p.overlap_score, p.scrap, p.reason,
             p.bend_deg) for p in res.parts]


def check_cv_threads(n_threads: int):
    """Wrap every cv2 function so that each call runs with 1 and with ``n_threads``
    threads on copies of its arguments; returns {name: calls} and {name: calls that
    differ} (filled as the judge runs)."""
    import collections

    import cv2
    calls, differ = collections.Counter(), collections.Counter()

    def copy(a):
        return a.copy() if isinstance(a, np.ndarray) else [copy(x) for x in a] \
            if isinstance(a, list) else a

    def same(a, b):
        if isinstance(a, np.ndarray):
            return isinstance(b, np.ndarray) and a.shape == b.shape and \
                np.array_equal(a, b, equal_nan=a.dtype.kind == "f")
        if isinstance(a, (tuple, list)):
            return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
        return a == b or (a != a and b != b)

    skip = {"setNumThreads", "getNumThreads"}
    for name in dir(cv2):
        f = getattr(cv2, name)
        if not name[0].isalpha() or name in skip or not callable(f) or isinstance(f, type):
            continue

        def wrapped(*a, _f=f, _name=name, **k):
            a1, k1 = copy(list(a)), {x: copy(y) for x, y in k.items()}
            cv2.setNumThreads(n_threads)
            r_n = _f(*a, **k)
            cv2.setNumThreads(1)
            r_1 = _f(*a1, **k1)
            cv2.setNumThreads(n_threads)
            calls[_name] += 1
            if not same(r_n, r_1) or not same(list(a), a1):
                differ[_name] += 1
            return r_n
        setattr(cv2, name, wrapped)
    return calls, differ


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ref", default="HEAD", help="git ref of the old version (HEAD)")
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--validation-dir", type=Path, default=None)
    ap.add_argument("--new-cv-threads", type=int, default=None,
                    help="cv2.setNumThreads for the new version's calls (old: the default)")
    ap.add_argument("--check-cv-threads", type=int, default=None, metavar="N",
                    help="run every cv2 call with 1 and N threads; list those that differ")
    a = ap.parse_args(argv)
    import cv2
    cv_default = cv2.getNumThreads()
    checked = check_cv_threads(a.check_cv_threads) if a.check_cv_threads else None
    import vision.drip as new
    with tempfile.TemporaryDirectory() as tmp:
        old = old_package(a.ref, Path(tmp))
        teaches, sc = scenes(a.validation_dir)
        models = {k: (old.teach_drip(*v), new.teach_drip(*v)) for k, v in teaches.items()}
        print(f"load at start {Path('/proc/loadavg').read_text().split()[:3]}")
        cpu = {"old": [], "new": []}
        fams, differ = [], set()
        for rep in range(a.reps):
            for i, (fam, key, img) in enumerate(sc):
                runs = [("old", old, models[key][0]), ("new", new, models[key][1])]
                if (i + rep) % 2:
                    runs.reverse()
                got = {}
                for name, mod, model in runs:
                    if a.new_cv_threads is not None and checked is None:
                        cv2.setNumThreads(a.new_cv_threads if name == "new" else cv_default)
                    c0 = time.process_time()
                    got[name] = mod.judge_drip(model, img)
                    cpu[name].append((time.process_time() - c0) * 1000.0)
                fams.append(fam)
                if answers(got["old"]) != answers(got["new"]):
                    differ.add(i)
    ab.print_summary(cpu["old"], cpu["new"], fams, len(sc), a.reps, differ)
    if a.new_cv_threads is not None:
        print(f"OpenCV threads: old {cv_default}, new {a.new_cv_threads}")
    if checked is not None:
        calls, differ = checked
        print(f"cv2 calls run with 1 and {a.check_cv_threads} threads: {sum(calls.values())} "
              f"({len(calls)} functions: {', '.join(sorted(calls))}); outputs that differ: "
              f"{dict(differ) or 'none'}")
    print(f"load at end {Path('/proc/loadavg').read_text().split()[:3]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
