"""A/B of two versions of vision/drip on the same six-part scenes, interleaved in one process.

    .venv/bin/python -m benchmarks.bench_drip_ab [--ref HEAD] [--reps 2]
        [--validation-dir /work/shared/data/validation/drip]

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
"""

from __future__ import annotations

import argparse
import importlib
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.bench_drip import LIGHTS, design_teach_scene, load_validation, read_image
from mocks.drip_heldout import (heldout_scene, heldout_teach_scene, heldout_truth,
                                random_heldout_design, render_heldout)
from mocks.drip_part import random_design
from mocks.drip_scene import family_scene, random_drip_scene, render_drip_scene, teach_scene

ROOT = Path(__file__).resolve().parents[1]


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
    pkg = where / "vision_old"
    pkg.mkdir(parents=True)
    arc = subprocess.run(["git", "-C", str(ROOT), "archive", ref, "vision/drip"],
                         check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(pkg), "--strip-components=1"], input=arc, check=True)
    (pkg / "__init__.py").write_text("")
    for f in (pkg / "drip").glob("*.py"):
        f.write_text(f.read_text("utf-8").replace("vision.drip", "vision_old.drip"), "utf-8")
    sys.path.insert(0, str(where))
    return importlib.import_module("vision_old.drip")


def answers(res):
    return [(p.x, p.y, p.angle_deg, p.layer, p.score, p.overlap_score, p.scrap, p.reason,
             p.bend_deg) for p in res.parts]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ref", default="HEAD", help="git ref of the old version (HEAD)")
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--validation-dir", type=Path, default=None)
    a = ap.parse_args(argv)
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
                    c0 = time.process_time()
                    got[name] = mod.judge_drip(model, img)
                    cpu[name].append((time.process_time() - c0) * 1000.0)
                fams.append(fam)
                if answers(got["old"]) != answers(got["new"]):
                    differ.add(i)
    o, n, f = np.array(cpu["old"]), np.array(cpu["new"]), np.array(fams)
    print(f"{len(sc)} scenes x {a.reps}; scenes whose answers differ in any bit: "
          f"{len(differ)} {sorted(differ)}")
    print(f"CPU ms median old {np.median(o):.1f} new {np.median(n):.1f}; mean old {o.mean():.1f} "
          f"new {n.mean():.1f}; median of new/old per scene {np.median(n / o):.3f}")
    for fam in dict.fromkeys(fams):
        s = f == fam
        print(f"  {fam}: old {np.median(o[s]):.1f} new {np.median(n[s]):.1f} ms")
    print(f"load at end {Path('/proc/loadavg').read_text().split()[:3]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
