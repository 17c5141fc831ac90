"""Topic profiles: which topic plays which role, and in which frames the log is written.

- ``default``: LOG_FORMAT.md (what quadlog's simulator writes), ENU world / FLU body.
- ``mavros``: a PX4/ArduPilot rig under ROS1 with mavros and vrpn_client_ros. mavros already
  publishes ROS frames (ENU / FLU "base_link"), so the conversion is the default one. IMU:
  ``/mavros/imu/data``. Mocap: ``/vrpn_client_node/<name>/pose``; a body whose name suggests the
  landing target (target, platform, pad, deck, boat, ugv, rover, car) is the target, the other
  the vehicle. Command: a WrenchStamped ``/controller/command`` (the default layout), else
  mavros' AttitudeTarget (``/mavros/setpoint_raw/target_attitude``, what the FCU reports, or
  ``/mavros/setpoint_raw/attitude``): its thrust is *normalised* in [0, 1] and scaled to N with
  ``[vehicle] thrust_scale_N`` (a motor model, flagged as an assumption); it carries body rates
  and no torque, so only the thrust is compared.
- ``px4`` also reads PX4 ULog files (quadlog.bagio.ulog, quadlog.bagio.ulog_roles):
  sensor_combined at its full rate with vehicle_attitude slerped to it (imu; vehicle_attitude
  alone without it), vehicle_mocap_odometry / vehicle_visual_odometry, else
  vehicle_local_position (mocap_vehicle: the EKF estimate, a warning), landing_target_pose
  (mocap_target), and the normalised vehicle_thrust_setpoint + vehicle_torque_setpoint or
  actuator_controls_0 (command, scaled by [vehicle] thrust_scale_N / torque_scale_Nm, or from
  the log's hover thrust where those are not set).
- ``px4``: the PX4 ROS2 bridge (uXRCE-DDS, ``/fmu/out/...``), NED / FRD, so no conversion.
  ``px4_msgs`` types are not in rosbags' bundled stores and are decoded from the log's embedded
  definitions. ``/fmu/out/vehicle_odometry`` (VehicleOdometry: position, q, velocity,
  angular_velocity) gives both the imu role (R, omega; accel NaN) and mocap_vehicle (when the
  EKF is fed by mocap this is the mocap-aided estimate); ``/fmu/out/vehicle_attitude`` is the
  imu fallback (R only). ``/fmu/out/vehicle_thrust_setpoint`` (normalised, FRD) is the
  command, compared on its thrust (the torque setpoint is a topic of its own, not joined).
  Stamps come from the messages' ``timestamp`` [us, PX4 boot clock].

Auto-detection looks at names and types: ``px4_msgs`` types or ``/fmu/`` topics mean px4;
``/mavros/`` or ``/vrpn_client_node/`` topics mean mavros; otherwise default. Roles a profile
cannot place by name are then placed by type when exactly one topic has the role's type
(e.g. the only sensor_msgs/Imu topic becomes imu), with a note.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

from quadlog.roles import ROLES

#: tf trees (ROS2 tf2_msgs, ROS1 tf2_msgs and the old tf): a pose role reads one frame pair of
#: them, named with the topic as ``/tf:PARENT>CHILD`` (the pose of CHILD in PARENT)
TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")

PROFILE_NAMES = ("default", "mavros", "px4")

_POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped",
               "nav_msgs/msg/Odometry", "px4_msgs/msg/VehicleOdometry",
               "geometry_msgs/msg/TransformStamped", *TF_TYPES)

#: types each role accepts (normalised names)
ROLE_TYPES: dict[str, tuple[str, ...]] = {
    "image": ("sensor_msgs/msg/Image",),
    "image_compressed": ("sensor_msgs/msg/CompressedImage",),
    "camera_info": ("sensor_msgs/msg/CameraInfo",),
    "imu": ("sensor_msgs/msg/Imu", "nav_msgs/msg/Odometry", "px4_msgs/msg/VehicleOdometry",
            "px4_msgs/msg/VehicleAttitude", "px4_ulog/vehicle_attitude",
            "px4_ulog/sensor_combined"),
    "mocap_vehicle": (*_POSE_TYPES, "px4_ulog/vehicle_mocap_odometry",
                      "px4_ulog/vehicle_visual_odometry", "px4_ulog/vehicle_local_position",
                      "px4_ulog/vehicle_odometry"),
    "mocap_target": (*_POSE_TYPES, "px4_ulog/landing_target_pose"),
    # f [N], tau [N m]; or normalised (mavros AttitudeTarget thrust in [0, 1]; PX4's thrust /
    # torque setpoints, actuator_controls_0), scaled with [vehicle] thrust_scale_N and
    # torque_scale_Nm by the reader
    "command": ("geometry_msgs/msg/WrenchStamped", "mavros_msgs/msg/AttitudeTarget",
                "px4_ulog/vehicle_thrust_setpoint", "px4_ulog/actuator_controls_0",
                "px4_msgs/msg/VehicleThrustSetpoint"),
    "relative_state": ("nav_msgs/msg/Odometry",),
    "tag_pose": ("geometry_msgs/msg/PoseStamped",),
    "relative_velocity": ("geometry_msgs/msg/TwistStamped", "geometry_msgs/msg/Vector3Stamped"),
    "truth_vehicle": ("nav_msgs/msg/Odometry",),
    "truth_target": ("nav_msgs/msg/Odometry",),
    "truth_d_f": ("geometry_msgs/msg/Vector3Stamped",),
    "truth_d_tau": ("geometry_msgs/msg/Vector3Stamped",),
    "truth_eta_f": ("geometry_msgs/msg/Vector3Stamped",),
    # the wrench the simulator's motors produced (after the mixer's limits), ENU/FLU always
    "truth_applied": ("geometry_msgs/msg/WrenchStamped",),
    # body-rate setpoints of another controller (what it carries besides the thrust):
    # compared with the replayed stack's desired rate Omega_d (26), informative
    "rate_setpoint": ("mavros_msgs/msg/AttitudeTarget", "px4_ulog/vehicle_rates_setpoint",
                      "geometry_msgs/msg/Vector3Stamped"),
    "battery": ("sensor_msgs/msg/BatteryState", "px4_ulog/battery_status",
                "px4_msgs/msg/BatteryStatus"),
    "log_messages": ("rosgraph_msgs/msg/Log", "rcl_interfaces/msg/Log",
                     "mavros_msgs/msg/StatusText", "px4_msgs/msg/LogMessage"),
}

#: roles placed by type when a profile's names are absent and the type is unique in the log
BY_TYPE_ROLES = ("image", "image_compressed", "camera_info", "imu", "command")

DEFAULT_TOPICS: dict[str, tuple[str, ...]] = {
    "image": ("/camera/image_raw",),
    "image_compressed": ("/camera/image_raw/compressed",),
    "camera_info": ("/camera/camera_info",),
    "imu": ("/imu/data",),
    "mocap_vehicle": ("/mocap/quadrotor/pose",),
    "mocap_target": ("/mocap/target/pose",),
    "command": ("/controller/command",),
    "relative_state": ("/estimator/relative_state",),
    "tag_pose": ("/vision/tag_pose",),
    "relative_velocity": ("/vision/relative_velocity",),
    "truth_vehicle": ("/sim/vehicle/odom",),
    "truth_target": ("/sim/target/odom",),
    "truth_d_f": ("/sim/disturbance/force",),
    "truth_d_tau": ("/sim/disturbance/torque",),
    "truth_eta_f": ("/sim/eta_f",),
    "truth_applied": ("/sim/actuator/wrench",),
    "rate_setpoint": (),
    "battery": (),
    "log_messages": (),
}

_TARGET_WORDS = re.compile(r"target|platform|pad|deck|boat|ship|ugv|rover|car|landing", re.I)


def is_target_name(topic: str) -> bool:
    """Whether a topic's name suggests the landing target (target, platform, pad, deck, ...)."""
    return bool(_TARGET_WORDS.search(topic))


@dataclass(frozen=True)
class Profile:
    name: str
    frames: str  # "enu_flu" | "ned_frd"
    topics: dict[str, tuple[str, ...]] = field(default_factory=dict)  # role -> candidates
    notes: dict[str, str] = field(default_factory=dict)  # role -> why it is absent/how mapped


def _mavros() -> Profile:
    t = dict(DEFAULT_TOPICS)
    t.update({
        "image": ("/camera/image_raw", "/usb_cam/image_raw", "/camera/color/image_raw"),
        "image_compressed": ("/camera/image_raw/compressed", "/usb_cam/image_raw/compressed"),
        "camera_info": ("/camera/camera_info", "/usb_cam/camera_info",
                        "/camera/color/camera_info"),
        "imu": ("/mavros/imu/data", "/imu/data"),
        "mocap_vehicle": (),  # from /vrpn_client_node/<name>/pose, see resolve()
        "mocap_target": (),
        "command": ("/controller/command", "/mavros/setpoint_raw/target_attitude",
                    "/mavros/setpoint_raw/attitude"),
        "rate_setpoint": ("/mavros/setpoint_raw/target_attitude",
                          "/mavros/setpoint_raw/attitude"),
    })
    notes = {"command": "no command topic (/controller/command WrenchStamped, or mavros' "
                        "AttitudeTarget on /mavros/setpoint_raw/target_attitude)"}
    return Profile("mavros", "enu_flu", t, notes)


def _px4() -> Profile:
    t: dict[str, tuple[str, ...]] = {r: () for r in ROLES}
    t.update({
        "image": ("/camera/image_raw", "/camera"),
        "image_compressed": ("/camera/image_raw/compressed",),
        "camera_info": ("/camera/camera_info", "/camera_info"),
        "imu": ("/fmu/out/vehicle_odometry", "/fmu/out/vehicle_attitude", "sensor_combined",
                "vehicle_attitude"),
        "mocap_vehicle": ("/fmu/out/vehicle_odometry", "/fmu/in/vehicle_visual_odometry",
                          "/fmu/in/vehicle_mocap_odometry", "vehicle_mocap_odometry",
                          "vehicle_visual_odometry", "vehicle_local_position"),
        "mocap_target": ("landing_target_pose",),
        "command": ("vehicle_thrust_setpoint", "actuator_controls_0",
                    "/fmu/out/vehicle_thrust_setpoint"),
        "rate_setpoint": ("vehicle_rates_setpoint",),
        "tag_pose": ("/vision/tag_pose",),
        "relative_state": ("/estimator/relative_state",),
    })
    notes = {"command": "no thrust setpoint (ULog vehicle_thrust_setpoint or "
                        "actuator_controls_0, the bridge's /fmu/out/vehicle_thrust_setpoint)"}
    return Profile("px4", "ned_frd", t, notes)


PROFILES: dict[str, Profile] = {
    "default": Profile("default", "enu_flu", dict(DEFAULT_TOPICS)),
    "mavros": _mavros(),
    "px4": _px4(),
}


def detect_profile(topic_types: dict[str, str]) -> str:
    """Choose a profile name from the log's {topic: normalised type}."""
    if any(t.startswith(("px4_msgs/", "px4_ulog/")) for t in topic_types.values()) or any(
            n.startswith("/fmu/") for n in topic_types):
        return "px4"
    if any(n.startswith(("/mavros/", "/vrpn_client_node/")) for n in topic_types):
        return "mavros"
    return "default"


def match_topic(name: str, topic_types: dict[str, str]) -> str | None:
    """The log's topic that ``name`` means: itself, or with/without its leading slash (as ROS
    tools resolve a relative name in the root namespace); None when absent."""
    if name in topic_types:
        return name
    alt = name[1:] if name.startswith("/") else "/" + name
    if alt in topic_types:
        return alt
    # a PX4 ULog topic logged in several instances is one topic per instance (name.N): the
    # bare name means instance 0
    return name + ".0" if name + ".0" in topic_types else None


def topics_of_types(topic_types: dict[str, str], types: tuple[str, ...]) -> list[str]:
    return sorted(n for n, t in topic_types.items() if t in types)


class MappingError(ValueError):
    """A role mapped (by config or flag) to a topic that is absent or of the wrong type."""


def split_frame_pair(value: str) -> tuple[str, tuple[str, str] | None]:
    """``"/tf:world>base_link"`` -> ``("/tf", ("world", "base_link"))``; a plain topic ->
    ``(topic, None)``. (ROS names hold no ``:``.) Raises MappingError on a malformed pair."""
    topic, sep, pair = value.partition(":")
    if not sep:
        return value, None
    parent, gt, child = pair.partition(">")
    parent, child = parent.strip().strip("/"), child.strip().strip("/")
    if not gt or not parent or not child:
        raise MappingError(f"{value!r}: a tf frame pair is written TOPIC:PARENT>CHILD, e.g. "
                           "/tf:world>base_link (the pose of CHILD in PARENT)")
    return topic.strip(), (parent, child)


def resolve(profile: Profile, topic_types: dict[str, str],
            overrides: dict[str, str] | None = None, *,
            origins: dict[str, str] | None = None, strict: bool = False,
            why: dict[str, str] | None = None,
            frame_pairs: dict[str, tuple[str, str]] | None = None
            ) -> tuple[dict[str, str], list[str]]:
    """Map roles to topics present in the log. Returns (role -> topic, notes).

    Order: explicit overrides (must exist and have an accepted type; a name without its leading
    slash matches too), the profile's candidate names, the mavros vrpn rule, then by unique type
    for BY_TYPE_ROLES.

    ``origins``: role -> where its override came from (a config file, ``--topic``), used in the
    messages. ``strict``: a bad override raises :class:`MappingError` naming the role, the
    topic and the log's topics of an accepted type (else it is a note, as before). ``why``: a
    dict filled with role -> how the role was resolved (``config FILE``, ``--topic``,
    ``profile NAME``, ``type``). ``frame_pairs``: a dict filled with role -> (parent, child)
    for a role mapped to a tf topic as ``TOPIC:PARENT>CHILD`` (a tf topic needs its pair).
    """
    roles: dict[str, str] = {}
    notes: list[str] = []
    why = why if why is not None else {}
    origins = origins or {}
    overrides = {k: v for k, v in (overrides or {}).items() if v}
    used: set[str] = set()
    frame_pairs = frame_pairs if frame_pairs is not None else {}
    for role, value in overrides.items():
        src = origins.get(role, "config")
        src_text = src if src.startswith("--") else f"[topics] {role} in {src}" \
            if src != "config" else f"[topics] {role}"
        try:
            topic, pair = split_frame_pair(value)
        except MappingError as err:
            if strict:
                raise MappingError(f"role {role} ({src_text}): {err}") from None
            notes.append(f"role {role} ({src_text}): {err}")
            continue
        found = match_topic(topic, topic_types)
        accepted = ROLE_TYPES[role]
        is_tf = found is not None and topic_types[found] in TF_TYPES
        if found is not None and topic_types[found] in accepted and is_tf != (pair is not None):
            msg = (f"role {role}: topic {found} ({src_text}) is a tf tree "
                   f"({topic_types[found]}): name the frame pair, {found}:PARENT>CHILD (e.g. "
                   f"{found}:world>base_link, the pose of CHILD in PARENT)" if is_tf else
                   f"role {role}: {value!r} ({src_text}) names a tf frame pair, but {found} is a"
                   f" {topic_types[found]}, not a tf tree ({' or '.join(TF_TYPES)})")
            if strict:
                raise MappingError(msg)
            notes.append(msg)
            continue
        if found is None or topic_types[found] not in accepted:
            alts = topics_of_types(topic_types, accepted)
            have = (f"topics of type {' or '.join(accepted)} in the log: {', '.join(alts)}"
                    if alts else f"the log has no topic of type {' or '.join(accepted)}")
            if found is None:
                msg = f"role {role}: topic {topic} ({src_text}) is not in the log; {have}"
            else:
                msg = (f"role {role}: topic {found} ({src_text}) has type {topic_types[found]},"
                       f" expected {' or '.join(accepted)}; {have}")
            if strict:
                raise MappingError(msg)
            notes.append(msg)
            continue
        roles[role] = found
        if pair is not None:
            frame_pairs[role] = pair
        used.add(found)
        why[role] = src if src.startswith("--") else f"config {src}" if src != "config" \
            else "config"
    for role in ROLES:
        if role in roles or role in overrides:
            continue
        for cand in profile.topics.get(role, ()):
            found = match_topic(cand, topic_types) if not cand.startswith("/") else (
                cand if cand in topic_types else None)
            if found is not None and topic_types[found] in ROLE_TYPES[role]:
                roles[role] = found
                used.add(found)
                why[role] = f"profile {profile.name}"
                break
    if profile.name == "mavros":
        poses = sorted(n for n, t in topic_types.items()
                       if re.fullmatch(r"/vrpn_client_node/[^/]+/pose", n)
                       and t in ROLE_TYPES["mocap_vehicle"])
        targets = [n for n in poses if _TARGET_WORDS.search(n.split("/")[2])]
        vehicles = [n for n in poses if n not in targets]
        if "mocap_target" not in roles and targets:
            roles["mocap_target"] = targets[0]
            used.add(targets[0])
            why["mocap_target"] = "profile mavros (vrpn body name)"
        if "mocap_vehicle" not in roles and vehicles:
            roles["mocap_vehicle"] = vehicles[0]
            used.add(vehicles[0])
            why["mocap_vehicle"] = "profile mavros (vrpn body name)"
            if len(vehicles) > 1:
                notes.append(f"mocap_vehicle: several vrpn bodies ({', '.join(vehicles)});"
                             f" using {vehicles[0]} (set [topics] mocap_vehicle or --topic "
                             "mocap_vehicle=TOPIC to choose)")
    for role in BY_TYPE_ROLES:
        if role in roles or role in overrides:
            continue
        cands = [n for n, t in topic_types.items()
                 if t == ROLE_TYPES[role][0] and n not in used]
        if len(cands) == 1:
            roles[role] = cands[0]
            used.add(cands[0])
            why[role] = f"guessed from the message type {ROLE_TYPES[role][0]}"
            notes.append(f"role {role} mapped by type to {cands[0]} ({ROLE_TYPES[role][0]})")
    return roles, notes
