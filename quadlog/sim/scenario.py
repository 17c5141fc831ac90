"""Scenario files: one TOML per scenario (``quadlog/data/scenarios/*.toml``, copied to
``pipelines/scenarios/``), user-extensible: copy one, edit it, pass its path.

A scenario holds the duration, the rates, the initial states, the target motion, the
disturbances, the sensor settings, the recording imperfections and an embedded quadlog config
override (``[config.<section>]``, validated by :func:`quadlog.config.config_from_dict`).
Unknown keys, wrong types and out-of-range values raise a one-line
:class:`~quadlog.errors.ConfigError` naming the file and the dotted key.

All vectors are in the paper's frames (ERRATA "Frames and signs"): world z down, body FRD.

Time-dependent vectors (target velocity, d_f, d_tau) are sums of harmonic terms::

    [[target.term]]            # v_t[axis] += amp * fn(omega * t + phase)
    axis = "x"; fn = "cos"; amp = 3.0; omega = 0.4; phase = 0.0
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

from quadlog.config import POS, Bounds, Config, coerce_value, config_from_dict, is_number, read_toml
from quadlog.config import field_spec as _f
from quadlog.errors import ConfigError

Vec3 = tuple[float, float, float]


NONNEG: Bounds = {"lo": 0.0}
Z3: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Term:
    """One harmonic term ``amp * fn(omega * t + phase)`` on one axis (units of the vector)."""

    axis: str = _f("x", choices=("x", "y", "z"), doc="axis the term adds to")
    fn: str = _f("cos", choices=("cos", "sin"), doc="cos or sin")
    amp: float = _f(0.0, doc="amplitude")
    omega: float = _f(0.0, lo=0.0, doc="angular frequency [rad/s]")
    phase: float = _f(0.0, doc="phase [rad]")

    @property
    def index(self) -> int:
        return "xyz".index(self.axis)

    @property
    def cos_phase(self) -> float:
        """Phase of the same term written as amp*cos(omega t + phase')."""
        return self.phase - (0.5 * math.pi if self.fn == "sin" else 0.0)


@dataclass(frozen=True)
class Rates:
    """[rates]: every rate in Hz. Periods are rounded to whole nanoseconds (log stamps)."""

    control_hz: float = _f(500.0, lo=1.0, hi=10000.0,
                           doc="controller rate; Table I's gains need >= 200 Hz (ERRATA)")
    plant_hz: float = _f(1000.0, lo=1000.0, hi=100000.0,
                         doc="largest RK4 step of the plant is 1/plant_hz (>= 1 kHz)")
    imu_hz: float = _f(400.0, lo=1.0, hi=2000.0, doc="IMU rate")
    mocap_hz: float = _f(120.0, lo=1.0, hi=1000.0, doc="OptiTrack rate (both bodies)")
    camera_hz: float = _f(20.0, lo=0.1, hi=200.0, doc="camera frame rate")
    truth_hz: float = _f(100.0, lo=1.0, hi=10000.0, doc="rate of the /sim/... truth topics")


@dataclass(frozen=True)
class Initial:
    """[initial]: initial states (paper frames). The paper gives none (ERRATA)."""

    p: Vec3 = _f((0.0, 0.0, -1.0), doc="vehicle position [m], world z down")
    v: Vec3 = _f(Z3, doc="vehicle velocity [m/s], world")
    rpy_deg: Vec3 = _f(Z3, doc="vehicle roll, pitch, yaw [deg] (ZYX)")
    omega: Vec3 = _f(Z3, doc="body rates [rad/s], FRD")
    target_p: Vec3 = _f(Z3, doc="target (tag centre) position [m], world")


@dataclass(frozen=True)
class Target:
    """[target]: v_t(t) = v_const + sum of terms; p_t is its exact integral."""

    v_const: Vec3 = _f(Z3, doc="constant velocity part [m/s]")
    term: tuple[Term, ...] = _f((), doc="harmonic terms of v_t [m/s]")
    heading: str = _f("fixed", choices=("fixed", "velocity"),
                      doc="target yaw: fixed yaw_deg, or along its horizontal velocity")
    yaw_deg: float = _f(0.0, doc="yaw of the target (and its tag) when heading = fixed [deg]")


@dataclass(frozen=True)
class Fan:
    """[disturbance.fan]: a fan whose wind is stronger near it (the paper's experiments).

    Wind speed at the vehicle: u(d) = speed_ref * min(max_gain, distance_ref / d), d the distance
    to the fan (a free jet's axial speed decays like 1/d past its core), times (1 + gust) where
    gust is a sum of 3 random-phase sinusoids of relative size gust_rel. The force on the
    vehicle is rotor (induced) drag, linear in the relative airspeed: F = drag_coeff * u *
    direction [N], so d_f = F / m [m/s^2] (eq. 4b adds d_f to the acceleration) and
    d_tau = r_cp x (R^T F) [N m] with the centre of pressure r_cp (body FRD).
    """

    enabled: bool = _f(False, doc="switch the fan on")
    position: Vec3 = _f((2.0, 0.0, -1.0), doc="fan position [m], world")
    direction: Vec3 = _f((-1.0, 0.0, 0.0), doc="wind direction (normalised), world")
    speed_ref: float = _f(0.312, **NONNEG, doc="wind speed at distance_ref [m/s] (paper 0.312)")
    distance_ref: float = _f(2.0, **POS, doc="distance where the wind is speed_ref [m]")
    max_gain: float = _f(4.0, lo=1.0, doc="cap of distance_ref/d near the fan")
    drag_coeff: float = _f(0.6, **NONNEG, doc="linear rotor-drag coefficient [N s/m]")
    r_cp: Vec3 = _f((0.0, 0.0, -0.05), doc="centre of pressure in the body [m], FRD")
    gust_rel: float = _f(0.3, lo=0.0, hi=1.0, doc="relative gust amplitude")
    gust_hz: float = _f(0.5, **POS, doc="typical gust frequency [Hz]")


@dataclass(frozen=True)
class Disturbance:
    """[disturbance]: d_f (world, m/s^2) and d_tau (body, N m) of (4b) and (4d)."""

    force: tuple[Term, ...] = _f((), doc="harmonic terms of d_f [m/s^2], world")
    torque: tuple[Term, ...] = _f((), doc="harmonic terms of d_tau [N m], body FRD")
    fan: Fan = field(default_factory=Fan)


@dataclass(frozen=True)
class Actuators:
    """[actuators]: ``limits = true`` is the scenario-level spelling of ``[config.vehicle]
    motor_limits = true`` (it is folded into the flown config, so the log's /sim/config says
    so): per-motor thrust limits through the quad-X mixer (cfg.vehicle.arm_length,
    motor_thrust_min/max, yaw_moment_coeff, mixer_airmode). Off reproduces the paper. The
    motor lag is ``[config.vehicle] motor_lag`` (quadlog.sim.plant)."""

    limits: bool = _f(False, doc="apply per-motor thrust limits through the quad-X mixer "
                      "(sets vehicle.motor_limits)")


@dataclass(frozen=True)
class ImuSensor:
    """[sensors.imu]: orientation = attitude with small noise, angular_velocity = body rates +
    noise + bias, linear_acceleration = specific force + noise + bias (body FRD in the sim)."""

    gyro_noise: float = _f(0.003, **NONNEG, doc="gyro white noise std [rad/s]")
    gyro_bias: float = _f(0.002, **NONNEG, doc="std of the constant gyro bias [rad/s]")
    accel_noise: float = _f(0.05, **NONNEG, doc="accelerometer white noise std [m/s^2]")
    accel_bias: float = _f(0.02, **NONNEG, doc="std of the constant accel bias [m/s^2]")
    attitude_noise: float = _f(0.0005, **NONNEG,
                               doc="orientation noise std [rad] per axis (an EKF output)")


@dataclass(frozen=True)
class MocapSensor:
    """[sensors.mocap]: OptiTrack poses of both bodies."""

    position_noise: float = _f(0.001, **NONNEG, doc="position noise std [m]")
    attitude_noise: float = _f(0.002, **NONNEG, doc="attitude noise std [rad]")


@dataclass(frozen=True)
class CameraSensor:
    """[sensors.camera]: the downward camera (intrinsics in cfg.camera) and the tag."""

    enabled: bool = _f(True, doc="render frames (off: no /camera topics)")
    tag_id: int = _f(0, lo=0, hi=586, doc="tag36h11 id on the target")
    noise_std: float = _f(2.0, **NONNEG, doc="pixel noise std [grey levels]")
    blur_px: float = _f(0.6, **NONNEG, doc="Gaussian blur sigma [px]")
    exposure_jitter: float = _f(0.1, lo=0.0, hi=0.9, doc="relative frame-to-frame exposure change")
    dropout_prob: float = _f(0.0, lo=0.0, hi=1.0, doc="probability a frame is lost")
    occlusion_prob: float = _f(0.0, lo=0.0, hi=1.0, doc="probability a frame is partly occluded")


@dataclass(frozen=True)
class NoisyTruth:
    """[sensors.noisy_truth]: the fast onboard estimate: true (s, e_v) + smooth noise
    (white noise through three cascaded low-pass filters; see
    :class:`quadlog.sim.sensors.NoisyTruthEstimator` for why it must be smooth)."""

    position_noise: float = _f(0.005, **NONNEG, doc="std on s [m]")
    velocity_noise: float = _f(0.02, **NONNEG, doc="std on e_v [m/s]")
    correlation_s: float = _f(0.3, lo=0.0, doc="noise correlation time [s] (0: white)")
    tag_position_noise: float = _f(0.005, **NONNEG, doc="std on the logged tag position [m]")


@dataclass(frozen=True)
class Sensors:
    """[sensors]"""

    estimator: str = _f("vision", choices=("vision", "noisy_truth"),
                        doc="onboard estimator: render->detect->pose->(6)->Kalman, or truth+noise")
    flow_noise: float = _f(0.005, **NONNEG,
                           doc="std of the optical-flow e_v on /vision/relative_velocity [m/s]")
    imu: ImuSensor = field(default_factory=ImuSensor)
    mocap: MocapSensor = field(default_factory=MocapSensor)
    camera: CameraSensor = field(default_factory=CameraSensor)
    noisy_truth: NoisyTruth = field(default_factory=NoisyTruth)


@dataclass(frozen=True)
class Recording:
    """[recording]: imperfections of a real recording, on SENSOR topics only (imu, mocap,
    camera, tag poses). /controller/command and /estimator/relative_state stay exact so that a
    logged-mode replay reproduces the commands (LOG_FORMAT.md "Time")."""

    start_time_s: float = _f(1_700_000_000.0, lo=0.0, doc="stamp of t = 0 [s since the epoch]")
    clock_offset_s: float = _f(0.0, lo=-10.0, hi=10.0,
                               doc="clock offset of the mocap and camera stamps [s]")
    jitter_s: float = _f(0.0, lo=0.0, hi=0.01,
                         doc="std of a non-negative (latency-like) stamp jitter [s]")
    drop_prob: float = _f(0.0, lo=0.0, hi=0.5, doc="probability a sensor message is dropped")
    receive_latency_s: float = _f(0.002, lo=0.0, hi=0.5,
                                  doc="log (receive) time minus stamp for sensor topics [s]")


@dataclass(frozen=True)
class FieldFlight:
    """[field_flight]: a hardware-like flight (quadlog.sim.field): on the ground (minimal ground
    contact), disarmed, arms, takes off under a simple takeoff law (mode AUTO.TAKEOFF), flies
    the landing approach under the paper's controller (OFFBOARD), lands under a simple landing
    law (AUTO.LAND) and disarms; written in a mavros + vrpn layout. Off: the paper's
    simulations (in the air from t = 0, no ground)."""

    enabled: bool = _f(False, doc="fly the hardware-like flight instead of the paper's")
    ground_z: float = _f(0.0, lo=-100.0, hi=100.0, doc="the ground plane's z [m], world down")
    disarmed_s: float = _f(0.3, lo=0.0, hi=60.0, doc="time on the ground, disarmed [s]")
    spool_s: float = _f(0.3, lo=0.0, hi=10.0, doc="armed on the ground: motors spool up [s]")
    takeoff_height_m: float = _f(1.0, lo=0.2, hi=20.0, doc="takeoff law's height [m]")
    climb_rate_mps: float = _f(1.0, lo=0.1, hi=5.0, doc="takeoff law's climb rate [m/s]")
    approach_s: float = _f(1.5, lo=0.1, hi=600.0, doc="time under the paper's controller [s]")
    descent_rate_mps: float = _f(0.6, lo=0.1, hi=3.0, doc="landing law's descent rate [m/s]")
    disarm_after_s: float = _f(0.3, lo=0.0, hi=10.0, doc="on the ground before disarming [s]")
    mocap_clock_offset_s: float = _f(0.012, lo=-1.0, hi=1.0,
                                     doc="mocap header stamps minus the IMU's clock [s]")
    mocap_latency_s: float = _f(0.008, lo=0.0, hi=1.0,
                                doc="mocap log (receive) time minus the true time [s]")
    imu_hz: float = _f(250.0, lo=10.0, hi=2000.0, doc="raw IMU rate (/mavros/imu/data_raw)")
    attitude_hz: float = _f(50.0, lo=1.0, hi=500.0,
                            doc="attitude IMU rate (/mavros/imu/data, with orientation)")
    mocap_hz: float = _f(100.0, lo=1.0, hi=1000.0, doc="vrpn pose rate (both bodies)")
    camera_hz: float = _f(5.0, lo=0.0, hi=60.0, doc="camera rate (0: no images)")
    state_hz: float = _f(5.0, lo=0.5, hi=100.0,
                         doc="/mavros/state and /mavros/extended_state rate (and on change)")


@dataclass(frozen=True)
class Scenario:
    """A whole scenario file. ``config`` is the effective quadlog Config of the scenario."""

    name: str = _f("", doc="scenario name")
    description: str = _f("", doc="one paragraph")
    duration_s: float = _f(15.0, **POS, hi=3600.0, doc="flight duration [s]")
    seed: int = _f(0, lo=0, doc="default seed (the CLI's --seed overrides)")
    rates: Rates = field(default_factory=Rates)
    initial: Initial = field(default_factory=Initial)
    target: Target = field(default_factory=Target)
    disturbance: Disturbance = field(default_factory=Disturbance)
    actuators: Actuators = field(default_factory=Actuators)
    sensors: Sensors = field(default_factory=Sensors)
    recording: Recording = field(default_factory=Recording)
    field_flight: FieldFlight = field(default_factory=FieldFlight)
    config_overrides: Mapping[str, Any] = field(default_factory=dict)
    config: Config = field(default_factory=Config)
    source: str = "<defaults>"

    def replace(self, **changes: Any) -> Scenario:
        return dataclasses.replace(self, **changes)

    def with_overrides(self, data: Mapping[str, Any], source: str = "<overrides>") -> Scenario:
        """Apply a nested mapping of scenario keys (same layout as the file) on top."""
        return _load_section(Scenario, data, source, "", base=self)


# ---------------------------------------------------------------------------------------------
# loading and validation


def _coerce(value: Any, typ: Any, meta: Mapping[str, Any], key: str, path: str) -> Any:
    if typ in (bool, int, float, str):
        return coerce_value(value, typ, meta, key, path)
    if get_origin(typ) is tuple:
        args = get_args(typ)
        if len(args) == 2 and args[1] is Ellipsis and dataclasses.is_dataclass(args[0]):
            if isinstance(value, Mapping):
                value = [value]
            if not isinstance(value, list):
                raise ConfigError("must be an array of tables ([[...]])", path=path, key=key)
            return tuple(_load_section(args[0], v, path, f"{key}[{i}]")
                         for i, v in enumerate(value))
        if not (isinstance(value, list) and len(value) == 3 and all(is_number(x) for x in value)):
            raise ConfigError(f"must be a list of 3 numbers, got {value!r}", path=path, key=key)
        out = tuple(float(x) for x in value)
        if not all(math.isfinite(x) for x in out):
            raise ConfigError("must be finite", path=path, key=key)
        return out
    if dataclasses.is_dataclass(typ):
        return _load_section(typ, value, path, key)
    raise ConfigError(f"unsupported value {value!r}", path=path, key=key)  # pragma: no cover


def _load_section(cls: Any, data: Any, path: str, prefix: str, base: Any = None) -> Any:
    where = prefix or "top level"
    if not isinstance(data, Mapping):
        raise ConfigError(f"must be a table, got {data!r}", path=path, key=where)
    hints = get_type_hints(cls)
    fmap = {f.name: f for f in fields(cls)}
    hidden = {"config", "config_overrides", "source"} if cls is Scenario else set()
    known = [n for n in fmap if n not in hidden] + (["config"] if cls is Scenario else [])
    current = base if base is not None else cls()
    changes: dict[str, Any] = {}
    for key, value in data.items():
        dotted = f"{prefix}.{key}" if prefix else key
        if cls is Scenario and key == "config":
            if not isinstance(value, Mapping):
                raise ConfigError("must be a table of quadlog config sections", path=path,
                                  key="config")
            merged = _merge(dict(current.config_overrides), value)
            changes["config_overrides"] = merged
            continue
        if key not in fmap or key in hidden:
            close = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            if key == "imu_aided":  # moved: the onboard estimator is shared with the replay
                hint = " (moved to [config.kalman] imu_aided)"
            raise ConfigError(f"unknown scenario key{hint}; known keys here: {', '.join(known)}",
                              path=path, key=dotted)
        sub_t = hints[key]
        if dataclasses.is_dataclass(sub_t) and base is not None:
            changes[key] = _load_section(sub_t, value, path, dotted, base=getattr(current, key))
        else:
            changes[key] = _coerce(value, sub_t, fmap[key].metadata, dotted, path)
    out = dataclasses.replace(current, **changes)
    if cls is Scenario:
        cfg = _build_config(out.config_overrides, path)
        if out.actuators.limits and not cfg.vehicle.motor_limits:
            cfg = cfg.replace(vehicle=dataclasses.replace(cfg.vehicle, motor_limits=True))
        out = dataclasses.replace(out, config=cfg, source=path)
        _cross_check(out, path)
    return out


def _merge(a: dict[str, Any], b: Mapping[str, Any]) -> dict[str, Any]:
    for k, v in b.items():
        if isinstance(v, Mapping) and isinstance(a.get(k), Mapping):
            a[k] = _merge(dict(a[k]), v)
        else:
            a[k] = v
    return a


def _build_config(overrides: Mapping[str, Any], path: str) -> Config:
    try:
        return config_from_dict(overrides, source=path)
    except ConfigError as err:
        key = f"config.{err.key}" if err.key else "config"
        detail = err.detail
        if err.key and detail.startswith(f"[{err.key}] "):
            detail = detail[len(err.key) + 3:]
        raise ConfigError(detail, path=path, key=key) from None


def _cross_check(sc: Scenario, path: str) -> None:
    r = sc.rates
    ctrl_ns = period_ns(r.control_hz)
    if ctrl_ns * r.control_hz != 1e9 and abs(1e9 / ctrl_ns - r.control_hz) > 1e-6 * r.control_hz:
        raise ConfigError(f"= {r.control_hz:g} Hz has no whole-nanosecond period; "
                          "pick a rate that divides 1e9 (e.g. 200, 250, 400, 500, 1000)",
                          path=path, key="rates.control_hz")
    if sc.rates.camera_hz > sc.rates.control_hz:
        raise ConfigError("must not exceed rates.control_hz", path=path, key="rates.camera_hz")


def period_ns(rate_hz: float) -> int:
    """Whole-nanosecond period of a rate [ns]."""
    return int(round(1e9 / rate_hz))


def load_scenario(path: str | Path, _chain: tuple[str, ...] = ()) -> Scenario:
    """Load and validate one scenario TOML file (any path).

    ``extends = "NAME"`` (or a path) at the top of a file starts from that scenario and applies
    this file's keys on top (tables merge key by key; ``[config.*]`` overrides merge too), so a
    variant such as "the same with the CBF off" is a three-line file. A name is looked up
    beside the file first, then like any scenario name.
    """
    p = Path(path)
    data = dict(read_toml(p))
    base_ref = data.pop("extends", None)
    name = data.get("name") or p.stem
    if base_ref is None:
        sc = _load_section(Scenario, data, str(p), "")
    else:
        if not isinstance(base_ref, str) or not base_ref:
            raise ConfigError("must be a scenario name or path", path=p, key="extends")
        local = p.parent / f"{base_ref}.toml"
        base_path = local if local.is_file() else resolve_scenario(base_ref)
        key = str(base_path.resolve())
        if key in _chain or key == str(p.resolve()):
            raise ConfigError(f"extends {base_ref!r} makes a cycle", path=p, key="extends")
        base = load_scenario(base_path, _chain + (str(p.resolve()),))
        base = base.replace(description="")
        sc = _load_section(Scenario, data, str(p), "", base=base)
    return sc.replace(name=name)


# ---------------------------------------------------------------------------------------------
# finding scenarios by name


def builtin_dir() -> Path:
    """The packaged scenario folder (quadlog/data/scenarios, shipped in wheels)."""
    return Path(str(resources.files("quadlog") / "data" / "scenarios"))


def search_dirs(cwd: Path | None = None) -> list[Path]:
    """Where names are looked up, first match wins: ./pipelines/scenarios (a user's edited
    copies), then the packaged scenarios."""
    here = Path.cwd() if cwd is None else cwd
    dirs = [here / "pipelines" / "scenarios", builtin_dir()]
    out: list[Path] = []
    for d in dirs:
        if d.is_dir() and d.resolve() not in [o.resolve() for o in out]:
            out.append(d)
    return out


def list_scenarios(cwd: Path | None = None) -> dict[str, Path]:
    """name -> file of every scenario found (first match per name wins)."""
    found: dict[str, Path] = {}
    for d in search_dirs(cwd):
        for f in sorted(d.glob("*.toml")):
            found.setdefault(f.stem, f)
    return dict(sorted(found.items()))


def resolve_scenario(name_or_path: str | Path, cwd: Path | None = None) -> Path:
    """A scenario name (see :func:`search_dirs`) or a path to a TOML file -> the file."""
    s = str(name_or_path)
    p = Path(s)
    if s.endswith(".toml") or p.exists() or "/" in s:
        if not p.is_file():
            raise ConfigError("no such scenario file", path=p)
        return p
    found = list_scenarios(cwd)
    if s in found:
        return found[s]
    close = difflib.get_close_matches(s, list(found), n=1, cutoff=0.5)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise ConfigError(f"unknown scenario {s!r}{hint}; known: {', '.join(found) or 'none'}"
                      " (or give a path to a .toml file)")


def get_scenario(name_or_path: str | Path, cwd: Path | None = None) -> Scenario:
    """Resolve and load a scenario by name or path."""
    return load_scenario(resolve_scenario(name_or_path, cwd))
