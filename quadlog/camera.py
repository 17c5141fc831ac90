"""Camera model shared by log reading (CameraInfo), vision and the simulator.

Pixel convention: OpenCV's (pixel centres at integer coordinates, origin at the centre of the
top-left pixel). Distortion models, coefficients in OpenCV's order:

- ``plumb_bob`` (ROS name; OpenCV's default model): k1, k2, p1, p2, k3;
- ``rational_polynomial``: k1, k2, p1, p2, k3, k4, k5, k6;
- ``equidistant`` (ROS name; OpenCV's cv2.fisheye, Kalibr's ``equidistant``): k1, k2, k3, k4
  on the angle theta = atan(r): theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6
  + k4 theta^8), x_d = theta_d / r x.

:meth:`CameraModel.project` is the numpy form of cv2.projectPoints (plumb_bob, rational) and
cv2.fisheye.projectPoints (equidistant), tested against both; quadlog.vision.lens does the
inverse through OpenCV. This module stays free of cv2 (the simulator imports it).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from quadlog.config import CameraConfig

DISTORTION_MODELS = ("plumb_bob", "rational_polynomial", "equidistant")
#: ROS / Kalibr / OpenCV spellings of the models
MODEL_ALIASES = {"plumb_bob": "plumb_bob", "radtan": "plumb_bob", "radial-tangential":
                 "plumb_bob", "rational_polynomial": "rational_polynomial",
                 "equidistant": "equidistant", "fisheye": "equidistant", "kannala_brandt":
                 "equidistant", "none": "plumb_bob", "": "plumb_bob"}


@dataclass(frozen=True)
class CameraModel:
    K: np.ndarray  # (3, 3) intrinsics [px]
    D: np.ndarray = field(default_factory=lambda: np.zeros(5))  # coefficients, OpenCV order
    width: int = 640
    height: int = 480
    distortion_model: str = "plumb_bob"
    source: str = "config"  # "camera_info" | "config" | "file"
    #: optical -> body FRD rotation and camera origin in body FRD [m] when the calibration
    #: gives the mounting (a Kalibr camchain's T_cam_imu), else None (the config's)
    R_C_B: np.ndarray | None = None
    t_C_B: np.ndarray | None = None

    @classmethod
    def from_config(cls, cam: CameraConfig) -> CameraModel:
        D = np.array(cam.distortion, dtype=float)
        if cam.distortion_model == "equidistant":
            D = np.concatenate([D, np.zeros(4)])[:4]
        return cls(K=cam.K, D=D, width=cam.width, height=cam.height,
                   distortion_model=cam.distortion_model, source="config")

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

    @property
    def is_fisheye(self) -> bool:
        return self.distortion_model == "equidistant"

    def scaled_to(self, width: int, height: int) -> CameraModel:
        """The same lens on an image of ``width`` x ``height`` (the camera driver binned or
        resized the frames): K's rows scaled by the size ratios, with OpenCV's pixel-centre
        convention (c' = (c + 0.5) s - 0.5). Distortion coefficients are unchanged (they act
        on normalised coordinates)."""
        sx, sy = width / self.width, height / self.height
        K = np.array(self.K, dtype=float)
        K[0, 0] *= sx
        K[1, 1] *= sy
        K[0, 1] *= sx
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        return CameraModel(K=K, D=self.D, width=int(width), height=int(height),
                           distortion_model=self.distortion_model, source=self.source,
                           R_C_B=self.R_C_B, t_C_B=self.t_C_B)

    def project(self, P_C: np.ndarray) -> np.ndarray:
        """Project optical-frame points (N, 3) to pixels (N, 2), with the lens distortion."""
        P = np.atleast_2d(np.asarray(P_C, dtype=float))
        x = P[:, 0] / P[:, 2]
        y = P[:, 1] / P[:, 2]
        if self.has_distortion and self.is_fisheye:
            d4 = np.zeros(4)
            d4[: min(4, len(self.D))] = self.D[:4]
            r = np.hypot(x, y)
            th = np.arctan(r)
            t2 = th * th
            thd = th * (1 + t2 * (d4[0] + t2 * (d4[1] + t2 * (d4[2] + t2 * d4[3]))))
            with np.errstate(invalid="ignore", divide="ignore"):
                sc = np.where(r > 1e-12, thd / r, 1.0)
            x, y = x * sc, y * sc
        elif self.has_distortion:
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
        skew = float(self.K[0, 1])
        return np.stack([self.fx * x + skew * y + self.cx, self.fy * y + self.cy], axis=1)
