"""A hardware-like flight (scenario ``[field_flight] enabled = true``): what a real rig logs,
for testing the replay on time on the ground, phases, clocks and layouts.

The flight, in the autopilot's modes (mavros ``/mavros/state.mode``):

1. ``MANUAL``, disarmed, on the ground (``[field_flight] disarmed_s``): motors off; the plant's
   minimal ground contact (:func:`quadlog.sim.plant.ground_contact`) holds it at ground height.
2. armed, ``AUTO.TAKEOFF``: the motors spool up (``spool_s``) and the takeoff law
   (:func:`phase_law`) climbs at ``climb_rate_mps`` to ``takeoff_height_m``; the vehicle rests on
   the ground until its thrust exceeds its weight.
3. ``OFFBOARD``: the paper's controller (the one ControllerStack, the scenario's flyable gains,
   the motor model on) flies the landing approach for ``approach_s``; it sends its commands as
   mavros AttitudeTarget (/mavros/setpoint_raw/attitude: normalised thrust f / thrust_scale,
   the attitude R_d and the body rates Omega_d (26)).
4. ``AUTO.LAND``: the landing law descends at ``descent_rate_mps`` above the pad until touchdown,
   then cuts the thrust; ``disarm_after_s`` later the vehicle disarms.

The takeoff and landing law (:func:`phase_law`) is a textbook geometric position controller:
a_d = kp (p_ref - p) + kv (v_ref - v) (clipped), the thrust direction
R_d e3 = (g e3 - a_d) / ||g e3 - a_d||, f = m (g e3 - a_d) . R e3, yaw held at 0, and
tau = -kR e_R - kW Omega with e_R = vee(R_d^T R - R^T R_d) / 2 (world z down, body FRD, as the
plant (4a)-(4d)). It is not the paper's and is logged as its own phase (the modes above).

Written as a ROS1 bag in a mavros + vrpn layout: /mavros/imu/data_raw (``imu_hz``, 250 Hz: no
orientation, REP 145), /mavros/imu/data (``attitude_hz``, with orientation: role imu),
/vrpn_client_node/quad/pose and /vrpn_client_node/landing_pad/pose (``mocap_hz``; header stamps
on the mocap's clock, ``mocap_clock_offset_s`` ahead of the IMU's, received
``mocap_latency_s`` late), /mavros/state, /mavros/extended_state (landed_state from the plant's
contact: on ground, takeoff, in air, landing), /mavros/setpoint_raw/attitude (OFFBOARD only),
/mavros/setpoint_position/local (the position setpoint of each airborne phase: the law's
p_ref, in OFFBOARD the target + s_d), /camera/image_raw/compressed (``camera_hz``). No truth
topics: a real rig has none. :func:`field_config_toml` is the config (profile mavros, the
thrust scale, the mocap's clock offset) a replay of it takes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quadlog.errors import QuadlogError
from quadlog.sim.plant import MotorLag, QuadPlant, QuadXMixer
from quadlog.sim.scenario import Scenario, period_ns
from quadlog.sim.sensors import ImuModel, MocapModel, NoisyTruthEstimator

TOPICS = {"imu": "/mavros/imu/data", "mocap_vehicle": "/vrpn_client_node/quad/pose",
          "mocap_target": "/vrpn_client_node/landing_pad/pose",
          "image_compressed": "/camera/image_raw/compressed"}
IMU_RAW_TOPIC = "/mavros/imu/data_raw"
STATE_TOPIC = "/mavros/state"
EXTENDED_TOPIC = "/mavros/extended_state"
ATTITUDE_TOPIC = "/mavros/setpoint_raw/attitude"
SETPOINT_TOPIC = "/mavros/setpoint_position/local"

MSGDEFS = {
    "mavros_msgs/msg/State": "std_msgs/Header header\nbool connected\nbool armed\nbool guided\n"
                             "bool manual_input\nstring mode\nuint8 system_status\n",
    "mavros_msgs/msg/ExtendedState": "std_msgs/Header header\nuint8 vtol_state\n"
                                     "uint8 landed_state\n",
    "mavros_msgs/msg/AttitudeTarget": "std_msgs/Header header\nuint8 type_mask\n"
                                      "geometry_msgs/Quaternion orientation\n"
                                      "geometry_msgs/Vector3 body_rate\nfloat32 thrust\n",
}
#: mavros_msgs/ExtendedState.landed_state
ON_GROUND, IN_AIR, TAKEOFF, LANDING = 1, 2, 3, 4

_T_W = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # NED <-> ENU
_T_B = np.diag([1.0, -1.0, -1.0])                                       # FRD <-> FLU


@dataclass
class FieldResult:
    """What the flight did: the mode timeline [(mode, t_s)], the true touchdown / lift-off
    times [s from the log start], the control steps' arrays (t_s, p, v, f, mode index)."""

    modes: list[tuple[str, float]]
    lift_off_s: float | None
    touchdown_s: float | None
    disarm_s: float | None
    end_s: float
    t_s: np.ndarray
    p: np.ndarray
    v: np.ndarray
    f: np.ndarray
    phase: list[str] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)


def _vee(M: np.ndarray) -> np.ndarray:
    return np.array([M[2, 1], M[0, 2], M[1, 0]])


def phase_law(p: np.ndarray, v: np.ndarray, R: np.ndarray, omega: np.ndarray,
              p_ref: np.ndarray, v_ref: np.ndarray, m: float, g: float, J: np.ndarray,
              a_max: float = 4.0) -> tuple[float, np.ndarray]:
    """The takeoff and landing law (module docstring): (f [N], tau [N m], body FRD)."""
    a_d = 4.0 * (p_ref - p) + 3.5 * (v_ref - v)
    a_d = np.clip(a_d, -a_max, a_max)
    F = m * (np.array([0.0, 0.0, g]) - a_d)
    b3 = F / max(float(np.linalg.norm(F)), 1e-9)
    b2 = np.cross(b3, np.array([1.0, 0.0, 0.0]))
    b2 /= max(float(np.linalg.norm(b2)), 1e-9)
    b1 = np.cross(b2, b3)
    R_d = np.column_stack([b1, b2, b3])
    f = max(0.0, float(F @ R[:, 2]))
    e_R = 0.5 * _vee(R_d.T @ R - R.T @ R_d)
    Jd = np.diag(J)
    tau = -100.0 * Jd * e_R - 16.0 * Jd * omega + np.cross(omega, J @ omega)
    return f, tau


def _quat_enu(R_ned_frd: np.ndarray) -> dict[str, float]:
    from quadlog.geometry.so3 import matrix_to_quat_xyzw

    q = matrix_to_quat_xyzw(_T_W @ R_ned_frd @ _T_B)
    return {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])}


def _vec(v: np.ndarray) -> dict[str, float]:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def field_config_toml(sc: Scenario) -> str:
    """The config a replay of the flight takes: the flown gains, the mavros profile, the thrust
    scale of the normalised AttitudeTarget, the mocap's clock offset removed from the vrpn
    stamps ([topics] clock_offsets_s)."""
    from quadlog.config import to_toml

    ff = sc.field_flight
    off = -float(ff.mocap_clock_offset_s)
    cfg = sc.config.with_overrides({"topics": {
        "profile": "mavros",
        "clock_offsets_s": {TOPICS["mocap_vehicle"]: off, TOPICS["mocap_target"]: off}}},
        source=f"scenario {sc.name}")
    return (f"# quadlog simulate: scenario {sc.name} (hardware-like flight, mavros + vrpn "
            f"layout): the config a replay takes\n" + to_toml(cfg, comments=False))


def simulate_field(sc: Scenario, *, sink: Any = None, seed: int | None = None,
                   duration_s: float | None = None) -> FieldResult:
    """Fly the hardware-like flight of ``sc`` (module docstring); ``sink`` a LogWriter made
    with :data:`TOPICS` (or None). Ends ``0.2 s`` after disarming, or at ``duration_s``."""
    from quadlog.controllers.stack import ControllerStack

    ff = sc.field_flight
    cfg = sc.config
    veh = cfg.vehicle
    m, g = float(veh.m), float(veh.g)
    J = veh.J_array
    seed = sc.seed if seed is None else int(seed)
    rng = {k: np.random.default_rng([seed, i]) for i, k in
           enumerate(("imu", "mocap", "estimate", "render"))}
    cap_s = sc.duration_s if duration_s is None else float(duration_s)
    plant = QuadPlant(veh, None, max_step_s=1.0 / sc.rates.plant_hz)
    plant.ground_z = float(ff.ground_z)
    p0 = np.array(sc.initial.p, dtype=float)
    p0[2] = ff.ground_z  # it starts on the ground, level
    plant.set_state(0.0, p0.tolist(), [0.0] * 3, np.eye(3), [0.0] * 3)
    mixer = QuadXMixer(veh)
    if not (veh.motor_limits and veh.motor_lag):
        raise QuadlogError("a hardware-like flight needs the motor model: [config.vehicle] "
                           "motor_limits = true and motor_lag = true (a *_flyable scenario)",
                           path=sc.source)
    lag = MotorLag(veh.motor_time_constant, np.zeros(4))
    T_sp = np.zeros(4)
    imu = ImuModel(sc.sensors.imu, rng["imu"])
    mocap = MocapModel(sc.sensors.mocap, rng["mocap"])
    ctrl_ns = period_ns(sc.rates.control_hz)
    dt = ctrl_ns * 1e-9
    est = NoisyTruthEstimator(sc.sensors.noisy_truth, rng["estimate"], dt)
    stack = ControllerStack(cfg)
    p_t = np.array(sc.initial.target_p, dtype=float)
    from quadlog.metrics.tracking import feasible_reference

    # the position setpoint logged in OFFBOARD: where the paper's controller may go (its s_d,
    # clamped to gamma by the CBF when s_d asks for less)
    s_d = np.asarray(feasible_reference(cfg.controller.s_d_array, cfg.controller.gamma,
                                        bool(cfg.controller.cbf))[0], dtype=float)
    t0 = int(round(sc.recording.start_time_s * 1e9))
    off_ns = int(round(ff.mocap_clock_offset_s * 1e9))
    lat_ns = int(round(ff.mocap_latency_s * 1e9))
    thrust_scale = float(veh.thrust_scale)

    base_ns = 2_000_000  # 500 Hz tick: every rate below is a whole number of ticks
    def every(hz: float) -> int:
        return max(1, int(round(1e9 / hz / base_ns)))
    k_imu, k_att, k_moc = every(ff.imu_hz), every(ff.attitude_hz), every(ff.mocap_hz)
    k_ctl, k_st = max(1, ctrl_ns // base_ns), every(ff.state_hz)
    k_cam = every(ff.camera_hz) if ff.camera_hz > 0 else 0
    render = None
    if k_cam and sink is not None:
        from quadlog.camera import CameraModel
        from quadlog.vision import flat_tag_pose
        from quadlog.vision.render import render_tag_frame

        camera = CameraModel.from_config(cfg.camera)
        R_C_B = np.array(cfg.camera.R_C_B, dtype=float)
        t_C_B = np.array(cfg.camera.t_C_B, dtype=float)
        tag_id = int(sc.sensors.camera.tag_id)
        tag_size = float(cfg.vision.size_of(tag_id))
        tag_pose = flat_tag_pose(p_t)

        def render(R: np.ndarray, p: np.ndarray) -> np.ndarray:
            return render_tag_frame(camera, R @ R_C_B, p + R @ t_C_B, tag_pose, tag_id,
                                    tag_size, rng["render"]).gray

    if sink is not None:
        for typ, text in MSGDEFS.items():
            sink.register_msgdef(typ, text)

    mode, armed, landed_state = "MANUAL", False, ON_GROUND
    modes: list[tuple[str, float]] = [(mode, 0.0)]
    t_arm = ff.disarmed_s
    t_climb = t_arm + ff.spool_s
    t_off = t_land = t_touch = t_disarm = t_lift = None
    land_start = np.zeros(3)
    f_cmd, tau_cmd = 0.0, np.zeros(3)
    p_ref = p0.copy()
    rows_t, rows_p, rows_v, rows_f, rows_ph = [], [], [], [], []
    counts = {"imu_raw": 0, "imu": 0, "mocap": 0, "commands": 0, "frames": 0}
    state_dirty = True
    end_s = cap_s
    k = 0
    while True:
        t_s = k * base_ns * 1e-9
        if t_s > end_s + 1e-12:
            break
        plant.advance_motors(t_s, T_sp, lag, mixer)
        st = plant.state
        on_ground = st[2] >= ff.ground_z and st[3] == st[4] == st[5] == 0.0
        stamp = t0 + k * base_ns
        # -- the mode machine ---------------------------------------------------------------
        new_mode = mode
        if not armed and t_disarm is None and t_s >= t_arm:
            armed, new_mode = True, "AUTO.TAKEOFF"
        if mode == "AUTO.TAKEOFF" and t_lift is None and not on_ground:
            t_lift, landed_state, state_dirty = t_s, TAKEOFF, True
        if mode == "AUTO.TAKEOFF" and ff.ground_z - st[2] >= ff.takeoff_height_m - 0.05:
            new_mode, t_off, landed_state = "OFFBOARD", t_s, IN_AIR
        if mode == "OFFBOARD" and t_off is not None and t_s >= t_off + ff.approach_s:
            new_mode, t_land, landed_state = "AUTO.LAND", t_s, LANDING
            land_start = np.array(st[0:3])
        if mode == "AUTO.LAND" and t_touch is None and on_ground:
            t_touch, landed_state, state_dirty = t_s, ON_GROUND, True
        if t_touch is not None and armed and t_s >= t_touch + ff.disarm_after_s:
            armed, t_disarm, state_dirty = False, t_s, True
            end_s = min(cap_s, t_s + 0.2)
        if new_mode != mode:
            mode, state_dirty = new_mode, True
            modes.append((mode, t_s))
        ctl = k % k_ctl == 0
        sense = sink is not None and (k % k_imu == 0 or k % k_att == 0 or k % k_moc == 0
                                      or bool(k_cam and k % k_cam == 0))
        if ctl or sense:
            p = np.array(st[0:3])
            v = np.array(st[3:6])
            R = np.array(plant.R9).reshape(3, 3)
            f_now = float(mixer.A[0] @ lag.T)
        # -- the controllers, at the control rate ---------------------------------------------
        if ctl:
            R_m, om_m, _acc = imu.measure((st[6], st[7], st[8], st[9]), st[10:13],
                                          plant.acceleration(f_now)[1])
            if not armed:
                f_cmd, tau_cmd = 0.0, np.zeros(3)
            elif mode == "OFFBOARD":
                s_est, ev_est = est.estimate((p - p_t).tolist(), v.tolist())
                out = stack.step(t_s - float(t_off or 0.0), dt, s_est, ev_est, R_m, om_m)
                f_cmd, tau_cmd = float(out.f), np.asarray(out.tau, dtype=float)
                p_ref = p_t + s_d
                if sink is not None:
                    sink.generic(ATTITUDE_TOPIC, "mavros_msgs/msg/AttitudeTarget", {
                        "type_mask": 0, "orientation": _quat_enu(np.asarray(out.R_d)),
                        "body_rate": _vec(_T_B @ np.asarray(out.Omega_d)),
                        "thrust": f_cmd / thrust_scale}, stamp_ns=stamp, frame_id="base_link")
                counts["commands"] += 1
            else:
                if mode == "AUTO.TAKEOFF":
                    climb = max(0.0, t_s - t_climb) * ff.climb_rate_mps
                    h = min(climb, ff.takeoff_height_m)
                    p_ref = np.array([p0[0], p0[1], ff.ground_z - h])
                    v_ref = np.array([0.0, 0.0, -ff.climb_rate_mps if h < ff.takeoff_height_m
                                      else 0.0])
                else:  # AUTO.LAND: above the pad, down at the descent rate
                    z = min(land_start[2] + (t_s - float(t_land or 0.0)) * ff.descent_rate_mps,
                            ff.ground_z + 0.1)
                    p_ref = np.array([p_t[0], p_t[1], z])
                    v_ref = np.array([0.0, 0.0, ff.descent_rate_mps if z < ff.ground_z
                                      else 0.0])
                f_cmd, tau_cmd = phase_law(p, v, R_m, om_m, p_ref, v_ref, m, g, J)
                if mode == "AUTO.TAKEOFF" and t_s < t_climb:  # spool-up
                    f_cmd *= (t_s - t_arm) / max(ff.spool_s, 1e-9)
                if t_touch is not None:  # touched down: below the weight, cut over 0.2 s
                    f_cmd = min(f_cmd, 0.8 * m * g) * max(0.0, 1.0 - (t_s - t_touch) / 0.2)
                    tau_cmd = np.zeros(3)
            f_app, tau_app, _sat = mixer.saturate(f_cmd, tau_cmd.tolist())
            T_sp = np.clip(mixer.to_motors(f_app, tau_app), 0.0, None) if armed else np.zeros(4)
            rows_t.append(t_s)
            rows_p.append(p)
            rows_v.append(v)
            rows_f.append(f_cmd)
            rows_ph.append(mode if armed else "DISARMED")
            if sink is not None and armed and mode != "MANUAL" and k % (2 * k_ctl) == 0:
                sink.generic(SETPOINT_TOPIC, "geometry_msgs/msg/PoseStamped", {
                    "pose": {"position": _vec(_T_W @ p_ref),
                             "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}},
                    stamp_ns=stamp, frame_id="map")
        # -- sensors ------------------------------------------------------------------------
        if sink is not None:
            if k % k_imu == 0:
                _R_m, om_m, acc_m = imu.measure((st[6], st[7], st[8], st[9]), st[10:13],
                                                plant.acceleration(f_now)[1])
                sink.generic(IMU_RAW_TOPIC, "sensor_msgs/msg/Imu", {
                    "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 0.0},
                    "orientation_covariance": np.array([-1.0] + [0.0] * 8),
                    "angular_velocity": _vec(_T_B @ om_m),
                    "angular_velocity_covariance": np.zeros(9),
                    "linear_acceleration": _vec(_T_B @ acc_m),
                    "linear_acceleration_covariance": np.zeros(9)},
                    stamp_ns=stamp, log_ns=stamp + 1_000_000, frame_id="base_link")
                counts["imu_raw"] += 1
            if k % k_att == 0:
                R_m, om_m, acc_m = imu.measure((st[6], st[7], st[8], st[9]), st[10:13],
                                               plant.acceleration(f_now)[1])
                sink.imu(stamp, R_m, om_m, acc_m, log_ns=stamp + 2_000_000)
                counts["imu"] += 1
            if k % k_moc == 0:
                pv, Rv = mocap.measure(st[0:3], (st[6], st[7], st[8], st[9]))
                pp, Rp = mocap.measure(p_t.tolist(), (1.0, 0.0, 0.0, 0.0))
                sink.pose("mocap_vehicle", stamp + off_ns, pv, Rv, log_ns=stamp + lat_ns)
                sink.pose("mocap_target", stamp + off_ns, pp, Rp, log_ns=stamp + lat_ns)
                counts["mocap"] += 1
            if state_dirty or k % k_st == 0:
                sink.generic(STATE_TOPIC, "mavros_msgs/msg/State", {
                    "connected": True, "armed": armed, "guided": mode != "MANUAL",
                    "manual_input": mode == "MANUAL", "mode": mode,
                    "system_status": 4 if armed else 3}, stamp_ns=stamp)
                sink.generic(EXTENDED_TOPIC, "mavros_msgs/msg/ExtendedState", {
                    "vtol_state": 0, "landed_state": landed_state}, stamp_ns=stamp)
                state_dirty = False
            if render is not None and k_cam and k % k_cam == 0:
                sink.image(stamp + 5_000_000, render(R, p), log_ns=stamp + 30_000_000)
                counts["frames"] += 1
        k += 1
    if t_off is None:
        raise QuadlogError(f"the hardware-like flight never reached its takeoff height "
                           f"({ff.takeoff_height_m:g} m) in {cap_s:g} s", path=sc.source)
    return FieldResult(modes=modes, lift_off_s=t_lift, touchdown_s=t_touch, disarm_s=t_disarm,
                       end_s=end_s, t_s=np.asarray(rows_t), p=np.asarray(rows_p),
                       v=np.asarray(rows_v), f=np.asarray(rows_f), phase=rows_ph,
                       counts=counts)


def simulate_field_to_log(sc: Scenario, out: str | Path, *, fmt: str = "bag",
                          seed: int | None = None, duration_s: float | None = None,
                          overwrite: bool = False, images: bool = True,
                          jpeg_quality: int = 80) -> tuple[FieldResult, Path]:
    """Fly it and write the log (a ROS1 bag by default) and, beside it, the replay's config
    (``<log stem>.config.toml``, :func:`field_config_toml`). Returns (result, config path)."""
    from dataclasses import replace

    from quadlog.bagio.writer import LogWriter

    if not images:
        sc = sc.replace(field_flight=replace(sc.field_flight, camera_hz=0.0))
    out = Path(out)
    with LogWriter(out, fmt=fmt, image_encoding="jpeg", topics=TOPICS, overwrite=overwrite,
                   jpeg_quality=jpeg_quality) as w:
        res = simulate_field(sc, sink=w, seed=seed, duration_s=duration_s)
    cfg_path = out.with_name(out.name.split(".")[0] + ".config.toml")
    cfg_path.write_text(field_config_toml(sc))
    return res, cfg_path


def phase_of(res: FieldResult, t_s: float) -> str:
    """The mode at ``t_s`` (the mode timeline)."""
    cur = res.modes[0][0]
    for name, t in res.modes:
        if t <= t_s + 1e-12:
            cur = name
    return cur


__all__ = ["FieldResult", "phase_law", "simulate_field", "simulate_field_to_log",
           "field_config_toml", "phase_of", "TOPICS"]
