"""The ``vision`` estimator of a re-flight: the tag rendered from the re-flown pose with the
simulator's camera (quadlog.vision.render), the real detection, and the onboard Kalman filter
(:class:`quadlog.estimation.onboard.OnboardEstimator`, the simulator's and the replay's), as
the simulator runs them (quadlog.sim.runner), on the re-flown truth:

* frames at ``camera_hz`` (default 20 Hz, the simulator's), each rendered at the first command
  stamp at or after its nominal time and stamped with it (a frame between two command stamps
  is taken at the next one: at most one control period late, 5 ms at 200 Hz); the tag's pose
  is the target's reconstructed position and attitude at that stamp (its yaw when no attitude
  was reconstructed: the identity);
* the IMU the filter uses: the re-flown attitude, body rates and specific force at each command
  stamp (no IMU noise: the re-flown truth);
* the optical flow (``[kalman] fuse_velocity``): the re-flown true e_v at each frame;
* before the first tag fix the controller has not started (None), as in the simulator.

Rendering and detection cost ~10 ms a frame: a vision re-flight is several times slower than
replayed-error. Imports quadlog.vision (cv2) lazily: the module itself is pure numpy.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from quadlog.config import Config


class VisionEstimator:
    """``estimate(k, stamp_ns, plant, f_applied, R9, omega)`` -> (s, e_v) lists or None."""

    def __init__(self, cfg: Config, inp: Any, *, camera_hz: float = 20.0, seed: int = 0) -> None:
        from quadlog.camera import CameraModel
        from quadlog.estimation.onboard import ImuHistory
        from quadlog.sim.runner import _make_vision
        from quadlog.vision.render import RenderParams

        self.cfg = cfg
        self.inp = inp
        self.camera = CameraModel.from_config(cfg.camera)
        self.R_C_B = np.array(cfg.camera.R_C_B, dtype=float)
        self.t_C_B = np.array(cfg.camera.t_C_B, dtype=float)
        tid = int(cfg.vision.target_id)
        self.tag_id = tid if tid >= 0 else 0
        self.tag_size = float(cfg.vision.size_of(self.tag_id))
        self.imu = ImuHistory(keep=1024)
        self.est, self.detect = _make_vision(cfg, self.camera, self.imu)
        self.rng = np.random.default_rng(seed)
        self.params = RenderParams(floor_seed=seed % 1000)
        self.period_ns = int(round(1e9 / float(camera_hz)))
        self.next_ns: int | None = None
        self.n_frames = 0
        self.notes: list[str] = [
            f"vision estimator: the tag rendered at {camera_hz:g} Hz from the re-flown pose, "
            "detected and filtered onboard-style; the IMU and the optical flow are the "
            "re-flown truth (no sensor noise)"]

    def estimate(self, k: int, stamp_ns: int, plant: Any, f_applied: float,
                 R9: list[float], omega: list[float]) -> tuple[list[float], list[float]] | None:
        from quadlog.vision.render import render_tag_frame

        R = np.array(R9, dtype=float).reshape(3, 3)
        _, sf = plant.acceleration(f_applied)
        self.imu.append(int(stamp_ns), R, np.array(sf), np.array(omega, dtype=float))
        if self.next_ns is None:
            self.next_ns = int(stamp_ns)
        if stamp_ns >= self.next_ns:
            while self.next_ns <= stamp_ns:
                self.next_ns += self.period_ns
            st = plant.state
            p = np.array(st[0:3])
            R_W_C = R @ self.R_C_B
            p_W_C = p + R @ self.t_C_B
            pt = np.asarray(self.inp.p_t[k], dtype=float)
            R_W_M = (np.asarray(self.inp.R_t[k], dtype=float) if self.inp.R_t is not None
                     else np.eye(3))
            gray = render_tag_frame(self.camera, R_W_C, p_W_C, (R_W_M, pt), self.tag_id,
                                    self.tag_size, self.rng, self.params).gray
            self.est.add_frame(int(stamp_ns), self.detect(gray))
            vt = np.asarray(self.inp.v_t[k], dtype=float)
            self.est.add_flow(int(stamp_ns), np.array(st[3:6]) - vt)
            self.n_frames += 1
        e = self.est.estimate(int(stamp_ns))
        if e is None:
            return None
        s, ev = e
        return [float(x) for x in s], [float(x) for x in ev]
