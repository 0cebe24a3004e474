"""Alignment maths of recipe 1: planar poses from corners, residuals, corrections.

Frames: the *plate frame* (origin at the plate centre, x along its length)
and the *target frame* (where the plate frame must lie when placed) are
planar frames in the robot base frame, each a :class:`PlanarPose`
``(x_mm, y_mm, theta_deg)``: a point ``p`` of the frame lies at
``R(theta) p + t`` in the base frame; theta turns base +x toward +y.

The correction that takes the plate onto the target is the rigid motion
``C = T_target * inv(T_plate)``: a rotation by ``theta_t - theta_p`` about
the plate's *current centre* in the base frame, then the translation that
takes that centre onto the target's centre.  It is applied to the TCP as a
composed transform (:func:`calib.geometry.rotate_about_base_z`), never by
adding to rotation-vector components.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from calib.geometry import Pose, rotate_about_base_z


def wrap_deg(a: float) -> float:
    """Wrap an angle to (-180, 180] degrees."""
    a = math.fmod(a + 180.0, 360.0)
    if a <= 0:
        a += 360.0
    return a - 180.0


@dataclass(frozen=True)
class PlanarPose:
    """A planar frame in the base frame: ``base = R(theta) p + (x, y)``."""

    x_mm: float
    y_mm: float
    theta_deg: float

    def apply(self, pts_mm) -> np.ndarray:
        """Frame points (N, 2) mm -> base points (N, 2) mm."""
        p = np.asarray(pts_mm, float).reshape(-1, 2)
        t = math.radians(self.theta_deg)
        R = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
        return p @ R.T + np.array([self.x_mm, self.y_mm])


def pose_from_corners(frame_pts_mm, base_pts_mm) -> tuple[PlanarPose, float]:
    """Least-squares rigid fit (no scale) of frame points onto measured base points.

    Parameters
    ----------
    frame_pts_mm : (N, 2) float, N >= 2 - corners in the part/target frame.
    base_pts_mm : (N, 2) float - the same corners measured in the base frame.

    Returns
    -------
    pose : PlanarPose of the frame in the base frame.
    fit_error_mm : largest distance between a fitted and a measured corner;
        with two corners it is half the disagreement of their distance with the
        geometry (a wrong product, a false match).
    """
    P = np.asarray(frame_pts_mm, float).reshape(-1, 2)
    B = np.asarray(base_pts_mm, float).reshape(-1, 2)
    if len(P) < 2 or len(P) != len(B):
        raise ValueError("pose_from_corners needs >= 2 matching corner pairs")
    pc, bc = P.mean(0), B.mean(0)
    H = (P - pc).T @ (B - bc)
    theta = math.atan2(H[0, 1] - H[1, 0], H[0, 0] + H[1, 1])
    R = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    t = bc - R @ pc
    pose = PlanarPose(float(t[0]), float(t[1]), math.degrees(theta))
    err = float(np.max(np.linalg.norm(pose.apply(P) - B, axis=1)))
    return pose, err


@dataclass(frozen=True)
class Residual:
    mm: float            # largest distance plate corner -> its goal (mm)
    deg: float           # |theta_target - theta_plate| (deg)
    per_corner_mm: tuple[float, ...]


def residual(plate: PlanarPose, target: PlanarPose, plate_corners_mm) -> Residual:
    """How far the plate is from the target, at its own corners."""
    P = np.asarray(plate_corners_mm, float).reshape(-1, 2)
    d = np.linalg.norm(plate.apply(P) - target.apply(P), axis=1)
    return Residual(float(d.max()), abs(wrap_deg(target.theta_deg - plate.theta_deg)),
                    tuple(float(v) for v in d))


@dataclass(frozen=True)
class Correction:
    """Rotate by ``dtheta_deg`` about ``pivot_xy_mm``, then translate by (dx, dy)."""

    dtheta_deg: float
    pivot_xy_mm: tuple[float, float]
    dx_mm: float
    dy_mm: float


def correction(plate: PlanarPose, target: PlanarPose) -> Correction:
    """The base-frame rigid motion ``T_target * inv(T_plate)``, pivot at the plate centre."""
    return Correction(wrap_deg(target.theta_deg - plate.theta_deg), (plate.x_mm, plate.y_mm),
                      target.x_mm - plate.x_mm, target.y_mm - plate.y_mm)


def apply_correction(tcp: Pose, c: Correction) -> Pose:
    """The TCP pose that carries the gripped plate through the correction."""
    return rotate_about_base_z(tcp, math.radians(c.dtheta_deg), c.pivot_xy_mm, c.dx_mm, c.dy_mm)


def compose_planar(a: PlanarPose, b: PlanarPose) -> PlanarPose:
    """``a * b`` (apply b, then a)."""
    x, y = a.apply([[b.x_mm, b.y_mm]])[0]
    return PlanarPose(float(x), float(y), wrap_deg(a.theta_deg + b.theta_deg))


def relative_to_nominal(actual: PlanarPose, nominal: PlanarPose) -> Correction:
    """The base-frame motion taking ``nominal`` onto ``actual`` (e.g. where the BLM
    really is compared with where the inspection pose expects it)."""
    return correction(nominal, actual)
