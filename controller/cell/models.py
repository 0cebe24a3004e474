"""Vision models (corner templates, drip template) loaded once per file version.

Files are read by :mod:`vision.model_io` (npz, ``allow_pickle=False``); a
missing or damaged model is a :class:`~controller.errors.ModelError` naming
the file and what to do.  Paths are relative to ``cell.data_dir``.
"""

from __future__ import annotations

import importlib
import logging
import os
from pathlib import Path
from typing import Any

from controller.config import resolve_path
from controller.errors import ModelError

log = logging.getLogger(__name__)

HINT = "teach it with `cellctl vision` or `cellctl calibrate` (simulated cell: --auto)"


class ModelCache:
    """``{path: (mtime, size, model)}``; reloads a file that changed."""

    def __init__(self):
        self._cache: dict[Path, tuple[tuple, Any]] = {}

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
        loader = _load_drip_model if func_name == "load_drip_model" else \
            getattr(importlib.import_module("vision.model_io"), func_name)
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

    def drip(self, cfg: dict, rel: str) -> Any:
        return self._load(cfg, rel, "load_drip_model")


def _load_drip_model(path):
    """vision.model_io generic loader (kind "drip") + DripModel.from_arrays."""
    from vision.drip import MODEL_KIND, DripModel
    from vision.model_io import load_model
    arrays, meta = load_model(path, MODEL_KIND)
    return DripModel.from_arrays(arrays, meta)
