"""Drip-chamber locator and layer judges on rendered scenes (issue 4).

    .venv/bin/python -m benchmarks.bench_drip [--quick] [--n N] [--seed S]

Per lighting level (low, medium, intense) on N rendered 2592x1944 scenes
(1-8 parts, random density): the paper's Table 2 layout (confusion of actual
vs predicted layer, recall, precision, F-measure with alpha = 0.8 as Eq. 15,
FPS) for the paper's judge (Eqs. 9-13) and ours (intersection) side by side,
both on the same located parts in the same run; plus the share of parts found
(grasp within 20 px and angle within 10 deg), grasp-point and angle errors.
Writes the "drip" section of docs/BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import numpy as np

from benchmarks.report import machine_line, write_section
from mocks.drip_scene import random_drip_scene, render_drip_scene, teach_scene, truth
from vision.drip import teach_drip
from vision.drip.judge import judge_intersection, judge_paper
from vision.drip.locate import locate_drip

ALPHA = 0.8
LIGHTS = ("low", "medium", "intense")


def f_measure(p: float, r: float, alpha: float = ALPHA) -> float:
    """Eq. 15: (1 + alpha) P R / (alpha P + R)."""
    den = alpha * p + r
    return (1 + alpha) * p * r / den if den > 0 else 0.0


def _assign(parts, tr):
    """Greedy nearest assignment of detections to truth (within 20 px, 10 deg)."""
    pairs = []
    for ti, t in enumerate(tr):
        for di, p in enumerate(parts):
            d = math.hypot(p.x - t["x"], p.y - t["y"])
            a = abs((p.angle_deg - t["angle_deg"] + 180) % 360 - 180)
            if d <= 20 and a <= 10:
                pairs.append((d, ti, di, a))
    pairs.sort()
    used_t, used_d, out = set(), set(), []
    for d, ti, di, a in pairs:
        if ti in used_t or di in used_d:
            continue
        used_t.add(ti)
        used_d.add(di)
        out.append((ti, di, d, a))
    return out


def run(n_per_light: int, seed: int):
    ts = teach_scene(0.0)
    model = teach_drip(render_drip_scene(ts), (ts.parts[0].x_px, ts.parts[0].y_px), 0.0)
    rng = np.random.default_rng(seed)
    res = {}
    for light in LIGHTS:
        conf = {j: dict(tp=0, fp=0, fn=0, tn=0) for j in ("intersection", "paper")}
        t_loc, t_int, t_pap, c_loc = [], [], [], []
        n_truth = found = false_det = 0
        missed = {"upper": 0, "lower": 0}
        gerr, aerr = [], []
        for _ in range(n_per_light):
            sc = random_drip_scene(rng, lighting=light)
            img = render_drip_scene(sc)
            tr = truth(sc)
            c0 = time.process_time()
            t0 = time.perf_counter()
            matches, flags, pyr = locate_drip(model, img)
            t1 = time.perf_counter()
            li, _, _ = judge_intersection(model, matches) if matches else ([], [], [])
            t2 = time.perf_counter()
            c_loc.append(time.process_time() - c0)
            lp, _, _ = judge_paper(model, matches, pyr) if matches else ([], [], [])
            t3 = time.perf_counter()
            t_loc.append(t1 - t0)
            t_int.append(t2 - t1)
            t_pap.append(t3 - t2)

            class _P:  # a light view of a match for the assignment
                def __init__(self, m):
                    self.x, self.y, self.angle_deg = m.x, m.y, m.angle_deg
            asg = _assign([_P(m) for m in matches], tr)
            n_truth += len(tr)
            found += len(asg)
            false_det += len(matches) - len(asg)
            got = {ti for ti, _, _, _ in asg}
            for ti, t in enumerate(tr):
                if ti not in got:
                    missed[t["layer"]] += 1
            for ti, di, d, a in asg:
                gerr.append(d)
                aerr.append(a)
                act = tr[ti]["layer"]
                for j, layers in (("intersection", li), ("paper", lp)):
                    pred = layers[di]
                    key = {("upper", "upper"): "tp", ("upper", "lower"): "fp",
                           ("lower", "upper"): "fn", ("lower", "lower"): "tn"}[(pred, act)]
                    conf[j][key] += 1
        res[light] = dict(conf=conf, t_loc=np.array(t_loc), t_int=np.array(t_int),
                          c_loc=np.array(c_loc),
                          t_pap=np.array(t_pap), n_truth=n_truth, found=found,
                          false_det=false_det, missed=missed, gerr=np.array(gerr),
                          aerr=np.array(aerr), n_img=n_per_light)
        print(f"{light}: {n_per_light} images done", file=sys.stderr)
    return res


def _metrics(c):
    tp, fp, fn = c["tp"], c["fp"], c["fn"]
    r = tp / (tp + fn) if tp + fn else 0.0
    p = tp / (tp + fp) if tp + fp else 0.0
    return r, p, f_measure(p, r)


def report(res, cmd: str, load=None) -> str:
    ld = (f"; load average (1 min) {load[0]:.1f} at the start, {load[1]:.1f} at the end on "
          f"{os.cpu_count()} cores: other jobs shared the machine, so FPS and ms are pessimistic"
          if load else "")
    L = ["## Drip-chamber locator and layer judge (issue 4)", "",
         f"Machine: {machine_line()}{ld}.", "",
         f"Command: `{cmd}`", "",
         "Scenes: mocks/drip_scene.py, 2592x1944 BGR, 1-8 parts, random density, bending "
         "ends and chamber bend, scale +-4 %, noise 1.5-4 grey levels.  Template taught "
         "once from a rendered single part.  Both judges see the same located parts "
         "(counts are over parts found; missed parts are listed separately).  FPS = "
         "1 / mean(locate + judge) wall time in one process; \"by CPU time\" uses the "
         "process's CPU time instead (less sensitive to other jobs on the machine, "
         "though still slowed by them).", "",
         "### Table 2 layout (rows: actual layer; columns: predicted)", "",
         "| lighting | actual | ours: upper | ours: lower | paper: upper | paper: lower |",
         "|---|---|---|---|---|---|"]
    for light, r in res.items():
        ci, cp = r["conf"]["intersection"], r["conf"]["paper"]
        L.append(f"| {light} | upper | {ci['tp']} | {ci['fn']} | {cp['tp']} | {cp['fn']} |")
        L.append(f"| | lower | {ci['fp']} | {ci['tn']} | {cp['fp']} | {cp['tn']} |")
        ri, pi, fi = _metrics(ci)
        rp, pp, fp_ = _metrics(cp)
        fps_i = 1.0 / float(np.mean(r["t_loc"] + r["t_int"]))
        fps_p = 1.0 / float(np.mean(r["t_loc"] + r["t_pap"]))
        L.append(f"| | recall | {ri * 100:.2f} % | | {rp * 100:.2f} % | |")
        L.append(f"| | precision | {pi * 100:.2f} % | | {pp * 100:.2f} % | |")
        L.append(f"| | F-measure (alpha 0.8) | {fi * 100:.2f} % | | {fp_ * 100:.2f} % | |")
        L.append(f"| | FPS | {fps_i:.1f} | | {fps_p:.1f} | |")
        L.append(f"| | FPS by CPU time (locate + ours) | {1.0 / float(np.mean(r['c_loc'])):.1f} "
                 "| | | |")
    L += ["", "### Location", "",
          "| lighting | images | parts | found (20 px, 10 deg) | missed upper / lower | "
          "false detections | grasp err median / p95 (px) | angle err median / p95 (deg) | "
          "ms per image median / p95 (locate + ours) |", "|---|---|---|---|---|---|---|---|---|"]
    for light, r in res.items():
        ms = (r["t_loc"] + r["t_int"]) * 1000
        g, a = r["gerr"], r["aerr"]
        L.append(f"| {light} | {r['n_img']} | {r['n_truth']} | "
                 f"{r['found'] / max(1, r['n_truth']) * 100:.2f} % | "
                 f"{r['missed']['upper']} / {r['missed']['lower']} | {r['false_det']} | "
                 f"{np.median(g):.2f} / {np.percentile(g, 95):.2f} | "
                 f"{np.median(a):.2f} / {np.percentile(a, 95):.2f} | "
                 f"{np.median(ms):.0f} / {np.percentile(ms, 95):.0f} |")
    L += ["", "Targets (issue 4): >= 20 images/s; precision of upper >= 99.5 % and recall "
          ">= 99 % at every lighting level; found >= 98 %; median grasp error <= 2 px; "
          "median angle error <= 1 deg.  The default judge is the one with the higher "
          "precision, then F-measure, here (see docs/DRIP.md)."]
    return "\n".join(L)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="30 images per lighting level")
    ap.add_argument("--n", type=int, default=None, help="images per lighting level (default 300)")
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument("--no-write", action="store_true", help="print only")
    args = ap.parse_args(argv)
    n = args.n or (30 if args.quick else 300)
    cmd = ".venv/bin/python -m benchmarks.bench_drip" + (" --quick" if args.quick else "") + \
        (f" --n {args.n}" if args.n else "") + (f" --seed {args.seed}" if args.seed != 2024 else "")
    load0 = os.getloadavg()[0]
    res = run(n, args.seed)
    md = report(res, cmd, (load0, os.getloadavg()[0]))
    print(md)
    if not args.no_write:
        write_section("drip", md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
