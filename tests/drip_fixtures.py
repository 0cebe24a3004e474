"""Drip models the drip test modules share (module-scoped: taught once per module).

``model``: the default design taught at 0 deg; ``other``: another supplier's design
(elliptical chambers, thin tubes) taught at -25 deg, as ``(design, model)``.  A module
takes them with ``from drip_fixtures import model, other``.
"""

from __future__ import annotations

import numpy as np
import pytest

from mocks.drip_part import random_design
from mocks.drip_scene import render_drip_scene, teach_scene, truth
from vision.drip import teach_drip


@pytest.fixture(scope="module")
def model():
    ts = teach_scene(angle_deg=0.0)
    return teach_drip(render_drip_scene(ts), (ts.parts[0].x_px, ts.parts[0].y_px), 0.0)


@pytest.fixture(scope="module")
def other():
    """Another supplier's design (elliptical chambers, thin tubes) and its model."""
    d = random_design(np.random.default_rng(3))
    ts = teach_scene(-25.0, design=d)
    t = truth(ts)[0]
    return d, teach_drip(render_drip_scene(ts), (t["x"], t["y"]), t["angle_deg"])
