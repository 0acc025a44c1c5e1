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


def gate_from_relative_pose(
    position: np.ndarray, rpy: np.ndarray, gate_pose: np.ndarray
) -> tuple[np.ndarray, float]:
    """The inverse of `relative_gate_pose`: the gate's world centre and yaw seen from a state."""
    r, theta, psi, phi = (float(v) for v in gate_pose)
    offset_body = r * np.array(
        [math.sin(psi) * math.cos(theta), math.sin(psi) * math.sin(theta), math.cos(psi)]
    )
    centre = np.asarray(position, dtype=np.float64) + rotation_matrix(*rpy) @ offset_body
    return centre, float(wrap_angle(phi + rpy[2]))


def gate_in_view(gate_pose: np.ndarray, fov_rad: float, fraction: float) -> bool:
    """Whether the gate centre lies inside `fraction` of a square camera's field of view."""
    _, theta, psi, _ = gate_pose
    half = 0.5 * fov_rad * fraction
    return abs(theta) <= half and abs(psi - 0.5 * math.pi) <= half


def gate_frame_in_picture(
    gate_pose: np.ndarray,
    tilt: np.ndarray,
    opening: float,
    bar: float,
    fov_rad: float,
    aspect: float = 1.0,
    forward_offset: float = 0.0,
    grid: int = 32,
) -> np.ndarray:
    """Fraction of the next gate's frame inside the camera's picture, per frame: 1 when the
    whole frame is drawn, 0 when none of it is.

    Why: a frame in which the gate is not drawn shows nothing of it (close to a gate its bars
    leave a 90 deg picture and only the view through the opening remains), so its pose can
    only be guessed from what lies behind; perception errors are reported on frames split by
    this fraction. Computed from the
    labels alone, without rendering: `gate_pose` (N, 4) as in `relative_gate_pose`, `tilt`
    (N, 2) the body's roll and pitch (rad). The gate is upright; its bars (square cross-section
    `bar`, as `RacingWorld` builds them) are sampled on a `grid` x `grid` lattice of the square
    around the opening, edges included, in three layers through their depth, so that the inner
    faces seen from inside the opening count; occlusion by other gates is left out. The camera
    looks along body x from `forward_offset` ahead of the body centre; `fov_rad` is its
    vertical field of view and `aspect` its width over height, as pybullet's
    computeProjectionMatrixFOV takes them.
    """
    gate_pose = np.asarray(gate_pose, dtype=np.float64).reshape(-1, 4)
    tilt = np.asarray(tilt, dtype=np.float64).reshape(-1, 2)
    r, theta, psi, phi = gate_pose.T
    centre = r[:, None] * np.stack(
        [np.sin(psi) * np.cos(theta), np.sin(psi) * np.sin(theta), np.cos(psi)], axis=1
    )
    # the gate's normal, lateral and vertical axes: heading frame -> body frame (R_tilt^T v)
    zero, one = np.zeros_like(phi), np.ones_like(phi)
    axes = np.stack(
        [
            np.stack([np.cos(phi), np.sin(phi), zero], axis=1),
            np.stack([-np.sin(phi), np.cos(phi), zero], axis=1),
            np.stack([zero, zero, one], axis=1),
        ],
        axis=1,
    )  # (N, 3 axes, 3)
    to_body = np.stack([rotation_matrix(roll, pitch, 0.0).T for roll, pitch in tilt])
    axes_body = np.einsum("nij,naj->nai", to_body, axes)
    half_outer = 0.5 * opening + bar
    edges = [-0.5 * opening, 0.5 * opening]  # the lattice holds every edge of the bars
    cells = np.union1d(np.linspace(-half_outer, half_outer, grid + 1), edges)
    n, u, v = (a.ravel() for a in np.meshgrid([-0.5 * bar, 0.0, 0.5 * bar], cells, cells))
    on_bar = np.maximum(np.abs(u), np.abs(v)) >= 0.5 * opening
    lattice = np.stack([n[on_bar], u[on_bar], v[on_bar]], axis=1)  # (G, 3), gate frame
    points = centre[:, None, :] + np.einsum("ga,nai->ngi", lattice, axes_body)  # (N, G, 3)
    depth = points[..., 0] - forward_offset
    half_height = math.tan(0.5 * fov_rad)
    inside = (
        (depth > 0.0)
        & (np.abs(points[..., 1]) <= depth * half_height * aspect)
        & (np.abs(points[..., 2]) <= depth * half_height)
    )
    return inside.mean(axis=1)
