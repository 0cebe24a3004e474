"""Occlusion: the diffuser plate lies on top of everything in view.

Image frame: x right, y down, pixels; a positive angle turns +x toward +y.

What lies under a thick diffuser plate is seen only through its diffusion (tens of pixels),
so no sharp corner can lie inside a plate's corner.  A candidate with another candidate's
sharp corner inside its interior is a film's or the module's corner around the plate's
(nested quadrants), not the plate's.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

NESTED = (0.7, 0.9)       # a sharp corner scoring this much inside a candidate's interior: 1 .. 0 left


def occluded(model, matches, edge_of, rescore):
    """Occlusion: the plate is the topmost layer, so nothing sharp lies inside its corner.

    What lies under a diffuser plate is seen only through its diffusion (tens of pixels), so
    a candidate with another candidate's *sharp* corner (both arms' edges peaks at their
    lines, not ramps: ``edge_of``) inside its interior -- past the interior's margin from
    both arms, at any depth -- is not the plate's corner: it is a film's or the module's
    corner around the plate's.  Its plate score is scaled by ``(hi - s) / (hi - lo)``
    clipped to [0, 1], ``s = min(F, sharpness)`` of the sharpest such corner.

    Parameters
    ----------
    model : CornerModel
        A two-arm model (``has_arms``).
    matches : list of CornerMatch
        Every scored candidate (image frame: x right, y down, pixels; a positive angle
        turns +x toward +y).
    edge_of : dict
        ``(x, y, angle_deg)`` -> the geometric mean of the two arms' sharp-segment shares.
    rescore : callable
        ``rescore(match, new_surface_score)`` -> the hybrid score U with that plate score.

    Returns
    -------
    list of CornerMatch
        The same candidates, in the same order, with S and U lowered where occluded.
    """
    o, e1, e2, _ = model.arm_frame()
    lo, hi = NESTED
    m_in = max(float(model.interior_px[0]), 4.0)
    corners, bases = [], []
    for m in matches:
        a = math.radians(m.angle_deg)
        R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        corners.append(np.array([m.x, m.y]) + R @ o)
        bases.append(np.linalg.inv(np.column_stack([R @ e1, R @ e2])))
    sharp = [min(m.shape_score, edge_of.get((m.x, m.y, m.angle_deg), 0.0)) for m in matches]
    out = []
    for i, m in enumerate(matches):
        worst = 0.0
        for j in range(len(matches)):
            if j != i and sharp[j] > lo and (bases[i] @ (corners[j] - corners[i])).min() >= m_in:
                worst = max(worst, sharp[j])
        k = float(np.clip((hi - worst) / (hi - lo), 0.0, 1.0))
        if k < 1.0:
            s = m.surface_score * k
            m = replace(m, surface_score=s, score=rescore(m, s))
        out.append(m)
    return out
