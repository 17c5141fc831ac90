"""Pinhole camera model shared by log reading (CameraInfo), vision and the simulator.

Pixel convention: OpenCV's (pixel centres at integer coordinates, origin at the centre of the
top-left pixel). Distortion: ROS ``plumb_bob`` (k1, k2, p1, p2, k3), OpenCV's order, or the
8-coefficient ``rational_polynomial`` model (k1, k2, p1, p2, k3, k4, k5, k6).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from quadlog.config import CameraConfig


@dataclass(frozen=True)
class CameraModel:
    K: np.ndarray  # (3, 3) intrinsics [px]
    D: np.ndarray = field(default_factory=lambda: np.zeros(5))  # plumb_bob coefficients
    width: int = 640
    height: int = 480
    distortion_model: str = "plumb_bob"
    source: str = "config"  # "camera_info" | "config"

    @classmethod
    def from_config(cls, cam: CameraConfig) -> CameraModel:
        return cls(K=cam.K, D=np.array(cam.distortion, dtype=float), width=cam.width,
                   height=cam.height, source="config")

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.D != 0))

    def project(self, P_C: np.ndarray) -> np.ndarray:
        """Project optical-frame points (N, 3) to pixels (N, 2), with the lens distortion."""
        P = np.atleast_2d(np.asarray(P_C, dtype=float))
        x = P[:, 0] / P[:, 2]
        y = P[:, 1] / P[:, 2]
        if self.has_distortion:
            # plumb_bob (k1 k2 p1 p2 k3) or OpenCV's rational model (+ k4 k5 k6), OpenCV's order
            d = np.zeros(8)
            d[: min(8, len(self.D))] = self.D[:8]
            k1, k2, p1, p2, k3, k4, k5, k6 = d
            r2 = x * x + y * y
            radial = ((1 + k1 * r2 + k2 * r2 * r2 + k3 * r2**3)
                      / (1 + k4 * r2 + k5 * r2 * r2 + k6 * r2**3))
            xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
            x, y = xd, yd
        return np.stack([self.fx * x + self.cx, self.fy * y + self.cy], axis=1)
