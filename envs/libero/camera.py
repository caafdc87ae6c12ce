"""Pinhole camera model of a MuJoCo camera in the library's upright image convention.

Pixel coordinates are continuous (x = column, y = row; pixel (i, j) covers [i, i+1) x [j, j+1)), so
the principal point of robosuite's intrinsics (W/2, H/2) is the image centre. Projections are never
clipped: points outside the image or behind the camera are reported through `in_image` and `depth`.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from tracepolicy.envs.libero.quiet import import_robosuite_quietly

import_robosuite_quietly()  # before robosuite's first import

from robosuite.utils import camera_utils  # noqa: E402


@dataclass(frozen=True)
class Projection:
    xy: np.ndarray  # (N, 2) float pixels, x = column, y = row, upright image
    depth: np.ndarray  # (N,) distance along the optical axis; <= 0 means behind the camera
    in_image: np.ndarray  # (N,) bool: in front of the camera and inside [0, W) x [0, H)

    def normalized(self, height: int, width: int) -> np.ndarray:
        return self.xy / np.array([width, height], dtype=self.xy.dtype)


@dataclass(frozen=True)
class CameraModel:
    """K (3, 3) intrinsics at (height, width); world_to_camera (4, 4) maps world points to the
    OpenCV-style camera frame (x right, y down, z forward). A snapshot: a moving camera (the wrist
    camera) needs a fresh model after each step."""

    name: str
    K: np.ndarray
    world_to_camera: np.ndarray
    height: int
    width: int

    @property
    def camera_to_world(self) -> np.ndarray:
        return np.linalg.inv(self.world_to_camera)

    @property
    def projection_matrix(self) -> np.ndarray:
        """(3, 4) matrix P with pixel ~ P @ [X, Y, Z, 1]."""
        return self.K @ self.world_to_camera[:3, :]

    @property
    def normalized_projection_matrix(self) -> np.ndarray:
        """(3, 4) matrix P with normalised image xy ~ P @ [X, Y, Z, 1] (independent of resolution)."""
        return np.diag([1.0 / self.width, 1.0 / self.height, 1.0]) @ self.projection_matrix

    def project(self, points_world: np.ndarray) -> Projection:
        pts = np.asarray(points_world, dtype=np.float64)
        single = pts.ndim == 1
        pts = np.atleast_2d(pts)
        if pts.shape[-1] != 3:
            raise ValueError(f"expected world points shaped (N, 3), got shape {pts.shape}")
        cam = pts @ self.world_to_camera[:3, :3].T + self.world_to_camera[:3, 3]
        depth = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uvw = cam @ self.K.T
            xy = uvw[:, :2] / uvw[:, 2:3]
        in_image = (
            (depth > 0)
            & (xy[:, 0] >= 0)
            & (xy[:, 0] < self.width)
            & (xy[:, 1] >= 0)
            & (xy[:, 1] < self.height)
        )
        if single:
            return Projection(xy[0], depth[0], in_image[0])
        return Projection(xy, depth, in_image)


def camera_model(sim, camera: str, height: int, width: int) -> CameraModel:
    """The camera's model at the current simulator state, for images of (height, width)."""
    model = sim.model._model
    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera) < 0:
        names = [model.camera(i).name for i in range(model.ncam)]
        raise ValueError(f"unknown camera {camera!r}; this scene has {', '.join(names)}")
    K = camera_utils.get_camera_intrinsic_matrix(sim, camera, height, width)
    camera_to_world = camera_utils.get_camera_extrinsic_matrix(sim, camera)
    return CameraModel(camera, K, np.linalg.inv(camera_to_world), int(height), int(width))
