"""Configuration: frozen dataclasses with the paper's values as defaults, loaded from TOML.

Section and key names of ``[vehicle]`` and ``[controller]`` are a public interface: user TOML files
and pipelines name them, so they are kept exactly (renaming one breaks those files).
Precedence is defaults < TOML file < explicit overrides (CLI flags). Unknown sections or keys,
wrong types and out-of-range values raise :class:`~quadlog.errors.ConfigError` naming the file,
the key and the allowed range.

Frames follow the paper (ERRATA "Frames and signs"): world z down, body FRD. ``s_d`` is in those
frames, so "one metre above the target" is ``[0, 0, -1]``.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, TypedDict, get_args, get_origin, get_type_hints

import numpy as np

from quadlog.errors import ConfigError
from quadlog.roles import ROLE_DOCS, ROLES

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]


def _f(default: Any, *, lo: float | None = None, hi: float | None = None, lo_open: bool = False,
       choices: tuple[Any, ...] | None = None, doc: str = "", shape: str | None = None) -> Any:
    """A dataclass field with validation metadata (range, choices) and a one-line doc."""
    meta = {"lo": lo, "hi": hi, "lo_open": lo_open, "choices": choices, "doc": doc, "shape": shape}
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: default, metadata=meta)  # pragma: no cover
    return field(default=default, metadata=meta)


class Bounds(TypedDict, total=False):
    """Lower-bound keywords of :func:`_f`, typed so that ``_f(..., **POS, hi=...)`` checks."""

    lo: float
    lo_open: bool


POS: Bounds = {"lo": 0.0, "lo_open": True}


@dataclass(frozen=True)
class VehicleConfig:
    """[vehicle]: rigid-body parameters of (4a)-(4d) and Table I's text."""

    m: float = _f(1.5, **POS, doc="mass [kg]")
    g: float = _f(9.81, **POS, doc="gravity [m/s^2]")
    J: Mat3 = _f(((0.0756, 0.0, 0.0), (0.0, 0.0756, 0.0), (0.0, 0.0, 0.1277)), shape="mat3spd",
                 doc="inertia [kg m^2]: 3 diagonal values or a 3x3 symmetric positive "
                     "definite matrix")
    arm_length: float = _f(0.25, **POS, doc="centre-to-rotor distance of the quad-X mixer [m]"
                           " (0.5 m frame)")
    yaw_moment_coeff: float = _f(0.016, **POS, doc="rotor torque/thrust ratio c_tau [m]")
    motor_thrust_max: float = _f(8.0, **POS, doc="per-motor thrust limit [N] (actuator limits)")
    # the scale of logged *normalised* commands (mavros AttitudeTarget.thrust in [0, 1], PX4
    # vehicle_thrust_setpoint / vehicle_torque_setpoint or actuator_controls_0 in [-1, 1]):
    # f = thrust_scale_N * u_f, tau_i = torque_scale_Nm[i] * u_tau_i. 0 = derived from the
    # quad-X motor model above (docs/INTERFACES.md "Normalised commands"), an assumption
    # the replay's summary flags.
    thrust_scale_N: float = _f(0.0, lo=0.0, doc="thrust [N] of a normalised thrust of 1 "
                               "(0: 4 motor_thrust_max, the motor model)")
    torque_scale_Nm: Vec3 = _f((0.0, 0.0, 0.0), shape="vec3",
                               doc="torque [N m] of a normalised torque of 1 per body axis "
                                   "(0: from the quad-X motor model)")
    # motor model of the simulator's quad-X mixer (quadlog.sim.plant; docs/equations.md
    # "Motors and mixer"). Defaults: a 1.5 kg, 0.5 m (F450-class) quad with 10" props on 2212
    # motors: ~8 N per motor (thrust/weight 2.2), c_tau ~ 0.016 m, ~30 ms spin-up time constant
    motor_thrust_min: float = _f(0.0, lo=0.0, doc="per-motor thrust floor [N] (idle)")
    motor_time_constant: float = _f(0.03, lo=0.0, lo_open=True, hi=1.0,
                                    doc="first-order motor lag time constant [s] (motor_lag)")
    motor_limits: bool = _f(False, doc="simulator: per-motor thrust limits through the quad-X "
                            "mixer (false: the wrench is applied as commanded, the paper)")
    motor_lag: bool = _f(False, doc="simulator: first-order motor lag after the mixer "
                         "(needs motor_limits)")
    mixer_airmode: str = _f("roll_pitch", choices=("roll_pitch", "rpy", "disabled"),
                            doc="saturation rule, PX4 ControlAllocationSequentialDesaturation "
                                "MC_AIRMODE 1 / 2 / 0")

    @property
    def J_array(self) -> np.ndarray:
        return np.array(self.J, dtype=float)

    @property
    def thrust_scale(self) -> float:
        """[N] per unit of normalised thrust: the key, else all four motors at their limit."""
        return self.thrust_scale_N if self.thrust_scale_N > 0 else 4.0 * self.motor_thrust_max

    @property
    def torque_scale(self) -> np.ndarray:
        """[N m] per unit of normalised torque (roll, pitch, yaw): the key's non-zero entries,
        else the quad-X motor model: roll/pitch sqrt(2) L T_max (two motors at the limit on
        one side, arm L at 45 degrees), yaw 2 c_tau T_max."""
        model = np.array([math.sqrt(2.0) * self.arm_length * self.motor_thrust_max] * 2
                         + [2.0 * self.yaw_moment_coeff * self.motor_thrust_max])
        given = np.array(self.torque_scale_Nm, dtype=float)
        return np.where(given > 0, given, model)


@dataclass(frozen=True)
class ControllerConfig:
    """[controller]: Table I gains and the safety/observer parameters (eqs. 13-43)."""

    alpha: float = _f(10.0, **POS, doc="EEQ observer gain (13)")
    b1: float = _f(10.0, **POS, doc="saturation level of the position tanh term (23)")
    b2: float = _f(10.0, **POS, doc="saturation level of the velocity tanh term (23)")
    kp: float = _f(3.0, **POS, doc="position gain inside tanh (23)")
    kv: float = _f(5.0, **POS, doc="velocity gain inside tanh (23)")
    kx1: float = _f(10.0, **POS, doc="differentiator gain (28), ERRATA order")
    kx2: float = _f(20.0, **POS, doc="differentiator gain (28)")
    kx3: float = _f(30.0, **POS, doc="differentiator gain (28)")
    kr1: float = _f(40.0, **POS, doc="attitude gain k_r1 (33)")
    kr2: float = _f(10.0, **POS, doc="attitude gain k_r2 (33)")
    kr3: float = _f(5.0, **POS, doc="attitude gain k_r3 (35)")
    beta: float = _f(1.0, lo=0.0, doc="RISE sign gain (36)")
    k1: float = _f(5.0, **POS, doc="CBF gain k1 (41)")
    k2: float = _f(5.0, **POS, doc="CBF gain k2 (42)")
    gamma: float = _f(0.7, **POS, doc="smallest collision-avoidance radius [m] (40)")
    s_d: Vec3 = _f((0.0, 0.0, -1.0), shape="vec3",
                   doc="desired relative position [m], paper frames (z down): 1 m above = [0,0,-1]")
    psi_d: float = _f(0.0, lo=-2 * math.pi, hi=2 * math.pi, doc="desired yaw [rad] (25)")
    eta_dot_bound: float = _f(5.0, lo=0.0, doc="bound on ||d(eta_f)/dt|| [m/s^3] used by M_b (20)")
    eta_err0_bound: float = _f(4.0, lo=0.0, doc="bound on ||e_eta(0)|| [m/s^2] used by M_b (20)")
    cbf: bool = _f(True, doc="apply the CBF-QP safety filter (43)")
    rise_sign: int = _f(1, choices=(1, -1),
                        doc="sign of beta*sign(ebar) in (36): +1 ERRATA, -1 as printed")
    mb_bound: str = _f("paper", choices=("paper", "tight"),
                       doc="M_b used inside the CBF: (20) or the tighter ERRATA bound")
    qp_solver: str = _f("closed_form", choices=("closed_form", "osqp"),
                        doc="how (43) is solved; both agree to 1e-6")
    scheme: str = _f("euler", choices=("euler", "exact"),
                     doc="discretisation of the internal integrators "
                         "(ERRATA: euler is the reference)")
    apf: bool = _f(False, doc="use the artificial-potential-field baseline instead of the CBF")
    apf_gain: float = _f(4.0, **POS, doc="APF repulsive gain k_rep [m^4/s^2]")
    apf_influence: float = _f(1.0, **POS, doc="APF influence altitude rho_0 [m] (> gamma)")
    psi_guard_tol: float = _f(1e-3, **POS, hi=0.5,
                              doc="(25) guard: ||r3d x Psi|| below this keeps the previous heading")
    exact_substeps: int = _f(1, lo=1, hi=1000,
                             doc="scheme 'exact': Euler sub-steps of the differentiator per period")

    @property
    def s_d_array(self) -> np.ndarray:
        return np.array(self.s_d, dtype=float)


@dataclass(frozen=True)
class CameraConfig:
    """[camera]: intrinsics used when the log has no CameraInfo, and the mounting on the body.

    Defaults: the paper's 1.8 mm lens on a 640x480 sensor with a 3.0 um pixel pitch, so
    f = 1.8 mm / 3.0 um = 600 px. ``fx``/``fy`` [px] give a real calibration's two focal
    lengths; when 0, both are focal_length_mm / pixel_pitch_um (the shorthand).
    ``distortion_model``: plumb_bob (k1 k2 p1 p2 k3) and rational_polynomial (+ k4 k5 k6) go
    through cv2.projectPoints / undistortPoints, equidistant (fisheye k1 k2 k3 k4) through
    cv2.fisheye. ``R_C_B`` maps optical-frame vectors to the FRD body frame; the identity is
    the paper's mounting (looking down, image x along body forward).
    """

    width: int = _f(640, lo=1, doc="image width [px]")
    height: int = _f(480, lo=1, doc="image height [px]")
    focal_length_mm: float = _f(1.8, **POS, doc="lens focal length [mm]")
    pixel_pitch_um: float = _f(3.0, **POS, doc="pixel pitch [um]")
    fx: float = _f(0.0, lo=0.0, doc="focal length x [px] (0: focal_length_mm / pixel_pitch_um)")
    fy: float = _f(0.0, lo=0.0, doc="focal length y [px] (0: focal_length_mm / pixel_pitch_um)")
    cx: float = _f(319.5, doc="principal point x [px] (OpenCV convention)")
    cy: float = _f(239.5, doc="principal point y [px]")
    distortion: tuple[float, ...] = _f((0.0, 0.0, 0.0, 0.0, 0.0), shape="vec5",
                                      doc="coefficients in OpenCV's order: plumb_bob k1 k2 p1"
                                          " p2 k3, rational_polynomial 8, equidistant k1..k4")
    distortion_model: str = _f("plumb_bob",
                               choices=("plumb_bob", "rational_polynomial", "equidistant"),
                               doc="lens model of distortion")
    R_C_B: Mat3 = _f(((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)), shape="mat3rot",
                     doc="rotation optical -> body FRD")
    t_C_B: Vec3 = _f((0.0, 0.0, 0.0), shape="vec3", doc="camera origin in body FRD [m]")
    info_file: str = _f("", doc="calibration file (ROS camera_info YAML, Kalibr camchain, "
                        "OpenCV FileStorage; --camera-info): wins over the log's CameraInfo; "
                        "a relative path is taken from the config file's folder")

    @property
    def f_px(self) -> float:
        return self.focal_length_mm * 1e-3 / (self.pixel_pitch_um * 1e-6)

    @property
    def K(self) -> np.ndarray:
        f = self.f_px
        fx = self.fx if self.fx > 0 else f
        fy = self.fy if self.fy > 0 else f
        return np.array([[fx, 0.0, self.cx], [0.0, fy, self.cy], [0.0, 0.0, 1.0]])

    #: the keys that describe the intrinsics (a user setting one of them overrides the log's
    #: CameraInfo)
    INTRINSIC_KEYS = ("width", "height", "focal_length_mm", "pixel_pitch_um", "fx", "fy", "cx",
                      "cy", "distortion", "distortion_model")


@dataclass(frozen=True)
class VisionConfig:
    """[vision]: AprilTag detection and pose (Section II-C)."""

    backend: str = _f("pupil", choices=("pupil", "opencv"), doc="tag detector backend")
    family: str = _f("tag36h11", choices=("tag36h11",), doc="tag family")
    quad_decimate: float = _f(1.0, lo=1.0, hi=8.0, doc="pupil quad_decimate")
    threads: int = _f(1, lo=1, hi=64, doc="detector threads per process")
    refine_edges: bool = _f(False, doc="pupil refine_edges")
    tag_size: float = _f(0.2, **POS, doc="default tag side length [m]")
    tag_sizes: tuple[tuple[int, float], ...] = _f((), shape="idmap",
                                                  doc="per-id tag sizes, TOML table {\"0\" = 0.2}")
    target_id: int = _f(-1, lo=-1, doc="tag id on the target (-1: any)")
    ambiguity_ratio: float = _f(0.6, **POS, hi=1.0,
                                doc="flag a pose ambiguous when err_best/err_second > this")
    workers: int = _f(0, lo=0, hi=256, doc="detection processes (0: one per core)")
    corner_refine: str = _f("edges", choices=("edges", "none"),
                            doc="sub-pixel corners from the tag's 4 edge lines (edges) or the"
                                " detector's own corners (none, as AprilTag reports them)")

    def size_of(self, tag_id: int) -> float:
        for i, s in self.tag_sizes:
            if i == tag_id:
                return s
        return self.tag_size


@dataclass(frozen=True)
class KalmanConfig:
    """[kalman]: constant-velocity filter of Remark 1."""

    accel_noise: float = _f(4.0, **POS,
                            doc="process noise: white acceleration std [m/s^2/sqrt(Hz)]")
    position_noise: float = _f(0.02, **POS, doc="observation noise std O [m]")
    velocity_noise: float = _f(0.1, **POS, doc="optical-flow e_v noise std [m/s]")
    fuse_velocity: bool = _f(True, doc="fuse /vision/relative_velocity when present")
    stale_after_s: float = _f(0.25, **POS,
                              doc="flag the estimate stale after this long without a fix [s]")
    init_velocity_std: float = _f(1.0, **POS, doc="initial e_v std [m/s]")
    imu_aided: bool = _f(False, doc="predict with the IMU's acceleration R a_imu + g e3 as a "
                         "known input (extension of Remark 1; false = the paper's filter)")


@dataclass(frozen=True)
class ReplayConfig:
    """[replay]: how a log is replayed and compared."""

    state_source: str = _f("auto", choices=("auto", "vision", "detections", "logged", "mocap"),
                           doc="where s and e_v come from")
    rate_hz: float = _f(0.0, lo=0.0,
                        doc="fixed replay rate when the log has no commands (0: 200 Hz)")
    stamps: str = _f("header", choices=("header", "log"),
                     doc="time base: header stamps or log time")
    thrust_tol_N: float = _f(0.05, **POS, doc="divergence tolerance on thrust [N]")
    torque_tol_Nm: float = _f(0.01, **POS, doc="divergence tolerance on torque [N m]")
    command_rel_tol: float = _f(1e-6, **POS, doc="commands_match: RMSE within this share of "
                                "the command's own RMS (thrust; torque norm), at most the "
                                "absolute tolerances")
    max_lag_s: float = _f(0.1, lo=0.0, doc="largest lag searched when aligning commands [s]")
    settle_band_m: float = _f(0.1, **POS, doc="settling band on ||e_p|| [m]")
    max_dt_s: float = _f(0.1, **POS, doc="a step longer than this is a time jump: skipped, reset")
    partial_share: float = _f(0.9, lo=0.0, hi=1.0,
                              doc="a verdict computed on less than this share of the flight's "
                                  "steps is partial (never a pass)")
    target_position: Vec3 = _f((0.0, 0.0, 0.0), shape="vec3",
                               doc="a fixed landing pad in the log's world frame [m], used when"
                                   " the log has no target pose (PX4 ULog without"
                                   " landing_target_pose); only when set")


def _role_overrides(cls: type) -> type:
    """One ``str`` override field per role of quadlog.roles.ROLES (the one list), placed after
    ``profile``: ``[topics] imu = "/mavros/imu/data"``."""
    own = dict(cls.__annotations__)
    ann: dict[str, Any] = {"profile": own.pop("profile")}
    for role in ROLES:
        ann[role] = "str"
        setattr(cls, role, _f("", doc=f"override topic for role {role}: {ROLE_DOCS[role]}"))
    ann.update(own)
    cls.__annotations__ = ann
    return cls


@dataclass(frozen=True)
@_role_overrides
class TopicsConfig:
    """[topics]: topic profile and per-role overrides (see LOG_FORMAT.md). The role keys
    (one per quadlog.roles.ROLES) are added by ``_role_overrides``; read them with
    :meth:`override`. A pose role may name a tf frame pair: ``"/tf:world>base_link"``."""

    profile: str = _f("auto", doc="topic profile: auto, default, mavros, px4")
    frames: str = _f("", choices=("", "enu_flu", "ned_frd"), doc="override the profile's frames")
    clock_offsets_s: tuple[tuple[str, float], ...] = _f((), shape="strmap",
                                                       doc="per-topic clock offset [s], "
                                                           "added to stamps")

    def override(self, role: str) -> str:
        """The topic ``[topics] <role>`` names ("" when not set)."""
        return str(getattr(self, role))


@dataclass(frozen=True)
class WhatifConfig:
    """[whatif]: the closed-loop counterfactual replay's reconstruction from the log
    (quadlog.whatif.reconstruct; docs/equations.md "What-if reconstruction")."""

    sg_window_s: float = _f(0.5, lo=0.01, hi=5.0,
                            doc="Savitzky-Golay window of the mocap smoothing differentiator "
                                "(target p, v, a; vehicle p, v) [s]")
    sg_polyorder: int = _f(3, lo=2, hi=6, doc="Savitzky-Golay polynomial order (>= 2: the "
                           "target's acceleration is its second derivative)")
    inertial_window_s: float = _f(0.5, lo=0.01, hi=10.0,
                                  doc="Savitzky-Golay window of the vehicle's mocap track "
                                      "once the IMU's double-integrated acceleration is "
                                      "removed (x0, truth of s and e_v) [s]")
    bandwidth_hz: float = _f(5.0, lo=0.05, hi=100.0,
                             doc="low-pass bandwidth of the reconstructed d_f and d_tau [Hz] "
                                 "(2nd-order Butterworth run forward and backward: zero "
                                 "phase, -6 dB at this frequency)")


@dataclass(frozen=True)
class RequirementsConfig:
    """[requirements]: what the verdicts judge a flight against, apart from the parameters of
    the controller that flew it. Defaults: the paper's values. Never taken from a log (nor
    from a flown config): a log whose controller used gamma 0.3 m is still judged at 0.7 m,
    and the verdict says both (quadlog.metrics.requirements)."""

    gamma_m: float = _f(0.7, **POS, doc="required clearance above the target [m]: safety's "
                        "|s_z| >= gamma (40)")
    eta_err0_bound: float = _f(4.0, lo=0.0, doc="bound on ||e_eta(0)|| [m/s^2] of the M_b (20) "
                               "observer_bound judges against")
    eta_dot_bound: float = _f(5.0, lo=0.0, doc="bound on ||d(eta_f)/dt|| [m/s^3] of the M_b "
                              "(20) observer_bound judges against")


@dataclass(frozen=True)
class Config:
    """The whole configuration."""

    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    vision: VisionConfig = field(default_factory=VisionConfig)
    kalman: KalmanConfig = field(default_factory=KalmanConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    topics: TopicsConfig = field(default_factory=TopicsConfig)
    whatif: WhatifConfig = field(default_factory=WhatifConfig)
    requirements: RequirementsConfig = field(default_factory=RequirementsConfig)

    #: the keys a user set, ``("section.key", source)`` with source a file name or the flag
    #: that set it: a default value is not an override (the log's CameraInfo wins over the
    #: default intrinsics, not over intrinsics written in the user's [camera]). Not part of
    #: the config's value (equality, hash, TOML).
    origins: tuple[tuple[str, str], ...] = field(default=(), compare=False, repr=False,
                                                 metadata={"internal": True})
    #: every key set on top of the defaults, ``("section.key", source)`` in the order applied:
    #: a user's file or flag (as in ``origins``) and also "log" for the keys of a flown config
    #: taken from the log. quadlog.config_overlay.key_sources turns it into the per-key map
    #: of summary.json's config_sources. Not part of the config's value.
    provenance: tuple[tuple[str, str], ...] = field(default=(), compare=False, repr=False,
                                                    metadata={"internal": True})

    def origin(self, section: str, key: str) -> str | None:
        """Where ``[section] key`` was set (a file name or a flag), None for a default."""
        want = f"{section}.{key}"
        for k, src in reversed(self.origins):
            if k == want:
                return src
        return None

    def user_set(self, section: str) -> dict[str, str]:
        """``{key: source}`` of the keys of ``section`` that a user set."""
        out: dict[str, str] = {}
        for k, src in self.origins:
            sec, _, key = k.partition(".")
            if sec == section:
                out[key] = src
        return out

    def replace(self, **sections: Any) -> Config:
        """Return a copy with whole sections replaced, e.g. ``cfg.replace(controller=c)``."""
        return dataclasses.replace(self, **sections)

    def with_overrides(self, overrides: Mapping[str, Mapping[str, Any]],
                       source: str = "<overrides>", *, label: str | None = None,
                       user: bool = True) -> Config:
        """Apply ``{"section": {"key": value}}`` on top of this config, validated like a file.
        ``label``: the keys' source in ``provenance`` (default ``source``); ``user`` False:
        not a user's override (a flown config's keys: not recorded in ``origins``)."""
        return _apply(self, overrides, source, label=label, user=user)


SECTIONS: dict[str, type] = {f.name: f.type for f in fields(Config)  # type: ignore[misc]
                             if not f.metadata.get("internal")}


def _section_types() -> dict[str, type]:
    hints = get_type_hints(Config)
    return {name: hints[name] for name in SECTIONS}


# ---------------------------------------------------------------------------------------------
# validation


def _range_text(meta: Mapping[str, Any]) -> str:
    if meta.get("choices"):
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    lo, hi = meta.get("lo"), meta.get("hi")
    lo_br = "(" if meta.get("lo_open") else "["
    if lo is not None and hi is not None:
        return f"{lo_br}{lo:g}, {hi:g}]"
    if lo is not None:
        return f"{'> ' if meta.get('lo_open') else '>= '}{lo:g}"
    if hi is not None:
        return f"<= {hi:g}"
    return "any"


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _coerce(value: Any, typ: Any, meta: Mapping[str, Any], key: str, path: str) -> Any:
    shape = meta.get("shape")

    def bad(what: str) -> ConfigError:
        if len(what) > 240:  # a huge value is not echoed whole (one line, not megabytes)
            what = what[:200] + f"... ({len(what)} characters)"
        return ConfigError(what, path=path, key=key)

    if shape == "vec3":
        if not (isinstance(value, list) and len(value) == 3 and all(_is_num(x) for x in value)):
            raise bad(f"must be a list of 3 numbers, got {value!r}")
        vals = tuple(float(x) for x in value)
        if not all(math.isfinite(x) for x in vals):
            raise bad("must be finite")
        return vals
    if shape == "vec5":
        if not (isinstance(value, list) and len(value) in (4, 5, 8)
                and all(_is_num(x) for x in value)):
            raise bad(f"must be a list of 4, 5 or 8 numbers (plumb_bob), got {value!r}")
        return tuple(float(x) for x in value)
    if shape in ("mat3spd", "mat3rot"):
        if isinstance(value, list) and len(value) == 3 and all(_is_num(x) for x in value):
            if shape == "mat3rot":
                raise bad("must be a 3x3 rotation matrix")
            mat = np.diag([float(x) for x in value])
        elif (isinstance(value, list) and len(value) == 3
              and all(isinstance(r, list) and len(r) == 3 and all(_is_num(x) for x in r)
                      for r in value)):
            mat = np.array(value, dtype=float)
        else:
            raise bad(f"must be 3 diagonal values or a 3x3 matrix, got {value!r}")
        if not np.all(np.isfinite(mat)):
            raise bad("must be finite")
        if shape == "mat3spd":
            if not np.allclose(mat, mat.T, atol=1e-12):
                raise bad("must be symmetric")
            if np.min(np.linalg.eigvalsh(mat)) <= 0:
                raise bad("must be positive definite (all eigenvalues > 0)")
        else:
            if not np.allclose(mat @ mat.T, np.eye(3), atol=1e-6) or np.linalg.det(mat) < 0:
                raise bad("must be a rotation matrix (orthonormal, det +1)")
        return tuple(tuple(float(x) for x in row) for row in mat)
    if shape == "idmap":
        if not isinstance(value, dict):
            raise bad('must be a table of tag id -> size, e.g. { "0" = 0.2 }')
        out = []
        for k, v in value.items():
            try:
                i = int(k)
            except ValueError:
                raise bad(f"tag id {k!r} is not an integer") from None
            if not _is_num(v) or v <= 0:
                raise bad(f"size of tag {k} must be a number > 0, got {v!r}")
            out.append((i, float(v)))
        return tuple(sorted(out))
    if shape == "strmap":
        if not isinstance(value, dict):
            raise bad('must be a table of topic -> seconds, e.g. { "/imu/data" = 0.01 }')
        out2 = []
        for k, v in value.items():
            if not _is_num(v) or not math.isfinite(v):
                raise bad(f"offset of {k!r} must be a finite number, got {v!r}")
            out2.append((str(k), float(v)))
        return tuple(sorted(out2))

    if typ is bool:
        if not isinstance(value, bool):
            raise bad(f"must be true or false, got {value!r}")
        return value
    if typ is int:
        if not isinstance(value, int) or isinstance(value, bool):
            raise bad(f"must be an integer, got {value!r}")
        out_v: Any = value
    elif typ is float:
        if not _is_num(value):
            raise bad(f"must be a number, got {value!r}")
        out_v = float(value)
        if not math.isfinite(out_v):
            raise bad(f"must be finite, got {value!r}")
    elif typ is str:
        if not isinstance(value, str):
            raise bad(f"must be a string, got {value!r}")
        out_v = value
    else:  # pragma: no cover - all fields are covered above
        out_v = value
    choices = meta.get("choices")
    if choices is not None and out_v not in choices:
        raise bad(f"= {value!r} is not allowed; allowed: {_range_text(meta)}")
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and (out_v < lo or (meta.get("lo_open") and out_v == lo)):
        raise bad(f"= {value!r} is out of range; allowed: {_range_text(meta)}")
    if hi is not None and out_v > hi:
        raise bad(f"= {value!r} is out of range; allowed: {_range_text(meta)}")
    return out_v


def _apply(base: Config, data: Mapping[str, Any], path: str, *, label: str | None = None,
           user: bool = True) -> Config:
    types = _section_types()
    new_sections: dict[str, Any] = {}
    set_keys: list[tuple[str, str]] = []
    for sec_name, sec_val in data.items():
        if sec_name not in types:
            close = difflib.get_close_matches(sec_name, list(types), n=1, cutoff=0.6)
            hint = f" (did you mean [{close[0]}]?)" if close else ""
            raise ConfigError(
                f"unknown section [{sec_name}]{hint}; known sections: {', '.join(types)}",
                path=path)
        if not isinstance(sec_val, Mapping):
            raise ConfigError(f"[{sec_name}] must be a table", path=path)
        cls = types[sec_name]
        hints = get_type_hints(cls)
        fmap = {f.name: f for f in fields(cls)}
        current = getattr(base, sec_name)
        changes: dict[str, Any] = {}
        for key, value in sec_val.items():
            if key not in fmap:
                close = difflib.get_close_matches(key, list(fmap), n=1, cutoff=0.6)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise ConfigError(
                    f"unknown key {key!r}{hint}; known keys: {', '.join(fmap)}",
                    path=path, key=f"{sec_name}.{key}")
            changes[key] = _coerce(value, _base_type(hints[key]), fmap[key].metadata,
                                   f"{sec_name}.{key}", path)
        new_sections[sec_name] = dataclasses.replace(current, **changes)
        set_keys.extend((f"{sec_name}.{k}", path) for k in changes)
    cam = new_sections.get("camera")
    if cam is not None and cam.info_file and "info_file" in sec_val_keys(data, "camera") \
            and not Path(cam.info_file).is_absolute() and Path(path).is_file():
        new_sections["camera"] = dataclasses.replace(
            cam, info_file=str(Path(path).parent / cam.info_file))
    lab = path if label is None else label
    cfg = dataclasses.replace(
        base, **new_sections, origins=base.origins + (tuple(set_keys) if user else ()),
        provenance=base.provenance + tuple((k, lab) for k, _p in set_keys))
    _cross_check(cfg, path)
    return cfg


def sec_val_keys(data: Mapping[str, Any], section: str) -> set[str]:
    sec = data.get(section)
    return set(sec) if isinstance(sec, Mapping) else set()


def _base_type(t: Any) -> Any:
    if get_origin(t) is tuple:
        return tuple
    if t in (int, float, str, bool):
        return t
    args = get_args(t)
    return args[0] if args else t


def _cross_check(cfg: Config, path: str) -> None:
    v = cfg.vehicle
    if v.motor_thrust_min >= v.motor_thrust_max:
        raise ConfigError(f"= {v.motor_thrust_min} must be < vehicle.motor_thrust_max "
                          f"({v.motor_thrust_max})", path=path, key="vehicle.motor_thrust_min")
    if v.motor_lag and not v.motor_limits:
        raise ConfigError("needs vehicle.motor_limits = true (the lag acts on the mixer's motor "
                          "thrusts)", path=path, key="vehicle.motor_lag")
    if v.motor_limits and 4.0 * v.motor_thrust_max <= v.m * v.g:
        raise ConfigError(f"4 x {v.motor_thrust_max} N cannot lift m g = {v.m * v.g:.3g} N",
                          path=path, key="vehicle.motor_thrust_max")
    c = cfg.controller
    if c.cbf and c.apf:
        raise ConfigError("cbf and apf are both true; choose one safety layer",
                          path=path, key="controller.apf")
    cam = cfg.camera
    if cam.distortion_model == "equidistant" and any(x != 0 for x in cam.distortion[4:]):
        raise ConfigError("equidistant takes 4 coefficients k1..k4", path=path,
                          key="camera.distortion")
    if cam.distortion_model == "rational_polynomial" and len(cam.distortion) != 8:
        raise ConfigError("rational_polynomial takes 8 coefficients (k1 k2 p1 p2 k3 k4 k5 k6)",
                          path=path, key="camera.distortion")
    if c.apf and c.apf_influence <= c.gamma:
        raise ConfigError(f"= {c.apf_influence} must be > controller.gamma ({c.gamma})",
                          path=path, key="controller.apf_influence")


def load_config(path: str | Path | None = None,
                overrides: Mapping[str, Mapping[str, Any]] | None = None) -> Config:
    """Load a config: defaults, then the TOML file (if any), then ``overrides``."""
    cfg = Config()
    if path is not None:
        cfg = _apply(cfg, read_toml(path), str(path))
    if overrides:
        cfg = _apply(cfg, overrides, "overrides")
    return cfg


#: the largest config input read (a config, pipeline, tolerance or scenario file, a log's
#: /sim/config): a 16 MB tag_sizes table took 109 s and 287 MB
MAX_CONFIG_BYTES = 1_000_000


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file, turning every failure into a one-line ConfigError (also one larger
    than MAX_CONFIG_BYTES, or nested too deeply for the parser)."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            data = fh.read(MAX_CONFIG_BYTES + 1)
            if len(data) > MAX_CONFIG_BYTES:
                raise ConfigError(f"is larger than {MAX_CONFIG_BYTES // 1000} kB, the most a "
                                  "config input may have", path=p)
            return tomllib.loads(data.decode("utf-8"))
    except RecursionError:
        raise ConfigError("not valid TOML: nested too deeply", path=p) from None
    except FileNotFoundError:
        raise ConfigError("no such file", path=p) from None
    except IsADirectoryError:
        raise ConfigError("is a directory, not a TOML file", path=p) from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"not valid TOML: {err}", path=p) from err
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"cannot read: {err}", path=p) from err


#: The field/validation helpers, shared with the scenario files of quadlog.sim (one validator,
#: one message style for every TOML file the tool reads).
field_spec = _f
coerce_value = _coerce
is_number = _is_num


def config_from_dict(data: Mapping[str, Any], source: str = "<dict>") -> Config:
    """Build a config from a parsed TOML-like mapping (used by scenario and pipeline files)."""
    return _apply(Config(), data, source)


# ---------------------------------------------------------------------------------------------
# TOML output


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        r = repr(v)
        return r if ("." in r or "e" in r or "inf" in r or "nan" in r) else r + ".0"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")  # pragma: no cover


def _section_fields(cfg: Config) -> list[Any]:
    return [f for f in fields(cfg) if not f.metadata.get("internal")]


def to_dict(cfg: Config) -> dict[str, dict[str, Any]]:
    """The config as plain TOML-able data (tuples as lists, maps as dicts)."""
    out: dict[str, dict[str, Any]] = {}
    for sec in _section_fields(cfg):
        obj = getattr(cfg, sec.name)
        d: dict[str, Any] = {}
        for f in fields(obj):
            v = getattr(obj, f.name)
            shape = f.metadata.get("shape")
            if shape == "idmap":
                v = {str(i): s for i, s in v}
            elif shape == "strmap":
                v = {k: s for k, s in v}
            elif isinstance(v, tuple):
                v = [list(x) if isinstance(x, tuple) else x for x in v]
            d[f.name] = v
        out[sec.name] = d
    return out


def to_toml(cfg: Config, *, comments: bool = True, skip: tuple[str, ...] = ()) -> str:
    """The effective config as TOML text; with ``comments`` each key carries its doc and range.
    ``skip``: sections left out."""
    lines: list[str] = []
    data = to_dict(cfg)
    for sec in _section_fields(cfg):
        if sec.name in skip:
            continue
        lines.append(f"[{sec.name}]")
        obj = getattr(cfg, sec.name)
        for f in fields(obj):
            v = data[sec.name][f.name]
            if isinstance(v, dict):
                text = "{ " + ", ".join(f"{_toml_value(str(k))} = {_toml_value(x)}"
                                        for k, x in v.items()) + " }" if v else "{}"
            else:
                text = _toml_value(v)
            line = f"{f.name} = {text}"
            if comments and f.metadata.get("doc"):
                rng = _range_text(f.metadata)
                extra = f"; {rng}" if rng != "any" else ""
                line = f"{line:<44} # {f.metadata['doc']}{extra}"
            lines.append(line)
        lines.append("")
    return "\n".join(lines)


#: (section, key) of the keys that change only how fast a result is computed, never the
#: result (detection processes and detector threads). They are left out of config_hash, of
#: batch's cache key, and of the replay's "the replay config differs from the one the flight
#: ran" note. The one definition of that set.
SPEED_ONLY_KEYS: frozenset[tuple[str, str]] = frozenset({("vision", "workers"),
                                                         ("vision", "threads")})


def without_speed_only(cfg: Config) -> Config:
    """``cfg`` with every SPEED_ONLY_KEYS key at its default (the result-relevant config)."""
    from dataclasses import replace

    secs: dict[str, Any] = {}
    for sec, key in SPEED_ONLY_KEYS:
        obj = secs.get(sec, getattr(cfg, sec))
        default = type(obj)()
        secs[sec] = replace(obj, **{key: getattr(default, key)})
    return replace(cfg, **secs)


def result_dict(cfg: Config) -> dict[str, dict[str, Any]]:
    """The config as data (to_dict) less what cannot change a result: the speed-only keys
    (SPEED_ONLY_KEYS) and the ``[topics]`` role overrides left unset (""). An unset override
    is the absence of a key, so a role added to quadlog.roles.ROLES changes no existing hash.
    What config_hash and batch's cache key are computed from."""
    d = to_dict(cfg)
    for sec, key in SPEED_ONLY_KEYS:
        d[sec].pop(key, None)
    d["topics"] = {k: v for k, v in d["topics"].items() if not (k in ROLES and v == "")}
    return d


def config_hash(cfg: Config) -> str:
    """A stable short hash of the effective config (for caching and reports), over
    :func:`result_dict`: two configs that give the same results hash alike, and a new role
    (or speed-only key) at its default changes no hash."""
    import hashlib
    import json

    text = json.dumps(result_dict(cfg), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]
