"""Vision models (corner templates, drip template) loaded once per file version.

Files are read by :mod:`vision.model_io` (npz, ``allow_pickle=False``); a
missing or damaged model is a :class:`~cellctl.errors.ModelError` naming
the file and what to do.  Paths are relative to ``cell.data_dir``.
"""

from __future__ import annotations

import dataclasses
import importlib
import logging
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from controller.config import resolve_path
from cellctl.errors import ModelError

log = logging.getLogger(__name__)

HINT = "teach it with `cellctl vision` or `cellctl calibrate` (simulated cell: --auto)"


class ModelCache:
    """``{path: (mtime, size, model)}``; reloads a file that changed."""

    def __init__(self):
        self._cache: dict[Path, tuple[tuple, Any]] = {}
        self._derived: dict[str, tuple[tuple, Any]] = {}

    def _load(self, cfg: dict, rel: str, func_name: str) -> Any:
        path = resolve_path(cfg, rel)
        try:
            st = os.stat(path)
        except OSError:
            raise ModelError(f"model file {path} not found; {HINT}") from None
        stamp = (st.st_mtime_ns, st.st_size)
        hit = self._cache.get(path)
        if hit is not None and hit[0] == stamp:
            return hit[1]
        loader = getattr(importlib.import_module("vision.model_io"), func_name)
        try:
            model = loader(path)
        except ModelError:
            raise
        except (OSError, ValueError, KeyError) as exc:
            raise ModelError(f"model file {path} is damaged ({exc}); {HINT}") from None
        self._cache[path] = (stamp, model)
        log.info("model loaded: %s", path)
        return model

    def corner(self, cfg: dict, rel: str) -> Any:
        return self._load(cfg, rel, "load_corner_model")

    def corner_outline(self, cfg: dict, rel: str, band_px: float) -> Any:
        """The corner model of ``rel`` reduced to its two arms (:func:`outline_model`),
        recomputed when the file changes."""
        model = self.corner(cfg, rel)
        key = ("outline", id(model), float(band_px))
        hit = self._derived.get(rel)
        if hit is not None and hit[0] == key:
            return hit[1]
        out = outline_model(model, band_px)
        self._derived[rel] = (key, out)
        return out

    def drip(self, cfg: dict, rel: str) -> Any:
        return self._load(cfg, rel, "load_drip_model")


def outline_model(model, band_px: float = 2.5, min_points: int = 40):
    """The corner template reduced to the edge points on the corner's two arms.

    The target of the DP recipe is the back plate's corner of the backlight
    module: the product geometry (``target_corner_mm``) names that corner, and the
    films laminated on the module lie a few tenths of a mm differently on every
    module (their edges and textures inside the taught ROI are not the target).
    Only the points within ``band_px`` of the two straight arms through the taught
    corner, with their gradient across the arm, are kept.

    The arms' directions come from the model's surface rectangle (it lies inside the
    corner, on the bisector of the arms: :func:`vision.corner.corner_rois`), refined
    by the points themselves (narrowing bands of 8, 4, ``band_px`` px).

    Parameters
    ----------
    model : vision.corner.CornerModel
        Points relative to the taught corner, pixels (x right, y down; a positive
        angle turns +x toward +y).
    band_px : float
        Largest distance of a kept point from an arm, pixels.
    min_points : int
        Fewer points left than this (a template taught off the outline): the model
        is returned unchanged and a warning logged.

    Returns
    -------
    CornerModel
        A copy with ``points_xy`` / ``dirs_xy`` reduced; the rest as taught.
    """
    p = np.asarray(model.points_xy, np.float64)
    d = np.asarray(model.dirs_xy, np.float64)
    r = np.asarray(model.surface_rect, np.float64)
    bis = math.atan2(0.5 * (r[1] + r[3]), 0.5 * (r[0] + r[2]))
    keep = np.zeros(len(p), bool)
    for a in (bis - math.pi / 4, bis + math.pi / 4):
        for band in (8.0, 4.0, float(band_px)):
            e = np.array([math.cos(a), math.sin(a)])
            along, across = p @ e, p @ np.array([-e[1], e[0]])
            far = (along > 20.0) & (np.abs(across) < band) & (np.abs(d @ e) < 0.5)
            if far.sum() >= 8:
                a += math.atan(float(np.median(across[far] / along[far])))
        e = np.array([math.cos(a), math.sin(a)])
        along, across = p @ e, p @ np.array([-e[1], e[0]])
        keep |= (along > -band_px) & (np.abs(across) < band_px) & (np.abs(d @ e) < 0.5)
    if keep.sum() < min_points:
        log.warning("corner template: only %d of %d points on the outline; using it as taught",
                    int(keep.sum()), len(p))
        return model
    log.info("corner template reduced to its outline: %d of %d points", int(keep.sum()), len(p))
    return dataclasses.replace(model, points_xy=np.ascontiguousarray(model.points_xy[keep]),
                               dirs_xy=np.ascontiguousarray(model.dirs_xy[keep]), _cache={})
