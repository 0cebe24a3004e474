"""Layer judges for overlapping drip chambers (seed 000 Sec. 2.3, Eqs. 9-13).

Physics: the backlight shines up through the parts; a translucent part
scatters the light that enters it from below, so a part lying *under* another
is seen through a diffuser: its edges there are blurred (by the upper part's
wall, a few px) and dimmed, while the upper part's own edges stay sharp (they
are only dimmed by what lies beneath).  A part whose footprint touches no
other part's footprint has nothing on it: it is upper by construction, and
the judges are asked only where footprints intersect.

Two judges, both per intersecting pair:

``"intersection"`` (ours, the default).  Where the two footprints intersect,
    each part's own edge points (template points at the fitted chamber poses,
    traced tube walls) are measured at full resolution and compared with *the
    same point's* strength on the training image, times the part's contrast
    gain here (its edges away from every neighbour).  Seen through the other
    part they keep ~0.1-0.35 of it; on top of it ~0.6-1 (dimmed by what lies
    beneath).  The sharper part is upper; when only one part has points in the
    intersection, its ratio decides; contradictory or weak evidence makes both
    "lower" with overlap_score 0.5 (never offer an uncertain part).  Footprints
    sharing >= 600 px overlap for certain (solid parts do not interpenetrate), so
    two sharp-looking parts there are never both upper; two parts each blurred
    inside the other's footprint lie under a third (both lower).
``"paper"``  the seed's model.  The overlap ROI of Eq. 9 around the Step 4
    rectangle (H1 80 %, W1 95 %, H2 20 %, W2 5 %), Sobel edges in it,
    Sharpness (Eq. 10), Entropy (Eq. 11), OverlapScore (Eq. 12), rule Eq. 13
    (the higher score is upper).  Eq. 10 printed as ``100 - std`` would rank a
    blurred ROI sharper (contrary to the paper's own Fig. 9); it is read here
    as the standard deviation of the Sobel magnitude, clipped into [0, 100]
    (higher = sharper).  Eq. 11 is printed without its minus sign; the
    Shannon entropy (bits) is used.  alpha = 0.5, beta = 0.5 / 8 (both terms
    in [0, 0.5]; the paper gives no values).  Pairs from the same footprints.
"""

from __future__ import annotations

import logging
import math

import cv2
import numpy as np

from vision.drip import match as M
from vision.drip import sharpness as SH
from vision.drip import tubes as TB
from vision.drip.footprint import Footprint, bounds, footprint_polys, shared_px, tubes_key
from vision.drip.locate import Match, Pyramid
from vision.drip.model import LARGE_LOWER, LARGE_UPPER, SMALL_LOWER, SMALL_UPPER, DripModel
from vision.drip.refine import step4_rect, template_points

log = logging.getLogger(__name__)

ROI_H1, ROI_W1, ROI_H2, ROI_W2 = 0.80, 0.95, 0.20, 0.05
PAPER_ALPHA, PAPER_BETA = 0.5, 0.5 / 8.0
JUDGES = ("intersection", "paper")
#: pixels two footprints must share for one part to lie on the other (a tube tip resting
#: on a tube tip is not a cover); the scene renderer's truth uses the same definition
MIN_COVER_PX = 150
#: a tube narrower than this (half width, px) hides what lies under it (its dark walls)
THIN_TUBE_HW_PX = 6.0
#: a tube traced to less than this share of its taught length, ending at another part,
#: goes on beneath it (tube lengths of one design vary by less than this)
SHORT_TUBE_FRAC = 0.6
#: tube evidence this close (arc length, px) to a traced tip or to the chamber is not used
TIP_GUARD_PX = 12.0
#: a tube lost short of its length at another part is assumed to go on beneath it
ASSUME_LOST_TUBES = True
#: an assumed dive (no image evidence) votes in full only when its trace falls short of
#: the threshold by at least this (px x scale; 9 = one trace step, the length's quantum);
#: less is within the noise of the rule and votes in proportion (alone: both lower).
#: 0 = off (the default: not measured on its own, docs/DRIP.md)
ASSUME_MARGIN_PX = 0.0
#: a contact under 2 x MIN_COVER_PX where nothing is measurable: True, they touch (both
#: stay pickable); False, both lower (nothing says which, never offer an uncertain part)
UNMEASURED_TOUCH = True
#: where a part's own edges say one thing and the tube evidence the other, the edges decide
EDGES_OVER_TUBES = True
#: another part's edges exclude a point only where they run roughly parallel to it
CROSSINGS = True
#: a tube whose trace ends at another part is probed straight on over it (this far, px):
#: where its walls run on sharp across the other part, it lies on that part
PROBE_PX = 60.0
#: wall points of a probe inside the other part (not along its parallel edges) needed, and
#: their median ratio (to the taught wall strength x gain) that says "on top"
PROBE_POINTS, PROBE_SHARP = 8, 0.7
#: off by default: measured against the judge without it (bench_drip --n 150, seed 2024)
#: lighting 2 images better / 0 worse, held-out 2 / 0, randomized 0 / 6 (docs/DRIP.md)
PROBE_TUBES = False
CHAMBER_LABELS = (SMALL_UPPER, SMALL_LOWER, LARGE_UPPER, LARGE_LOWER)


# -- tubes traced near other parts (footprints: vision/drip/footprint.py) ----------
def _reach(model: DripModel) -> float:
    """How far beyond the body a tube may reach (px)."""
    lens = [t["length_px"] for t in model.tubes if t is not None]
    return (max(lens) if lens else 0.0) * model.params["tube_len_factor"] + 10.0


def _tube_roots(model: DripModel, m: Match):
    """Per side None or (root (2,), heading rad, max length px) of a match's tubes."""
    fr = m.extra["frame"]
    out = []
    for k, t in enumerate(model.tubes):
        if t is None:
            out.append(None)
            continue
        small = k == 0
        root = fr.points(np.asarray(t["root"])[None], np.array([small]))[0]
        out.append((root, t["heading"] + fr.angle(small),
                    t["length_px"] * model.params["tube_len_factor"] * fr.scale))
    return out


def trace_tubes(model: DripModel, matches: list[Match], which: set, image: np.ndarray) -> None:
    """Trace the tubes ``which`` = {(match index, side)} not yet traced, all of one side in
    one pass; results in ``m.extra["tubes"]`` (per side None or dict(centre, hw, end))."""
    for side, t in enumerate(model.tubes):
        todo = [i for i, k in sorted(which) if k == side and t is not None
                and matches[i].extra.setdefault("tubes", [None, None])[side] is None]
        if not todo:
            continue
        roots = [_tube_roots(model, matches[i])[side] for i in todo]
        res = TB.trace_many(image, model.weights_rgb, np.array([r[0] for r in roots]),
                            [r[1] for r in roots], t["hw"], t["profile"], [r[2] for r in roots])
        for i, (centre, cc, end) in zip(todo, res):
            matches[i].extra["tubes"][side] = dict(centre=centre, ncc=cc, hw=t["hw"], end=end,
                                                   side=side)


def _length(centre: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(centre, axis=0), axis=1))) if len(centre) > 1 else 0.0


def _blurred_profile(model: DripModel, side: int, sigma_px: float = 4.0) -> np.ndarray:
    """The taught tube cross-section as seen through another part (blurred)."""
    key = f"blurred_profile{side}_{sigma_px}"
    if key not in model.cache:
        prof = np.asarray(model.tubes[side]["profile"], np.float64)
        x = np.arange(-12, 13)
        g = np.exp(-0.5 * (x / sigma_px) ** 2)
        pad = np.pad(prof, 12, mode="edge")
        model.cache[key] = TB.normalise(np.convolve(pad, g / g.sum(), mode="same")[12:-12])
    return model.cache[key]


def _near_ends(matches: list[Match], fps: dict) -> dict:
    """{(match index, side): [j, ...]}: the footprints ``fps`` (in their order, the match's
    own left out) whose "near" mask holds the last point of a tube that ended at a tip.
    One ``contains`` call per footprint for all tube ends."""
    keys, ends = [], []
    for i, m in enumerate(matches):
        for side, tb in enumerate(m.extra.get("tubes", ())):
            if tb is not None and tb["end"] == "tip":
                keys.append((i, side))
                ends.append(tb["centre"][-1])
    out = {k: [] for k in keys}
    if not keys:
        return out
    ends = np.array(ends)
    owner = np.array([k[0] for k in keys])
    for j, fp in fps.items():
        for q in np.flatnonzero(fp.contains(ends, "near") & (owner != j)):
            out[keys[q]].append(j)
    return out


def trace_dives(model: DripModel, matches: list[Match], image: np.ndarray, fps: dict) -> list:
    """Tubes that go under another part: a tube whose trace ends at or in another part's
    footprint is followed on with its blurred cross-section; where it goes on inside that
    footprint it lies beneath it.  Returns [(i, side, j)] and adds the hidden stretch to
    the tube (``hidden`` centre line) so that the footprints intersect."""
    # tubes found beneath another part by an earlier judge call on these matches (the
    # paper's judge after ours, rejudge): the same answer again
    out = [(i, side, tb["under"]) for i, m in enumerate(matches)
           for side, tb in enumerate(m.extra.get("tubes", ()))
           if tb is not None and tb.get("under") is not None]
    # this design's tube length here, as a share of the taught one: the tubes that end in
    # the open (both sides)
    near_end = _near_ends(matches, fps)
    free_ratios = []
    for i, m in enumerate(matches):
        for side, tb in enumerate(m.extra.get("tubes", [None, None])):
            if tb is None or tb["end"] != "tip" or len(tb["centre"]) < 2:
                continue
            if not near_end[(i, side)]:
                free_ratios.append(_length(tb["centre"]) / m.extra["frame"].scale
                                   / model.tubes[side]["length_px"])
    for side, t in enumerate(model.tubes):
        if t is None:
            continue
        if PROBE_TUBES and _probe_on_top(model, matches, image, fps, side):
            near_end = _near_ends(matches, fps)     # the probed tubes end further on
        cand = []
        for i, m in enumerate(matches):
            tb = m.extra.get("tubes", [None, None])[side]
            if tb is None or tb["end"] != "tip":
                continue
            if len(tb["centre"]) >= 2:
                d = tb["centre"][-1] - tb["centre"][-2]
                head = math.atan2(d[1], d[0])
            else:   # lost at once: the root itself may lie under another part
                head = _tube_roots(model, m)[side][1]
            for j in near_end[(i, side)]:
                cand.append((i, j, tb, head))
        if not cand:
            continue
        # one continuation per tube end; each part near the end is then checked
        ends = {}
        for c in cand:
            ends.setdefault((c[0], id(c[2])), c)
        uniq = list(ends.values())
        starts = np.array([c[2]["centre"][-1] for c in uniq])
        res = TB.trace_many(image, model.weights_rgb, starts, [c[3] for c in uniq], t["hw"],
                            _blurred_profile(model, side, 4.0),
                            [t["length_px"] * model.params["tube_len_factor"]] * len(uniq),
                            min_ncc=0.7, max_miss=2)
        cont = {(c[0], id(c[2])): r[0] for c, r in zip(uniq, res)}
        def hidden_in(j, c):
            # well inside j and away from j's own walls (a wall is a dark line too)
            inside = fps[j].contains(c[1:], "inner")
            if getattr(fps[j], "edges", None) is not None:
                inside &= ~fps[j].contains(c[1:], "edges")
            # hidden like a cover: its area under j reaches the truth's cover threshold
            return int(inside.sum()) >= 2 and inside.sum() * TB.STEP_PX * 2 * t["hw"] >= MIN_COVER_PX

        free = free_ratios
        if len(free) >= 3:
            typical = float(np.median(free))
            mad = float(np.median(np.abs(np.subtract(free, typical))))
            short = (typical - max(6.0 / t["length_px"], 2.5 * mad)) * t["length_px"]
        else:
            typical, short = 1.0, SHORT_TUBE_FRAC * t["length_px"]
        for i, j, tb, head in cand:
            if tb.get("under") is not None or tb.get("probed") == j:
                continue
            centre = cont[(i, id(tb))]
            if not hidden_in(j, centre):
                if not ASSUME_LOST_TUBES:
                    continue
                # a tube traced to well short of its length that ends at another part goes
                # on beneath it (its own cross-section is lost there): assume it straight on
                length = _length(tb["centre"])
                scale = matches[i].extra["frame"].scale
                if length >= short * scale:
                    continue
                expect = max(1.0, typical) * t["length_px"] * scale
                steps = np.arange(1, int((expect - length) // TB.STEP_PX) + 2) * TB.STEP_PX
                centre = np.vstack([tb["centre"][-1:], tb["centre"][-1] + steps[:, None]
                                    * np.array([math.cos(head), math.sin(head)])])
                if not fps[j].contains(centre[1:], "full").sum() >= 2:
                    continue
                tb["assumed"] = True
                # how far short of the threshold (px): the trace length moves in whole
                # steps, so a shortfall under a step is within the noise of the rule
                tb["shortfall_px"] = float(short * scale - length)
            tb["hidden"] = centre
            tb["under"] = j
            out.append((i, side, j))
    return out


def _probe_on_top(model: DripModel, matches: list[Match], image: np.ndarray, fps: dict,
                  side: int) -> set:
    """Tubes whose trace stops at or before another part but run on *on top of* it.

    The tracer correlates the taught cross-section, taken on the bare backlight; where a
    tube crosses another part's chamber or tube the background under it changes and the
    trace can stop at the other part's edge (or at once, when it starts across it),
    although the tube's walls run on sharp and continuous: an upper wall is only dimmed
    by what lies beneath and keeps its relative contrast.  Every tube of ``side`` whose
    trace ends at its "tip" is probed straight on from there (its last heading, the
    taught one when lost at once) for :data:`PROBE_PX`; the probe's wall points inside
    another part j's footprint, not along j's own parallel edges, are measured like any
    edge point, against the taught wall strength times the part's gain.  When
    :data:`PROBE_POINTS` of them read a median of at least :data:`PROBE_SHARP`, the tube
    lies on j: the probe, up to where it leaves j, is added to the tube (``probed`` = j),
    so that the footprints intersect and the judge measures it there, and no dive under
    j is assumed.  A probe that misses (a tube that ends there, curves away or goes
    beneath j: no wall, or a blurred one) adds nothing.  Returns the (i, j) found."""
    t = model.tubes[side]
    found = set()
    steps = np.arange(0, int(PROBE_PX // TB.STEP_PX) + 1) * TB.STEP_PX
    for i, m in enumerate(matches):
        tubes = m.extra.get("tubes")
        tb = tubes[side] if tubes else None
        if tb is None or tb["end"] != "tip" or tb.get("under") is not None or \
                tb.get("probed") is not None or len(tb["centre"]) == 0 or i not in fps:
            continue
        c = tb["centre"]
        if len(c) >= 2:
            head = math.atan2(c[-1][1] - c[-2][1], c[-1][0] - c[-2][0])
        else:
            head = _tube_roots(model, m)[side][1]
        probe = c[-1] + steps[:, None] * np.array([math.cos(head), math.sin(head)])
        pts, dirs, _ = TB.tube_edges(probe, t["hw"])
        if len(pts) == 0:
            continue
        g = None
        for j, fp in fps.items():
            if j == i:
                continue
            sel = fp.contains(pts, "inner")
            if sel.sum() < PROBE_POINTS:
                continue
            sel &= ~fp.parallel(pts, dirs)      # not where j's own edge would be measured
            if sel.sum() < PROBE_POINTS:
                continue
            if g is None:
                ev = _evidence_points(model, m)
                g = max(_gain(model, m, image, *ev, [f for k, f in fps.items() if k != i]),
                        1e-3)
            r = SH.edge_strength(image, model.weights_rgb, pts[sel], dirs[sel]) / (t["edge"] * g)
            r = r[np.isfinite(r)]
            if len(r) < PROBE_POINTS or float(np.median(r)) < PROBE_SHARP:
                continue
            inside = np.flatnonzero(fp.contains(probe, "full"))
            stop = min(len(probe), int(inside.max()) + 2) if len(inside) else len(probe)
            ext = probe[1:stop]
            if len(ext) == 0:
                continue
            tb["centre"] = np.vstack([c, ext])
            tb["ncc"] = np.concatenate([np.asarray(tb["ncc"], np.float64),
                                        np.full(len(ext), np.nan)])
            tb["probed"] = j
            found.add((i, j))
            log.debug("tube %d/%d probed on top of part %d (median %.2f of %d)", i, side, j,
                      float(np.median(r)), len(r))
            break
    return found


def intersecting_pairs(model: DripModel, matches: list[Match], image: np.ndarray,
                       min_px: int = 1) -> list[tuple[int, int, int]]:
    """Pairs (i, j, shared px) whose footprints intersect.  Tubes are traced only for
    parts whose bodies come within a tube's reach of another's."""
    reach = _reach(model)
    boxes = [bounds(m.extra["body"]) for m in matches]
    near = []
    for i in range(len(matches)):
        for j in range(i + 1, len(matches)):
            lo = np.maximum(boxes[i][0], boxes[j][0]) - 2 * reach
            hi = np.minimum(boxes[i][1], boxes[j][1])
            if np.all(hi > lo):
                near.append((i, j))
    # a tube is traced when its reach can meet another part's body or tubes
    which = set()
    roots = {}
    for i, j in near:
        for a, b in ((i, j), (j, i)):
            if a not in roots:
                roots[a] = _tube_roots(model, matches[a])
            for side, r in enumerate(roots[a]):
                if r is None:
                    continue
                lo, hi = boxes[b][0] - reach - r[2], boxes[b][1] + reach + r[2]
                if np.all(r[0] >= lo) and np.all(r[0] <= hi):
                    which.add((a, side))
    trace_tubes(model, matches, which, image)
    polys = [footprint_polys(model, m) for m in matches]
    out = []
    for i, j in near:
        n = shared_px(polys[i], polys[j])
        if n >= min_px:
            out.append((i, j, n))
    return out


# -- ours: the intersection judge ----------------------------------------------------
def _evidence_points(model: DripModel, m: Match):
    """(pts, dirs, taught strength, is chamber) of a part: template points at the fitted
    poses and the traced tubes' walls (cached in the match until its tubes change)."""
    key = tubes_key(m)
    hit = m.extra.get("_ev_cache")
    if hit is not None and hit[0] == key:
        return hit[1]
    out = _evidence_points_(model, m)
    m.extra["_ev_cache"] = (key, out)
    return out


def _evidence_points_(model: DripModel, m: Match):
    L0 = model.levels[0]
    p0, d0 = template_points(model, m)
    per_model = model.cache.get("evidence_template")     # the same for every part
    if per_model is None:
        per_model = model.cache["evidence_template"] = (
            L0["sharp"][::2].astype(np.float64), np.isin(L0["labels"][::2], CHAMBER_LABELS))
    pts, dirs, ref = [p0[::2]], [d0[::2]], [per_model[0]]
    cham = [per_model[1]]
    for k, t in enumerate(m.extra.get("tubes", ())):
        if t is None:
            continue
        p, d, arc = TB.tube_edges(t["centre"], t["hw"])
        # the last step of a trace may overshoot the tube's tip, its first joins the chamber
        total = float(arc.max()) if len(arc) else 0.0
        keep = (arc >= TIP_GUARD_PX) & ((arc <= total - TIP_GUARD_PX) | (t["end"] != "tip"))
        pts.append(p[keep])
        dirs.append(d[keep])
        ref.append(np.full(int(keep.sum()), model.tubes[k]["edge"]))
        cham.append(np.zeros(int(keep.sum()), bool))
    return np.concatenate(pts), np.concatenate(dirs), np.concatenate(ref), np.concatenate(cham)


def _gain(model, m, image, pts, dirs, ref, cham, others) -> float:
    """The part's contrast here relative to the teach: its chamber edges away from every
    other footprint (or the backlight's level when too few are free)."""
    free = cham & (ref > 0)
    for fpj in others:
        free &= ~fpj.contains(pts, "outer")
    idx = np.flatnonzero(free)
    if len(idx) >= 20:
        idx = idx[:: max(1, len(idx) // 150)]
        e = SH.edge_strength(image, model.weights_rgb, pts[idx], dirs[idx])
        r = e / ref[idx]
        r = r[np.isfinite(r)]
        if len(r) >= 15:
            return float(np.median(r))
    bg = model.measured.get("backlight_grey") or 1.0
    d = 1.5 * model.length_px
    ring = SH.sample(image, model.weights_rgb, np.array([m.x - d, m.x + d, m.x, m.x]),
                     np.array([m.y, m.y, m.y - d, m.y + d]))
    lv = np.nanmax(ring) if np.isfinite(ring).any() else bg
    return float(lv / bg)


def _footprint(model: DripModel, m: Match) -> Footprint:
    """A part's footprint with its evidence points' edges (orientation-aware when
    :data:`CROSSINGS`)."""
    fp = Footprint(footprint_polys(model, m), inner_px=5)
    ev = _evidence_points(model, m)
    fp.add_edges(ev[0], dirs=ev[1] if CROSSINGS else None)
    return fp


def find_pairs(model: DripModel, matches: list[Match], image: np.ndarray,
               min_cover_px: int = MIN_COVER_PX):
    """Where footprints intersect: (pairs with at least ``min_cover_px`` shared px, every
    touching pair, the footprints, the tubes found to go beneath another part).  Tubes
    are traced for parts within a tube's reach of another; a tube lost at another part
    is followed on beneath it (:func:`trace_dives`)."""
    touching = intersecting_pairs(model, matches, image)
    near = sorted({k for i, j, _ in touching for k in (i, j)}
                  | {i for i, m in enumerate(matches) if m.extra.get("tubes")})
    fps = {k: _footprint(model, matches[k]) for k in near}
    dives = trace_dives(model, matches, image, fps)
    probed = [(i, tb["probed"]) for i, m in enumerate(matches)
              for tb in m.extra.get("tubes", ()) if tb is not None and tb.get("probed") is not None]
    # a tube found running on over another part, or beneath it: the part's footprint
    # reaches into the other now, and the pair touches (a dive by at least min_cover_px)
    grown = [(i, j, 0) for i, j in probed] + [(i, j, min_cover_px) for i, _, j in dives]
    for i in dict.fromkeys(i for i, _, _ in grown):
        fps[i] = _footprint(model, matches[i])
    polys = {}
    for i, j, floor in grown:
        a, b = min(i, j), max(i, j)
        for k in (a, b):
            if k not in polys:
                polys[k] = footprint_polys(model, matches[k])
        npx = max(shared_px(polys[a], polys[b]), floor)
        touching = [t for t in touching if (t[0], t[1]) != (a, b)] + [(a, b, npx)]
    pairs = [p for p in touching if p[2] >= min_cover_px]
    return pairs, touching, fps, dives


def judge_intersection(model: DripModel, matches: list[Match], pyr: Pyramid,
                       min_points: int = 8, diffused: float = 0.5, sharp: float = 0.7,
                       decisive: float = 1.7, min_cover_px: int = MIN_COVER_PX,
                       tube_vote: float = 0.8, cover_px: int | None = 600,
                       lean: float | None = 1.15, relaxed_points: int | None = 4,
                       relaxed_decisive: float = 2.5, both_blurred: bool = True):
    """Layer per match by the intersection judge (see the module docstring).

    Parameters
    ----------
    diffused, sharp : ratios (to the taught strength x gain) below which a part's edges in
        an intersection are seen through the other part, above which they are on top.
    decisive : one median ratio at least this x the other's decides the pair.
    min_cover_px : footprints sharing fewer pixels merely touch (both stay pickable).
    tube_vote : weight of a tube traced sharply across the other part.
    cover_px : footprints sharing at least this many pixels overlap for certain (two
        solid parts cannot interpenetrate: one lies on the other), so "both sharp" there
        does not mean "nobody covers anybody": the sharper by ``lean`` x is upper, else
        both are lower.  None: the first release's rule (both sharp -> both upper).
    lean : ratio of the two medians that says which of two sharp-looking parts is upper
        in a certain overlap (a thin, clear upper wall blurs little).
    relaxed_points : on a small contact where neither part has ``min_points`` measurable
        points, this many decide, only when one side is sharp (>= ``sharp``) and the
        other blurred (< ``diffused``) by ``relaxed_decisive`` x (one side alone: below
        half ``diffused`` or above 1.2 ``sharp``).  None: off.
    both_blurred : when each part's edges are blurred inside the other's footprint, a
        third part lies over both: both lower (whatever the tubes say).

    Returns
    -------
    layers : list of "upper" | "lower"; scores : list of float in [0, 1] (1 = certainly on
    top, 0.5 undecided, < 0.5 covered); details : list of dict.
    """
    n = len(matches)
    image = pyr.image
    lower = [False] * n
    score = [1.0] * n
    details = [dict(pairs=[]) for _ in range(n)]
    pairs, touching, fps, dives = find_pairs(model, matches, image, min_cover_px)
    if not pairs:
        return ["upper"] * n, score, details
    dive_w = {}
    for i, side, j in dives:
        tb = matches[i].extra["tubes"][side]
        w = 0.5
        if tb.get("assumed") and ASSUME_MARGIN_PX:
            margin = ASSUME_MARGIN_PX * matches[i].extra["frame"].scale
            w = 0.5 * min(1.0, max(0.0, tb.get("shortfall_px", margin)) / margin)
        dive_w[(i, j)] = max(dive_w.get((i, j), 0.0), w)
    dive_set = set(dive_w)
    involved = sorted({k for i, j, _ in pairs for k in (i, j)})
    nbrs = {k: set() for k in involved}
    for i, j, _ in touching:
        if i in nbrs and j in nbrs:
            nbrs[i].add(j)
            nbrs[j].add(i)
    # a point under another part's thin tube is hidden by the tube's dark walls: no evidence
    thin = {}
    for k in involved:
        tp = footprint_polys(model, matches[k], thin_px=THIN_TUBE_HW_PX)
        thin[k] = Footprint(tp, inner_px=1, outer_px=3) if tp else None
    ev, gain = {}, {}
    for k in involved:
        ev[k] = _evidence_points(model, matches[k])
        gain[k] = max(_gain(model, matches[k], image, *ev[k], [fps[q] for q in nbrs[k]]), 1e-3)

    def ratios(i, j, need=min_points, where="inner"):
        """i's template points and wide tube walls inside j's footprint: their edge
        strength relative to the teach (None when fewer than ``need`` are measurable)."""
        pts, dirs, ref, _ = ev[i]
        sel = fps[j].contains(pts, where) & (ref > 0) & ~fps[j].parallel(pts, dirs)
        if thin[j] is not None:
            sel &= ~thin[j].contains(pts, "outer")
        if sel.sum() < need:
            return None
        e = SH.edge_strength(image, model.weights_rgb, pts[sel], dirs[sel])
        r = e / (ref[sel] * gain[i])
        r = r[np.isfinite(r)]
        return r if len(r) >= need else None

    def tube_steps(i, j) -> tuple[int, int]:
        """(sharp, weak) steps of i's traced tubes well inside j's footprint.  A step whose
        cross-section matches the taught one sharply lies on j; a weak step the tracer
        bridged lies under it (the last step of a trace ending at a tip may overshoot it)."""
        n_sharp = n_weak = 0
        for tb in matches[i].extra.get("tubes", ()):
            if tb is None or len(tb["centre"]) < 3:
                continue
            last = -1 if tb["end"] == "tip" else None
            c, cc = tb["centre"][1:last], tb["ncc"][1:last]
            inside = fps[j].contains(c) & ~fps[j].contains(c, "edges")
            n_sharp += int((inside & (cc >= 0.93)).sum())
            n_weak += int((inside & (cc < 0.85)).sum())
        return n_sharp, n_weak

    for i, j, npx in pairs:
        ri, rj = ratios(i, j), ratios(j, i)
        mi = float(np.median(ri)) if ri is not None else None
        mj = float(np.median(rj)) if rj is not None else None
        (ti, _), (tj, _) = tube_steps(i, j), tube_steps(j, i)
        di, dj = (i, j) in dive_set, (j, i) in dive_set
        if relaxed_points is not None and mi is None and mj is None and not (ti or tj or di or dj):
            # a small contact (a tube tip on a wall, a crescent of two chambers): the few
            # points there decide only when one side is sharp and the other clearly blurred
            ri2, rj2 = ratios(i, j, relaxed_points, "full"), ratios(j, i, relaxed_points, "full")
            a = float(np.median(ri2)) if ri2 is not None else None
            b = float(np.median(rj2)) if rj2 is not None else None
            if a is not None and b is not None:
                hi_, lo_ = max(a, b), min(a, b)
                if hi_ >= sharp and lo_ < diffused and hi_ >= relaxed_decisive * max(lo_, 1e-3):
                    mi, mj = a, b
            elif a is not None or b is not None:    # one side only: stricter
                v = a if a is not None else b
                if v < 0.5 * diffused or v >= 1.2 * sharp:
                    mi, mj = a, b
        # votes for "i beneath j" / "j beneath i", weighted by how reliable the evidence is:
        # the parts' own edges 1, a sharply traced tube on the other part 0.8, a tube that
        # fades out under it (dive, bridged steps) 0.5
        v_i, v_j = 0.0, 0.0
        if mi is not None:
            v_i += 1.0 if mi < diffused else 0.0
            v_j += 1.0 if mi >= sharp else 0.0
        if mj is not None:
            v_j += 1.0 if mj < diffused else 0.0
            v_i += 1.0 if mj >= sharp else 0.0
        # the parts' own edges against their taught strength measure blur; a tube's
        # normalised cross-section (and so a trace) hardly changes under a few px of blur
        edges_say = (v_i > v_j) if EDGES_OVER_TUBES and (v_i > 0) != (v_j > 0) else None
        v_j += tube_vote if ti >= 2 else 0.0          # i's tube lies on j
        v_i += tube_vote if tj >= 2 else 0.0
        v_i += dive_w.get((i, j), 0.0)          # i's tube goes under j
        v_j += dive_w.get((j, i), 0.0)
        verdict, conf = None, 0.0    # True: i lower, False: j lower, "both", "none"
        ratio_decides = mi is not None and mj is not None and max(mi, mj) >= 0.15 and \
            max(mi, mj) / max(min(mi, mj), 1e-3) >= decisive
        lean_ok = lean is not None and mi is not None and mj is not None and \
            max(mi, mj) / max(min(mi, mj), 1e-3) >= lean
        solid = cover_px is not None and npx >= cover_px
        if both_blurred and mi is not None and mj is not None and max(mi, mj) < diffused:
            verdict = "both"        # each seen through the other: a third part lies over both
        elif mi is not None and mj is not None and min(mi, mj) >= sharp and not (ti or tj or di or dj) \
                and not solid:
            verdict = "none"        # both sharp: a cover always blurs what lies beneath it
        elif solid and mi is not None and mj is not None and min(mi, mj) >= sharp and \
                not (ti or tj or di or dj):
            verdict, conf = (mi < mj, 0.2) if lean_ok else ("both", 0.0)
        elif abs(v_i - v_j) >= 0.5:
            verdict = v_i > v_j
            conf = min(1.0, 0.2 + 0.3 * abs(v_i - v_j))
        elif v_i > 0 or v_j > 0:
            if ratio_decides or lean_ok:
                verdict, conf = mi < mj, 0.2
            elif edges_say is not None:     # edges one way, the tubes the other: the edges
                verdict, conf = edges_say, 0.2
            else:
                verdict, conf = "both", 0.0
        elif ratio_decides:
            verdict, conf = mi < mj, 0.3
        elif mi is None and mj is None and npx < 2 * min_cover_px and UNMEASURED_TOUCH:
            verdict = "none"        # nothing measurable on a small contact: they touch
        else:
            verdict = "both"
        details[i]["pairs"].append((j, verdict, mi, mj, npx, ti, tj, di, dj))
        details[j]["pairs"].append((i, verdict, mj, mi, npx, tj, ti, dj, di))
        if verdict == "none":
            continue
        if verdict == "both":
            lower[i] = lower[j] = True
            score[i] = min(score[i], 0.5)
            score[j] = min(score[j], 0.5)
            continue
        lo, hi = (i, j) if verdict else (j, i)
        lower[lo] = True
        s_hi = 0.5 + 0.5 * conf
        score[hi] = min(score[hi], s_hi)
        score[lo] = min(score[lo], 1.0 - s_hi)
    return ["lower" if lw else "upper" for lw in lower], score, details


# -- the paper's judge ------------------------------------------------------------------
def overlap_roi(m: Match, model: DripModel | None = None) -> tuple:
    """Eq. 9: the overlap ROI around the Step 4 rectangle, as a cv2 RotatedRect.

    Length_ROI = Length' (1 + H2) / H1, Width_ROI = Width' (1 + W2) / W1, same centre
    and angle (the Row/Column relations of Eq. 9 keep the centre fixed).  The
    scale factor of Eq. 9 is already in the matched rectangle.
    """
    (cx, cy), (a, b), ang = m.rect if model is None else step4_rect(model, m)
    if a >= b:
        L, W, ang_l = a, b, ang
    else:
        L, W, ang_l = b, a, ang + 90.0
    return ((cx, cy), (L * (1 + ROI_H2) / ROI_H1, W * (1 + ROI_W2) / ROI_W1), ang_l)


def entropy_bits(gray: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Shannon entropy (bits) of the 256-bin grey histogram (Eqs. 2, 11)."""
    hist = cv2.calcHist([gray], [0], mask, [256], [0, 256]).ravel()
    tot = hist.sum()
    if tot <= 0:
        return 0.0
    p = hist[hist > 0] / tot
    return float(-(p * np.log2(p)).sum())


def paper_overlap_score(pyr: Pyramid, m: Match, model: DripModel | None = None
                        ) -> tuple[float, float, float]:
    """(OverlapScore, Sharpness, Entropy) of one part in its ROI (Eqs. 10-12)."""
    roi = overlap_roi(m, model)
    box = cv2.boxPoints(roi)
    x0, y0 = np.floor(box.min(0)).astype(int)
    x1, y1 = np.ceil(box.max(0)).astype(int) + 1
    gray, (ox, oy) = pyr.patch(x0, y0, x1, y1)
    if gray.size == 0:
        return 0.0, 0.0, 0.0
    mask = np.zeros(gray.shape, np.uint8)
    cv2.fillPoly(mask, [np.round(box - (ox, oy)).astype(np.int32)], 255)
    dx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3)
    dy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3)
    sob = M.magnitude(dx, dy)[mask > 0]
    sharp = float(min(100.0, sob.std())) if sob.size else 0.0
    ent = entropy_bits(gray, mask)
    return PAPER_ALPHA * sharp / 100.0 + PAPER_BETA * ent, sharp, ent


def judge_paper(model: DripModel, matches: list[Match], pyr: Pyramid):
    """Layer per match by the paper's rule (Eq. 13) on every intersecting pair."""
    scores = [paper_overlap_score(pyr, m, model) for m in matches]
    lower = [False] * len(matches)
    for i, j, _ in find_pairs(model, matches, pyr.image)[0]:
        if scores[i][0] > scores[j][0]:
            lower[j] = True
        else:
            lower[i] = True
    return (["lower" if lw else "upper" for lw in lower], [s[0] for s in scores],
            [dict(sharpness=s[1], entropy=s[2]) for s in scores])
