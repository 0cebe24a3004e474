"""Teaching a corner model: the two arms of the corner, or (for other shapes) its edges.

Image frame: x right, y down, pixels; a positive angle turns +x toward +y.

A plate corner is taught as its two straight arms (:mod:`vision.corner.arms`): the edge
points of the shape ROI that lie on the two long straight edges ending at the given
corner are kept, everything else in the ROI -- films, dots, holes, the edges of what
lies under or around the plate, which are not there in the next image -- is dropped.
The template is then the arms themselves, sampled every pixel, each placed where the
gray profile across it crosses half way between the plate's and the outside's levels
(:func:`vision.corner.teach_edges.straighten`).  A template that is not a two-arm
corner (a machined part, a mark) keeps every edge of its ROI, as before.
"""

from __future__ import annotations

import logging
import math

import cv2
import numpy as np

from cellctl.errors import ImageError
from vision.corner import extend, plate
from vision.corner import surface as surf
from vision.corner.arms import arm_points, find_arms
from vision.corner.image import check_roi, gradients, to_gray
from vision.gradient import magnitude
from vision.corner.model import POLARITIES, CornerModel, _default_surface_roi, _subpixel_edges, surf_gain

log = logging.getLogger(__name__)

MOSTLY_BACKGROUND = 0.5   # warn when fewer than this share of the ROI's edge points is kept
TEXTURED_RATIO = 50.0     # a taught inside with this much more energy than noise is no plate


def _domain(shape, mask, exclude) -> np.ndarray | None:
    """Boolean (H, W) map of the pixels the template may use (None: all)."""
    if mask is None and not exclude:
        return None
    h, w = shape
    if mask is not None:
        m = np.asarray(mask)
        if m.ndim == 3:
            m = m[..., 0]
        if m.shape != (h, w):
            raise ImageError(f"mask is {m.shape[1]}x{m.shape[0]} px, the training image {w}x{h}")
        dom = m != 0
    else:
        dom = np.ones((h, w), bool)
    for r in exclude or ():
        x0, y0, x1, y1 = check_roi(r, (h, w), "excluded rectangle")
        dom[y0:y1, x0:x1] = False
    return dom


def _edges(gray, roi, smooth_sigma, canny_low, canny_high, min_component_px, domain):
    """Canny edge pixels of the ROI (image coordinates), with the gradients of the image."""
    x0, y0, x1, y1 = roi
    g32 = gray.astype(np.float32)
    gx, gy = gradients(g32, smooth_sigma)
    mag = magnitude(gx, gy)
    sm = cv2.GaussianBlur(gray, (0, 0), smooth_sigma) if smooth_sigma > 0 else gray
    roi_mag = mag[y0:y1, x0:x1]
    # noise-relative thresholds: gradient magnitudes of noise are Rayleigh-distributed
    # (median ~1.18 sigma); most of a corner ROI is flat, so its median is the noise level
    noise_mag = float(np.median(roi_mag))
    if canny_high is None:
        canny_high = max(8.0, 5.0 * noise_mag, 0.15 * float(np.percentile(roi_mag, 99.5)))
    if canny_low is None:
        canny_low = max(4.0, 0.5 * canny_high)
    edges = cv2.Canny(sm[y0:y1, x0:x1], canny_low, canny_high, apertureSize=3, L2gradient=True)
    if domain is not None:
        edges[~domain[y0:y1, x0:x1]] = 0
    # short chains are texture and noise for an every-edge template; the arm search uses
    # them all (a soft, low-contrast arm breaks into short Canny chains)
    _, labels, stats, _ = cv2.connectedComponentsWithStats(edges, connectivity=8)
    long_ = ~np.isin(labels, np.flatnonzero(stats[:, cv2.CC_STAT_AREA] < min_component_px))
    ys, xs = np.nonzero(edges)
    return xs + x0, ys + y0, long_[ys, xs], gx, gy, mag


def _signs(gx, gy, pts_img, normals, r_px: int = 2) -> np.ndarray:
    """+1/-1 per arm point: the sign of the image gradient along the arm's normal there
    (averaged over a few pixels; +1 where there is no contrast)."""
    acc = np.zeros(len(pts_img))
    for dt in range(-r_px, r_px + 1):
        q = pts_img + dt * normals
        xi = np.clip(np.rint(q[:, 0]).astype(int), 0, gx.shape[1] - 1)
        yi = np.clip(np.rint(q[:, 1]).astype(int), 0, gx.shape[0] - 1)
        acc += gx[yi, xi] * normals[:, 0] + gy[yi, xi] * normals[:, 1]
    # within a 24 px segment the sign is taken as one (a plate's contrast changes where
    # the film under it changes, not from pixel to pixel)
    return np.where(acc >= 0, 1.0, -1.0)


def teach_corner(image, corner_xy, shape_roi, surface_roi=None, *, polarity: str = "ignore_local_polarity",
                 lambda_: float | None = None, tau_score: float = 0.8, tau_grad: float = 0.98,
                 min_contrast: float | None = None, canny_low: float | None = None,
                 canny_high: float | None = None, smooth_sigma: float = 1.5,
                 min_component_px: int = 30, noise_floor: float = 1.5,
                 max_points: int = 1500, straight_edges: bool = True, mask=None, exclude=(),
                 arms: bool = True) -> CornerModel:
    """Teach a corner model from one training image.

    Parameters
    ----------
    image : ndarray (H, W) uint8/uint16, or BGR/BGRA colour (see :mod:`vision.corner.image`)
    corner_xy : (float, float)
        The reference point (the corner), pixels, x right, y down.
    shape_roi : (x0, y0, x1, y1)
        Where the corner's edges are looked for (x1, y1 exclusive).
    surface_roi : (x0, y0, x1, y1), optional
        A part of the plate's interior near the corner: it says on which side of the arms
        the plate lies, and how far into the plate the surface score looks.  Default: a
        square inside the two arms.
    polarity : {'use_polarity', 'ignore_global_polarity', 'ignore_local_polarity'}
        Default ignores local polarity: along its edges a plate may be brighter than
        one film and darker than another.
    lambda_ : float, optional
        Weight of the shape score in the hybrid score (see :func:`vision.corner.find_corners`):
        default 0.5, or 1 (shape alone, with a warning) when the taught inside cannot be
        measured against the sensor noise (clipped, or far quieter than the image's noise:
        saturated or smoothed), so that the plate score would say nothing.
    tau_score, tau_grad : float
        Kept for model files of the first release (paper's T_global / T_local targets).
    min_contrast : float, optional
        Gradient magnitude (Sobel units) below which an image point has no orientation
        (default 3).
    canny_low, canny_high : float, optional
        Canny thresholds (Sobel L2 magnitude); default from the ROI's magnitudes.
    smooth_sigma : float
        Gaussian sigma before Sobel (px), used again at find time.
    min_component_px : int
        Edge chains shorter than this are dropped (texture, noise).
    noise_floor : float
        Sensor noise floor (gray std) of the first release's surface template.
    max_points : int
        The template is thinned evenly to at most this many points.
    straight_edges : bool
        Place each arm where its gray profile crosses half way between the plate's and the
        outside's levels (:func:`vision.corner.teach_edges.straighten`).
    mask : ndarray (H, W), optional
        Nonzero where the template may take edges (HALCON's domain); the rest is ignored.
    exclude : sequence of (x0, y0, x1, y1)
        Rectangles whose edges are ignored.
    arms : bool
        Look for the corner's two straight arms (default); False keeps every edge of the
        ROI (the first release's template).

    Returns
    -------
    CornerModel
        ``teach_info`` says what was kept (arm lengths and angles, points kept and
        dropped, warnings).

    Raises
    ------
    ImageError
        Bad image, mask or ROI, corner outside the image, no edges found.
    """
    if polarity not in POLARITIES:
        raise ImageError(f"polarity must be one of {POLARITIES}, got {polarity!r}")
    gray = to_gray(image, "training image")
    h, w = gray.shape
    roi = check_roi(shape_roi, gray.shape, "shape ROI")
    try:
        cx, cy = float(corner_xy[0]), float(corner_xy[1])
    except (TypeError, ValueError, IndexError):
        raise ImageError(f"corner must be X,Y, got {corner_xy!r}") from None
    if not (math.isfinite(cx) and math.isfinite(cy) and 0 <= cx < w and 0 <= cy < h):
        raise ImageError(f"corner ({cx}, {cy}) lies outside the {w}x{h} training image")
    domain = _domain(gray.shape, mask, exclude)
    xs, ys, long_, gx, gy, mag = _edges(gray, roi, smooth_sigma, canny_low, canny_high,
                                        min_component_px, domain)
    if long_.sum() < 8:
        raise ImageError(f"no usable edges in the shape ROI {tuple(shape_roi)} (found {len(xs)} points); "
                         "check the ROI and the contrast")
    min_contrast = 3.0 if min_contrast is None else float(min_contrast)
    m = mag[ys, xs]
    keep = m >= min_contrast
    xs, ys, m, long_ = xs[keep], ys[keep], m[keep], long_[keep]
    normals = np.stack([gx[ys, xs] / m, gy[ys, xs] / m], 1).astype(np.float32)
    rel = np.stack([xs - cx, ys - cy], 1).astype(np.float64)
    x0, y0, x1, y1 = roi
    hint = None
    if surface_roi is not None:
        sx0, sy0, sx1, sy1 = check_roi(surface_roi, gray.shape, "surface ROI")
        hint = (0.5 * (sx0 + sx1) - cx, 0.5 * (sy0 + sy1) - cy)
    found = find_arms(rel, normals, hint, (x0 - cx, y0 - cy, x1 - cx, y1 - cy)) if arms else None
    info = {"edge_points": int(long_.sum()), "warnings": []}
    if found is not None:
        a1, a2, corner_rel, on = found
        pts, nrm, lab = arm_points((a1, a2), corner_rel)
        img_pts = pts.astype(np.float64) + np.array([cx, cy])
        sg = _signs(gx, gy, img_pts, nrm.astype(np.float64))
        dirs = (nrm * sg[:, None]).astype(np.float32)
        on_long = on & long_
        info["_edges_xy"] = np.stack([xs[long_], ys[long_]], 1).astype(np.float32)
        info["_edges_on"] = on[long_]
        info.update(kind="arms", kept=int(on_long.sum()), dropped=int(long_.sum() - on_long.sum()),
                    arm_px=[round(a1.length_px, 1), round(a2.length_px, 1)],
                    arms_deg=[round(a1.angle_deg, 3), round(a2.angle_deg, 3)],
                    arm_angle_deg=round((a2.angle_deg - a1.angle_deg) % 360.0, 3),
                    corner_offset_px=round(float(np.hypot(*corner_rel)), 2))
        if info["kept"] < MOSTLY_BACKGROUND * info["edge_points"]:
            info["warnings"].append(f"the shape ROI is mostly background: {info['dropped']} of "
                                    f"{info['edge_points']} edge points are not on the arms and were dropped")
        if np.hypot(*corner_rel) > 2.0:
            info["warnings"].append(f"the arms meet {np.hypot(*corner_rel):.1f} px from the given corner")
    else:
        xs, ys, normals = xs[long_], ys[long_], normals[long_]
        info.update(kind="edges", kept=int(len(xs)), dropped=0, arms_missing=bool(arms))
        if arms:
            info["warnings"].append("no two straight arms through the corner: the template is every "
                                    "edge of the shape ROI")
        if len(xs) > max_points:
            sel = np.linspace(0, len(xs) - 1, max_points).astype(int)
            xs, ys, normals = xs[sel], ys[sel], normals[sel]
        pts = _subpixel_edges(mag, xs, ys, normals) - np.array([cx, cy], np.float32)
        dirs = normals
        lab = None
    if surface_roi is None:
        surface_roi = _default_surface_roi(pts, dirs, (cx, cy), gray.shape)
    sx0, sy0, sx1, sy1 = check_roi(surface_roi, gray.shape, "surface ROI")
    # the first release's surface template (kept in the file for older readers)
    patch = gray[sy0:sy1, sx0:sx1].astype(np.float32)
    m_top = int(min(len(pts), max(1, (patch.size // 2))))
    std, top = surf.patch_stats(patch, m_top)
    std_t = max(std, noise_floor)
    noise_t = surf.estimate_noise(gray)
    texture_t = math.sqrt(max(std * std - (surf.NOISE_GAIN * noise_t) ** 2, 0.0))
    gz_min = 2.5 * noise_floor * surf_gain() * tau_grad / math.sqrt(1 - tau_grad ** 2)
    gz = surf.solve_gz(top, tau_grad, gz_min)
    model = CornerModel(points_xy=pts.astype(np.float32), dirs_xy=dirs.astype(np.float32),
                        surface_rect=np.array([sx0 - cx, sy0 - cy, sx1 - cx, sy1 - cy], np.float32),
                        surface_std=float(std_t), surface_gz=float(gz), surface_m=m_top,
                        polarity=polarity, lambda_=0.5 if lambda_ is None else float(lambda_),
                        tau_score=float(tau_score),
                        tau_grad=float(tau_grad), min_contrast=float(min_contrast),
                        smooth_sigma=float(smooth_sigma), reference_xy=(cx, cy), train_shape=(h, w),
                        noise_sigma=float(noise_t), surface_texture=float(texture_t))
    if straight_edges and lab is not None:
        from vision.corner.teach_edges import straighten
        straighten(model, gray)
    if lab is not None:
        model.set_arms(lab)
        info["arms_deg"] = [round(v, 3) for v in model.arm_angles_deg()]
        info["arm_angle_deg"] = round((info["arms_deg"][1] - info["arms_deg"][0]) % 360.0, 3)
        sigma_edge = plate.edge_sigma(model, gray, cx, cy, 0.0)
        o, e1, e2, _ = model.arm_frame()
        corners = np.array([[sx0, sy0], [sx1, sy0], [sx1, sy1], [sx0, sy1]], np.float64) - [cx, cy] - o
        ab = corners @ np.linalg.inv(np.stack([e1, e2], 1)).T
        far = float(0.5 * (ab[:, 0].max() + ab[:, 1].max()))
        model.interior_px = (plate.near_margin(sigma_edge), max(far, plate.near_margin(sigma_edge) + 32.0))
        model.arm_ext_px = extend.taught_extension(model, gray)
        info["arm_ext_px"] = [round(float(v), 1) for v in model.arm_ext_px]
        info["edge_sigma_px"] = round(sigma_edge, 2)
        info["interior_px"] = [round(v, 1) for v in model.interior_px]
    model.plate_ref = plate.taught_excess(model, plate.pyramid(gray), noise_t)
    ratios, sig_in = plate.band_ratios(model, plate.pyramid(gray), cx, cy, 0.0, noise_t)
    info["noise_sigma"] = round(noise_t, 2)
    info["band_ratios"] = [round(float(v), 2) for v in ratios]
    quiet = not (sig_in >= plate.QUIET_FACTOR * noise_t)
    textured = bool(np.nanmax(ratios) > TEXTURED_RATIO) if np.isfinite(ratios).any() else True
    if quiet or textured:
        why = (f"far quieter than the image's noise ({sig_in:.2f} against {noise_t:.2f} gray: "
               "clipped or smoothed)") if quiet else \
            f"textured (energy up to {np.nanmax(ratios):.0f}x the noise's)"
        if lambda_ is None and arms and model.has_arms:
            # not a plate: a part's own structure (inside and around its corner) is what
            # locates it, as in any shape matcher -- every edge of the ROI, shape alone
            again = teach_corner(image, corner_xy, shape_roi, surface_roi, polarity=polarity, lambda_=1.0,
                                 tau_score=tau_score, tau_grad=tau_grad, min_contrast=min_contrast,
                                 canny_low=canny_low, canny_high=canny_high, smooth_sigma=smooth_sigma,
                                 min_component_px=min_component_px, noise_floor=noise_floor,
                                 max_points=max_points, straight_edges=straight_edges, mask=mask,
                                 exclude=exclude, arms=False)
            again.teach_info["warnings"].append(
                f"the inside of the corner is {why}: not a texture-less plate, the model is every "
                "edge of the shape ROI and scores by its shape alone")
            log.info("teach: %s", again.teach_info["warnings"][-1])
            return again
        if lambda_ is None and not model.has_arms:
            model.lambda_ = 1.0
            why += ": not a texture-less plate, the model scores by its shape alone"
        info["warnings"].append(f"the inside of the corner is {why}")
    info["points"] = int(len(model.points_xy))
    model.teach_info = info
    log.info("taught corner at (%.1f, %.1f): %s, %d points, radius %.0f px", cx, cy, info["kind"],
             len(model.points_xy), model.radius_px)
    # the warnings travel with the model (teach_info["warnings"]): the caller says them
    # where the user can act (teach-corner prints them; the wizard's target corner is
    # textured by design and its log has them)
    for wmsg in info["warnings"]:
        log.info("teach: %s", wmsg)
    return model
