"""What a log allows (quadlog.bagio.reader.Log.state_sources / capabilities): which replay
state sources it has what for, and plain sentences about it. ``log`` is a
quadlog.bagio.reader.Log."""

from __future__ import annotations

from typing import Any


def state_sources(log: Any, target_position: bool = False) -> dict[str, dict[str, Any]]:
    """What each replay state source needs and whether this log has it:
    ``{source: {"needs": text, "ok": bool, "missing": [what]}}``.

    Attitude and body rates come from the IMU, or without one from the mocap pose's
    orientation (rates differentiated from it). ``target_position``: a fixed pad is
    configured (``[replay] target_position``), standing in for a target pose."""
    att = log.has("imu") or log.has("mocap_vehicle")
    att_txt = "attitude (IMU, or the vehicle's mocap pose)"
    cam = log.has("image") or log.has("image_compressed")
    tgt = log.has("mocap_target") or target_position
    spec = {
        "vision": ("camera images and " + att_txt,
                   [] if cam else ["camera images"]),
        "detections": ("logged tag poses (tag_pose) and " + att_txt,
                       [] if log.has("tag_pose") else ["tag_pose"]),
        "logged": ("the onboard relative state (relative_state) and " + att_txt,
                   [] if log.has("relative_state") else ["relative_state"]),
        "mocap": ("mocap poses of the vehicle and of the target (or [replay] "
                  "target_position, a fixed pad)",
                  ([] if log.has("mocap_vehicle") else ["mocap_vehicle"])
                  + ([] if tgt else ["mocap_target or [replay] target_position"])),
    }
    out: dict[str, dict[str, Any]] = {}
    for name, (needs, missing) in spec.items():
        if not att and "attitude" not in " ".join(missing):
            missing = [*missing, "imu or mocap_vehicle (attitude)"]
        out[name] = {"needs": needs, "ok": not missing, "missing": missing}
    return out

def capabilities(log: Any) -> list[str]:
    """Plain sentences about what this log allows."""
    out = []
    cam = log.has("image") or log.has("image_compressed")
    out.append("camera present: vision replay possible" if cam
               else "no camera: vision replay impossible")
    if cam and not log.has("camera_info"):
        out.append("no CameraInfo: the config's intrinsics will be used")
    if log.has("imu"):
        out.append("IMU present: attitude and rates available")
    elif log.has("mocap_vehicle"):
        out.append("no IMU: attitude from the vehicle's mocap pose, body rates "
                   "differentiated from it")
    else:
        out.append("no IMU and no vehicle pose: attitude and body rates unavailable "
                   "(replay needs them)")
    if log.has("mocap_vehicle") and log.has("mocap_target"):
        out.append("mocap present (vehicle and target): truth metrics available")
    elif log.has("mocap_vehicle"):
        out.append("mocap of the vehicle only: no relative truth (target pose missing)")
    elif log.has("truth_vehicle"):
        out.append("simulator truth present: truth metrics available")
    else:
        out.append("no mocap: truth metrics unavailable")
    if log.has("command") and log.command_convention == "normalised":
        out.append("logged commands are another controller's normalised setpoints: "
                   "compared for information only (different controller), scaled by "
                   + ("the log's hover thrust (see the notes)" if log.thrust_scale_from
                      else "[vehicle] thrust_scale_N / torque_scale_Nm"))
    else:
        out.append("logged commands present: replayed commands can be compared"
                   if log.has("command") else
                   "no logged commands: nothing to compare against")
    if log.format == "ulog" and not log.has("mocap_target"):
        out.append("no landing_target_pose: a mocap replay needs a fixed pad "
                   "([replay] target_position, in the log's NED frame)")
    if log.has("relative_state"):
        out.append("onboard relative state present: replay from the logged estimate possible")
    if log.has("tag_pose"):
        out.append("onboard tag detections present: replay from detections possible")
    return out
