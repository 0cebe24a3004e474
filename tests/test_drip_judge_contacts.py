"""Layer judge where the tube tracer stops: a tube that starts across another part's
chamber is lost by the tracer (its taught cross-section was taken on the bare backlight),
yet its walls run on sharp over the chamber it lies on; probed straight on, they show it
on top, and the tube then goes on beneath the next part."""

from __future__ import annotations

import math

from mocks.drip_part import DripPartSpec
from mocks.drip_scene import DripScene, render_drip_scene, truth
from drip_fixtures import model  # noqa: F401 (shared fixture)
from vision.drip import judge_drip
import vision.drip.judge as J


def _tube_across_a_chamber_scene():
    # a dev draw of the lighting family (seed 2024, image 44), three of its parts: the
    # middle part's small-side tube starts on top of the first part's chamber and runs
    # on beneath the third part's chamber
    middle = DripPartSpec(1490.87, 313.03, 43.063, z=3, bend_deg=3.342,
                          end_bend_deg=(14.125, 0.232), scale=0.96824)
    below = DripPartSpec(1557.55, 316.27, -108.524, z=2, bend_deg=-1.866,
                         end_bend_deg=(15.607, 28.254), scale=1.01672)
    top = DripPartSpec(1620.03, 393.41, -78.759, z=4, bend_deg=-2.393,
                       end_bend_deg=(-29.548, -24.283), scale=1.01513)
    return DripScene(parts=[middle, below, top], lighting="low", seed=558899955)


def test_a_tube_lost_across_a_chamber_is_probed_on_top_of_it(model, monkeypatch):
    # the probe is an option (off by default: measured 4 images better, 6 worse over the
    # families, docs/DRIP.md); without it the middle part here is offered as upper, its
    # tube assumed to dive under the chamber it visibly lies on
    monkeypatch.setattr(J, "PROBE_TUBES", True)
    sc = _tube_across_a_chamber_scene()
    tr = truth(sc)
    assert [t["layer"] for t in tr] == ["lower", "lower", "upper"]
    res = judge_drip(model, render_drip_scene(sc))
    got = []
    for t in tr:
        p = min(res.parts, key=lambda q: math.hypot(q.x - t["x"], q.y - t["y"]))
        assert math.hypot(p.x - t["x"], p.y - t["y"]) < 5
        got.append(p.layer)
    assert got == ["lower", "lower", "upper"]
    tubes = [tb for m in res.matches for tb in m.extra.get("tubes", ()) if tb is not None]
    assert any(tb.get("probed") is not None for tb in tubes)
