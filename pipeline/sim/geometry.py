"""Frames, rotations and the next-gate pose: the one place that owns the project's geometry.

Conventions: world frame is ENU (x east, y north, z up), as in pybullet and PyFlyt. Euler angles
are (roll, pitch, yaw) with R = Rz(yaw) @ Ry(pitch) @ Rx(roll), pybullet's convention. The body
frame is FLU (x forward, y left, z up). Commands live in the *heading* frame: the body frame with
roll and pitch removed (as AirSim's moveByVelocityBodyFrame, which the reference used), so a
command means the same thing whatever the vehicle's tilt.
"""

from __future__ import annotations

import math

import numpy as np

GATE_POSE_FIELDS = ("r", "theta", "psi", "phi")
COMMAND_FIELDS = ("vx", "vy", "vz", "yaw_rate")
COMMAND_UNITS = ("m/s", "m/s", "m/s", "rad/s")


def wrap_angle(angle: float | np.ndarray) -> float | np.ndarray:
    """Wrap to [-pi, pi)."""
    return (np.asarray(angle) + math.pi) % (2.0 * math.pi) - math.pi


def rotation_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Body-to-world rotation for pybullet's Euler convention."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def world_to_heading(vector_world: np.ndarray, yaw: float) -> np.ndarray:
    """Express a world vector in the heading frame (rotate by -yaw about z)."""
    c, s = math.cos(yaw), math.sin(yaw)
    x, y, z = vector_world
    return np.array([c * x + s * y, -s * x + c * y, z])


def heading_to_body(vector_heading: np.ndarray, roll: float, pitch: float) -> np.ndarray:
    """Express a heading-frame vector in the tilted body frame, as PyFlyt's mode 5 expects."""
    tilt = rotation_matrix(roll, pitch, 0.0)
    return tilt.T @ vector_heading


def relative_gate_pose(
    position: np.ndarray, rpy: np.ndarray, gate_centre: np.ndarray, gate_yaw: float
) -> np.ndarray:
    """Next-gate pose (r, theta, psi, phi) relative to the drone, as in the reference CM-VAE.

    r is the distance to the gate centre, theta its azimuth in the body frame (left positive),
    psi its polar angle from the body z axis (pi/2 when level with the drone) and phi the gate
    normal's yaw relative to the drone's yaw (0 when the gate faces the drone head-on).
    """
    offset_body = rotation_matrix(*rpy).T @ (np.asarray(gate_centre) - np.asarray(position))
    r = float(np.linalg.norm(offset_body))
    theta = math.atan2(offset_body[1], offset_body[0])
    psi = math.acos(np.clip(offset_body[2] / max(r, 1e-9), -1.0, 1.0))
    phi = float(wrap_angle(gate_yaw - rpy[2]))
    return np.array([r, theta, psi, phi], dtype=np.float64)


def gate_in_view(gate_pose: np.ndarray, fov_rad: float, fraction: float) -> bool:
    """Whether the gate centre lies inside `fraction` of a square camera's field of view."""
    _, theta, psi, _ = gate_pose
    half = 0.5 * fov_rad * fraction
    return abs(theta) <= half and abs(psi - 0.5 * math.pi) <= half
