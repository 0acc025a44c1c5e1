"""Forward-looking RGB camera rendered with our own getCameraImage call.

PyFlyt's built-in camera re-renders per physics step and draws the drone's own mesh (about 9 ms
a frame at 64x64); rendering once per policy step with TinyRenderer and no segmentation mask
costs about 1 ms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

from pipeline.sim.geometry import rotation_matrix


@dataclass(frozen=True)
class CameraConfig:
    width: int
    height: int
    fov_deg: float
    near: float
    far: float
    forward_offset: float


class Camera:
    def __init__(self, cfg: CameraConfig):
        if cfg.width < 1 or cfg.height < 1:
            raise ValueError(f"camera size must be positive, got {cfg.width}x{cfg.height}")
        self.cfg = cfg
        self.projection = p.computeProjectionMatrixFOV(
            fov=cfg.fov_deg, aspect=cfg.width / cfg.height, nearVal=cfg.near, farVal=cfg.far
        )

    def view_matrix(self, position: np.ndarray, rpy: np.ndarray) -> tuple[float, ...]:
        body_to_world = rotation_matrix(*rpy)
        forward, up = body_to_world[:, 0], body_to_world[:, 2]
        eye = np.asarray(position) + self.cfg.forward_offset * forward
        return p.computeViewMatrix(
            cameraEyePosition=eye.tolist(),
            cameraTargetPosition=(eye + forward).tolist(),
            cameraUpVector=up.tolist(),
        )

    def capture(self, client, position: np.ndarray, rpy: np.ndarray) -> np.ndarray:
        """uint8 RGB image (height, width, 3) seen from a camera at this pose."""
        _, _, rgba, _, _ = client.getCameraImage(
            width=self.cfg.width,
            height=self.cfg.height,
            viewMatrix=self.view_matrix(position, rpy),
            projectionMatrix=self.projection,
            renderer=p.ER_TINY_RENDERER,
            flags=p.ER_NO_SEGMENTATION_MASK,
        )
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(self.cfg.height, self.cfg.width, 4)
        return np.ascontiguousarray(rgba[:, :, :3])
