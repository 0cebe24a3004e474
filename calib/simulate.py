"""Known-truth simulation of the 2D calibration views (tests and benchmarks).

Pure maths: a true pixel -> base affine per camera, a mark at a true offset
from the tool axis, the robot's repeatability as Gaussian noise on the
actual TCP position, and the detector's noise on the pixel.  The world model
of the simulated cell (``mocks/world.py``) renders real images; this module
only generates the numbers the fit sees, so the maths can be checked against
exact truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from calib.planar import PlannedPose, apply_affine, invert_affine

ISO_REPEATABILITY_TO_SIGMA = 3.6
"""ISO 9283 repeatability RP = mean + 3 std of the 3D distance; for Gaussian
per-axis noise sigma that is ~3.6 sigma, so UR5e's 0.03 mm -> 0.0083 mm/axis."""


@dataclass
class TrueCamera:
    """True pixel (x right, y down) -> base xy mm map, and the image size."""

    A_base_px: np.ndarray
    image_size_wh: tuple[int, int] = (640, 640)

    @classmethod
    def make(cls, mm_per_px: float, angle_deg: float, centre_xy_mm, *, mirrored: bool = False,
             image_size_wh=(640, 640), shear: float = 0.0, aspect: float = 1.0) -> "TrueCamera":
        """A camera whose image centre sees ``centre_xy_mm``."""
        a = math.radians(angle_deg)
        R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        L = mm_per_px * R @ np.array([[1.0, shear], [0.0, aspect]])
        if mirrored:
            L = L @ np.diag([1.0, -1.0])
        c_px = np.array(image_size_wh, float) / 2.0
        b = np.asarray(centre_xy_mm, float) - L @ c_px
        return cls(np.hstack([L, b.reshape(2, 1)]), tuple(image_size_wh))

    def to_pixel(self, xy_mm) -> np.ndarray:
        return apply_affine(invert_affine(self.A_base_px), xy_mm)

    def grid_px(self, n: int = 25) -> np.ndarray:
        w, h = self.image_size_wh
        g = np.meshgrid(np.linspace(0, w, n), np.linspace(0, h, n))
        return np.stack(g, -1).reshape(-1, 2)


def truth_error_mm(A_fit, cam: TrueCamera, n: int = 25) -> float:
    """Largest distance over the field of view between fitted and true mapping."""
    g = cam.grid_px(n)
    return float(np.max(np.linalg.norm(apply_affine(A_fit, g) - apply_affine(cam.A_base_px, g),
                                       axis=1)))


def simulate_views(cam: TrueCamera, plan: list[PlannedPose], mark_offset_mm, rng, *,
                   noise_px: float = 0.1, robot_sigma_mm: float = 0.03 / 3.6,
                   robot_sigma_deg: float = 0.0, reported: bool = False):
    """Pixels seen for each planned pose.

    The robot lands at the planned pose plus N(0, robot_sigma_mm) per axis
    and N(0, robot_sigma_deg) in angle.  By default the fit is given the
    *planned* (commanded) TCP xy and angle, so the robot's repeatability is
    an error the fit must live with; ``reported=True`` gives it the pose the
    robot landed at (a controller that reads back the actual pose).

    Returns
    -------
    pixels_px : (N, 2), tcp_xy_mm : (N, 2) commanded, angles_deg : (N,)
    """
    c = np.asarray(mark_offset_mm, float).reshape(2)
    pix, tcp, ang = [], [], []
    for pp in plan:
        t_cmd = np.array(pp.tcp_xy_mm)
        t_act = t_cmd + rng.normal(0.0, robot_sigma_mm, 2)
        a_deg = pp.angle_deg + (rng.normal(0.0, robot_sigma_deg) if robot_sigma_deg else 0.0)
        a = math.radians(a_deg)
        R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        mark = t_act + R @ c
        pix.append(cam.to_pixel(mark)[0] + rng.normal(0.0, noise_px, 2))
        tcp.append(t_act if reported else t_cmd)
        ang.append(a_deg if reported else pp.angle_deg)
    return np.array(pix), np.array(tcp), np.array(ang)
