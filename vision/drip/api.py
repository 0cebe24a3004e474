"""The drip-chamber vision core: locate every part, judge its layer, order picks.

Coordinates: full-resolution image pixels, x right, y down; an angle is
positive when it turns +x toward +y.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from cellctl.errors import ImageError
from vision.drip.judge import JUDGES, judge_intersection, judge_paper
from vision.drip.locate import locate_drip
from vision.drip.model import DripModel

log = logging.getLogger(__name__)

DEFAULT_JUDGE = "intersection"  # chosen by benchmarks/bench_drip.py (docs/BENCHMARKS.md)


@dataclass
class DripPart:
    """One located part.

    x, y : grasp point, the centre of the larger chamber (px).
    angle_deg : axis direction from the smaller chamber to the larger one
        (x right, y down, positive turns +x toward +y), in (-180, 180].
    layer : "upper" | "lower".  score : fused global-local match score [0, 1].
    overlap_score : the judge's score (intersection judge: 1 = certainly on top,
        0.5 undecided, < 0.5 covered; paper judge: Eq. 12 OverlapScore).
    scrap : not to be picked; ``reason`` says why: "bent" (the chambers turned against
        each other beyond ``scrap_bend_deg``), "deformed" (a chamber does not fit its
        template), "cut_by_border" (a chamber leaves the image).
    bend_deg : turn of the small chamber relative to the large one.
    small_x, small_y : centre of the smaller chamber (px).
    """

    x: float
    y: float
    angle_deg: float
    layer: str
    score: float
    overlap_score: float
    scrap: bool
    bend_deg: float = 0.0
    small_x: float = 0.0
    small_y: float = 0.0
    reason: str = ""

    def to_json(self) -> dict:
        """The CLI contract's fields."""
        return {"x": round(self.x, 3), "y": round(self.y, 3),
                "angle_deg": round(self.angle_deg, 3), "layer": self.layer,
                "score": round(self.score, 4), "overlap_score": round(self.overlap_score, 4),
                "scrap": bool(self.scrap), "reason": self.reason}


@dataclass
class DripResult:
    """All parts in one image, plus flags ("no_backlight", "saturated", "empty",
    "no_contrast") that say why a frame gave nothing, and the time taken (ms)."""

    parts: list[DripPart] = field(default_factory=list)
    flags: list[str] = field(default_factory=list)
    judge: str = DEFAULT_JUDGE
    ms: float = 0.0
    cpu_ms: float = 0.0
    #: the located parts and image pyramid, for :func:`rejudge` (never serialised)
    matches: list = field(default_factory=list, repr=False, compare=False)
    pyramid: object = field(default=None, repr=False, compare=False)


def judge_drip(model: DripModel, image: np.ndarray, judge: str = DEFAULT_JUDGE) -> DripResult:
    """Locate the drip chambers in ``image`` and judge which lie on top.

    Parameters
    ----------
    model : a taught :class:`DripModel`.
    image : (H, W, 3) uint8 BGR (or (H, W) uint8 when the model was taught grey).
    judge : "intersection" (default, ours) or "paper" (Eqs. 9-13).

    Returns
    -------
    DripResult.  Raises ImageError for an unusable array (wrong dtype, channels,
    size); a dark, saturated or empty frame gives an empty result with a flag.
    """
    if judge not in JUDGES:
        raise ImageError(f"unknown layer judge {judge!r}; choose one of {', '.join(JUDGES)}")
    t0 = time.perf_counter()
    c0 = time.process_time()
    matches, flags, pyr = locate_drip(model, image)
    res = _judged(model, matches, flags, pyr, judge)
    res.ms = (time.perf_counter() - t0) * 1000.0
    res.cpu_ms = (time.process_time() - c0) * 1000.0
    return res


def rejudge(model: DripModel, result: DripResult, judge: str) -> DripResult:
    """The same located parts of ``result`` judged by another layer judge."""
    if judge not in JUDGES:
        raise ImageError(f"unknown layer judge {judge!r}; choose one of {', '.join(JUDGES)}")
    t0 = time.perf_counter()
    c0 = time.process_time()
    res = _judged(model, result.matches, list(result.flags), result.pyramid, judge)
    res.ms = (time.perf_counter() - t0) * 1000.0
    res.cpu_ms = (time.process_time() - c0) * 1000.0
    return res


def _judged(model, matches, flags, pyr, judge) -> DripResult:
    if matches:
        if judge == "paper":
            layers, oscores, _ = judge_paper(model, matches, pyr)
        else:
            layers, oscores, _ = judge_intersection(model, matches, pyr)
    else:
        layers, oscores = [], []
    parts = []
    for m, layer, osc in zip(matches, layers, oscores):
        a = (m.angle_deg + 180.0) % 360.0 - 180.0
        parts.append(DripPart(x=m.x, y=m.y, angle_deg=a if a != -180.0 else 180.0, layer=layer,
                              score=float(m.score), overlap_score=float(osc), scrap=m.scrap,
                              bend_deg=m.bend_deg, small_x=m.small_xy[0], small_y=m.small_xy[1],
                              reason=m.reason))
    return DripResult(parts=parts, flags=flags, judge=judge, matches=matches, pyramid=pyr)


def pick_order(result: DripResult, include_lower: bool = False) -> list[DripPart]:
    """Parts in picking order: upper, non-scrap parts first, best match first.

    Lower and scrap parts are left out unless ``include_lower`` (then they follow,
    lower before scrap is not implied: upper non-scrap, upper scrap, lower).
    """
    def key(p: DripPart):
        return (p.layer != "upper", p.scrap, -p.overlap_score, -p.score)

    ordered = sorted(result.parts, key=key)
    if include_lower:
        return ordered
    return [p for p in ordered if p.layer == "upper" and not p.scrap]
