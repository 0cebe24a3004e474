"""Footprints of located drip chambers: where a part lies in the image (image px, x right,
y down), for the layer judge.

A footprint is the fitted body (both sides of the neck) and the traced tubes (with
any stretch found or assumed to go on beneath another part), rasterised at 1/2
resolution on its bounding box, with the same shrunk and grown, and the part's own
edge points marked (per orientation) so that another part's measurement can leave
them out.  Pure numpy/OpenCV, no I/O.
"""

from __future__ import annotations

import cv2
import numpy as np

from vision.drip import tubes as TB
from vision.drip.locate import Match
from vision.drip.model import DripModel


def tubes_key(m: Match) -> tuple:
    """What a match's tube-derived caches depend on: which tubes are traced and hidden."""
    return tuple((id(t), len(t["centre"]), len(t.get("hidden", ()))) if t is not None else None
                 for t in m.extra.get("tubes", ()))


def footprint_polys(model: DripModel, m: Match, thin_px: float | None = None) -> list[np.ndarray]:
    """The part's outline pieces in image px: the body on both sides of the neck and the
    traced tubes (when traced).  With ``thin_px``, only the tubes narrower than that.
    Cached in the match until its tubes change."""
    key = tubes_key(m)
    cache = m.extra.setdefault("_fp_cache", {})
    hit = cache.get(thin_px)
    if hit is not None and hit[0] == key:
        return hit[1]
    polys = _polys(model, m, thin_px)
    cache[thin_px] = (key, polys)
    return polys


def _polys(model: DripModel, m: Match, thin_px: float | None) -> list[np.ndarray]:
    polys = [] if thin_px is not None else list(m.extra["body"])
    for t in m.extra.get("tubes", ()):
        if t is not None and len(t["centre"]) >= 2 and (thin_px is None or t["hw"] < thin_px):
            polys.append(TB.tube_polygon(t["centre"], t["hw"] + 1.0))
        if thin_px is None and t is not None and "hidden" in t:
            polys.append(TB.tube_polygon(t["hidden"], t["hw"] + 1.0))
    return polys


def bounds(polys):
    allp = np.concatenate(polys, 0)
    return allp.min(0), allp.max(0)


def raster(polys, x0: int, y0: int, w: int, h: int) -> np.ndarray:
    mask = np.zeros((h, w), np.uint8)
    cv2.fillPoly(mask, [np.round((p - (x0, y0)) * 4).astype(np.int32) for p in polys], 255,
                 shift=2)
    return mask


class Footprint:
    """A part's footprint rasterised at 1/2 resolution on its bounding box, with the same
    footprint shrunk by ``inner_px`` and grown by ``outer_px`` (full-res px; fast
    rectangular kernels)."""

    def __init__(self, polys, inner_px: int = 3, outer_px: int = 8):
        lo, hi = bounds(polys)
        m = max(outer_px, 12) + 4
        self.x0, self.y0 = int(np.floor(lo[0])) - m, int(np.floor(lo[1])) - m
        w = (int(np.ceil(hi[0])) + m - self.x0) // 2 + 1
        h = (int(np.ceil(hi[1])) + m - self.y0) // 2 + 1
        self.full = np.zeros((h, w), np.uint8)
        cv2.fillPoly(self.full, [np.round((p - (self.x0, self.y0)) * 2).astype(np.int32)
                                 for p in polys], 255, shift=2)
        ki, ko = max(1, inner_px // 2), max(1, outer_px // 2)
        self.inner = cv2.erode(self.full, np.ones((2 * ki + 1,) * 2, np.uint8))
        self.outer = cv2.dilate(self.full, np.ones((2 * ko + 1,) * 2, np.uint8))
        self.near = cv2.dilate(self.full, np.ones((13,) * 2, np.uint8))   # 12 px
        self.edges = None

    def add_edges(self, pts: np.ndarray, grow_px: int = 4, dirs: np.ndarray | None = None) -> None:
        """Mark the part's own edge points (grown by ``grow_px``): another part's points
        there measure this part's edges, not their own.  With ``dirs`` (unit gradient
        directions of ``pts``) also per orientation (:meth:`parallel`)."""
        h, w = self.full.shape
        e = np.zeros_like(self.full)
        xi = np.rint((pts[:, 0] - self.x0) * 0.5).astype(np.int64)
        yi = np.rint((pts[:, 1] - self.y0) * 0.5).astype(np.int64)
        ok = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
        e[yi[ok], xi[ok]] = 255
        k = max(1, grow_px // 2)
        ker = np.ones((2 * k + 1,) * 2, np.uint8)
        self.edge_bins = None
        if dirs is None:
            self.edges = cv2.dilate(e, ker)
            return
        # the all-orientation mask and the N_ORIENT per-orientation masks stacked with k
        # zero rows between them: one dilation, the same pixels as one dilation each
        # (rows of zeros are what the constant border gives a max filter there)
        b = orientation_bin(dirs)
        g = h + k
        stack = np.zeros(((N_ORIENT + 1) * g, w), np.uint8)
        stack[:h] = e
        stack[(b[ok] + 1) * g + yi[ok], xi[ok]] = 255
        grown = cv2.dilate(stack, ker)
        self.edges = grown[:h]
        self.edge_bins = np.stack([grown[(q + 1) * g:(q + 1) * g + h]
                                   for q in range(N_ORIENT)]) > 0

    def parallel(self, pts: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """Points lying on this part's edges that run within ~45 deg of the point's own edge
        (orientation bins b-1..b+1 of 30 deg): there the profile along the point's normal
        would measure this part's edge.  An edge crossing at a steep angle adds no
        derivative along the point's normal: the points on it stay measurable (where two
        outlines cross, the upper one runs on sharp).  Falls back to :meth:`contains`
        "edges" without orientations."""
        if self.edge_bins is None:
            return self.contains(pts, "edges")
        out = np.zeros(len(pts), bool)
        if len(pts) == 0:
            return out
        xi, yi, ok = self._cells(pts, self.full.shape)
        b = orientation_bin(dirs[ok])
        x, y = xi[ok], yi[ok]
        eb = self.edge_bins
        out[ok] = eb[b, y, x] | eb[(b + 1) % N_ORIENT, y, x] | eb[(b - 1) % N_ORIENT, y, x]
        return out

    def _cells(self, pts: np.ndarray, shape) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Half-resolution mask cells of full-resolution points (x right, y down): column,
        row and whether the cell lies inside a mask of ``shape``."""
        h, w = shape
        xi = np.rint((pts[:, 0] - self.x0) * 0.5).astype(np.int64)
        yi = np.rint((pts[:, 1] - self.y0) * 0.5).astype(np.int64)
        return xi, yi, (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)

    def contains(self, pts: np.ndarray, which: str = "inner") -> np.ndarray:
        mask = getattr(self, which)
        out = np.zeros(len(pts), bool)
        if len(pts) == 0:
            return out
        xi, yi, ok = self._cells(pts, mask.shape)
        out[ok] = mask[yi[ok], xi[ok]] > 0
        return out


N_ORIENT = 6     # edge orientation bins (30 deg, modulo 180 deg)


def orientation_bin(dirs: np.ndarray) -> np.ndarray:
    """(N,) int orientation bin of unit directions (N, 2), modulo 180 deg."""
    th = np.mod(np.arctan2(dirs[:, 1], dirs[:, 0]), np.pi)
    return np.minimum((th / (np.pi / N_ORIENT)).astype(np.int64), N_ORIENT - 1)


def shared_px(pa, pb) -> int:
    (la, ha), (lb, hb) = bounds(pa), bounds(pb)
    lo, hi = np.maximum(la, lb), np.minimum(ha, hb)
    if np.any(hi <= lo):
        return 0
    x0, y0 = int(lo[0]), int(lo[1])
    w, h = int(hi[0] - x0) + 2, int(hi[1] - y0) + 2
    return int(cv2.countNonZero(cv2.bitwise_and(raster(pa, x0, y0, w, h), raster(pb, x0, y0, w, h))))
