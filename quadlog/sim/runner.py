"""The closed loop: plant + sensors + onboard estimator + the one ControllerStack, writing a log.

Timeline (integer nanoseconds from t = 0; stamps add ``recording.start_time_s``). Every event
time is a whole-ns multiple of its period: control (default 500 Hz), IMU, mocap, camera, truth.
Events are processed in time order; at equal times sensors come first (truth, mocap, IMU,
camera), then the controller, so a command stamped t can use a sample stamped t. Between events
the plant is integrated with RK4 (steps <= 1/plant_hz) with the wrench held (zero-order hold).

Replay contract (LOG_FORMAT.md "Time"): a command stamped t was computed from the newest
/estimator/relative_state and /imu/data samples with stamp <= t. So at each control step:

* R and Omega are those of the newest IMU sample *as logged* (orientation with its noise,
  angular_velocity with noise and bias) whose logged stamp is <= t. Recording imperfections on
  the IMU (jitter, drops) are applied before the controller sees a sample, so the controller
  only ever uses samples that are in the log;
* the (s, e_v) it used are logged on /estimator/relative_state with the command's stamp (exact
  float64 values; ENU<->NED is a permutation with sign flips, so it round-trips exactly);
* t passed to the stack is (stamp - first command stamp) * 1e-9 and dt the control period in
  whole ns * 1e-9, the values a replay derives from the stamps.

Before the first estimate exists (vision: before the first tag fix) the onboard controller has
not started: the vehicle holds hover thrust m g and zero torque and no command is logged.

The vision estimator is :class:`quadlog.estimation.onboard.OnboardEstimator`, the same object
the replay's vision/detections sources run, fed the same way: each camera frame is queued with
the stamp that is logged for it (the header stamp a real driver gives, jitter included) and the
detections on the pixels that are logged (with jpeg/png images the simulated camera driver
delivers compressed frames and the recording stores them as delivered, so the detector runs on
the decoded frame), its tag pose logged on /vision/tag_pose and its optical flow on
/vision/relative_velocity; at each control step the estimator applies the events with stamp
<= t and predicts to t (its event order and IMU rules: quadlog.estimation.onboard). The
replay therefore reproduces the onboard estimate exactly, with two documented exceptions: a
frame the recording model drops (``recording.drop_prob``) still reached the onboard estimator
(at its nominal stamp), and a clock offset on the camera stamps is seen by both.

This module imports no I/O library: rendering, detection and writing come from quadlog.vision,
quadlog.estimation and quadlog.bagio through lazy imports (or a caller's ``sink``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from quadlog.camera import CameraModel
from quadlog.errors import QuadlogError
from quadlog.sim.disturbances import DisturbanceModel, TargetMotion
from quadlog.sim.plant import MotorLag, QuadPlant, QuadXMixer, rpy_to_R
from quadlog.sim.scenario import Scenario, period_ns
from quadlog.sim.sensors import (
    ImuModel,
    MocapModel,
    NoisyTruthEstimator,
    StampModel,
)

#: topic of the effective config (std_msgs/String, TOML) written at the first stamp
CONFIG_TOPIC = "/sim/config"
#: with motor limits on: the wrench the mixer commanded the motors to after saturation
#: (geometry_msgs/WrenchStamped, FLU; with vehicle.motor_lag the motors reach it with lag)
APPLIED_TOPIC = "/sim/actuator/wrench"
#: which onboard estimator flew: "vision" or "noisy_truth" (std_msgs/String, written once at
#: the first stamp beside /sim/config); the replay's observer-input auto rule reads it
ESTIMATOR_TOPIC = "/sim/estimator"
#: the onboard controller's internal states before each control step (z (3), x1, x2, x3 (3x3
#: row-major each), V_T (3): 33 float64, quadlog_msgs/ControllerState, the command's stamp);
#: ``quadlog replay --resync`` sets the replayed stack to them
CONTROLLER_STATE_TOPIC = "/sim/controller/state"
CONTROLLER_STATE_TYPE = "quadlog_msgs/msg/ControllerState"


class SimulationError(QuadlogError):
    """The closed loop diverged or could not run (exit code 1: a failed run, not bad input)."""

    exit_code = 1


class Sink(Protocol):
    """Where messages go; :class:`quadlog.bagio.writer.LogWriter` is one."""

    def imu(self, stamp_ns: int, R: np.ndarray, omega: np.ndarray, accel: np.ndarray,
            log_ns: int | None = None) -> None: ...
    def pose(self, role: str, stamp_ns: int, p: np.ndarray, R: np.ndarray,
             log_ns: int | None = None) -> None: ...
    def tag_pose(self, stamp_ns: int, t_M_C: np.ndarray, R_M_C: np.ndarray,
                 log_ns: int | None = None) -> None: ...
    def command(self, stamp_ns: int, f: float, tau: np.ndarray,
                log_ns: int | None = None) -> None: ...
    def relative_state(self, stamp_ns: int, s: np.ndarray, e_v: np.ndarray,
                       log_ns: int | None = None) -> None: ...
    def relative_velocity(self, stamp_ns: int, e_v: np.ndarray,
                          log_ns: int | None = None) -> None: ...
    def image(self, stamp_ns: int, gray_uint8: np.ndarray, log_ns: int | None = None) -> None: ...
    def camera_info(self, stamp_ns: int, camera: CameraModel,
                    log_ns: int | None = None) -> None: ...
    def truth_odom(self, role: str, stamp_ns: int, p: np.ndarray, v: np.ndarray, R: np.ndarray,
                   omega: np.ndarray, log_ns: int | None = None) -> None: ...
    def truth_vector(self, role: str, stamp_ns: int, v: np.ndarray,
                     log_ns: int | None = None) -> None: ...


@dataclass
class SimResult:
    """Arrays per control step (N rows) in the paper's frames, plus run counters.

    ``s_true``/``e_v_true`` are the true relative state, ``s``/``e_v`` what the controller
    used; ``eta_f_true`` = -dv_t/dt + d_f (7); ``accel`` the vehicle's true acceleration after
    the step's command was applied (for jerk); ``f_applied``/``tau_applied`` the wrench the
    plant got: the command itself with the motor model off, else the mixer's saturated setpoint
    (:meth:`QuadXMixer.saturate`), which the motors reach through the lag when
    ``vehicle.motor_lag`` is on; ``saturated`` marks the commands outside the attainable set.
    """

    scenario: Scenario
    seed: int
    estimator: str
    stamp_ns: np.ndarray
    t_s: np.ndarray
    s_true: np.ndarray
    e_v_true: np.ndarray
    s: np.ndarray
    e_v: np.ndarray
    f: np.ndarray
    tau: np.ndarray
    f_applied: np.ndarray
    tau_applied: np.ndarray
    U: np.ndarray
    U_c: np.ndarray
    eta_hat: np.ndarray
    M_b: np.ndarray
    M_b_tight: np.ndarray
    h: np.ndarray
    cbf_active: np.ndarray
    eta_f_true: np.ndarray
    p: np.ndarray
    v: np.ndarray
    p_t: np.ndarray
    accel: np.ndarray
    saturated: np.ndarray
    counts: dict[str, int] = field(default_factory=dict)
    #: the controller's attitude error e_R (29) [rad] per step (on the IMU attitude it used)
    e_R: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    vision_errors_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def gamma(self) -> float:
        return float(self.scenario.config.controller.gamma)

    @property
    def clearance_true_m(self) -> np.ndarray:
        """|s_z| - gamma on the true state [m] (negative: inside the collision radius)."""
        return np.abs(self.s_true[:, 2]) - self.gamma

    @property
    def e_eta(self) -> np.ndarray:
        """||eta_hat - eta_f|| [m/s^2] (observer error on the truth)."""
        return np.linalg.norm(self.eta_hat - self.eta_f_true, axis=1)


def _streams(seed: int) -> dict[str, np.random.Generator]:
    names = ("imu", "mocap", "camera", "render", "estimate", "flow", "stamps", "gust", "frames",
             "stamps_mocap", "stamps_camera", "tag")
    kids = np.random.SeedSequence(int(seed)).spawn(len(names))
    return {n: np.random.default_rng(k) for n, k in zip(names, kids, strict=True)}


def _times(dur_ns: int, rate_hz: float) -> np.ndarray:
    n = int(math.floor(dur_ns * rate_hz / 1e9 + 1e-9))
    return np.round(np.arange(n + 1) * (1e9 / rate_hz)).astype(np.int64)


def _quat_yaw(psi: float) -> tuple[float, float, float, float]:
    return (math.cos(0.5 * psi), 0.0, 0.0, math.sin(0.5 * psi))


def simulate(scenario: Scenario, *, seed: int | None = None, duration_s: float | None = None,
             estimator: str | None = None, render_frames: bool = False,
             sink: Sink | None = None, progress: Callable[[float], None] | None = None,
             stack_factory: Callable[[Any], Any] | None = None,
             image_encoding: str = "raw", jpeg_quality: int = 90) -> SimResult:
    """Run one scenario in closed loop.

    Args:
        scenario: a loaded :class:`~quadlog.sim.scenario.Scenario`.
        seed: overrides ``scenario.seed``; every random draw comes from it.
        duration_s: overrides ``scenario.duration_s`` [s].
        estimator: ``"vision"`` or ``"noisy_truth"``; overrides ``sensors.estimator``.
        render_frames: render camera frames for the sink even when the estimator does not
            need them (``--images`` other than none).
        sink: receives every message (a LogWriter, or None for no log).
        progress: called with the simulated time [s] every 0.1 s of flight.
        stack_factory: builds the controller from the Config (default ControllerStack).
        image_encoding: ``"raw"`` | ``"jpeg"`` | ``"png"``: how the camera driver delivers the
            frames (and the log stores them, as delivered). With jpeg/png the vision estimator
            detects on the decoded frame, i.e. exactly the pixels that are logged.
        jpeg_quality: 1..100, for ``"jpeg"`` (the writer's parameter).

    Returns:
        :class:`SimResult` with per-control-step arrays and counters.
    """
    sc = scenario
    cfg = sc.config
    seed = sc.seed if seed is None else int(seed)
    dur_s = sc.duration_s if duration_s is None else float(duration_s)
    if not (dur_s > 0 and math.isfinite(dur_s)):
        raise QuadlogError(f"duration must be > 0 s, got {dur_s}")
    est_kind = sc.sensors.estimator if estimator is None else estimator
    if est_kind not in ("vision", "noisy_truth"):
        raise QuadlogError(f"unknown estimator {est_kind!r}; choose vision or noisy_truth")
    rng = _streams(seed)
    veh = cfg.vehicle
    m, g = float(veh.m), float(veh.g)

    # -- models ------------------------------------------------------------------------------
    target = TargetMotion(sc.target, sc.initial.target_p)
    dist = DisturbanceModel(sc.disturbance, m, rng["gust"])
    plant = QuadPlant(veh, dist.eval, max_step_s=1.0 / sc.rates.plant_hz)
    plant.dist_time_only = dist.time_only
    ini = sc.initial
    R0 = rpy_to_R(*(math.radians(a) for a in ini.rpy_deg))
    plant.set_state(0.0, ini.p, ini.v, R0, ini.omega)
    # motor model (vehicle.motor_limits / motor_lag; [actuators] limits sets motor_limits):
    # off, the commanded wrench is applied as it is (the paper, Table I scenarios)
    mixer = QuadXMixer(veh) if veh.motor_limits else None
    lag = (MotorLag.at_hover(veh, mixer)
           if mixer is not None and veh.motor_lag else None)
    T_sp = lag.T.copy() if lag is not None else None
    imu = ImuModel(sc.sensors.imu, rng["imu"])
    mocap = MocapModel(sc.sensors.mocap, rng["mocap"])
    # one stamp stream per sensor, so that skipping a sensor (no log) changes nothing else
    stamps = StampModel(sc.recording, rng["stamps"])
    stamps_mocap = StampModel(sc.recording, rng["stamps_mocap"])
    stamps_cam = StampModel(sc.recording, rng["stamps_camera"])
    t0 = stamps.t0_ns
    cam_cfg = sc.sensors.camera
    camera = CameraModel.from_config(cfg.camera)
    R_C_B = np.array(cfg.camera.R_C_B, dtype=float)
    t_C_B = np.array(cfg.camera.t_C_B, dtype=float)
    tag_id = int(cam_cfg.tag_id)
    tag_size = float(cfg.vision.size_of(tag_id))
    truth_est = NoisyTruthEstimator(sc.sensors.noisy_truth, rng["estimate"],
                                    period_ns(sc.rates.control_hz) * 1e-9, rng["tag"])
    flow_sd = float(sc.sensors.flow_noise)

    if stack_factory is None:
        from quadlog.controllers.stack import ControllerStack

        stack = ControllerStack(cfg)
    else:
        stack = stack_factory(cfg)

    need_frames = cam_cfg.enabled and (render_frames or est_kind == "vision")
    if est_kind == "vision" and not cam_cfg.enabled:
        raise QuadlogError("estimator 'vision' needs the camera: set [sensors.camera] "
                           "enabled = true or use estimator = 'noisy_truth'",
                           path=sc.source)
    render = None
    if need_frames:
        from quadlog.vision.render import RenderParams, render_tag_frame

        rparams = RenderParams(blur_sigma_px=cam_cfg.blur_px, read_noise_dn=cam_cfg.noise_std,
                               exposure_gain=cam_cfg.exposure_jitter,
                               exposure_offset_dn=40.0 * cam_cfg.exposure_jitter,
                               occlusion_prob=cam_cfg.occlusion_prob,
                               floor_seed=seed % 1000)

        def render(R_W_C: np.ndarray, p_W_C: np.ndarray, tag_pose: tuple) -> np.ndarray:
            return render_tag_frame(camera, R_W_C, p_W_C, tag_pose, tag_id, tag_size,
                                    rng["render"], rparams).gray

    # logged IMU samples (what the controller and the onboard estimator may use)
    from quadlog.estimation.onboard import ImuHistory, OnboardEstimator

    imu_hist = ImuHistory(keep=1024)
    vis: OnboardEstimator | None = None
    detect: Callable[[np.ndarray], Any] | None = None
    deliver: Callable[[np.ndarray], tuple] | None = None
    if est_kind == "vision":
        vis, detect = _make_vision(cfg, camera, imu_hist)
        deliver = _camera_driver(image_encoding, jpeg_quality)
    fix_truth: dict[int, np.ndarray] = {}  # frame stamp -> true s (vision error statistics)

    # -- timeline ----------------------------------------------------------------------------
    dur_ns = int(round(dur_s * 1e9))
    ctrl_ns = period_ns(sc.rates.control_hz)
    dt_ctrl = ctrl_ns * 1e-9
    r = sc.rates
    ev_t = [_times(dur_ns, r.truth_hz), _times(dur_ns, r.mocap_hz), _times(dur_ns, r.imu_hz),
            _times(dur_ns, r.camera_hz) if cam_cfg.enabled else np.zeros(0, np.int64),
            np.arange(0, dur_ns + 1, ctrl_ns, dtype=np.int64)]
    times = np.concatenate(ev_t)
    kinds = np.concatenate([np.full(len(a), k, np.int64) for k, a in enumerate(ev_t)])
    order = np.lexsort((kinds, times))
    times_l = times[order].tolist()
    kinds_l = kinds[order].tolist()

    # -- loop state ----------------------------------------------------------------------------
    f_app, tau_app = m * g, (0.0, 0.0, 0.0)
    f_now = f_app  # the collective the motors give now (= f_app without motor lag)
    first_ctrl_ns: int | None = None
    rows: list[tuple] = []
    vis_err: list[np.ndarray] = []
    counts = {"imu": 0, "mocap": 0, "frames": 0, "frames_lost": 0, "fixes": 0, "commands": 0,
              "truth": 0, "dropped": 0, "saturated": 0, "tag_poses": 0}
    next_progress = 0.0
    S = sink
    if S is not None:
        S.camera_info(t0, camera) if cam_cfg.enabled else None

    for t_ns, kind in zip(times_l, kinds_l, strict=True):
        t_s = t_ns * 1e-9
        if lag is None:
            plant.advance(t_s, f_app, tau_app)
        else:
            assert mixer is not None and T_sp is not None
            plant.advance_motors(t_s, T_sp, lag, mixer)
            f_now = float(mixer.A[0] @ lag.T)
        st = plant.state
        if kind == 4:  # ------------------------------------------------------- control
            pt = target.position(t_s)
            vt = target.velocity(t_s)
            s_true = [st[0] - pt[0], st[1] - pt[1], st[2] - pt[2]]
            ev_true = [st[3] - vt[0], st[4] - vt[1], st[5] - vt[2]]
            if not math.isfinite(sum(st)) or max(abs(x) for x in s_true) > 1e4:
                raise SimulationError(f"the closed loop diverged at t = {t_s:.3f} s "
                                      f"(|s| = {math.sqrt(sum(x * x for x in s_true)):.3g} m); "
                                      "check the rates (control >= 200 Hz) and the gains",
                                      path=sc.source)
            stamp = t0 + t_ns
            sample = imu_hist.at(stamp)  # (R, accel, omega): newest logged, stamp <= t
            est = None
            if sample is not None:
                if vis is not None:
                    # the shared event order (quadlog.estimation.onboard): frames and flow
                    # with stamp <= t, then the prediction to t (IMU-aided per cfg.kalman)
                    est = vis.estimate(stamp)
                else:
                    est = truth_est.estimate(s_true, ev_true)
            if sample is None or est is None:
                continue  # the onboard controller has not started: hover thrust held
            s_used, ev_used = est
            if first_ctrl_ns is None:
                first_ctrl_ns = stamp
            t_ctrl = (stamp - first_ctrl_ns) * 1e-9
            if S is not None and hasattr(S, "generic"):
                if not stack.initialized:  # what step() would do first, done here to log it
                    stack.reset(s_used, ev_used, sample[0], t=t_ctrl)
                S.generic(CONTROLLER_STATE_TOPIC, CONTROLLER_STATE_TYPE,
                          {"data": _controller_state_values(stack)}, stamp_ns=stamp)
            out = stack.step(t_ctrl, dt_ctrl, s_used, ev_used, sample[0], sample[2])
            f_cmd = float(out.f)
            tau_cmd = out.tau
            if S is not None:
                S.command(stamp, f_cmd, tau_cmd, log_ns=stamp)
                S.relative_state(stamp, s_used, ev_used, log_ns=stamp)
            counts["commands"] += 1
            sat = False
            if mixer is not None:
                f_app, tau_app, sat = mixer.saturate(f_cmd, tau_cmd)
                counts["saturated"] += int(sat)
                if lag is not None:
                    T_sp = mixer.to_motors(f_app, tau_app)
                else:
                    f_now = f_app
                if S is not None and hasattr(S, "generic"):
                    # what the motors produced (truth), ENU/FLU like /controller/command
                    S.generic(APPLIED_TOPIC, "geometry_msgs/msg/WrenchStamped", {
                        "wrench": {"force": {"x": 0.0, "y": 0.0, "z": f_app},
                                   "torque": {"x": tau_app[0], "y": -tau_app[1],
                                              "z": -tau_app[2]}}},
                        stamp_ns=stamp, frame_id="base_link")
            else:
                f_app = f_cmd
                tau_app = (float(tau_cmd[0]), float(tau_cmd[1]), float(tau_cmd[2]))
                f_now = f_app
            acc, _ = plant.acceleration(f_now)
            at = target.acceleration(t_s)
            d = dist.eval(t_s, st[0], st[1], st[2], plant.R9)
            rows.append((stamp, t_s, *s_true, *ev_true, *s_used.tolist(), *ev_used.tolist(),
                         f_cmd, *tau_cmd.tolist(), f_app, *tau_app, *out.U.tolist(),
                         *out.U_c.tolist(), *out.eta_hat.tolist(), float(out.M_b),
                         float(out.M_b_tight), float(out.h), bool(out.cbf_active),
                         -at[0] + d[0], -at[1] + d[1], -at[2] + d[2],
                         st[0], st[1], st[2], st[3], st[4], st[5], pt[0], pt[1], pt[2],
                         *acc, *out.e_R.tolist(), sat))
            if progress is not None and t_s >= next_progress:
                progress(t_s)
                next_progress = t_s + 0.1
        elif kind == 2:  # ---------------------------------------------------- IMU
            q = (st[6], st[7], st[8], st[9])
            _, sf = plant.acceleration(f_now)
            R_m, om_m, acc_m = imu.measure(q, st[10:13], sf)
            stp = stamps.stamps(t_ns, offset=False)
            if stp is None:
                counts["dropped"] += 1
                continue
            imu_hist.append(stp[0], R_m, acc_m, om_m)
            counts["imu"] += 1
            if S is not None:
                S.imu(stp[0], R_m, om_m, acc_m, log_ns=stp[1])
        elif kind == 1:  # ---------------------------------------------------- mocap
            counts["mocap"] += 1
            if S is None:  # mocap only feeds the log (own random stream: skipping is exact)
                continue
            pt = target.position(t_s)
            psi, _ = target.yaw(t_s)
            p_v, R_v = mocap.measure(st[0:3], (st[6], st[7], st[8], st[9]))
            p_tg, R_tg = mocap.measure(pt, _quat_yaw(psi))
            for role, p_, R_ in (("mocap_vehicle", p_v, R_v), ("mocap_target", p_tg, R_tg)):
                stp = stamps_mocap.stamps(t_ns, offset=True)
                if stp is None:
                    counts["dropped"] += 1
                    continue
                S.pose(role, stp[0], p_, R_, log_ns=stp[1])
        elif kind == 3:  # ---------------------------------------------------- camera
            if vis is None and S is None:  # frames only feed the log here
                continue
            R_true = plant.R
            p_true = np.array(st[0:3])
            R_W_C = R_true @ R_C_B
            p_W_C = p_true + R_true @ t_C_B
            p_W_M = np.array(target.position(t_s))
            vt = target.velocity(t_s)
            R_W_M = target.R(t_s)
            lost = cam_cfg.dropout_prob > 0 and rng["frames"].random() < cam_cfg.dropout_prob
            if lost:
                counts["frames_lost"] += 1
                continue
            stp = stamps_cam.stamps(t_ns, offset=True)
            gray = render(R_W_C, p_W_C, (R_W_M, p_W_M)) if render is not None else None
            counts["frames"] += 1
            ev_flow = (np.array([st[3] - vt[0], st[4] - vt[1], st[5] - vt[2]])
                       + flow_sd * rng["flow"].standard_normal(3))
            tag = None
            if vis is not None:
                # the stamp the onboard stack sees is the one in the frame's header, i.e. the
                # logged stamp (with the recording's jitter/offset, as a real driver's); a
                # frame the recorder dropped still reached the estimator, at its nominal stamp
                f_ns = stp[0] if stp is not None else t0 + t_ns + stamps_cam.offset_ns
                assert detect is not None and deliver is not None  # made with vis
                seen, _ = deliver(gray)  # the log gets `gray`, encoded the same way
                fix = vis.add_frame(f_ns, detect(seen))
                vis.add_flow(f_ns, ev_flow)
                if fix.t_M_C is not None and fix.R_M_C is not None:  # a frame fix has both
                    tag = (fix.t_M_C, fix.R_M_C)
                    fix_truth[f_ns] = p_true - p_W_M
            else:
                t_M_C, R_M_C = truth_est.tag_pose(R_W_C, p_W_C, R_W_M, p_W_M)
                if t_M_C[2] > 0.05:
                    uv = camera.project(t_M_C[None, :])[0]
                    if 0 <= uv[0] <= camera.width - 1 and 0 <= uv[1] <= camera.height - 1:
                        tag = (t_M_C, R_M_C)
            if S is not None and stp is not None:
                if gray is not None and render_frames:
                    S.image(stp[0], gray, log_ns=stp[1])  # the writer encodes as delivered
                    S.camera_info(stp[0], camera, log_ns=stp[1])
                if tag is not None:
                    S.tag_pose(stp[0], tag[0], tag[1], log_ns=stp[1])
                    counts["tag_poses"] += 1
                S.relative_velocity(stp[0], ev_flow, log_ns=stp[1])
            elif stp is None:
                counts["dropped"] += 1
        else:  # ------------------------------------------------------------- truth
            counts["truth"] += 1
            if S is None:
                continue
            stamp = t0 + t_ns
            pt = target.position(t_s)
            vt = target.velocity(t_s)
            at = target.acceleration(t_s)
            psi, dpsi = target.yaw(t_s)
            R9 = plant.R9
            d = dist.eval(t_s, st[0], st[1], st[2], R9)
            S.truth_odom("truth_vehicle", stamp, np.array(st[0:3]), np.array(st[3:6]),
                         np.array(R9).reshape(3, 3), np.array(st[10:13]))
            c, s_ = math.cos(psi), math.sin(psi)
            S.truth_odom("truth_target", stamp, np.array(pt), np.array(vt),
                         np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]]),
                         np.array([0.0, 0.0, dpsi]))
            S.truth_vector("truth_d_f", stamp, np.array(d[0:3]))
            S.truth_vector("truth_d_tau", stamp, np.array(d[3:6]))
            S.truth_vector("truth_eta_f", stamp,
                           np.array([-at[0] + d[0], -at[1] + d[1], -at[2] + d[2]]))

    if not rows:
        raise SimulationError("the onboard controller never started (no tag fix and IMU "
                              "sample); check the initial state (is the tag in view?)",
                              path=sc.source)
    if vis is not None:
        counts["frames_processed"] = vis.n_frames
        counts["fixes"] = vis.n_fixes
        vis_err = [f.s - fix_truth[f.stamp_ns] for f in vis.fixes if f.stamp_ns in fix_truth]
    if progress is not None:
        progress(dur_s)
    A = np.array([r_[:-1] for r_ in rows], dtype=float)
    flags = np.array([(r_[-1], r_[34]) for r_ in rows], dtype=bool)
    stamp_ns = np.array([r_[0] for r_ in rows], dtype=np.int64)
    c = 1

    def take(n: int) -> np.ndarray:
        nonlocal c
        out = A[:, c:c + n] if n > 1 else A[:, c]
        c += n
        return out

    t_arr = take(1)
    s_true_a, ev_true_a, s_a, ev_a = take(3), take(3), take(3), take(3)
    f_a, tau_a, fapp_a, tauapp_a = take(1), take(3), take(1), take(3)
    U_a, Uc_a, eta_a = take(3), take(3), take(3)
    Mb_a, Mbt_a, h_a = take(1), take(1), take(1)
    c += 1  # cbf_active
    etaf_a, p_a, v_a, pt_a = take(3), take(3), take(3), take(3)
    acc_a = A[:, c:c + 3]
    e_R_a = A[:, c + 3:c + 6]
    return SimResult(
        scenario=sc, seed=seed, estimator=est_kind, stamp_ns=stamp_ns, t_s=t_arr,
        s_true=s_true_a, e_v_true=ev_true_a, s=s_a, e_v=ev_a, f=f_a, tau=tau_a,
        f_applied=fapp_a, tau_applied=tauapp_a, U=U_a, U_c=Uc_a, eta_hat=eta_a, M_b=Mb_a,
        M_b_tight=Mbt_a, h=h_a, cbf_active=flags[:, 1], eta_f_true=etaf_a, p=p_a, v=v_a,
        p_t=pt_a, accel=acc_a, saturated=flags[:, 0], counts=counts, e_R=e_R_a,
        vision_errors_m=np.array(vis_err).reshape(-1, 3))


def _controller_state_values(stack: Any) -> np.ndarray:
    """The stack's z, x1, x2, x3, V_T as the 33 floats of CONTROLLER_STATE_TOPIC."""
    st = stack.state
    return np.concatenate([st.z, st.x1.ravel(), st.x2.ravel(), st.x3.ravel(), st.V_T])


def _make_vision(cfg: Any, camera: CameraModel, imu: Any) -> tuple[Any, Any]:
    """The onboard estimator (quadlog.estimation.onboard, shared with the replay) and its
    detector, with the replay's settings: ``make_detector(cfg.vision, camera=camera)`` (the
    corner refinement uses the lens model). Lazy imports: quadlog.vision pulls in cv2, which
    sim/ must not import itself."""
    from quadlog.estimation.onboard import OnboardEstimator, make_pose
    from quadlog.vision.detect import make_detector
    from quadlog.vision.pose import estimate_pose

    det = make_detector(cfg.vision, camera=camera)
    est = OnboardEstimator.from_config(cfg, imu, pose=make_pose(estimate_pose, camera, cfg.vision))
    return est, det.detect


def _camera_driver(encoding: str, jpeg_quality: int) -> Callable[[np.ndarray], tuple]:
    """What the simulated camera driver delivers: ``gray -> (pixels the onboard stack sees,
    encoded bytes or None)``. With jpeg/png the driver delivers compressed frames and the
    recording stores them as delivered, so the estimator detects on the decoded image: the
    same pixels a replay decodes from the log (same encoder call and parameters as
    :meth:`quadlog.bagio.writer.LogWriter.image`, decoded by quadlog.bagio.images)."""
    if encoding == "raw":
        return lambda gray: (gray, None)
    if encoding not in ("jpeg", "png"):
        raise QuadlogError(f"unknown image encoding {encoding!r}; choose raw, jpeg or png")
    from quadlog.bagio.images import compressed_to_gray, encode_gray

    def deliver(gray: np.ndarray) -> tuple[np.ndarray, bytes]:
        data = encode_gray(gray, encoding, jpeg_quality)
        return compressed_to_gray(data, encoding), data

    return deliver


def simulate_to_log(scenario: Scenario, out: Any, *, fmt: str = "mcap", images: str = "jpeg",
                    seed: int | None = None, duration_s: float | None = None,
                    estimator: str | None = None, overwrite: bool = False,
                    progress: Callable[[float], None] | None = None,
                    jpeg_quality: int = 90) -> tuple[SimResult, Any]:
    """Run ``scenario`` and write its log with :class:`quadlog.bagio.writer.LogWriter`.

    Args:
        out: output path (a ``.mcap`` / ``.bag`` file, or a rosbag2 folder for ``ros2``).
        fmt: ``"mcap"`` | ``"bag"`` | ``"ros2"``.
        images: ``"raw"`` | ``"jpeg"`` | ``"png"`` | ``"none"`` (no frames in the log; the
            vision estimator still renders its own).
        overwrite: replace an existing output.

    Returns:
        (SimResult, the writer's stats).
    """
    from quadlog.bagio.writer import LogWriter

    if images not in ("raw", "jpeg", "png", "none"):
        raise QuadlogError(f"unknown --images {images!r}; choose raw, jpeg, png or none")
    enc = "raw" if images == "none" else images
    from quadlog.config import to_toml

    with LogWriter(out, fmt=fmt, image_encoding=enc, topics=scenario.config.topics,
                   overwrite=overwrite, jpeg_quality=jpeg_quality) as w:
        # the effective config the simulated controller flew, as TOML, so that a replay can
        # use the same gains and s_d (a real rig would log its parameters the same way); the
        # [requirements] are what a flight is judged against, not part of the flight
        seed_v = scenario.seed if seed is None else int(seed)
        text = (f"# quadlog simulate: scenario {scenario.name} "
                f"({Path(scenario.source).name}), seed {seed_v}, "
                f"estimator {estimator or scenario.sensors.estimator}\n"
                + to_toml(scenario.config, comments=False, skip=("requirements",)))
        t0 = int(round(scenario.recording.start_time_s * 1e9))
        w.generic(CONFIG_TOPIC, "std_msgs/msg/String", {"data": text}, stamp_ns=t0)
        w.generic(ESTIMATOR_TOPIC, "std_msgs/msg/String",
                  {"data": str(estimator or scenario.sensors.estimator)}, stamp_ns=t0)
        res = simulate(scenario, seed=seed, duration_s=duration_s, estimator=estimator,
                       render_frames=images != "none", sink=w, progress=progress,
                       image_encoding=enc, jpeg_quality=jpeg_quality)
    return res, w.stats
