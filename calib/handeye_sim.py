"""Simulated board views for hand-eye tests and the benchmark (known truth).

Synthetic robot poses, a chessboard projected with ``cv2.projectPoints``,
Gaussian pixel noise, board poses re-measured by ``solvePnP`` and robot poses
perturbed by the robot's repeatability: the solvers see what a real cell
would give them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from calib.geometry import rotvec_to_matrix
from calib.handeye import board_pose, inv_T, make_T
from calib.lens import chessboard_object_points


@dataclass
class HandEyeScene:
    T_base_gripper: list          # measured (noisy) flange poses
    T_cam_target: list            # board poses from solvePnP on noisy pixels
    T_true: np.ndarray            # T_gripper_cam (eye-in-hand) or T_base_cam (eye-to-hand)
    setup: str


def _rot(axis_angle_deg) -> np.ndarray:
    return rotvec_to_matrix(np.radians(np.asarray(axis_angle_deg, float)))


def _look_at(cam_pos, target, up_hint, roll_rad) -> np.ndarray:
    z = np.asarray(target, float) - cam_pos
    z /= np.linalg.norm(z)
    x = np.cross(up_hint, z)
    if np.linalg.norm(x) < 1e-6:
        x = np.cross([1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.column_stack([x, y, z]) @ rotvec_to_matrix([0.0, 0.0, roll_rad])
    return make_T(R, cam_pos)


def simulate_hand_eye(setup: str, rng, *, n_poses: int = 15, noise_px: float = 0.1,
                      robot_sigma_mm: float = 0.03 / 3.6, robot_sigma_deg: float = 0.002,
                      near_180: bool = False, tilt_deg: float = 25.0,
                      K=None, pattern=(9, 6), square_mm: float = 25.0) -> HandEyeScene:
    """Generate one hand-eye data set.

    eye_in_hand: camera on the flange, ``T_gripper_cam`` rotated 180 deg about
    z (plus a small tilt) when ``near_180``, else about 90 deg; the board lies
    on the table.  eye_to_hand: camera fixed 1 m above the table, looking
    straight down (``T_base_cam`` ~ 180 deg about x) when ``near_180``, else
    oblique (~135 deg); the board rides on the flange.  Views tilt up to
    ``tilt_deg`` about random axes and turn about the view axis.
    """
    K = np.array([[2400.0, 0, 1024], [0, 2400.0, 768], [0, 0, 1]]) if K is None else K
    obj = chessboard_object_points(pattern, square_mm).astype(np.float64)
    centre = obj.mean(axis=0)
    obj_c = obj - centre  # board frame at the board centre
    if setup == "eye_in_hand":
        R_gc = _rot([0.02, -0.03, 179.95]) if near_180 else _rot([3.0, -2.0, 90.0])
        T_true = make_T(R_gc, [40.0, -25.0, 90.0])
        T_base_board = make_T(_rot([0.0, 0.0, 20.0]), [600.0, 100.0, 0.0])
    elif setup == "eye_to_hand":
        R_bc = _rot([180.0, 0, 0]) @ _rot([0.03, -0.02, 0.5]) if near_180 \
            else _rot([0.0, 135.0, 0.0]) @ _rot([0, 0, 30.0])
        pos = [600.0, 0.0, 1000.0] if near_180 else [1300.0, 0.0, 700.0]
        T_true = make_T(R_bc, pos)
        T_gripper_board = make_T(_rot([0.0, 0.0, 15.0]), [10.0, -5.0, 120.0])
    else:
        raise ValueError(setup)
    T_bg, T_ct = [], []
    while len(T_bg) < n_poses:
        axis = rng.normal(size=3)
        axis[2] *= 0.3
        axis /= np.linalg.norm(axis)
        tilt = rng.uniform(0.3, 1.0) * tilt_deg
        spin = rng.uniform(-60.0, 60.0)
        if setup == "eye_in_hand":
            # camera 450 mm from the board, tilted about a random axis
            d = _rot(axis * tilt) @ np.array([0.0, 0.0, 450.0])
            cam_pos = T_base_board[:3, 3] + d + rng.normal(0, 20.0, 3) * [1, 1, 0]
            T_base_cam = _look_at(cam_pos, T_base_board[:3, 3], np.array([1.0, 0.0, 0.0]),
                                  math.radians(spin))
            Tg = T_base_cam @ inv_T(T_true)
            T_cam_board = inv_T(T_base_cam) @ T_base_board
        else:
            view_axis = T_true[:3, 2]
            board_c = T_true[:3, 3] + view_axis * rng.uniform(700.0, 900.0) \
                + rng.normal(0, 30.0, 3)
            # board normal roughly toward the camera, tilted, spun
            z_b = -view_axis
            R_face = _look_at(np.zeros(3), z_b, np.array([0.0, 1.0, 0.0]),
                              math.radians(spin))[:3, :3]
            T_base_board = make_T(_rot(axis * tilt) @ R_face, board_c)
            Tg = T_base_board @ inv_T(T_gripper_board)
            T_cam_board = inv_T(T_true) @ T_base_board
        T_board_c = T_cam_board @ make_T(np.eye(3), -centre)  # points given from the corner
        rvec, _ = cv2.Rodrigues(T_board_c[:3, :3])
        img, _ = cv2.projectPoints(obj, rvec, T_board_c[:3, 3], K, np.zeros(5))
        img = img.reshape(-1, 2)
        if np.any(img < 0) or np.any(img[:, 0] > 2 * K[0, 2]) or np.any(img[:, 1] > 2 * K[1, 2]):
            continue
        if np.any((T_board_c[:3, :3] @ obj_c.T)[2] + T_board_c[2, 3] <= 0):
            continue
        noisy = img + rng.normal(0.0, noise_px, img.shape)
        T_ct.append(board_pose(obj, noisy, K))
        # the robot reports its pose with repeatability noise
        dR = _rot(rng.normal(0.0, robot_sigma_deg, 3))
        T_bg.append(make_T(Tg[:3, :3] @ dR, Tg[:3, 3] + rng.normal(0.0, robot_sigma_mm, 3)))
    return HandEyeScene(T_bg, T_ct, T_true, setup)
