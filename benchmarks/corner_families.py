"""Scene families of the corner benchmark: what is taught, what is searched, the truth.

* ``easy`` / ``medium`` / ``hard``: the first benchmark's rendered difficulties
  (:func:`mocks.dp_scene.random_dp_scene`), taught from one medium teaching scene with
  the tight default ROIs of :func:`vision.corner.corner_rois` (the same draws as before).
* ``random``: the randomized family (:mod:`mocks.dp_family`), taught as the issue's CLI
  contract says (a 400x400 shape ROI centred on the corner, the 160x160 surface ROI from
  +20 to +180 px inside), from several teaching scenes, each used on its share of the
  find scenes.
* ``validation``: a folder with ``truth.json`` and PNGs (the independent generator's
  scenes; named on the command line, never read by default), taught with its own ROIs.

Rendered scenes are written once as PNG under ``benchmarks/out/corner_scenes/`` (named by
a hash of the scene, so a renderer change draws them anew) and read back with
``cv2.imread`` as the CLI reads files.  Truth angles are relative to the teaching scene.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from benchmarks.report import ROOT
from mocks.dp_family import family_scene, family_teach_scene, issue_rois
from mocks.dp_scene import random_dp_scene, render_dp_scene, teaching_dp_scene
from vision.corner import corner_rois

CACHE = ROOT / "benchmarks" / "out" / "corner_scenes"
OLD = ("easy", "medium", "hard")


@dataclass
class Teach:
    """One teaching image and the teach-corner arguments (pixels, x right, y down)."""

    path: str
    corner_xy: tuple
    shape_roi: tuple
    surface_roi: tuple
    angle_deg: float = 0.0


@dataclass
class Family:
    """Teaching images and scenes; ``items``: (path, truth (x, y, angle_deg rel. to the
    teaching scene) or None for a negative, index into ``teach``)."""

    name: str
    teach: list = field(default_factory=list)
    items: list = field(default_factory=list)
    scenes: list = field(default_factory=list)   # the rendered families' DpScene per item

    @property
    def n_pos(self) -> int:
        return sum(1 for _, t, _ in self.items if t is not None)


def _png(scene, folder: str) -> str:
    """Render ``scene`` to a cached PNG (key: the scene's repr, which holds every parameter)."""
    d = CACHE / folder
    d.mkdir(parents=True, exist_ok=True)
    key = hashlib.sha1(repr(scene).encode()).hexdigest()[:16]
    path = d / f"{key}.png"
    if not path.exists():
        tmp = path.with_suffix(".tmp.png")
        cv2.imwrite(str(tmp), render_dp_scene(scene))
        tmp.replace(path)
    return str(path)


def old_families(n_pos: int, n_neg: int, seed: int = 2024) -> list[Family]:
    """easy, medium, hard as the first benchmark drew them (one rng in that order)."""
    rng = np.random.default_rng(seed)
    tr = teaching_dp_scene(np.random.default_rng(99), "medium")
    p = tr.plate
    sh, su = corner_rois((p.x_px, p.y_px), p.angle_deg, image_shape=(tr.height, tr.width))
    teach = Teach(_png(tr, "old"), (p.x_px, p.y_px), sh, su, p.angle_deg)
    out = []
    for diff in OLD:
        fam = Family(diff, [teach])
        for i in range(n_pos + n_neg):
            sc = random_dp_scene(rng, diff, positive=i < n_pos)
            truth = None if sc.plate is None else (sc.plate.x_px, sc.plate.y_px,
                                                   sc.plate.angle_deg - p.angle_deg)
            fam.items.append((_png(sc, "old"), truth, 0))
        out.append(fam)
    return out


def random_family(n_pos: int, n_neg: int, n_teach: int = 4, seed: int = 11) -> Family:
    """The randomized family: ``n_teach`` teaching scenes, the finds dealt round-robin."""
    rng = np.random.default_rng(seed)
    fam = Family("random")
    for _ in range(n_teach):
        tr = family_teach_scene(rng)
        sh, su = issue_rois((tr.plate.x_px, tr.plate.y_px))
        fam.teach.append(Teach(_png(tr, "random"), (tr.plate.x_px, tr.plate.y_px), sh, su, 0.0))
    kinds = [True] * n_pos + [False] * n_neg
    rng.shuffle(kinds)
    for i, pos in enumerate(kinds):
        sc = family_scene(rng, positive=pos)
        truth = (sc.plate.x_px, sc.plate.y_px, sc.plate.angle_deg) if pos else None
        fam.items.append((_png(sc, "random"), truth, i % n_teach))
        fam.scenes.append(sc)
    return fam


def validation_family(folder) -> Family:
    """Scenes and truth of a validation folder (``truth.json`` as its README describes)."""
    folder = Path(folder)
    t = json.loads((folder / "truth.json").read_text())
    tr = t["train"]
    c = tr["corner"]
    fam = Family("validation", [Teach(str(folder / tr["image"]), (float(c["x"]), float(c["y"])),
                                      tuple(tr["shape_roi"]), tuple(tr["surface_roi"]),
                                      float(c.get("angle", 0.0)))])
    for name, g in sorted(t["scenes"].items()):
        truth = None if g is None else (float(g["x"]), float(g["y"]),
                                        float(g["angle"]) - float(c.get("angle", 0.0)))
        fam.items.append((str(folder / name), truth, 0))
    return fam


def angle_error_deg(a: float, b: float) -> float:
    """|a - b| folded into [0, 180] degrees."""
    return abs(((a - b) + 180.0) % 360.0 - 180.0)


def position_error_px(x: float, y: float, truth) -> float:
    if truth is None or not (math.isfinite(x) and math.isfinite(y)):
        return math.inf
    return math.hypot(x - truth[0], y - truth[1])
