"""Drip-chamber locator and layer judges, scored on three families of scenes (issue 15).

    .venv/bin/python -m benchmarks.bench_drip [--quick] [--family lighting,random,validation]
        [--n N] [--designs K] [--scenes S] [--seed SEED]
        [--validation-dir /work/shared/data/validation/drip] [--no-write]

Families, each taught and judged through the CLI's path (``teach_drip`` on one
image of one part with its grasp point and angle, ``judge_drip`` on every scene):

* ``lighting``: the renderer's default design (the simulated cell's part), N scenes
  per lighting level (low / medium / intense), 1-8 parts, taught once: the
  figures of issue 4.
* ``random``: K designs drawn by :func:`mocks.drip_part.random_design` (chamber
  outlines, size ratio 1.1-1.5, neck, collar, tubes, walls, translucency, inner
  structure, blur beneath), each taught on one part of its own and judged on S
  scenes of that design (1-6 parts, lighting levels in turn with randomized
  backlight and ambient light, up to half a chamber hidden, a few parts cut by
  the frame border or bent to scrap).
* ``heldout``: K designs of another supplier drawn by
  :func:`mocks.drip_heldout.random_heldout_design` (a second, independently written
  generator: swept bodies, hollow-cylinder transmission, drip spike / filter /
  meniscus / ring, haze and a refracted sharp share beneath, non-uniform aged
  backlight, cool ambient light, pillbox defocus, Bayer demosaicing, gamma, JPEG,
  parts cut by the border), each taught on one part of its own and judged on S
  scenes (1-6 parts).  Nothing in vision/ was developed on it: its figures are the
  estimate of performance on unseen parts.
* ``validation``: a folder named on the command line holding ``truth.json``, a
  training image and scenes (an independent generator's parts; nothing in the
  repo reads it by default).

Scoring (the validation README's rule): a part is found when an answer lies
within 20 px and 10 deg of its grasp point and axis (one answer per part,
nearest first); upper precision and recall over the found parts plus every
extra answer offered as upper.  An answer "offered as upper" is layer upper and
not scrap (what :func:`vision.drip.pick_order` would pick).  Parts cut by the
border or bent to scrap are scored apart: reported (an answer within 30 px,
scrap) or offered for picking (an error, counted as a false upper).  Both judges
see the same located parts in the same run; ``ms`` is the CPU time of
``judge_drip`` with our judge (locate + judge), the paper's judge's own time is
added to the same locate.  Writes the "drip" section of docs/BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from benchmarks.report import machine_line, write_section
from cellctl.errors import CellError
from mocks.drip_heldout import (heldout_scene, heldout_teach_scene, heldout_truth,
                                random_heldout_design, render_heldout)
from mocks.drip_part import DripPartSpec, random_design, random_part_shape
from mocks.drip_scene import (family_scene, random_drip_scene, random_lighting,
                              render_drip_scene, teach_scene, truth)
from vision.drip import judge_drip, teach_drip
from vision.drip.api import rejudge

ALPHA = 0.8
LIGHTS = ("low", "medium", "intense")
JUDGES = ("ours", "paper")


def f_measure(p: float, r: float, alpha: float = ALPHA) -> float:
    """Eq. 15: (1 + alpha) P R / (alpha P + R)."""
    den = alpha * p + r
    return (1 + alpha) * p * r / den if den > 0 else 0.0


def assign(parts, tr, max_px: float = 20.0, max_deg: float = 10.0):
    """Greedy nearest assignment of answers to truth (within ``max_px`` and ``max_deg``).

    parts : objects with x, y, angle_deg; tr : dicts with x, y, angle_deg.
    Returns [(truth index, answer index, distance px, angle error deg)].
    """
    pairs = []
    for ti, t in enumerate(tr):
        for di, p in enumerate(parts):
            d = math.hypot(p.x - t["x"], p.y - t["y"])
            a = abs((p.angle_deg - t["angle_deg"] + 180) % 360 - 180)
            if d <= max_px and a <= max_deg:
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


def judge_image(model, img, tr, lighting: str, n_parts: int | None = None) -> dict:
    """Judge one image with both judges; the record the scoring reads."""
    c0 = time.process_time()
    res = judge_drip(model, img)
    c1 = time.process_time()
    paper = rejudge(model, res, "paper")
    c2 = time.process_time()
    parts = [dict(x=p.x, y=p.y, angle_deg=p.angle_deg, scrap=p.scrap, reason=p.reason,
                  ours=p.layer, paper=q.layer, score=p.score, bend_deg=p.bend_deg,
                  chambers=[float(v) for v in m.chamber_scores],
                  rest=float(m.extra.get("global_score", 0.0)))
             for p, q, m in zip(res.parts, paper.parts, res.matches)]
    return dict(lighting=lighting, truth=tr, parts=parts, cpu_ms=(c1 - c0) * 1000.0,
                paper_ms=(c2 - c1) * 1000.0, wall_ms=res.ms,
                n_parts=len(tr) if n_parts is None else n_parts)


class _P:
    def __init__(self, d):
        self.x, self.y, self.angle_deg = d["x"], d["y"], d["angle_deg"]


def score(records: list[dict]) -> dict:
    """Table-2 confusions for both judges, found share, errors, cut/scrap handling."""
    conf = {j: dict(tp=0, fp=0, fn=0, tn=0, extra=0) for j in JUDGES}
    n = found = false_det = 0
    missed = {"upper": 0, "lower": 0}
    gerr, aerr, cpu, cpu6 = [], [], [], []
    special = dict(n=0, reported=0, offered=0, silent=0)
    for r in records:
        tr, parts = r["truth"], r["parts"]
        cpu.append(r["cpu_ms"])
        if r["n_parts"] == 6:
            cpu6.append(r["cpu_ms"])
        normal = [i for i, t in enumerate(tr) if not t.get("cut") and not t.get("scrap")]
        odd = [i for i, t in enumerate(tr) if t.get("cut") or t.get("scrap")]
        asg = assign([_P(p) for p in parts], [tr[i] for i in normal])
        asg = [(normal[ti], di, d, a) for ti, di, d, a in asg]
        used = {di for _, di, _, _ in asg}
        n += len(normal)
        found += len(asg)
        got = {ti for ti, _, _, _ in asg}
        for i in normal:
            if i not in got:
                missed[tr[i]["layer"]] += 1
        for ti, di, d, a in asg:
            gerr.append(d)
            aerr.append(a)
            act = tr[ti]["layer"]
            for j in JUDGES:
                pred = "upper" if parts[di][j] == "upper" and not parts[di]["scrap"] else "lower"
                key = {("upper", "upper"): "tp", ("upper", "lower"): "fp",
                       ("lower", "upper"): "fn", ("lower", "lower"): "tn"}[(pred, act)]
                conf[j][key] += 1
        # cut or bent parts: reported (scrap answer nearby) or offered (an error)
        for i in odd:
            special["n"] += 1
            near = [di for di, p in enumerate(parts) if di not in used
                    and math.hypot(p["x"] - tr[i]["x"], p["y"] - tr[i]["y"]) <= 30]
            if not near:
                special["silent"] += 1
                continue
            used.update(near)
            if any(parts[di]["scrap"] for di in near):
                special["reported"] += 1
            for j in JUDGES:
                if any(parts[di][j] == "upper" and not parts[di]["scrap"] for di in near):
                    conf[j]["extra"] += 1
                    if j == "ours":
                        special["offered"] += 1
        for di, p in enumerate(parts):
            if di in used:
                continue
            false_det += 1
            for j in JUDGES:
                if p[j] == "upper" and not p["scrap"]:
                    conf[j]["extra"] += 1
    return dict(conf=conf, n=n, found=found, missed=missed, false_det=false_det,
                gerr=np.array(gerr), aerr=np.array(aerr), cpu=np.array(cpu),
                cpu6=np.array(cpu6), special=special, n_img=len(records))


def metrics(c: dict) -> tuple[float, float, float]:
    """(recall, precision, F-measure) of upper; extra upper answers count as false."""
    tp, fp, fn = c["tp"], c["fp"] + c["extra"], c["fn"]
    r = tp / (tp + fn) if tp + fn else 1.0
    p = tp / (tp + fp) if tp + fp else 1.0
    return r, p, f_measure(p, r)


# -- families ------------------------------------------------------------------------
def family_lighting(n_per_light: int, seed: int, log=print):
    ts = teach_scene(0.0)
    model = teach_drip(render_drip_scene(ts), (ts.parts[0].x_px, ts.parts[0].y_px), 0.0)
    rng = np.random.default_rng(seed)
    recs = []
    for light in LIGHTS:
        for _ in range(n_per_light):
            sc = random_drip_scene(rng, lighting=light)
            recs.append(judge_image(model, render_drip_scene(sc), truth(sc), light))
        log(f"lighting {light}: {n_per_light} images")
    return recs


def design_teach_scene(rng: np.random.Generator, design):
    """One straight-ish part of ``design`` alone, at a random angle under medium light:
    (teach scene, its part's truth: what an operator clicks)."""
    angle = float(rng.uniform(-180, 180))
    ts = teach_scene(angle, design=design, **{k: v for k, v in random_lighting(
        rng, "medium").items() if k != "lighting"})
    spec = ts.parts[0]
    random_part_shape(rng, design, spec)
    spec.bend_deg = float(rng.uniform(-1, 1))
    spec.scale = 1.0
    return ts, truth(ts)[0]


def teach_design(rng: np.random.Generator, design):
    """:func:`design_teach_scene` taught from its truth: (model, teach scene)."""
    ts, t = design_teach_scene(rng, design)
    return teach_drip(render_drip_scene(ts), (t["x"], t["y"]), t["angle_deg"]), ts


def iter_random_family(n_designs: int, n_scenes: int, seed: int):
    """Yield (design index, design, model or teach error, scene or None) of the random
    family in order; a design that cannot be taught yields (k, design, error str, None)."""
    rng = np.random.default_rng(seed + 1)
    for k in range(n_designs):
        design = random_design(rng)
        try:
            model, _ = teach_design(rng, design)
        except CellError as exc:   # a design that cannot be taught is a finding, not a crash
            yield k, design, str(exc), None
            for s in range(n_scenes):   # drawn all the same: the scenes must not depend on
                family_scene(rng, design, LIGHTS[s % 3])    # the code under test
            continue
        for s in range(n_scenes):
            yield k, design, model, family_scene(rng, design, LIGHTS[s % 3])


def family_random(n_designs: int, n_scenes: int, seed: int, log=print):
    recs = []
    for k, design, model, sc in iter_random_family(n_designs, n_scenes, seed):
        if sc is None:
            log(f"design {k}: teach failed: {model}")
            recs.append(dict(teach_failed=model, design=k))
            continue
        r = judge_image(model, render_drip_scene(sc), truth(sc), sc.lighting)
        r["design"] = k
        recs.append(r)
        if len(recs) % n_scenes == 0:
            log(f"random design {k + 1}/{n_designs}: {n_scenes} scenes")
    return recs


def family_heldout(n_designs: int, n_scenes: int, seed: int, log=print):
    # a stream of its own: the designs looked at while the judge was changed (issue 15's
    # second round) were drawn from seed 2026; these are others
    rng = np.random.default_rng(seed + 7919)
    recs = []
    for k in range(n_designs):
        design = random_heldout_design(rng)
        ts = heldout_teach_scene(rng, design)
        t = heldout_truth(ts)[0]
        try:
            model = teach_drip(render_heldout(ts), (t["x"], t["y"]), t["angle_deg"])
        except CellError as exc:   # a design that cannot be taught is a finding, not a crash
            log(f"heldout design {k}: teach failed: {exc}")
            recs.append(dict(teach_failed=str(exc), design=k))
            model = None
        for s in range(n_scenes):
            # drawn also for a design that failed to teach: the family's scenes must not
            # depend on the code under test
            sc = heldout_scene(rng, design, LIGHTS[s % 3])
            if model is None:
                continue
            r = judge_image(model, render_heldout(sc), heldout_truth(sc), sc.lighting)
            r["design"] = k
            recs.append(r)
        log(f"heldout design {k + 1}/{n_designs}: {n_scenes} scenes")
    return recs


def load_validation(folder: Path):
    """(teach dict, [(name, lighting, truth list)]) of a validation folder."""
    meta = json.loads((folder / "truth.json").read_text("utf-8"))
    scenes = []
    for name, sc in meta["scenes"].items():
        tr = [dict(x=float(p["x"]), y=float(p["y"]), angle_deg=float(p["angle"]),
                   layer=p["layer"]) for p in sc["parts"]]
        scenes.append((name, sc.get("lighting", "?"), tr))
    return meta["train"], scenes


def read_image(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)   # as the CLI reads it
    if img is None:
        raise SystemExit(f"bench_drip: cannot read {path}")
    if img.ndim == 3 and img.shape[2] == 4:
        img = np.ascontiguousarray(img[:, :, :3])
    return img


def family_validation(folder: Path, log=print):
    train, scenes = load_validation(folder)
    model = teach_drip(read_image(folder / train["image"]), tuple(train["grasp"]),
                       float(train["angle_deg"]))
    recs = []
    for name, light, tr in scenes:
        r = judge_image(model, read_image(folder / name), tr, light)
        r["image"] = name
        recs.append(r)
    log(f"validation: {len(scenes)} scenes")
    return recs


# -- report ------------------------------------------------------------------------------
def _table2(title: str, groups: dict) -> list[str]:
    L = [f"#### {title}: Table 2 layout (rows: actual layer; columns: predicted; "
         "\"extra\" = answers offered as upper on no part, a cut or a scrap part)", "",
         "| lighting | actual | ours: upper | ours: lower | paper: upper | paper: lower |",
         "|---|---|---|---|---|---|"]
    for light, s in groups.items():
        ci, cp = s["conf"]["ours"], s["conf"]["paper"]
        L.append(f"| {light} | upper | {ci['tp']} | {ci['fn']} | {cp['tp']} | {cp['fn']} |")
        L.append(f"| | lower | {ci['fp']} | {ci['tn']} | {cp['fp']} | {cp['tn']} |")
        L.append(f"| | extra | {ci['extra']} | | {cp['extra']} | |")
        (ri, pi, fi), (rp, pp, fp_) = metrics(ci), metrics(cp)
        L.append(f"| | recall | {ri * 100:.2f} % | | {rp * 100:.2f} % | |")
        L.append(f"| | precision | {pi * 100:.2f} % | | {pp * 100:.2f} % | |")
        L.append(f"| | F-measure (alpha 0.8) | {fi * 100:.2f} % | | {fp_ * 100:.2f} % | |")
    return L


def _loc_row(label: str, s: dict) -> str:
    g, a, c = s["gerr"], s["aerr"], s["cpu"]
    med = (lambda v: f"{np.median(v):.2f}") if len(g) else (lambda v: "-")
    p95 = (lambda v: f"{np.percentile(v, 95):.2f}") if len(g) else (lambda v: "-")
    sp = s["special"]
    c6 = s["cpu6"]
    return (f"| {label} | {s['n_img']} | {s['n']} | {s['found'] / max(1, s['n']) * 100:.2f} % | "
            f"{s['missed']['upper']} / {s['missed']['lower']} | {s['false_det']} | "
            f"{sp['reported']} / {sp['offered']} / {sp['silent']} of {sp['n']} | "
            f"{med(g)} / {p95(g)} | {med(a)} / {p95(a)} | "
            f"{np.median(c):.0f} / {np.percentile(c, 95):.0f} | {1000.0 / np.mean(c):.1f} | "
            + (f"{1000.0 / np.mean(c6):.1f} ({len(c6)})" if len(c6) else "-") + " |")


def summarize(recs: list[dict]) -> tuple[dict, dict]:
    ok = [r for r in recs if "teach_failed" not in r]
    per = {light: score([r for r in ok if r["lighting"] == light])
           for light in sorted({r["lighting"] for r in ok}, key=lambda s: (s not in LIGHTS,
                                                                            LIGHTS.index(s) if s in LIGHTS else 0, s))}
    return per, score(ok)


def report(results: dict, cmd: str, load, extra_notes: str = "") -> str:
    L = ["## Drip-chamber locator and layer judge (issues 4, 15)", "",
         f"Machine: {machine_line()}; load average (1 min) {load[0]:.1f} at the start, "
         f"{load[1]:.1f} at the end on {os.cpu_count()} cores (other jobs may share the "
         "machine: CPU time is the figure to read, wall time is pessimistic).", "",
         f"Command: `{cmd}`", "",
         "Families (benchmarks/bench_drip.py docstring): `lighting` = the renderer's default "
         "design per lighting level (issue 4's figures); `random` = designs drawn at random, "
         "each taught on one part of its own; `heldout` = another supplier's designs from a second, independently written generator (mocks/drip_heldout.py) that nothing in vision/ was developed on: the estimate of unseen performance; `validation` = the folder named on the command "
         "line.  Found = an answer within 20 px and 10 deg.  Upper precision counts every "
         "answer offered as upper (layer upper, not scrap) on a lower part, on no part, on a "
         "part cut by the border or bent to scrap.  Both judges see the same located parts.  "
         "ms = CPU time of `judge_drip` (locate + our judge) per image; images/s by CPU = "
         "1000 / mean ms; \"6-part\" = scenes of exactly 6 parts (their count).", ""]
    L += ["### Location and speed", "",
          "| family / lighting | images | parts (not cut, not scrap) | found | missed upper / "
          "lower | false answers | cut or scrap parts: reported / offered / silent | grasp err "
          "median / p95 (px) | angle err median / p95 (deg) | CPU ms median / p95 | images/s "
          "by CPU | 6-part images/s by CPU |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for fam, (per, tot) in results.items():
        for light, s in per.items():
            L.append(_loc_row(f"{fam} / {light}", s))
        L.append(_loc_row(f"**{fam} / all**", tot))
    L += ["", "### Upper layer, both judges (all lighting levels of a family together)", "",
          "| family | ours: recall | ours: precision | ours: F | paper: recall | paper: precision "
          "| paper: F | paper judge's own CPU ms (median) |", "|---|---|---|---|---|---|---|---|"]
    for fam, (per, tot) in results.items():
        (ri, pi, fi), (rp, pp, fp_) = metrics(tot["conf"]["ours"]), metrics(tot["conf"]["paper"])
        L.append(f"| {fam} | {ri * 100:.2f} % | {pi * 100:.2f} % | {fi * 100:.2f} % | "
                 f"{rp * 100:.2f} % | {pp * 100:.2f} % | {fp_ * 100:.2f} % | "
                 f"{tot.get('paper_ms', float('nan')):.1f} |")
    L.append("")
    for fam, (per, tot) in results.items():
        L += _table2(fam, per) + [""]
    L += ["Targets (issue 15), on the validation and the randomized family: found >= 98 %, "
          "upper precision >= 99.5 %, upper recall >= 99 %, median grasp error <= 2 px, median "
          "angle error <= 1 deg, >= 20 images/s by CPU time; the lighting family no worse than "
          "issue 4's figures (found 99.2 %, upper recall 99.5 %, precision 99.9 %)."]
    if extra_notes:
        L += ["", extra_notes]
    return "\n".join(L)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="30 images per lighting level, 10 designs x 6 scenes")
    ap.add_argument("--family", default="lighting,random,heldout,validation",
                    help="comma-separated: lighting, random, heldout, validation")
    ap.add_argument("--n", type=int, default=None, help="lighting family: images per level (300)")
    ap.add_argument("--designs", type=int, default=None, help="random family: designs (40)")
    ap.add_argument("--scenes", type=int, default=None, help="random family: scenes per design (9)")
    ap.add_argument("--heldout-designs", type=int, default=None,
                    help="heldout family: designs (20)")
    ap.add_argument("--heldout-scenes", type=int, default=None,
                    help="heldout family: scenes per design (9)")
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument("--validation-dir", default=None, type=Path,
                    help="folder with truth.json, its training image and scenes")
    ap.add_argument("--records", default=None, type=Path,
                    help="also write every image's record as JSON lines here")
    ap.add_argument("--no-write", action="store_true", help="print only")
    ap.add_argument("--from-records", nargs="+", type=Path, default=None, metavar="FILE",
                    help="judge nothing: report the records of earlier runs (--records files, "
                         "e.g. one per family run in parallel), families in file order")
    args = ap.parse_args(argv)
    fams = [f.strip() for f in args.family.split(",") if f.strip()]
    bad = set(fams) - {"lighting", "random", "heldout", "validation"}
    if bad:
        ap.error(f"unknown family {sorted(bad)}")
    if "validation" in fams and args.validation_dir is None:
        fams.remove("validation")
        print("bench_drip: no --validation-dir, the validation family is skipped", file=sys.stderr)
    n = args.n or (30 if args.quick else 300)
    nd = args.designs or (10 if args.quick else 40)
    ns = args.scenes or (6 if args.quick else 9)
    hd = args.heldout_designs or (6 if args.quick else 20)
    hs = args.heldout_scenes or (6 if args.quick else 9)
    cmd = ".venv/bin/python -m benchmarks.bench_drip" + " ".join(
        [""] + [a for a in (argv if argv is not None else sys.argv[1:]) if a != "--no-write"])

    def log(msg):
        print(msg, file=sys.stderr, flush=True)
    load0 = os.getloadavg()[0]
    results, allrecs = {}, {}
    if args.from_records:
        fams = []
        for path in args.from_records:
            for line in path.read_text("utf-8").splitlines():
                r = json.loads(line)
                fam = r.pop("family")
                if fam not in allrecs:
                    fams.append(fam)
                allrecs.setdefault(fam, []).append(r)
    for fam in fams:
        if fam in allrecs:
            recs = allrecs[fam]
        elif fam == "lighting":
            recs = family_lighting(n, args.seed, log)
        elif fam == "random":
            recs = family_random(nd, ns, args.seed, log)
        elif fam == "heldout":
            recs = family_heldout(hd, hs, args.seed, log)
        else:
            recs = family_validation(args.validation_dir, log)
        per, tot = summarize(recs)
        tot["paper_ms"] = float(np.median([r["paper_ms"] for r in recs if "paper_ms" in r]))
        failed = [r for r in recs if "teach_failed" in r]
        if failed:
            tot["teach_failed"] = len(failed)
        results[fam] = (per, tot)
        allrecs[fam] = recs
    notes = ""
    if args.from_records:
        notes += ("Reported from the records of earlier runs (" + ", ".join(
            str(x) for x in args.from_records) + "); the load figures above are this "
            "report's, see the runs' own. ")
    for fam, (_, tot) in results.items():
        if tot.get("teach_failed"):
            notes += f"{fam}: {tot['teach_failed']} design(s) could not be taught (excluded). "
    md = report(results, cmd, (load0, os.getloadavg()[0]), notes.strip())
    print(md)
    if args.records:
        with open(args.records, "w") as fh:
            for fam, recs in allrecs.items():
                for r in recs:
                    fh.write(json.dumps(dict(r, family=fam), default=float) + "\n")
    if not args.no_write:
        write_section("drip", md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
