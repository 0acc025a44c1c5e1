import math

import numpy as np
import pybullet as p
import pytest

from pipeline.sim.geometry import (
    gate_from_relative_pose,
    gate_in_view,
    heading_to_body,
    relative_gate_pose,
    rotation_matrix,
    world_to_heading,
    wrap_angle,
)


def test_rotation_matches_pybullet():
    rng = np.random.default_rng(0)
    for _ in range(20):
        rpy = rng.uniform(-1.0, 1.0, 3)
        expected = np.array(p.getMatrixFromQuaternion(p.getQuaternionFromEuler(rpy))).reshape(3, 3)
        np.testing.assert_allclose(rotation_matrix(*rpy), expected, atol=1e-12)


def test_gate_straight_ahead_facing_us():
    pose = relative_gate_pose(np.zeros(3), np.zeros(3), np.array([5.0, 0.0, 0.0]), 0.0)
    np.testing.assert_allclose(pose, [5.0, 0.0, math.pi / 2, 0.0], atol=1e-12)


def test_gate_left_and_above_in_a_yawed_body():
    yaw = 0.7
    # 3 m ahead and 1 m to the left in the heading frame, 1 m up.
    offset = rotation_matrix(0, 0, yaw) @ np.array([3.0, 1.0, 1.0])
    pose = relative_gate_pose(
        np.array([1.0, 2.0, 3.0]),
        np.array([0, 0, yaw]),
        np.array([1.0, 2.0, 3.0]) + offset,
        yaw + 0.3,
    )
    r, theta, psi, phi = pose
    assert r == pytest.approx(math.sqrt(11))
    assert theta == pytest.approx(math.atan2(1, 3))
    assert psi == pytest.approx(math.acos(1 / math.sqrt(11)))
    assert phi == pytest.approx(0.3)


def test_gate_from_relative_pose_inverts_it():
    rng = np.random.default_rng(3)
    for _ in range(50):
        position, rpy = rng.uniform(-5, 5, 3), rng.uniform(-0.6, 0.6, 3) * [1, 1, 5]
        centre, yaw = rng.uniform(-8, 8, 3), float(wrap_angle(rng.uniform(-4, 4)))
        back, back_yaw = gate_from_relative_pose(
            position, rpy, relative_gate_pose(position, rpy, centre, yaw)
        )
        np.testing.assert_allclose(back, centre, atol=1e-9)
        assert abs(wrap_angle(back_yaw - yaw)) < 1e-9


def test_pitch_moves_gate_in_the_image():
    # Nose down by 0.2 rad: a gate level with the drone now appears above the optical axis.
    pose = relative_gate_pose(
        np.zeros(3), np.array([0.0, 0.2, 0.0]), np.array([5.0, 0.0, 0.0]), 0.0
    )
    assert pose[2] == pytest.approx(math.pi / 2 - 0.2)


def test_heading_to_body_inverts_tilt():
    roll, pitch = 0.2, -0.3
    v = np.array([3.0, -1.0, 0.5])
    body = heading_to_body(v, roll, pitch)
    np.testing.assert_allclose(rotation_matrix(roll, pitch, 0.0) @ body, v, atol=1e-12)


def test_world_to_heading_and_wrap():
    np.testing.assert_allclose(
        world_to_heading(np.array([0.0, 2.0, 1.0]), math.pi / 2), [2.0, 0.0, 1.0], atol=1e-12
    )
    assert wrap_angle(3 * math.pi) == pytest.approx(-math.pi)
    assert wrap_angle(-0.5) == pytest.approx(-0.5)


def test_gate_in_view():
    fov = math.radians(90)
    assert gate_in_view(np.array([5.0, 0.0, math.pi / 2, 0.0]), fov, 0.85)
    assert not gate_in_view(np.array([5.0, math.radians(40), math.pi / 2, 0.0]), fov, 0.85)
    assert not gate_in_view(np.array([5.0, 0.0, math.pi / 2 + math.radians(40), 0.0]), fov, 0.85)
