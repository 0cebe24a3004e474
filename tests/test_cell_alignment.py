"""Alignment maths: pose from corners, residual, correction composed about the plate centre."""

import math

import numpy as np
import pytest

from calib.geometry import Pose
from controller.cell import alignment as al

CORNERS = np.array([[-950.0, -535.0], [950.0, 535.0]])


def _frame(rng):
    return al.PlanarPose(800 + rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-3, 3))


def test_pose_from_two_corners_recovers_the_frame_and_flags_wrong_geometry():
    rng = np.random.default_rng(7)
    for _ in range(20):
        f = _frame(rng)
        pose, err = al.pose_from_corners(CORNERS, f.apply(CORNERS))
        assert abs(pose.x_mm - f.x_mm) < 1e-9 and abs(pose.theta_deg - f.theta_deg) < 1e-9
        assert err < 1e-9
    # corners 4 mm too far apart (another product): a fit error of 2 mm
    wrong = al.PlanarPose(800, 0, 0).apply(CORNERS * (1 + 4 / np.linalg.norm(CORNERS[1] - CORNERS[0])))
    assert al.pose_from_corners(CORNERS, wrong)[1] == pytest.approx(2.0, abs=1e-6)


def test_correction_applied_to_the_tcp_carries_the_held_plate_onto_the_target():
    """The plate is rigidly held with an unknown grip offset; one ideal correction
    (composed on the tool-down TCP pose) puts every corner on its goal."""
    rng = np.random.default_rng(7)
    for _ in range(30):
        grip = al.PlanarPose(rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-3, 3))
        tcp = Pose(800 + rng.uniform(-3, 3), rng.uniform(-3, 3), 67.0, math.pi, 0.0, 0.0)
        tcp = al.apply_correction(tcp, al.Correction(rng.uniform(-2, 2), (800.0, 0.0), 0, 0))
        target = _frame(rng)

        def plate_of(t: Pose) -> al.PlanarPose:
            T = t.to_matrix()
            heading = math.degrees(math.atan2(T[1, 0], T[0, 0]))
            tcp2d = al.PlanarPose(T[0, 3], T[1, 3], heading)
            # the tool frame is flipped (pointing down): in-plane, grip lives in the base
            # plane attached to the TCP's heading
            return al.compose_planar(tcp2d, grip)

        plate = plate_of(tcp)
        c = al.correction(plate, target)
        moved = al.apply_correction(tcp, c)
        r = al.residual(plate_of(moved), target, CORNERS)
        assert r.mm < 1e-6 and r.deg < 1e-9
        # tilt never introduced: tool z still straight down
        assert np.allclose(moved.to_matrix()[:3, 2], [0, 0, -1], atol=1e-6)
        assert abs(moved.z_mm - 67.0) < 1e-9


def test_residual_is_the_largest_corner_distance_and_angle():
    target = al.PlanarPose(800, 0, 0)
    plate = al.PlanarPose(800.1, 0, 0.01)
    r = al.residual(plate, target, CORNERS)
    d = np.linalg.norm(plate.apply(CORNERS) - target.apply(CORNERS), axis=1)
    assert r.mm == pytest.approx(d.max()) and r.deg == pytest.approx(0.01)
    assert al.wrap_deg(359.5) == pytest.approx(-0.5) and al.wrap_deg(-180) == 180
