"""The roles a log's topics play: the one list.

A role is what quadlog reads a topic for (the IMU, the vehicle's motion-capture pose, the logged
command, ...). Every other list derives from this one: the ``[topics]`` keys of the config
(quadlog.config.TopicsConfig: one override per role), the ``--topic ROLE=TOPIC`` flag of every
command (quadlog.cli.options), the topic profiles and the message types each role accepts
(quadlog.bagio.profiles.ROLE_TYPES), and ``quadlog init``'s starter config. Adding a role here
adds it everywhere; a role left at its default (no override) does not enter the config hash
(quadlog.config.config_hash), so adding one changes no existing hash.
"""

from __future__ import annotations

#: role -> what it is (one line; shown by ``quadlog config show`` and the --topic help)
ROLE_DOCS: dict[str, str] = {
    "image": "camera images (sensor_msgs/Image)",
    "image_compressed": "camera images (sensor_msgs/CompressedImage)",
    "camera_info": "camera calibration (sensor_msgs/CameraInfo)",
    "imu": "attitude, body rates and specific force of the vehicle",
    "mocap_vehicle": "the vehicle's pose (motion capture, tf frame pair, odometry)",
    "mocap_target": "the landing target's pose (motion capture, tf frame pair, odometry)",
    "command": "the logged command (wrench, or another controller's normalised setpoint)",
    "relative_state": "the onboard estimate of the relative state s, e_v",
    "tag_pose": "the onboard tag detections (camera frame)",
    "relative_velocity": "the onboard relative velocity estimate",
    "truth_vehicle": "simulator truth: the vehicle's odometry",
    "truth_target": "simulator truth: the target's odometry",
    "truth_d_f": "simulator truth: the force disturbance d_f",
    "truth_d_tau": "simulator truth: the torque disturbance d_tau",
    "truth_eta_f": "simulator truth: the lumped force term eta_f",
    "truth_applied": "simulator truth: the wrench the motors produced",
    "rate_setpoint": "another controller's body-rate setpoints",
    "battery": "battery state (voltage, current, remaining charge)",
    "log_messages": "the flight's text log messages (rosout, PX4 / mavros status text)",
}

#: every role, in the order they are listed (config show, init, --topic help)
ROLES: tuple[str, ...] = tuple(ROLE_DOCS)
