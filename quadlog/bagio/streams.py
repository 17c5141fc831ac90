"""Stream dataclasses returned by ``Log.read(role)``: columnar numpy arrays in the paper's frames
(world NED-like, z down; body FRD), sorted by ``stamp_ns``.

``stamp_ns`` is the time base chosen at read time (header stamp or log time, plus the topic's
clock offset); ``log_ns`` is always the recorder's receive time; ``header_ns`` the raw header
stamp (equal to ``log_ns`` for types without one).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from quadlog.bagio.timing import StampDiagnostics


@dataclass(frozen=True)
class Stream:
    """Common part of every stream. Arrays have a leading axis N."""

    stamp_ns: np.ndarray  # (N,) int64, the chosen time base
    log_ns: np.ndarray  # (N,) int64
    header_ns: np.ndarray = field(repr=False)  # (N,) int64
    topic: str = ""
    role: str = ""
    diagnostics: StampDiagnostics | None = field(default=None, repr=False, compare=False)

    def __len__(self) -> int:
        return int(self.stamp_ns.shape[0])

    @property
    def t_s(self) -> np.ndarray:
        """Seconds since the first sample (float64)."""
        if len(self) == 0:
            return np.zeros(0)
        return (self.stamp_ns - self.stamp_ns[0]) * 1e-9

    def data_fields(self) -> list[str]:
        """Names of the per-sample array fields besides the time columns."""
        base = {"stamp_ns", "log_ns", "header_ns", "topic", "role", "diagnostics"}
        return [f.name for f in fields(self) if f.name not in base]

    def to_frame(self) -> Any:
        """A pandas DataFrame, one row per sample: the time columns, vectors as ``name_x/y/z``,
        3x3 matrices as ``name_RC`` (the trace naming of docs/INTERFACES.md)."""
        import pandas as pd

        cols: dict[str, np.ndarray] = {"stamp_ns": self.stamp_ns, "log_ns": self.log_ns,
                                       "header_ns": self.header_ns}
        for name in self.data_fields():
            a = np.asarray(getattr(self, name))
            if a.ndim == 1:
                cols[name] = a
            elif a.ndim == 2 and a.shape[1] == 3:
                for k, ax in enumerate("xyz"):
                    cols[f"{name}_{ax}"] = a[:, k]
            elif a.ndim == 2:
                for k in range(a.shape[1]):
                    cols[f"{name}_{k}"] = a[:, k]
            else:
                for r in range(a.shape[1]):
                    for c in range(a.shape[2]):
                        cols[f"{name}_{r}{c}"] = a[:, r, c]
        return pd.DataFrame(cols)

    def take(self, idx: np.ndarray) -> Any:
        """A new stream with the samples at ``idx`` (an index or boolean array)."""
        changes = {name: getattr(self, name)[idx]
                   for name in ("stamp_ns", "log_ns", "header_ns", *self.data_fields())}
        return replace(self, **changes)


@dataclass(frozen=True)
class ImuStream(Stream):
    R: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))  # body -> world
    omega: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # body rates [rad/s]
    accel: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # specific force [m/s^2]


@dataclass(frozen=True)
class PoseStream(Stream):
    p: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # [m]
    R: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    #: the velocity the pose topic carries [m/s, world], NaN where it has none: a
    #: nav_msgs/Odometry's twist.linear (world frame, as LOG_FORMAT.md's odometry), PX4's
    #: vehicle_local_position vx, vy, vz (where v_xy_valid / v_z_valid) or vehicle_odometry's
    #: velocity; all NaN for a PoseStamped
    v: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def __post_init__(self) -> None:
        n = int(np.shape(self.p)[0])
        if int(np.shape(self.v)[0]) != n:  # no velocity given: NaN, one row per sample
            object.__setattr__(self, "v", np.full((n, 3), np.nan))

    @property
    def has_velocity(self) -> bool:
        """Whether any sample carries a finite velocity."""
        return bool(np.isfinite(self.v).all(axis=1).any()) if len(self.v) else False


@dataclass(frozen=True)
class CommandStream(Stream):
    f: np.ndarray = field(default_factory=lambda: np.zeros(0))  # collective thrust [N]
    tau: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # torque FRD [N m]


@dataclass(frozen=True)
class RelStateStream(Stream):
    s: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # p - p_t, world [m]
    e_v: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # v - v_t, world [m/s]


@dataclass(frozen=True)
class VectorStream(Stream):
    v: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


@dataclass(frozen=True)
class OdomStream(Stream):
    p: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # world [m]
    v: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # world [m/s]
    R: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    omega: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # body [rad/s]


@dataclass(frozen=True)
class CameraInfoStream(Stream):
    K: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    D: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))  # first 5 plumb_bob coeffs
    width: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    height: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))


@dataclass(frozen=True)
class ImageFrame:
    """One decoded camera frame: grey uint8 (H, W)."""

    stamp_ns: int
    log_ns: int
    gray: np.ndarray
    topic: str = ""


#: role -> stream class
ROLE_STREAM = {
    "imu": ImuStream,
    "mocap_vehicle": PoseStream,
    "mocap_target": PoseStream,
    "tag_pose": PoseStream,
    "command": CommandStream,
    "relative_state": RelStateStream,
    "relative_velocity": VectorStream,
    "truth_vehicle": OdomStream,
    "truth_target": OdomStream,
    "truth_d_f": VectorStream,
    "truth_d_tau": VectorStream,
    "truth_eta_f": VectorStream,
    "truth_applied": CommandStream,  # f [N], tau [N m] FRD: what the simulated motors gave
    "rate_setpoint": VectorStream,  # body rates [rad/s], FRD
    "camera_info": CameraInfoStream,
}
