"""Calibrated, undistorted views: what every dense/meshing stage works on."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class View:
    """One registered image after SfM and metric alignment (world = AR world, metres, +y up)."""

    name: str
    K: np.ndarray
    """3x3 pinhole matrix of `image` (undistorted, at the working resolution), in OpenCV's
    pixel convention: the centre of pixel (row r, column c) is at (c, r) — COLMAP's is at
    (c + 0.5, r + 0.5), so a COLMAP principal point is 0.5 px larger. Its last row is
    (0, 0, 1)."""
    R: np.ndarray
    """3x3 world-to-camera rotation (COLMAP/OpenCV axes: x right, y down, z forward)."""
    t: np.ndarray
    """World-to-camera translation, shape (3,): x_cam = R @ X + t."""
    width: int
    height: int
    image: np.ndarray | None = None
    """H x W x 3 uint8 RGB, undistorted."""
    mask: np.ndarray | None = None
    """H x W uint8 label image: 0 background, k > 0 food item k (undistorted)."""

    @property
    def center(self) -> np.ndarray:
        return -self.R.T @ self.t

    @property
    def P(self) -> np.ndarray:
        """3x4 projection matrix K [R | t]."""
        return self.K @ np.hstack([self.R, self.t[:, None]])

    def to_camera(self, X: np.ndarray) -> np.ndarray:
        return X @ self.R.T + self.t

    def project(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (N, 2) and depths (N,) of world points X (N, 3)."""
        # One product with P (K's last row is (0, 0, 1), so the third coordinate is the
        # depth): the hot loop of every per-view vote, half the time of camera coordinates
        # followed by K.
        P = self.P
        h = X @ np.ascontiguousarray(P[:, :3].T)
        h += P[:, 3]
        z = h[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = h[:, :2] / z[:, None]
        return uv, z

    def viewing_direction(self) -> np.ndarray:
        """Unit optical axis in world coordinates."""
        return self.R[2]
