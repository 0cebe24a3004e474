"""One radial lens term solved jointly with the planar mapping (:mod:`calib.planar`).

A DP camera calibrated by moving a mark over the whole field of view sees the
lens's radial distortion as a residual the affine map cannot take up (0.2-0.4 px
at the image corners for a good industrial lens, i.e. 0.01-0.02 mm at
0.05 mm/px).  With views spread over the field it is observable: ``k1`` about
the image centre (principal point assumed there; a real lens's offset of a few
tens of pixels changes the correction by a fraction of it) is solved by
minimising the joint fit's squared residuals; the stored model is an ordinary
``calib.lens.LensModel`` so that :class:`calib.calibfile.CameraCalibration`
undistorts before the mapping as for a chessboard-calibrated lens.

Pixels: x right, y down; radius normalised to half the image diagonal.
"""

from __future__ import annotations

import math

import numpy as np

from calib.planar import PlanarFit, _joint_lstsq, fit_planar_mapping


def radial_lens(k1: float, image_size_wh):
    """A one-term radial lens about the image centre: ``calib.lens.LensModel`` with
    ``f = cx = half the diagonal``-normalised radius, ``dist = [k1, 0, 0, 0, 0]``
    (OpenCV's model: a point at normalised ideal radius r appears at r (1 + k1 r^2),
    r = 1 at the image corner)."""
    from calib.lens import LensModel
    w, h = int(image_size_wh[0]), int(image_size_wh[1])
    f = math.hypot(w, h) / 2.0
    K = np.array([[f, 0.0, (w - 1) / 2.0], [0.0, f, (h - 1) / 2.0], [0.0, 0.0, 1.0]])
    return LensModel(K, np.array([float(k1), 0.0, 0.0, 0.0, 0.0]), (w, h))


def fit_radial(p, t, a_deg, image_size_wh, evidence_level=None, prior_k1_std=None,
               **kw) -> PlanarFit:
    """The planar fit with one radial distortion term solved jointly: the inliers of a
    fit without it, then the k1 that minimises the joint fit's squared residuals
    (parabolic steps; the residual is nearly quadratic in k1), then the fit again on
    the undistorted pixels."""
    from calib.lens import undistort_px
    base = fit_planar_mapping(p, t, a_deg, **kw)
    mask = base.inliers
    model = kw.get("model", "affine2d")
    a_rad = np.radians(a_deg) if base.rotation_solved else np.zeros(len(p))
    flip = model == "similarity" and base.mirrored

    def sse(k1: float) -> float:
        q = undistort_px(radial_lens(k1, image_size_wh), p)
        res = _joint_lstsq(q, t, a_rad, mask, model, flip, base.rotation_solved)[4]
        return float(np.sum(res[mask] ** 2))

    k, h = 0.0, 5e-4
    for _ in range(4):
        s0, sm, sp = sse(k), sse(k - h), sse(k + h)
        curv = sp + sm - 2 * s0
        step = 0.5 * h * (sm - sp) / curv if curv > 0 else (h if sp < sm else -h)
        k = float(np.clip(k + np.clip(step, -4 * h, 4 * h), -0.02, 0.02))
        h *= 0.3
    # does the term explain the residuals beyond noise? (F-test of one extra parameter)
    s0, s1 = sse(0.0), sse(k)
    dof = max(2 * int(mask.sum()) - (9 if base.rotation_solved else 7), 1)
    f_stat = (s0 - s1) / max(s1 / dof, 1e-30)
    evidence = {"k1": float(k), "f_stat": float(f_stat), "kept": True}
    if prior_k1_std:
        # a Gaussian prior on k1 (how much distortion a lens of this class has): the
        # least-squares k1 shrunk by its information against the prior's
        h = 1e-4
        curv = (sse(k + h) + sse(k - h) - 2 * s1) / (2 * h * h)     # SSE = s1 + C (k - k^)^2
        info = max(curv, 0.0) / max(s1 / dof, 1e-30)
        w = info / (info + 1.0 / float(prior_k1_std) ** 2)
        evidence.update(k1_lsq=float(k), shrink=float(w))
        k = float(k * w)
        evidence["k1"] = k
    if evidence_level is not None:
        evidence["f_critical"] = _f1_critical(evidence_level, dof)
        if f_stat < evidence["f_critical"]:
            base.radial_evidence = dict(evidence, kept=False)
            return base
    lens = radial_lens(k, image_size_wh)
    fit = fit_planar_mapping(undistort_px(lens, p), t, a_deg, **kw)
    fit.radial_evidence = evidence
    fit.lens = lens
    from calib.lens import distort_px
    fit.rotation_centre_px = distort_px(lens, fit.rotation_centre_px)[0]
    for o in fit.outliers:
        o["pixel"] = [float(v) for v in p[o["index"]]]
    return fit


def _f1_critical(alpha: float, dof: int) -> float:
    """Upper ``alpha`` quantile of F(1, dof) = t(dof)^2 (Cornish-Fisher for t)."""
    from statistics import NormalDist
    z = NormalDist().inv_cdf(1.0 - alpha / 2.0)
    d = float(dof)
    t = z + (z ** 3 + z) / (4 * d) + (5 * z ** 5 + 16 * z ** 3 + 3 * z) / (96 * d * d)
    return t * t
