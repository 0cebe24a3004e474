"""The drip-chamber template (seed 000, Sec. 2.3 B): what is kept of one taught part.

Template coordinates (u, v): origin at the grasp point (centre of the larger
chamber), u along the axis toward the larger chamber, v = u turned +90 deg
(image x right, y down: a positive angle turns +x toward +y).  Everything in
the model was measured on the training image by :func:`vision.drip.teach.teach_drip`;
what had to be assumed is in :data:`DEFAULT_PARAMS`, each with its range.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from cellctl.errors import ModelError
from vision.drip.preprocess import BACKLIGHT_WEIGHTS_RGB

log = logging.getLogger(__name__)

MODEL_KIND = "drip"
MODEL_VERSION = 2
LEVELS = (0, 1, 2, 3)       # pyramid levels kept (full, 1/2, 1/4, 1/8 resolution)
MAX_POINTS = {0: 1400, 1: 700, 2: 400, 3: 200}
#: contour labels: the two global contours (the outline's upper / lower side outside the
#: chambers), the four local contours (each chamber's upper / lower wall), inner edges
GLOBAL_UPPER, GLOBAL_LOWER, SMALL_UPPER, SMALL_LOWER, LARGE_UPPER, LARGE_LOWER, INNER = range(7)
LABEL_NAMES = ("global upper", "global lower", "small upper", "small lower", "large upper",
               "large lower", "inner")

#: model parameters: the value used, and the range it may take (documented in docs/DRIP.md)
PARAM_RANGES = dict(
    greediness=(0.9, (0.0, 1.0)),           # seed: search greediness 0.9
    min_score=(0.5, (0.3, 0.9)),            # seed: 0.5-0.55; fused global-local score
    max_overlap=(0.3, (0.0, 0.6)),          # seed: overlap coefficient 0.3 (paper's ROI rule)
    cut_px=(10.0, (0.0, 40.0)),             # seed: ends cut 10 px beyond the chambers
    chamber_width_frac=(0.55, (0.35, 0.8)),  # chamber = wider than neck + this x (its peak - neck)
    scrap_bend_deg=(12.0, (3.0, 30.0)),     # bend at the neck (against the taught part) = scrap
    max_bend_deg=(30.0, (5.0, 40.0)),       # search range of the small chamber about the neck
    scale_range=(0.08, (0.0, 0.2)),         # parts of one design differ in size by +-this
    tube_len_factor=(1.8, (1.0, 4.0)),      # a tube is followed up to this x its taught length
    angle_step_coarse_deg=(6.0, (6.0, 6.0)),
)
DEFAULT_PARAMS = {k: v[0] for k, v in PARAM_RANGES.items()}


def check_params(params: dict) -> dict:
    """Defaults updated by ``params``; unknown names or values out of range are a ModelError."""
    unknown = set(params) - set(DEFAULT_PARAMS)
    if unknown:
        raise ModelError(f"unknown drip parameters: {sorted(unknown)}")
    P = dict(DEFAULT_PARAMS)
    for k, v in params.items():
        lo, hi = PARAM_RANGES[k][1]
        try:
            v = float(v)
        except (TypeError, ValueError):
            raise ModelError(f"drip parameter {k} must be a number, got {v!r}") from None
        if not lo <= v <= hi:
            raise ModelError(f"drip parameter {k} = {v} is outside its range {lo}..{hi}")
        P[k] = v
    return P


@dataclass
class DripModel:
    """A taught drip-chamber template.

    levels : {level: dict(pts (K, 2) float32 template px at that level,
        dirs (K, 2) float32 unit gradient directions, labels (K,) int8,
        mag (float) median gradient magnitude at teach)}; level 0 also holds
        ``sharp`` (K,) float32: each point's edge strength on the training image
        (the layer judge's reference).
    footprint : (P, 2) float32 outline of the whole taught part (ends included).
    body : [(P, 2) small side, (P, 2) large side] outline of the part between the cut
        lines, split at the hinge (each side moves with its chamber).
    chambers : [(Q, 2) small, (Q, 2) large] convex outlines of the chambers.
    small_c, hinge : (2,) template px; centre of the small chamber, neck pivot.
    cut : (u0, u1) the cut lines; length_px, width_px: the cut template's size
        (Length_0, Width_0 of Eq. 9).  area_px : S_unit of Eq. 8.
    tubes : [small side, large side] dict(root (2,), heading (rad, template frame),
        hw (half width px), profile (S,) normalised cross-section, length_px (as
        taught), edge (median edge strength of its walls at teach), centre (M, 2) the
        traced centre line), or None where the part has no tube on that side.
    measured : what teach measured (chamber sizes, ratio, neck, tubes, S_unit), for
        the operator.  teach_pose : (x, y, angle_deg) of the taught part in its image.
    color : True when taught on a BGR image.  weights_rgb : Eq. 7 weights.
    params : :data:`DEFAULT_PARAMS` with the caller's overrides.
    """

    levels: dict
    footprint: np.ndarray
    body: list
    chambers: list
    small_c: np.ndarray
    hinge: np.ndarray
    cut: tuple[float, float]
    length_px: float
    width_px: float
    area_px: float
    tubes: list = field(default_factory=lambda: [None, None])
    measured: dict = field(default_factory=dict)
    teach_pose: tuple = (0.0, 0.0, 0.0)
    color: bool = True
    weights_rgb: tuple = BACKLIGHT_WEIGHTS_RGB
    params: dict = field(default_factory=lambda: dict(DEFAULT_PARAMS))
    #: derived tables (e.g. the coarse R-table), built on first use, never saved
    cache: dict = field(default_factory=dict, repr=False, compare=False)

    # -- model_io bridge: flat arrays + JSON-able meta --------------------------
    def to_arrays(self) -> tuple[dict, dict]:
        """Flat arrays and JSON meta for :func:`vision.model_io.save_model`."""
        arrays = {"footprint": self.footprint, "body_small": self.body[0],
                  "body_large": self.body[1], "chamber_small": self.chambers[0],
                  "chamber_large": self.chambers[1], "sharp0": self.levels[0]["sharp"]}
        for lv, d in self.levels.items():
            arrays[f"pts{lv}"] = d["pts"]
            arrays[f"dirs{lv}"] = d["dirs"]
            arrays[f"labels{lv}"] = d["labels"]
        tubes_meta = []
        for k, t in enumerate(self.tubes):
            if t is None:
                tubes_meta.append(None)
                continue
            arrays[f"tube{k}_profile"] = np.asarray(t["profile"], np.float64)
            arrays[f"tube{k}_centre"] = np.asarray(t["centre"], np.float32)
            tubes_meta.append({"root": [float(v) for v in t["root"]],
                               "heading": float(t["heading"]), "hw": float(t["hw"]),
                               "length_px": float(t["length_px"]), "edge": float(t["edge"])})
        meta = {"version": MODEL_VERSION, "small_c": [float(v) for v in self.small_c],
                "hinge": [float(v) for v in self.hinge], "cut": list(map(float, self.cut)),
                "length_px": self.length_px, "width_px": self.width_px,
                "area_px": self.area_px, "color": self.color, "tubes": tubes_meta,
                "measured": self.measured, "teach_pose": [float(v) for v in self.teach_pose],
                "weights_rgb": list(map(float, self.weights_rgb)), "params": dict(self.params),
                "mags": {str(lv): float(d["mag"]) for lv, d in self.levels.items()}}
        return arrays, meta

    @classmethod
    def from_arrays(cls, arrays: dict, meta: dict) -> "DripModel":
        """The inverse of :meth:`to_arrays`; a file of another version or a damaged one is a
        :class:`~cellctl.errors.ModelError` that says to teach again."""
        try:
            if int(meta.get("version", -1)) != MODEL_VERSION:
                raise ModelError(f"drip model version {meta.get('version')} is not supported "
                                 f"(this build reads version {MODEL_VERSION}); teach again")
            levels = {}
            for lv in LEVELS:
                pts = np.asarray(arrays[f"pts{lv}"], np.float32)
                dirs = np.asarray(arrays[f"dirs{lv}"], np.float32)
                labels = np.asarray(arrays[f"labels{lv}"], np.int8)
                if pts.ndim != 2 or pts.shape[1] != 2 or dirs.shape != pts.shape \
                        or labels.shape != (len(pts),) or len(pts) < 10:
                    raise ModelError(f"drip model level {lv} arrays are inconsistent; teach again")
                levels[lv] = dict(pts=pts, dirs=dirs, labels=labels, mag=float(meta["mags"][str(lv)]))
            levels[0]["sharp"] = np.asarray(arrays["sharp0"], np.float32)
            if levels[0]["sharp"].shape != (len(levels[0]["pts"]),):
                raise ModelError("drip model edge strengths are inconsistent; teach again")
            params = check_params(meta.get("params", {}))
            tubes = []
            for k, t in enumerate(meta["tubes"]):
                if t is None:
                    tubes.append(None)
                    continue
                tubes.append(dict(root=np.asarray(t["root"], np.float64), heading=float(t["heading"]),
                                  hw=float(t["hw"]), length_px=float(t["length_px"]),
                                  edge=float(t["edge"]),
                                  profile=np.asarray(arrays[f"tube{k}_profile"], np.float64),
                                  centre=np.asarray(arrays[f"tube{k}_centre"], np.float64)))
            m = cls(levels=levels, footprint=np.asarray(arrays["footprint"], np.float32),
                    body=[np.asarray(arrays["body_small"], np.float32),
                          np.asarray(arrays["body_large"], np.float32)],
                    chambers=[np.asarray(arrays["chamber_small"], np.float32),
                              np.asarray(arrays["chamber_large"], np.float32)],
                    small_c=np.asarray(meta["small_c"], np.float64),
                    hinge=np.asarray(meta["hinge"], np.float64), cut=tuple(meta["cut"]),
                    length_px=float(meta["length_px"]), width_px=float(meta["width_px"]),
                    area_px=float(meta["area_px"]), tubes=tubes, measured=dict(meta["measured"]),
                    teach_pose=tuple(meta["teach_pose"]), color=bool(meta["color"]),
                    weights_rgb=tuple(meta["weights_rgb"]), params=params)
        except ModelError:
            raise
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise ModelError(f"drip model is damaged or incomplete ({exc!r}); teach again") from None
        if not all(np.isfinite(a).all() for a in (m.footprint, m.small_c, m.hinge)):
            raise ModelError("drip model holds non-finite values; teach again")
        return m
