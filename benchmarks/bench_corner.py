"""Corner-matcher benchmark: the hybrid matcher against shape alone, NCC and LINE-2D.

    .venv/bin/python -m benchmarks.bench_corner [--quick] [--no-linemod]
        [--validation-dir DIR] [--families easy,medium,hard,random,heldout,validation]

Families (benchmarks/corner_families.py): the first benchmark's rendered easy / medium /
hard scenes, the randomized family (mocks/dp_family.py: background, films, contrast sign,
lighting and noise new in every scene, taught from 4 teaching scenes with the issue's
400x400 / 160x160 ROIs), the held-out family (mocks/dp_heldout.py: physics of its own,
real-image textures, one teaching image per camera; written before the matcher was run
on it and never tuned against: the honest estimate of unseen performance), and a
validation folder named on the command line (its own
truth.json and teach ROIs).  The hybrid is taught and run through the command line
(``cellctl vision teach-corner`` / ``find-corner --json``, in this process), so its
``ms`` is what find-corner reports; the shape-alone peer is the same model with
``lambda_=1``.  Top-1 answer per image; right = within 30 px of the truth; precision,
recall and F1 over thresholds 0.05..0.95; localizing error capped at 30 px (a positive
with no answer at the threshold counts 30 px).  Results go to docs/BENCHMARKS.md
(section "corner") and the F1 curves to docs/img/corner_prf.png.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from benchmarks import corner_families as cf
from benchmarks.corner_peers import NccPeer, linemod
from benchmarks.corner_real import external_md, run_external, run_external_corner
from benchmarks.report import ROOT, machine_line, write_section
from vision.corner import DEFAULT_MIN_SCORE, find_corner

THRESHOLDS = np.round(np.arange(0.05, 0.951, 0.05), 2)
RIGHT_PX = 30.0
PEER_THRESHOLD = 0.70
EXTERNAL = ROOT / "tests" / "data" / "external"   # in the repository (issue 16 item 5)
IMG_DIR = ROOT / "docs" / "img"
ANGLES = np.arange(-10, 10.01, 2.0)
METHODS = ("hybrid", "shape", "ncc", "line2d")


def _cli(argv):
    """Run ``cellctl`` in this process; (exit code, stdout)."""
    from controller.cli import main
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = main(argv)
    return rc, out.getvalue()


def _teach_cli(t: cf.Teach, model_path: str, every_edge: bool = False) -> dict | None:
    """teach-corner's JSON report, or None where it refused the image (no two arms found:
    it then writes no model and says so on one line)."""
    if os.path.exists(model_path):
        os.remove(model_path)
    rc, out = _cli(["vision", "teach-corner", t.path, "--corner", f"{t.corner_xy[0]},{t.corner_xy[1]}",
                    "--shape-roi", ",".join(str(v) for v in t.shape_roi),
                    "--surface-roi", ",".join(str(v) for v in t.surface_roi), "-o", model_path, "--json"]
                   + (["--every-edge"] if every_edge else []))
    if rc != 0:
        if not every_edge and not os.path.exists(model_path):
            return None
        raise RuntimeError(f"teach-corner failed on {t.path} (exit {rc})")
    return json.loads(out.strip().splitlines()[-1])


def _find_cli(model_path: str, paths) -> list[dict]:
    _, out = _cli(["vision", "find-corner", model_path, *paths, "--min-score", "0", "--json"])
    return [json.loads(x) for x in out.strip().splitlines()]


def run_family(fam: cf.Family, use_linemod: bool, tmpdir: str):
    """{method: [(is_positive, score, err_px, angle_err_deg, ms)]} and the teach reports."""
    from vision.model_io import load_corner_model
    per = {m: [] for m in METHODS}
    teach_info = []
    for ti, t in enumerate(fam.teach):
        items = [(p, truth) for p, truth, k in fam.items if k == ti]
        if not items:
            continue
        mpath = os.path.join(tmpdir, f"{fam.name}_{ti}.npz")
        info = _teach_cli(t, mpath)
        paths = [p for p, _ in items]
        if info is None:
            # teach-corner refused the image (no two arms): the hybrid has no model and answers
            # nothing on that camera; the shape-alone peer gets the every-edge model, as a user
            # of a plain shape matcher would teach it
            teach_info.append({"refused": True})
            _teach_cli(t, mpath, every_edge=True)
            found = [{"found": False, "x": None, "y": None, "angle_deg": None, "score": None,
                      "ms": math.nan} for _ in paths]
        else:
            teach_info.append(info)
            found = _find_cli(mpath, paths)
        model = load_corner_model(mpath)
        train = cv2.imread(t.path, cv2.IMREAD_GRAYSCALE)
        ncc = NccPeer(train, t.corner_xy, t.shape_roi, ANGLES)
        lm = linemod(train, t.corner_xy, t.shape_roi, ANGLES, paths, tmpdir) if use_linemod else None
        for k, ((path, truth), rec) in enumerate(zip(items, found)):
            img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
            outs = {"hybrid": (rec["x"] if rec["found"] else math.nan, rec["y"] if rec["found"] else math.nan,
                               rec["angle_deg"] or 0.0, rec["score"] or 0.0,
                               math.nan if rec["ms"] is None else rec["ms"])}
            t0 = time.perf_counter()
            m = find_corner(model, img, min_score=0, lambda_=1.0)
            outs["shape"] = (m.x, m.y, m.angle_deg, m.score, (time.perf_counter() - t0) * 1e3) if m else \
                (math.nan, math.nan, 0.0, 0.0, (time.perf_counter() - t0) * 1e3)
            gray = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
            t0 = time.perf_counter()
            x, y, a, s = ncc.find(gray)
            outs["ncc"] = (x, y, a, s, (time.perf_counter() - t0) * 1e3)
            if lm is not None:
                q = lm[k]
                outs["line2d"] = (q["x"], q["y"], q["angle_deg"], q["score"], q["ms"])
            for name, (x, y, a, s, ms) in outs.items():
                e = cf.position_error_px(x, y, truth)
                da = cf.angle_error_deg(a, truth[2]) if truth is not None else math.nan
                per[name].append((truth is not None, float(s), e, da, float(ms)))
    return {k: v for k, v in per.items() if v}, teach_info


def metrics(rows, threshold: float) -> dict:
    """Detection and localizing figures of one method's rows at one threshold."""
    n_pos = sum(1 for r in rows if r[0])
    right = [r for r in rows if r[0] and r[1] >= threshold and r[2] <= RIGHT_PX]
    det = [r for r in rows if r[1] >= threshold]
    tp, fp = len(right), len(det) - len(right)
    prec = tp / (tp + fp) if tp + fp else 1.0
    rec = tp / n_pos if n_pos else 0.0
    f1 = 2 * prec * rec / (prec + rec) if prec + rec else 0.0
    capped = [min(r[2], RIGHT_PX) if r[1] >= threshold else RIGHT_PX for r in rows if r[0]]
    return {"f1": f1, "p": prec, "r": rec, "capped": float(np.mean(capped)) if capped else math.nan,
            "err": float(np.median([r[2] for r in right])) if right else math.nan,
            "ang": float(np.median([r[3] for r in right])) if right else math.nan}


def curve(rows):
    return [(float(t), metrics(rows, float(t))["f1"]) for t in THRESHOLDS]


def _family_md(name, per, n_pos, n_neg, teach_info):
    lines = [f"### {name} ({n_pos} positives, {n_neg} negatives)", ""]
    if teach_info:
        lines += ["Taught: " + "; ".join(
            "refused by teach-corner (no two arms; nothing found on this camera)" if i.get("refused") else
            f"{i.get('points', '?')} points" + (f", arms {i['arm_px'][0]:.0f} / {i['arm_px'][1]:.0f} px at "
                                                f"{i['arm_angle_deg']:.2f} deg" if i.get("arm_px") else "")
            for i in teach_info), ""]
    lines += ["| method | threshold | F1 | P | R | best F1 (at) | mean err capped 30 px | "
              "top-1 mean err capped | median err (right) px | median angle err (right) deg | "
              "ms median | ms p95 |", "|---|" + "---|" * 11]
    for m, rows in per.items():
        thr = DEFAULT_MIN_SCORE if m == "hybrid" else PEER_THRESHOLD
        d = metrics(rows, thr)
        cv = curve(rows)
        bt, bf = max(cv, key=lambda c: (c[1], -abs(c[0] - thr)))
        top1 = np.mean([min(r[2], RIGHT_PX) for r in rows if r[0]]) if n_pos else math.nan
        ms = [r[4] for r in rows if math.isfinite(r[4])] or [math.nan]
        lines.append(f"| {m} | {thr:.2f} | {d['f1']:.3f} | {d['p']:.3f} | {d['r']:.3f} | {bf:.3f} ({bt:.2f}) | "
                     f"{d['capped']:.2f} | {top1:.2f} | {d['err']:.2f} | {d['ang']:.3f} | "
                     f"{np.median(ms):.0f} | {np.percentile(ms, 95):.0f} |")
    lines += ["", "F1 against the threshold:", "",
              "| method | " + " | ".join(f"{t:.2f}" for t in THRESHOLDS[5:19:1]) + " |",
              "|---|" + "---|" * len(THRESHOLDS[5:19])]
    for m, rows in per.items():
        cv = dict(curve(rows))
        lines.append(f"| {m} | " + " | ".join(f"{cv[float(t)]:.2f}" for t in THRESHOLDS[5:19]) + " |")
    return lines + [""]


def _plots(results):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    IMG_DIR.mkdir(parents=True, exist_ok=True)
    n = len(results)
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 3.0), dpi=80, squeeze=False)
    for ax, (fam, (per, *_)) in zip(axes[0], results.items()):
        for m, rows in per.items():
            cv = curve(rows)
            ax.plot([c[0] for c in cv], [c[1] for c in cv], label=m)
        ax.axvline(DEFAULT_MIN_SCORE, color="k", lw=0.6, ls=":")
        ax.set_title(fam)
        ax.set_xlabel("threshold")
        ax.set_ylim(0, 1.02)
    axes[0][0].set_ylabel("F1")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(IMG_DIR / "corner_prf.png")
    plt.close(fig)


def run_timing(fam: cf.Family, tmpdir: str, n: int = 12) -> dict:
    """find-corner's ms at the default threshold and at 0 (the benchmark's curves), and CPU
    ms, on the first ``n`` scenes of the family (one process; teaching not timed)."""
    from vision.corner import find_corners
    from vision.model_io import load_corner_model
    mpath = os.path.join(tmpdir, "timing.npz")
    next(t for t in fam.teach if _teach_cli(t, mpath) is not None)   # the first one it takes
    model = load_corner_model(mpath)
    imgs = [cv2.imread(p, cv2.IMREAD_UNCHANGED) for p, _, _ in fam.items[:n]]
    find_corners(model, imgs[0])  # warm-up
    out = {}
    for name, ms_ in (("default", DEFAULT_MIN_SCORE), ("0", 0.0)):
        wall, cpu = [], []
        for img in imgs:
            t0, c0 = time.perf_counter(), time.process_time()
            find_corners(model, img, min_score=ms_)
            wall.append((time.perf_counter() - t0) * 1e3)
            cpu.append((time.process_time() - c0) * 1e3)
        out[name] = (float(np.median(wall)), float(np.percentile(wall, 95)), float(np.median(cpu)))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer scenes: 20+8 per old difficulty, 60+20 random, 40+12 held-out")
    ap.add_argument("--no-linemod", action="store_true")
    ap.add_argument("--families", default="easy,medium,hard,random,heldout,validation")
    ap.add_argument("--validation-dir", default=None, help="folder with truth.json (the validation family)")
    ap.add_argument("--external-dir", default=str(EXTERNAL),
                    help="the real images (shape_based_matching/, fastest_image_pattern_matching/)")
    ap.add_argument("--positives", type=int, default=None, help="positives per old difficulty (default 200)")
    ap.add_argument("--negatives", type=int, default=None, help="negatives per old difficulty (default 40)")
    ap.add_argument("--random-positives", type=int, default=None, help="default 300")
    ap.add_argument("--random-negatives", type=int, default=None, help="default 100")
    ap.add_argument("--heldout-positives", type=int, default=None, help="default 160")
    ap.add_argument("--heldout-negatives", type=int, default=None, help="default 48")
    ap.add_argument("--no-write", action="store_true", help="print only, leave docs/ alone")
    args = ap.parse_args(argv)
    wanted = [f.strip() for f in args.families.split(",") if f.strip()]
    n_pos, n_neg = (20, 8) if args.quick else (200, 40)
    n_pos, n_neg = args.positives or n_pos, args.negatives or n_neg
    r_pos, r_neg = (60, 20) if args.quick else (300, 100)
    r_pos, r_neg = args.random_positives or r_pos, args.random_negatives or r_neg
    h_pos, h_neg = (40, 12) if args.quick else (160, 48)
    h_pos, h_neg = args.heldout_positives or h_pos, args.heldout_negatives or h_neg
    fams = []
    if any(f in cf.OLD for f in wanted):
        fams += [f for f in cf.old_families(n_pos, n_neg) if f.name in wanted]
    if "random" in wanted:
        fams.append(cf.random_family(r_pos, r_neg))
    if "heldout" in wanted:
        fams.append(cf.heldout_family(h_pos, h_neg))
    if "validation" in wanted and args.validation_dir:
        fams.append(cf.validation_family(args.validation_dir))
    results = {}
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmpdir:
        for fam in fams:
            per, info = run_family(fam, not args.no_linemod, tmpdir)
            results[fam.name] = (per, fam.n_pos, len(fam.items) - fam.n_pos, info)
            print("\n".join(_family_md(fam.name, per, *results[fam.name][1:])), flush=True)
        timing = {f.name: run_timing(f, tmpdir) for f in fams if f.name in ("random", "heldout", "validation")}
    ext_dir = Path(args.external_dir)
    ext, ext2 = run_external(ext_dir), run_external_corner(ext_dir)
    load = os.getloadavg()[0]
    cmd = "python -m benchmarks.bench_corner " + " ".join(argv if argv is not None else sys.argv[1:])
    lines = [f"Machine: {machine_line()}; load average at the end {load:.1f} (shared machine: "
             "wall-clock figures are pessimistic, CPU ms are given with the timing)", "",
             f"Command: `.venv/bin/{cmd.strip()}` ({(time.perf_counter() - t_start) / 60:.0f} min)", "",
             f"Default operating point of the hybrid: min score {DEFAULT_MIN_SCORE}; the peers at "
             f"{PEER_THRESHOLD} (their own score scales); best F1 over thresholds 0.05..0.95 for all.  "
             "Top-1 per image, right within 30 px; mean error capped at 30 px over the positives "
             "(no answer at the threshold = 30 px); 'top-1' = the same without the threshold.", ""]
    for name, (per, npos, nneg, info) in results.items():
        lines += _family_md(name, per, npos, nneg, info)
    if timing:
        lines += ["### Speed of find-corner (2592x1944, +-10 deg; the first 12 scenes of the family)", "",
                  "| family | min score | wall ms median | wall ms p95 | CPU ms median |", "|---|---|---|---|---|"]
        for fname, t in timing.items():
            for k, (a, b, c) in t.items():
                lines.append(f"| {fname} | {DEFAULT_MIN_SCORE if k == 'default' else 0} | {a:.0f} | {b:.0f} | {c:.0f} |")
        lines.append("")
    lines += external_md(ext, ext2) + ["", "![F1 curves](img/corner_prf.png)"]
    md = "## Corner matcher (issue 11)\n\n" + "\n".join(lines)
    print(md)
    if not args.no_write:
        _plots(results)
        write_section("corner", md)
        write_section("corner-timing", "## Corner matcher speed\n\nMeasured with the families: see "
                      "the section \"Corner matcher (issue 11)\", \"Speed of find-corner\".")
    return 0


if __name__ == "__main__":
    sys.exit(main())
