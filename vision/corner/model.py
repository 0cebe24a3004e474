"""The corner model and teaching it from one image.

Image frame everywhere: x right, y down, pixels; a positive angle turns +x
toward +y.  Template coordinates are relative to the reference point (the
taught corner) in the training image's orientation.
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from vision.corner import surface as surf

log = logging.getLogger(__name__)

POLARITIES = ("use_polarity", "ignore_global_polarity", "ignore_local_polarity")
SEGMENT_PX = 24.0  # edge-segment length within which the contrast keeps its sign


@dataclass
class CornerModel:
    """A taught corner: shape template, surface template and parameters.

    Attributes
    ----------
    points_xy : ndarray of shape (N, 2), float32
        Template edge points relative to the reference point, pixels.
    dirs_xy : ndarray of shape (N, 2), float32
        Unit gradient directions at those points (Sobel, dark -> bright).
    surface_rect : ndarray of shape (4,), float32
        Surface ROI ``(x0, y0, x1, y1)`` relative to the reference point.
    surface_std, surface_gz, surface_m : float, float, int
        Taught surface std (gray levels, floored), the solved g_z, the top-m count.
    polarity : str
        One of :data:`POLARITIES`.
    lambda_ : float
        Weight of the shape score in the hybrid score U.
    tau_score, tau_grad : float
        Targets of the global and local surface scores on the taught surface.
    min_contrast : float
        Gradient magnitude (Sobel units, ~2x gray step) below which an image
        point has no orientation.
    smooth_sigma : float
        Gaussian sigma (px) before the Sobel gradients.
    reference_xy : tuple of float
        The corner in the training image (for information).
    train_shape : tuple of int
        (H, W) of the training image.
    noise_sigma : float
        Sensor noise of the training image (gray levels; -1 = unknown, e.g. an older file).
    surface_texture : float
        The taught surface's own std once the training noise is taken out (gray levels;
        -1 = unknown): at find time the reference std is this combined with the image's
        own noise, so a noisier camera image does not make the plate look textured.
    """

    points_xy: np.ndarray
    dirs_xy: np.ndarray
    surface_rect: np.ndarray
    surface_std: float
    surface_gz: float
    surface_m: int
    polarity: str = "ignore_local_polarity"
    lambda_: float = 0.5
    tau_score: float = 0.8
    tau_grad: float = 0.98
    min_contrast: float = 6.0
    smooth_sigma: float = 1.0
    reference_xy: tuple = (0.0, 0.0)
    train_shape: tuple = (0, 0)
    noise_sigma: float = -1.0
    surface_texture: float = -1.0
    arm_lines: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.float32))
    interior_px: tuple = (0.0, 0.0)
    plate_ref: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))
    arm_ext_px: np.ndarray = field(default_factory=lambda: np.zeros(2, np.float32))
    teach_info: dict = field(default_factory=dict, repr=False, compare=False)
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    # -- files (vision/model_io.py stores what these give) -------------------------------
    _META = ("surface_std", "surface_gz", "surface_m", "polarity", "lambda_", "tau_score", "tau_grad",
             "min_contrast", "smooth_sigma", "noise_sigma", "surface_texture")

    def to_file(self) -> tuple[dict, dict]:
        """(arrays, meta) for a model file."""
        arrays = {"points_xy": self.points_xy, "dirs_xy": self.dirs_xy, "surface_rect": self.surface_rect,
                  "arm_lines": np.asarray(self.arm_lines, np.float32).reshape(-1, 4),
                  "plate_ref": np.asarray(self.plate_ref, np.float32),
                  "arm_ext_px": np.asarray(self.arm_ext_px, np.float32)}
        meta = {k: getattr(self, k) for k in self._META}
        meta["reference_xy"] = [float(v) for v in self.reference_xy]
        meta["train_shape"] = [int(v) for v in self.train_shape]
        meta["interior_px"] = [float(v) for v in self.interior_px]
        return arrays, meta

    @classmethod
    def from_file(cls, arrays: dict, meta: dict) -> "CornerModel":
        """The model from a file's (arrays, meta); KeyError / TypeError / ValueError when
        something is missing.  Files of the first release (every edge, no arms, no plate
        reference) load as such and are scored as they were taught."""
        return cls(points_xy=arrays["points_xy"].astype(np.float32),
                   dirs_xy=arrays["dirs_xy"].astype(np.float32),
                   surface_rect=arrays["surface_rect"].astype(np.float32),
                   surface_std=float(meta["surface_std"]), surface_gz=float(meta["surface_gz"]),
                   surface_m=int(meta["surface_m"]), polarity=str(meta["polarity"]),
                   lambda_=float(meta["lambda_"]), tau_score=float(meta["tau_score"]),
                   tau_grad=float(meta["tau_grad"]), min_contrast=float(meta["min_contrast"]),
                   smooth_sigma=float(meta["smooth_sigma"]),
                   reference_xy=tuple(meta["reference_xy"]), train_shape=tuple(meta["train_shape"]),
                   # files of the first release lack these: -1 = unknown (taught std used as is)
                   noise_sigma=float(meta.get("noise_sigma", -1.0)),
                   surface_texture=float(meta.get("surface_texture", -1.0)),
                   arm_lines=np.asarray(arrays.get("arm_lines", np.zeros((0, 4))), np.float32).reshape(-1, 4),
                   interior_px=tuple(float(v) for v in meta.get("interior_px", (0.0, 0.0))),
                   plate_ref=np.asarray(arrays.get("plate_ref", np.zeros(0)), np.float32),
                   arm_ext_px=np.asarray(arrays.get("arm_ext_px", np.zeros(2)), np.float32))

    # -- the two arms (models taught as a corner) --------------------------------------
    @property
    def has_arms(self) -> bool:
        """Whether the template is a corner's two straight arms (else: taught edges)."""
        return len(self.arm_lines) == 2

    def set_arms(self, label: np.ndarray) -> None:
        """Store the arms' lines from the points of each arm (``label`` 0 / 1 per point).

        ``arm_lines[k]`` = (x, y) of the arms' intersection and of arm k's far end,
        relative to the reference; the second arm is turned positively from the first."""
        p = self.points_xy.astype(np.float64)
        lines = []
        from vision.corner.teach_edges import fit_line
        for k in (0, 1):
            q = p[label == k]
            d = q[-1] - q[0]
            n0 = np.array([-d[1], d[0]]) / max(np.linalg.norm(d), 1e-9)
            n, off, _ = fit_line(q, n0)
            lines.append((n, off, q))
        A = np.array([lines[0][0], lines[1][0]])
        corner = np.linalg.solve(A, np.array([lines[0][1], lines[1][1]]))
        out = []
        for n, off, q in lines:
            e = np.array([-n[1], n[0]])
            t = (q - corner) @ e
            if np.median(t) < 0:
                e, t = -e, -t
            out.append([corner[0], corner[1], *(corner + float(t.max()) * e)])
        self.arm_lines = np.array(out, np.float32)
        self._cache.clear()

    def arm_frame(self):
        """(corner (2,), e1 (2,), e2 (2,), lengths (2,)) of the arms, relative to the reference."""
        L = self.arm_lines.astype(np.float64)
        c = L[0, :2]
        v1, v2 = L[0, 2:] - c, L[1, 2:] - c
        l1, l2 = np.linalg.norm(v1), np.linalg.norm(v2)
        return c, v1 / l1, v2 / l2, np.array([l1, l2])

    def arm_angles_deg(self) -> tuple[float, float]:
        """Directions of the two arms from the corner, degrees (x right, y down, positive
        turns +x toward +y)."""
        _, e1, e2, _ = self.arm_frame()
        return (math.degrees(math.atan2(e1[1], e1[0])), math.degrees(math.atan2(e2[1], e2[0])))

    def arm_label(self, pts_xy: np.ndarray) -> np.ndarray:
        """0 / 1: the arm nearer to each point (relative to the reference)."""
        c, e1, e2, _ = self.arm_frame()
        d = np.asarray(pts_xy, np.float64) - c
        r1 = np.abs(d @ np.array([-e1[1], e1[0]]))
        r2 = np.abs(d @ np.array([-e2[1], e2[0]]))
        return (r2 < r1).astype(np.int8)

    @property
    def radius_px(self) -> float:
        """Largest distance of a template point from the reference point."""
        return float(np.sqrt((self.points_xy.astype(np.float64) ** 2).sum(1)).max())

    @property
    def bbox(self) -> tuple[float, float, float, float]:
        """Template bounding box (x0, y0, x1, y1) relative to the reference (edges and surface)."""
        p = self.points_xy
        r = self.surface_rect
        return (float(min(p[:, 0].min(), r[0])), float(min(p[:, 1].min(), r[1])),
                float(max(p[:, 0].max(), r[2])), float(max(p[:, 1].max(), r[3])))

    def level(self, lev: int) -> tuple[np.ndarray, np.ndarray]:
        """Template at pyramid level ``lev`` (scale 1/2**lev): unique points, mean unit dirs."""
        key = ("level", lev)
        if key not in self._cache:
            f = 2.0 ** lev
            q = np.round(self.points_xy / f).astype(np.int32)
            keys = (q[:, 0].astype(np.int64) << 20) + q[:, 1]
            _, inv = np.unique(keys, return_inverse=True)
            n = int(inv.max()) + 1
            pts = np.zeros((n, 2)); dirs = np.zeros((n, 2)); cnt = np.zeros(n)
            np.add.at(pts, inv, self.points_xy / f)
            np.add.at(dirs, inv, self.dirs_xy)
            np.add.at(cnt, inv, 1)
            pts /= cnt[:, None]
            norm = np.linalg.norm(dirs, axis=1)
            keep = norm > 0.5 * cnt  # drop cells whose directions disagree
            dirs = dirs[keep] / norm[keep, None]
            self._cache[key] = (pts[keep].astype(np.float32), dirs.astype(np.float32))
        return self._cache[key]

    def arm_axes(self) -> tuple[float, float] | None:
        """Normal directions (rad, mod pi) of the two arms of a corner template, or None.

        A template is a two-arm corner when the doubled-angle histogram of its edge
        normals has two peaks at least 45 deg apart that hold >= 20 % of the points
        each and >= 70 % together (a plate corner: two straight edges).  Any other
        shape is scored as one group."""
        key = ("arm_axes",)
        if key not in self._cache:
            phi = np.mod(np.arctan2(self.dirs_xy[:, 1], self.dirs_xy[:, 0]), np.pi)
            nb = 36
            hist = np.bincount((phi / np.pi * nb).astype(int) % nb, minlength=nb).astype(float)
            sm = hist + np.roll(hist, 1) + np.roll(hist, -1)
            i1 = int(np.argmax(sm))
            d = np.abs(((np.arange(nb) - i1 + nb // 2) % nb) - nb // 2)
            sm2 = np.where(d >= nb // 4, sm, -1.0)
            i2 = int(np.argmax(sm2))
            axes = None
            n = float(len(phi))
            if sm2[i2] > 0:
                c1, c2 = self._axis_mean(phi, i1, nb), self._axis_mean(phi, i2, nb)
                lab = self._assign(phi, (c1, c2))
                near = self._axis_dist(phi, np.where(lab == 0, c1, c2)) < math.radians(20)
                f1 = float(np.sum(near & (lab == 0))) / n
                f2 = float(np.sum(near & (lab == 1))) / n
                if min(f1, f2) >= 0.2 and f1 + f2 >= 0.7:
                    axes = (c1, c2)
            self._cache[key] = axes
        return self._cache[key]

    @staticmethod
    def _axis_dist(phi, c):
        return np.abs(np.mod(phi - c + np.pi / 2, np.pi) - np.pi / 2)

    @staticmethod
    def _axis_mean(phi, i, nb):
        c = (i + 0.5) * np.pi / nb
        sel = CornerModel._axis_dist(phi, c) < math.radians(12)
        z = np.exp(2j * phi[sel]).mean()
        return float(np.mod(np.angle(z) / 2, np.pi))

    @staticmethod
    def _assign(phi, axes):
        return (CornerModel._axis_dist(phi, axes[1]) < CornerModel._axis_dist(phi, axes[0])).astype(np.int8)

    def arms(self, lev: int = 0, dirs: np.ndarray | None = None) -> np.ndarray | None:
        """Arm label (0 or 1, int8) of each template point at level ``lev`` (or of the given
        unit directions), None when the template is not a two-arm corner."""
        axes = self.arm_axes()
        if axes is None:
            return None
        if dirs is None:
            dirs = self.level(lev)[1]
        phi = np.mod(np.arctan2(dirs[:, 1], dirs[:, 0]), np.pi)
        return self._assign(phi, axes)

    def segments(self, pts_xy: np.ndarray, lev: int = 0) -> tuple[np.ndarray, int]:
        """Edge-segment id of each template point (``pts_xy`` at level ``lev``) and their count.

        Segments are cells of :data:`SEGMENT_PX` full-resolution pixels (at least 4 level
        pixels).  With ``ignore_local_polarity`` the sign of the contrast may change from
        one segment to the next, not within one: a plate's edge changes polarity only
        where the film beneath it changes (tens of pixels), while a free sign per point
        lets pure noise match any orientation (a flat area would score ~0.5)."""
        cs = max(SEGMENT_PX / 2.0 ** lev, 4.0)
        q = np.floor(np.asarray(pts_xy, np.float64) / cs).astype(np.int64)
        _, ids = np.unique((q[:, 0] << 20) + q[:, 1], return_inverse=True)
        ids = ids.ravel().astype(np.int32)
        return ids, int(ids.max()) + 1 if len(ids) else 0

    def auto_levels(self, image_shape=None, max_levels: int = 4, min_points: int = 24,
                    min_radius_px: float = 40.0) -> int:
        """Number of pyramid levels above the base: the coarsest level keeps >= ``min_points``
        template points and a radius >= ``min_radius_px`` (and fits the image).

        40 px keeps film corners 30 px from the plate's apart at the coarse level; a
        full-circle search uses 20 px (one level more) for speed."""
        lev = 0
        r = self.radius_px
        while lev < max_levels:
            nxt = lev + 1
            if r / 2 ** nxt < min_radius_px or len(self.level(nxt)[0]) < min_points:
                break
            if image_shape is not None and min(image_shape[:2]) / 2 ** nxt < 32:
                break
            lev = nxt
        return lev


def corner_rois(corner_xy, angle_deg: float = 0.0, arm_px: float = 400.0, margin_px: float = 4.0,
                image_shape=None):
    """Default shape and surface ROIs for a corner whose interior quadrant spans the
    directions ``angle_deg`` and ``angle_deg + 90`` (x right, y down, positive angle
    turns +x toward +y).

    Returns
    -------
    shape_roi, surface_roi : tuple of 4 int
        ``(x0, y0, x1, y1)``; the shape ROI covers both arms up to ``arm_px`` plus
        ``margin_px`` outside; the surface ROI is a square inside the corner, from
        max(10 px, 0.03 arm) to 0.35 arm along both edges.  Clipped to the image
        when ``image_shape`` is given.
    """
    cx, cy = float(corner_xy[0]), float(corner_xy[1])
    a = math.radians(angle_deg)
    ex = np.array([math.cos(a), math.sin(a)])
    ey = np.array([-math.sin(a), math.cos(a)])
    c = np.array([cx, cy])
    quad = [c - margin_px * (ex + ey), c + (arm_px) * ex - margin_px * ey,
            c + arm_px * (ex + ey), c - margin_px * ex + arm_px * ey]
    q = np.array(quad)
    shape = [q[:, 0].min(), q[:, 1].min(), q[:, 0].max() + 1, q[:, 1].max() + 1]
    # from just inside the (soft) edges: a film corner just outside the plate shows its
    # textured rim there, which is what the surface score must see
    lo, hi = max(10.0, 0.03 * arm_px), 0.35 * arm_px
    sq = np.array([c + lo * ex + lo * ey, c + hi * ex + lo * ey, c + hi * ex + hi * ey,
                   c + lo * ex + hi * ey])
    ctr = sq.mean(0)
    half = 0.5 * (hi - lo) / (abs(math.cos(a)) + abs(math.sin(a)))
    surface = [ctr[0] - half, ctr[1] - half, ctr[0] + half, ctr[1] + half]
    out = []
    for r in (shape, surface):
        r = [int(round(v)) for v in r]
        if image_shape is not None:
            h, w = image_shape[:2]
            r = [max(0, r[0]), max(0, r[1]), min(w, r[2]), min(h, r[3])]
        out.append(tuple(r))
    return out[0], out[1]


def _subpixel_edges(mag, xs, ys, dirs) -> np.ndarray:
    """Canny pixels moved along their gradient to the sub-pixel magnitude peak (parabola).

    Without this the template's edges are quantised to whole pixels and every
    match inherits up to 0.5 px of that bias.
    """
    p = np.stack([xs, ys], 1).astype(np.float32)
    samp = []
    for t in (-1.0, 0.0, 1.0):
        q = p + t * dirs
        samp.append(cv2.remap(mag, q[:, 0:1].copy(), q[:, 1:2].copy(), cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_REPLICATE)[:, 0])
    m0, m1, m2 = samp
    den = m0 - 2 * m1 + m2
    off = np.where(den < 0, 0.5 * (m0 - m2) / np.where(den < 0, den, -1.0), 0.0)
    off = np.clip(off, -0.5, 0.5).astype(np.float32)
    return p + off[:, None] * dirs


def _default_surface_roi(pts_rel: np.ndarray, dirs: np.ndarray, corner, shape):
    """Surface ROI when none is given: inside the cone of the two dominant arms."""
    ang = np.degrees(np.arctan2(pts_rel[:, 1], pts_rel[:, 0]))
    far = np.linalg.norm(pts_rel, axis=1) > 8
    hist, edges = np.histogram(ang[far], bins=72, range=(-180, 180))
    hist = hist + np.roll(hist, 1) + np.roll(hist, -1)
    i1 = int(np.argmax(hist))
    h2 = hist.copy()
    for d in range(-6, 7):
        h2[(i1 + d) % 72] = 0
    i2 = int(np.argmax(h2))
    a1, a2 = math.radians(edges[i1] + 2.5), math.radians(edges[i2] + 2.5)
    arm = float(np.percentile(np.linalg.norm(pts_rel[far], axis=1), 90))
    # the interior lies inside the smaller cone between the arms; start at the arm
    # turned toward the other one by +90 deg
    diff = (a2 - a1 + math.pi) % (2 * math.pi) - math.pi
    start = a1 if diff > 0 else a2
    _, roi = corner_rois(corner, math.degrees(start), arm, image_shape=shape)
    return roi


@functools.lru_cache(maxsize=1)
def surf_gain() -> float:
    """RMS Sobel gradient magnitude of unit white noise after the surface Gaussian (sigma 1)."""
    noise = np.random.default_rng(0).standard_normal((256, 256)).astype(np.float32)
    g = cv2.GaussianBlur(noise, (0, 0), surf.SURFACE_SIGMA)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)[2:-2, 2:-2]
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)[2:-2, 2:-2]
    return float(np.sqrt(np.mean(gx * gx + gy * gy)))
