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

Speed: the event loop is compiled (quadlog.sim.loop: the plant, truth, mocap, IMU and the
control steps with the compiled stack); it hands each camera frame to Python (render, detect,
the vision estimator's frame update) and, with the vision estimator, each control step's
estimate; every draw that does not depend on rendering is made before it from the same
Generators in the same order, so a seed gives the flight it gave when the loop was Python. The
log gets the loop's arrays every 1 s of flight, encoded in bulk (quadlog.bagio.bulk) and
queued in the order the per-message path pushed them (event order, then truth, mocap, IMU,
camera, controller within an instant), so the file is the one that path wrote.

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
from quadlog.controllers import kernel as _k
from quadlog.errors import QuadlogError
from quadlog.sim import loop as _lp
from quadlog.sim.disturbances import DisturbanceModel, TargetMotion
from quadlog.sim.plant import MotorLag, QuadPlant, QuadXMixer, rpy_to_R
from quadlog.sim.scenario import Scenario, period_ns
from quadlog.sim.sensors import (
    ImuModel,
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
    """Where messages go: :class:`quadlog.bagio.writer.LogWriter` is one. The simulator hands
    the fixed-layout streams over in bulk (``encode_*`` from arrays, then ``push_encoded``
    with the push-order keys; quadlog.bagio.bulk)."""

    def camera_info(self, stamp_ns: int, camera: CameraModel,
                    log_ns: int | None = None) -> None: ...
    def encode_imu(self, stamp_ns: Any, R: Any, omega: Any, accel: Any,
                   log_ns: Any = None) -> Any: ...
    def encode_pose(self, role: str, stamp_ns: Any, p: Any, R: Any,
                    log_ns: Any = None) -> Any: ...
    def encode_tag_pose(self, stamp_ns: Any, t_M_C: Any, R_M_C: Any,
                        log_ns: Any = None) -> Any: ...
    def encode_command(self, stamp_ns: Any, f: Any, tau: Any, log_ns: Any = None) -> Any: ...
    def encode_relative_state(self, stamp_ns: Any, s: Any, e_v: Any,
                              log_ns: Any = None) -> Any: ...
    def encode_relative_velocity(self, stamp_ns: Any, e_v: Any, log_ns: Any = None) -> Any: ...
    def encode_truth_odom(self, role: str, stamp_ns: Any, p: Any, v: Any, R: Any, omega: Any,
                          log_ns: Any = None) -> Any: ...
    def encode_truth_vector(self, role: str, stamp_ns: Any, v: Any,
                            log_ns: Any = None) -> Any: ...
    def encode_floats(self, topic: str, msgtype: str, stamp_ns: Any, frame_id: str,
                      values: Any, log_ns: Any = None, child_frame_id: str = "") -> Any: ...
    def encode_image(self, stamp_ns: Any, gray_uint8: np.ndarray, log_ns: Any = None
                     ) -> Any: ...
    def encode_camera_info(self, stamp_ns: Any, camera: CameraModel, log_ns: Any = None
                           ) -> Any: ...
    def push_encoded(self, parts: Any) -> None: ...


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
    imu = ImuModel(sc.sensors.imu, rng["imu"])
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

    from quadlog.controllers.stack import ControllerStack

    if stack_factory is None:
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
    EV_T = np.ascontiguousarray(times[order])
    EV_K = np.ascontiguousarray(kinds[order])
    E_of = [np.flatnonzero(EV_K == k) for k in range(5)]  # each kind's events, in time order
    n_imu, n_moc, n_tru, n_ctl = (len(E_of[k]) for k in (_lp.K_IMU, _lp.K_MOCAP,
                                                          _lp.K_TRUTH, _lp.K_CONTROL))

    # -- every random draw that does not depend on rendering, before the loop (sim/loop.py) --
    IMU_N = rng["imu"].standard_normal((n_imu, 9))
    MOC_N = rng["mocap"].standard_normal((n_moc, 12))
    imu_t = EV_T[E_of[_lp.K_IMU]]
    i_st, i_lg, i_ok = stamps.many(imu_t, offset=False)
    IMU_S = np.column_stack([i_st, i_lg, i_ok.astype(np.int64), imu_t])
    jit_ns = int((i_st - t0 - imu_t)[i_ok].max()) if i_ok.any() else 0
    m_st, m_lg, m_ok = stamps_mocap.many(np.repeat(EV_T[E_of[_lp.K_MOCAP]], 2), offset=True)
    EST = (truth_est.noise(n_ctl) if est_kind == "noisy_truth" else np.zeros((1, 6)))

    # -- the loop's arrays ------------------------------------------------------------------
    F = np.zeros(_lp.NF)
    F[_lp.F_LAG] = 1.0 if lag is not None else 0.0
    F[_lp.F_MIXER] = 1.0 if mixer is not None else 0.0
    if mixer is not None:
        F[_lp.F_LO], F[_lp.F_HI], F[_lp.F_AIRMODE] = mixer.t_min, mixer.t_max, mixer.airmode_code
    F[_lp.F_TAU_M] = lag.tau_m if lag is not None else 1.0
    F[_lp.F_MAX_STEP], F[_lp.F_DT_CTRL] = plant.max_step_s, dt_ctrl
    ic, mc = sc.sensors.imu, sc.sensors.mocap
    F[_lp.F_IMU_ATT], F[_lp.F_IMU_GN], F[_lp.F_IMU_AN] = (ic.attitude_noise, ic.gyro_noise,
                                                          ic.accel_noise)
    F[_lp.F_MOC_PN], F[_lp.F_MOC_AN] = mc.position_noise, mc.attitude_noise
    F[_lp.F_VISION] = 1.0 if vis is not None else 0.0
    F[_lp.F_FRAMES] = 1.0 if vis is not None or sink is not None else 0.0
    py_stack = not (type(stack) is ControllerStack and getattr(stack, "_osqp", 1) is None)
    F[_lp.F_PYSTACK] = 1.0 if py_stack else 0.0
    F[_lp.F_GB:_lp.F_GB + 3] = imu.gyro_bias
    F[_lp.F_AB:_lp.F_AB + 3] = imu.accel_bias
    Cy = np.zeros(_lp.NCY)
    Cy[_lp.CY_F], Cy[_lp.CY_FNOW] = m * g, m * g  # hover thrust before the first command
    I = np.zeros(_lp.NI, dtype=np.int64)  # noqa: E741
    I[_lp.I_T0], I[_lp.I_JIT], I[_lp.I_FIRST] = t0, jit_ns, -1
    D = dist.arrays()
    if mixer is not None:
        A_m, Ai_m = mixer.A, mixer.A_inv
    else:
        A_m, Ai_m = np.eye(4), np.eye(4)
    T_m = lag.T if lag is not None else np.zeros(4)
    Tsp = T_m.copy()
    if py_stack:
        P_k, S_k = _k.params(cfg), _k.new_state()
    else:
        P_k, S_k = stack.P, stack.S
    W_k, X_k, O_k = np.zeros(_k.NW), np.zeros(_k.NX), np.zeros(_k.NO)
    IMU_OUT = np.zeros((n_imu, 15))
    MOC_OUT = np.zeros((n_moc, 24))
    TRU_OUT = np.zeros((n_tru, _lp.NTR))
    ROWS = np.zeros((n_ctl + 1, _lp.NRW))  # + 1: a control event's scratch row
    RS = np.zeros((n_ctl + 1, 2), dtype=np.int64)
    CS = np.zeros((n_ctl + 1, 33))
    args = (EV_T, EV_K, F, Cy, I, plant.y, plant.C, *D[:5], target.TG, target.TV, T_m, Tsp,
            A_m, Ai_m, P_k, S_k, W_k, X_k, O_k, IMU_N, IMU_S, IMU_OUT, MOC_N, MOC_OUT,
            TRU_OUT, EST, ROWS, RS, CS)
    from quadlog._jit import compiling_notice

    compiling_notice(_lp.run)

    # -- the loop ----------------------------------------------------------------------------
    vis_err: list[np.ndarray] = []
    counts = {"imu": int(i_ok.sum()), "mocap": n_moc, "frames": 0, "frames_lost": 0,
              "fixes": 0, "commands": 0, "truth": n_tru,
              "dropped": int((~i_ok).sum()) + (int((~m_ok).sum()) if sink is not None else 0),
              "saturated": 0, "tag_poses": 0}
    S = sink
    if S is not None:
        S.camera_info(t0, camera) if cam_cfg.enabled else None
    frame_parts: list[tuple[Any, int]] = []  # the camera events' messages (key: event order)
    # the camera events' tag poses and flows (key, stamp, log, values...), encoded in bulk
    tags: list[tuple[int, int, int, np.ndarray, np.ndarray]] = []
    flows: list[tuple[int, int, int, np.ndarray]] = []
    imu_fed = 0  # IMU samples handed to imu_hist (the vision estimator's history)

    def feed_imu() -> None:
        """The IMU samples logged so far into imu_hist, in the order they were logged."""
        nonlocal imu_fed
        n_done = int(I[_lp.I_NIMU])
        for i in range(imu_fed, n_done):
            if i_ok[i]:
                o = IMU_OUT[i]
                imu_hist.append(int(i_st[i]), o[0:9].reshape(3, 3).copy(), o[12:15].copy(),
                                o[9:12].copy())
        imu_fed = n_done

    def frame(e: int) -> None:
        """A camera event (the plant at its time): render, the vision estimator's frame and
        flow updates (or the noisy truth's tag pose), the frame's messages."""
        t_ns = int(EV_T[e])
        t_s = t_ns * 1e-9
        st = plant.state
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
            return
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
            feed_imu()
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
            key = e * _KEYS
            one_s, one_l = np.array([stp[0]]), np.array([stp[1]])
            if gray is not None and render_frames:
                # the writer encodes as delivered
                frame_parts.append((S.encode_image(one_s, gray, one_l), key))
                frame_parts.append((S.encode_camera_info(one_s, camera, one_l), key + 1))
            if tag is not None:
                tags.append((key + 2, stp[0], stp[1], tag[0], tag[1]))
                counts["tag_poses"] += 1
            flows.append((key + 3, stp[0], stp[1], ev_flow))
        elif stp is None:
            counts["dropped"] += 1

    def python_stack(e: int) -> None:
        """A stack that is not compiled steps on X; its outputs into O, its state into CS."""
        j = int(I[_lp.I_NROWS])
        t_ctrl = (int(RS[j, 0]) - int(I[_lp.I_FIRST])) * 1e-9
        s_used, ev_used = X_k[0:3].copy(), X_k[3:6].copy()
        R_used, om_used = X_k[6:15].reshape(3, 3).copy(), X_k[15:18].copy()
        if not stack.initialized:  # what step() would do first, done here to log it
            stack.reset(s_used, ev_used, R_used, t=t_ctrl)
        CS[j] = _controller_state_values(stack)
        out = stack.step(t_ctrl, dt_ctrl, s_used, ev_used, R_used, om_used)
        O_k[_k.O_F] = float(out.f)
        for name, i0 in _PY_OUT:
            O_k[i0:i0 + 3] = np.asarray(getattr(out, name), dtype=float).reshape(3)
        O_k[_k.O_MB], O_k[_k.O_MBT], O_k[_k.O_H] = (float(out.M_b), float(out.M_b_tight),
                                                    float(out.h))
        O_k[_k.O_ACTIVE] = 1.0 if out.cbf_active else 0.0

    def diverged(e: int) -> SimulationError:
        row = ROWS[int(I[_lp.I_NROWS])]
        s_true = row[_lp.R_STRUE:_lp.R_STRUE + 3]
        t_s = int(EV_T[e]) * 1e-9
        if np.all(np.isfinite(plant.y)) and np.abs(s_true).max() <= 1e4:
            return SimulationError(f"the controller refused its input at t = {t_s:.3f} s "
                                   "(not finite)", path=sc.source)
        return SimulationError(f"the closed loop diverged at t = {t_s:.3f} s "
                               f"(|s| = {math.sqrt(float(np.sum(s_true * s_true))):.3g} m); "
                               "check the rates (control >= 200 Hz) and the gains",
                               path=sc.source)

    marks = _lp.RESUME_NONE
    flushed = [0, 0, 0, 0]  # rows, IMU, mocap, truth events written
    n_ev = len(EV_T)
    chunk_ns = 1_000_000_000
    e = 0
    while e < n_ev:
        e1 = int(np.searchsorted(EV_T, EV_T[e] + chunk_ns, side="left"))
        while True:
            code, e = _lp.run(e, e1, marks, *args)
            marks = _lp.RESUME_NONE
            if code == _lp.DONE:
                break
            if code == _lp.NEED_FRAME:
                frame(e)
                marks = _lp.RESUME_NEXT
            elif code == _lp.NEED_ESTIMATE:
                assert vis is not None
                feed_imu()
                # the shared event order (quadlog.estimation.onboard): frames and flow with
                # stamp <= t, then the prediction to t (IMU-aided per cfg.kalman)
                est = vis.estimate(int(RS[int(I[_lp.I_NROWS]), 0]))
                if est is None:
                    marks = _lp.RESUME_NEXT
                else:
                    X_k[0:3], X_k[3:6] = est[0], est[1]
                    marks = _lp.RESUME_EST
            elif code == _lp.NEED_STACK:
                python_stack(e)
                marks = _lp.RESUME_STACK
            else:
                raise diverged(e)
        if S is not None:
            _flush(S, flushed, I, E_of, EV_T, ROWS, RS, CS, IMU_OUT, IMU_S, MOC_OUT, m_st, m_lg,
                   m_ok, TRU_OUT, t0, mixer is not None, frame_parts, tags, flows)
            frame_parts.clear()
            tags.clear()
            flows.clear()
        if progress is not None:
            progress(min(float(EV_T[e - 1]) * 1e-9, dur_s))

    n = int(I[_lp.I_NROWS])
    if n == 0:
        raise SimulationError("the onboard controller never started (no tag fix and IMU "
                              "sample); check the initial state (is the tag in view?)",
                              path=sc.source)
    counts["commands"] = n
    counts["saturated"] = int(np.count_nonzero(ROWS[:n, _lp.R_SAT]))
    if vis is not None:
        counts["frames_processed"] = vis.n_frames
        counts["fixes"] = vis.n_fixes
        vis_err = [f.s - fix_truth[f.stamp_ns] for f in vis.fixes if f.stamp_ns in fix_truth]
    if progress is not None:
        progress(dur_s)
    Rw = ROWS[:n]

    def col(i: int, k: int = 3) -> np.ndarray:
        return Rw[:, i:i + k] if k > 1 else Rw[:, i]

    return SimResult(
        scenario=sc, seed=seed, estimator=est_kind, stamp_ns=RS[:n, 0].copy(),
        t_s=col(_lp.R_T, 1), s_true=col(_lp.R_STRUE), e_v_true=col(_lp.R_EVTRUE),
        s=col(_lp.R_S), e_v=col(_lp.R_EV), f=col(_lp.R_F, 1), tau=col(_lp.R_TAU),
        f_applied=col(_lp.R_FAPP, 1), tau_applied=col(_lp.R_TAUAPP), U=col(_lp.R_U),
        U_c=col(_lp.R_UC), eta_hat=col(_lp.R_ETA), M_b=col(_lp.R_MB, 1),
        M_b_tight=col(_lp.R_MBT, 1), h=col(_lp.R_H, 1), cbf_active=Rw[:, _lp.R_ACTIVE] != 0,
        eta_f_true=col(_lp.R_ETAF), p=col(_lp.R_P), v=col(_lp.R_V), p_t=col(_lp.R_PT),
        accel=col(_lp.R_ACC), saturated=Rw[:, _lp.R_SAT] != 0, counts=counts,
        e_R=col(_lp.R_ER), vision_errors_m=np.array(vis_err).reshape(-1, 3))


#: the order of a control event's messages, of a truth event's, ... (push-order keys: event
#: index * _KEYS + the message's place in its event, the order the per-message path had)
_KEYS = 8
_PY_OUT = (("tau", _k.O_TAU), ("U", _k.O_U), ("U_c", _k.O_UC), ("eta_hat", _k.O_ETA),
           ("e_R", _k.O_ER))


def _flush(S: Any, done: list[int], I: np.ndarray, E_of: list[np.ndarray], EV_T: np.ndarray,
           ROWS: np.ndarray, RS: np.ndarray, CS: np.ndarray, IMU_OUT: np.ndarray,
           IMU_S: np.ndarray, MOC_OUT: np.ndarray, m_st: np.ndarray, m_lg: np.ndarray,
           m_ok: np.ndarray, TRU_OUT: np.ndarray, t0: int, motors: bool,
           frame_parts: list[tuple[Any, int]], tags: list[tuple], flows: list[tuple]) -> None:
    """The messages of the events processed since the last flush, encoded in bulk from the
    loop's arrays and queued in the per-message path's order (quadlog.bagio.bulk)."""
    parts: list[tuple[Any, Any]] = list(frame_parts)
    # the camera frames' tag poses and optical flow
    if tags:
        tk, ts, tl, tv, tR = zip(*tags, strict=True)
        parts.append((S.encode_tag_pose(np.array(ts), np.array(tv), np.array(tR),
                                        log_ns=np.array(tl)), np.array(tk)))
    if flows:
        fk, fs, fl, fv = zip(*flows, strict=True)
        parts.append((S.encode_relative_velocity(np.array(fs), np.array(fv),
                                                 log_ns=np.array(fl)), np.array(fk)))
    K = _KEYS
    # control: the controller's state, the command, the relative state, the applied wrench
    a, b = done[0], int(I[_lp.I_NROWS])
    if b > a:
        R, st = ROWS[a:b], RS[a:b, 0]
        key = RS[a:b, 1] * K
        parts.append((S.encode_floats(CONTROLLER_STATE_TOPIC, CONTROLLER_STATE_TYPE, st, "",
                                      CS[a:b]), key))
        parts.append((S.encode_command(st, R[:, _lp.R_F], R[:, _lp.R_TAU:_lp.R_TAU + 3],
                                       log_ns=st), key + 1))
        parts.append((S.encode_relative_state(st, R[:, _lp.R_S:_lp.R_S + 3],
                                              R[:, _lp.R_EV:_lp.R_EV + 3], log_ns=st), key + 2))
        if motors:
            # what the motors produced (truth), ENU/FLU like /controller/command
            ta = R[:, _lp.R_TAUAPP:_lp.R_TAUAPP + 3]
            w = np.zeros((b - a, 6))
            w[:, 2], w[:, 3], w[:, 4], w[:, 5] = R[:, _lp.R_FAPP], ta[:, 0], -ta[:, 1], -ta[:, 2]
            parts.append((S.encode_floats(APPLIED_TOPIC, "geometry_msgs/msg/WrenchStamped", st,
                                          "base_link", w), key + 3))
        done[0] = b
    # IMU samples as logged
    a, b = done[1], int(I[_lp.I_NIMU])
    if b > a:
        ok = IMU_S[a:b, 2] != 0
        o = IMU_OUT[a:b][ok]
        parts.append((S.encode_imu(IMU_S[a:b, 0][ok], o[:, 0:9].reshape(-1, 3, 3), o[:, 9:12],
                                   o[:, 12:15], IMU_S[a:b, 1][ok]),
                      E_of[_lp.K_IMU][a:b][ok] * K))
        done[1] = b
    # mocap: the vehicle's pose, then the target's
    a, b = done[2], int(I[_lp.I_NMOC])
    if b > a:
        ev = E_of[_lp.K_MOCAP][a:b] * K
        o = MOC_OUT[a:b]
        for body, role in enumerate(("mocap_vehicle", "mocap_target")):
            k = 2 * np.arange(a, b) + body
            ok = m_ok[k]
            c = 12 * body
            parts.append((S.encode_pose(role, m_st[k][ok], o[ok, c:c + 3],
                                        o[ok, c + 3:c + 12].reshape(-1, 3, 3), m_lg[k][ok]),
                          ev[ok] + body))
        done[2] = b
    # truth: the vehicle's and the target's odometry, d_f, d_tau, eta_f
    a, b = done[3], int(I[_lp.I_NTRU])
    if b > a:
        T = TRU_OUT[a:b]
        ev = E_of[_lp.K_TRUTH][a:b]
        st = t0 + EV_T[ev]
        key = ev * K
        nt = b - a
        cs, sn = T[:, _lp.T_C], T[:, _lp.T_S]
        Rt = np.zeros((nt, 3, 3))
        Rt[:, 0, 0], Rt[:, 0, 1], Rt[:, 1, 0], Rt[:, 1, 1], Rt[:, 2, 2] = cs, -sn, sn, cs, 1.0
        om_t = np.zeros((nt, 3))
        om_t[:, 2] = T[:, _lp.T_DPSI]
        parts.append((S.encode_truth_odom("truth_vehicle", st, T[:, _lp.T_P:_lp.T_P + 3],
                                          T[:, _lp.T_V:_lp.T_V + 3],
                                          T[:, _lp.T_R:_lp.T_R + 9].reshape(nt, 3, 3),
                                          T[:, _lp.T_OM:_lp.T_OM + 3]), key))
        parts.append((S.encode_truth_odom("truth_target", st, T[:, _lp.T_PT:_lp.T_PT + 3],
                                          T[:, _lp.T_VT:_lp.T_VT + 3], Rt, om_t), key + 1))
        parts.append((S.encode_truth_vector("truth_d_f", st, T[:, _lp.T_D:_lp.T_D + 3]),
                      key + 2))
        parts.append((S.encode_truth_vector("truth_d_tau", st, T[:, _lp.T_D + 3:_lp.T_D + 6]),
                      key + 3))
        parts.append((S.encode_truth_vector("truth_eta_f", st,
                                            T[:, _lp.T_ETAF:_lp.T_ETAF + 3]), key + 4))
        done[3] = b
    S.push_encoded(parts)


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
