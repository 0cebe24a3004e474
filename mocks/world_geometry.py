"""Geometry of the simulated cell's world: in-plane poses and the cameras' true mapping.

Frames: robot base, millimetres, in-plane angles turn base +x toward +y; image
pixels x right, y down, pixel centres at integers (a positive image angle turns
+x toward +y).  Cameras are orthographic onto the working plane with a radial
distortion (see :class:`CameraModel`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np

from calib.geometry import Pose

IMAGE_W, IMAGE_H = 2592, 1944


# -- small 2D rigid transforms ----------------------------------------------------------------
@dataclass(frozen=True)
class Pose2D:
    """An in-plane rigid pose: position (mm) and heading (rad, turns +x toward +y)."""

    x_mm: float
    y_mm: float
    theta_rad: float = 0.0

    def compose(self, other: "Pose2D") -> "Pose2D":
        """``self * other`` (other expressed in self's frame)."""
        c, s = math.cos(self.theta_rad), math.sin(self.theta_rad)
        return Pose2D(self.x_mm + c * other.x_mm - s * other.y_mm,
                      self.y_mm + s * other.x_mm + c * other.y_mm,
                      self.theta_rad + other.theta_rad)

    def inverse(self) -> "Pose2D":
        c, s = math.cos(self.theta_rad), math.sin(self.theta_rad)
        return Pose2D(-(c * self.x_mm + s * self.y_mm), -(-s * self.x_mm + c * self.y_mm),
                      -self.theta_rad)

    def apply(self, pts_mm) -> np.ndarray:
        """Points (N, 2) in this frame -> the parent frame, (N, 2) float."""
        p = np.atleast_2d(np.asarray(pts_mm, float))
        c, s = math.cos(self.theta_rad), math.sin(self.theta_rad)
        return p @ np.array([[c, s], [-s, c]]) + np.array([self.x_mm, self.y_mm])

    def as_list(self) -> list[float]:
        return [self.x_mm, self.y_mm, math.degrees(self.theta_rad)]


def tcp_pose2d(pose: Pose) -> Pose2D:
    """The TCP's in-plane pose: position and heading of the tool x axis about base z."""
    R = pose.to_matrix()[:3, :3]
    return Pose2D(pose.x_mm, pose.y_mm, math.atan2(R[1, 0], R[0, 0]))


# -- cameras -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CameraModel:
    """True geometry of one simulated camera.

    Attributes
    ----------
    name : str
    centre_xy_mm : (float, float)
        Base point imaged at the image centre (before distortion).
    mm_per_px : float
    rot_deg : float
        Rotation of the image axes about base z.
    mirrored : bool
        Image x flipped on top of the normal downward view (determinant > 0).
    k1 : float
        Radial distortion, normalised to the half diagonal: an image point at
        distorted radius r (px) comes from ideal radius ``r (1 + k1 (r/r_n)^2)``.
    width, height : int
    """

    name: str
    centre_xy_mm: tuple[float, float]
    mm_per_px: float
    rot_deg: float = 0.0
    mirrored: bool = False
    k1: float = 0.0
    width: int = IMAGE_W
    height: int = IMAGE_H

    @property
    def principal_px(self) -> np.ndarray:
        return np.array([(self.width - 1) / 2.0, (self.height - 1) / 2.0])

    @property
    def r_norm_px(self) -> float:
        return math.hypot(self.width, self.height) / 2.0

    @property
    def L_px_per_mm(self) -> np.ndarray:
        """Linear part of base xy (mm) -> ideal image (px), 2x2."""
        a = math.radians(self.rot_deg)
        Rm = np.array([[math.cos(a), math.sin(a)], [-math.sin(a), math.cos(a)]])  # R(-a)
        S = np.diag([-1.0 if self.mirrored else 1.0, -1.0])  # image y down
        return S @ Rm / self.mm_per_px

    def base_to_ideal(self, xy_mm) -> np.ndarray:
        p = np.atleast_2d(np.asarray(xy_mm, float)) - np.asarray(self.centre_xy_mm, float)
        return p @ self.L_px_per_mm.T + self.principal_px

    def ideal_to_base(self, px) -> np.ndarray:
        p = np.atleast_2d(np.asarray(px, float)) - self.principal_px
        return p @ np.linalg.inv(self.L_px_per_mm).T + np.asarray(self.centre_xy_mm, float)

    def undistort(self, px) -> np.ndarray:
        """Distorted (observed) pixel -> ideal pixel (explicit model)."""
        p = np.atleast_2d(np.asarray(px, float)) - self.principal_px
        r2 = (p ** 2).sum(1, keepdims=True) / self.r_norm_px ** 2
        return p * (1.0 + self.k1 * r2) + self.principal_px

    def distort(self, px) -> np.ndarray:
        """Ideal pixel -> where it appears in the image (fixed-point inverse)."""
        q = np.atleast_2d(np.asarray(px, float)) - self.principal_px
        d = q.copy()
        for _ in range(8):
            r2 = (d ** 2).sum(1, keepdims=True) / self.r_norm_px ** 2
            d = q / (1.0 + self.k1 * r2)
        return d + self.principal_px

    def pixel_to_base(self, px) -> np.ndarray:
        """The TRUE mapping: observed pixel (N, 2) -> base xy (N, 2) mm."""
        return self.ideal_to_base(self.undistort(px))

    def base_to_pixel(self, xy_mm) -> np.ndarray:
        return self.distort(self.base_to_ideal(xy_mm))

    def image_angle_deg(self, base_dir_rad: float) -> float:
        """Image angle of a base-frame direction (x right, y down, +x toward +y)."""
        d = self.L_px_per_mm @ np.array([math.cos(base_dir_rad), math.sin(base_dir_rad)])
        return math.degrees(math.atan2(d[1], d[0]))

    def corner_in_image(self, corner_xy_mm, dir_a_rad: float, dir_b_rad: float):
        """Ideal-image corner pose of a part corner whose interior lies between two base
        directions: returns ``(x_px, y_px, angle_deg)`` with the interior the quadrant
        from ``angle_deg`` to ``angle_deg + 90`` (image sense)."""
        L = self.L_px_per_mm
        da = L @ np.array([math.cos(dir_a_rad), math.sin(dir_a_rad)])
        db = L @ np.array([math.cos(dir_b_rad), math.sin(dir_b_rad)])
        first = da if da[0] * db[1] - da[1] * db[0] > 0 else db
        p = self.base_to_ideal(corner_xy_mm)[0]
        return float(p[0]), float(p[1]), math.degrees(math.atan2(first[1], first[0]))

    def remap_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """``cv2.remap`` maps: for each output (distorted) pixel, the ideal pixel to sample."""
        key = (self.width, self.height, self.k1)
        cached = _MAPS.get(key)
        if cached is None:
            ys, xs = np.mgrid[0:self.height, 0:self.width].astype(np.float32)
            c = self.principal_px.astype(np.float32)
            dx, dy = xs - c[0], ys - c[1]
            f = 1.0 + np.float32(self.k1) * (dx * dx + dy * dy) / np.float32(self.r_norm_px ** 2)
            cached = (c[0] + dx * f, c[1] + dy * f)
            _MAPS.clear()
            _MAPS[key] = cached
        return cached

    def apply_distortion(self, image: np.ndarray) -> np.ndarray:
        if self.k1 == 0.0:
            return image
        mx, my = self.remap_maps()
        return cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["centre_xy_mm"] = list(self.centre_xy_mm)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "CameraModel":
        d = dict(d)
        d["centre_xy_mm"] = tuple(d["centre_xy_mm"])
        return cls(**d)

    def field_grid_px(self, n: int = 9, margin_px: float = 0.0) -> np.ndarray:
        """An n x n grid of pixels over the field of view, (n*n, 2)."""
        xs = np.linspace(margin_px, self.width - 1 - margin_px, n)
        ys = np.linspace(margin_px, self.height - 1 - margin_px, n)
        return np.array([(x, y) for y in ys for x in xs])


_MAPS: dict = {}


def _add_noise(img: np.ndarray, sigma: float, seed: int) -> np.ndarray:
    """Fresh sensor noise for one grab (the scene's textures stay as they are)."""
    if sigma <= 0:
        return img
    noise = np.empty(img.shape, np.float32)
    cv2.setRNGSeed(int(seed) & 0x7FFFFFFF)
    cv2.randn(noise, 0.0, float(sigma))
    out = img.astype(np.float32)
    out += noise
    np.clip(out, 0, 255, out=out)
    return np.rint(out).astype(np.uint8)


def mapping_error_mm(cam: CameraModel, fitted, n: int = 9) -> float:
    """Largest distance (mm) between a fitted mapping and the true one over the field.

    ``fitted(px) -> (N, 2) base mm`` for ``px`` of shape (N, 2) (observed pixels).
    """
    px = cam.field_grid_px(n)
    return float(np.max(np.linalg.norm(np.asarray(fitted(px), float) - cam.pixel_to_base(px), axis=1)))
