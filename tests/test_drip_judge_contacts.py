"""Layer judge on contacts the tube tracer does not follow: a tube that starts across
another part's chamber is lost by the tracer (its taught cross-section was taken on the
bare backlight), yet its walls run on sharp over the chamber it lies on."""

from __future__ import annotations

import math

from mocks.drip_part import DripPartSpec
from mocks.drip_scene import DripScene, render_drip_scene, truth
from drip_fixtures import model  # noqa: F401 (shared fixture)
from vision.drip import judge_drip


def _tube_along_a_chamber_scene():
    # the upper part's large-side tube starts at the edge of the lower part's small
    # chamber and runs along over its top (a dev draw of the lighting family)
    upper = DripPartSpec(1411.16, 1156.59, 26.834, z=2, bend_deg=-0.007,
                         end_bend_deg=(-30.99, 1.806), scale=0.9922)
    lower = DripPartSpec(1288.99, 1224.03, -175.392, z=1, bend_deg=-0.209,
                         end_bend_deg=(-34.71, -18.93), scale=1.0025)
    return DripScene(parts=[upper, lower], lighting="medium", seed=391929308)


def _layers(res, sc):
    out = []
    for t in truth(sc):
        p = min(res.parts, key=lambda q: math.hypot(q.x - t["x"], q.y - t["y"]))
        assert math.hypot(p.x - t["x"], p.y - t["y"]) < 5
        out.append((t["layer"], p.layer))
    return out


def test_a_tube_lost_across_a_chamber_is_probed_and_its_chamber_is_lower(model):
    # without the probe (judge.PROBE_TUBES = False) both parts were judged upper here
    sc = _tube_along_a_chamber_scene()
    assert [t["layer"] for t in truth(sc)] == ["upper", "lower"]
    res = judge_drip(model, render_drip_scene(sc))
    assert [p for _, p in _layers(res, sc)] == ["upper", "lower"]
    tubes = [tb for m in res.matches for tb in m.extra.get("tubes", ()) if tb is not None]
    assert any(tb.get("probed") is not None for tb in tubes)
