"""The replay's inputs: which state source a log allows, the streams read in one pass, the
step grid (command stamps or a fixed rate) and the state source built over them."""

from __future__ import annotations

import collections
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from quadlog._heap import trim_heap
from quadlog._spill import allocator
from quadlog.config import Config
from quadlog.errors import MissingTopicError, UsageError, lost_to_damage
from quadlog.replay import sources as src
from quadlog.replay.truth import MOCAP_DIFF_WINDOW_S, _stamps

DEFAULT_RATE_HZ = 200.0


def available_sources(roles: dict[str, str], target_position: bool = False) -> list[str]:
    """State sources the log's roles allow, in the order ``auto`` prefers them. Each needs an
    attitude too: the IMU, or the vehicle's pose (``has_attitude``). ``target_position``: a
    fixed pad is configured ([replay] target_position), standing in for the target's pose."""
    out: list[str] = []
    if not has_attitude(roles):
        return out
    if "image" in roles or "image_compressed" in roles:
        out.append("vision")
    if "relative_state" in roles:
        out.append("logged")
    if "tag_pose" in roles:
        out.append("detections")
    if "mocap_vehicle" in roles and ("mocap_target" in roles or target_position):
        out.append("mocap")
    return out


def has_attitude(roles: dict[str, str]) -> bool:
    """The replay needs R and Omega: from the IMU, or without one from the vehicle's pose."""
    return "imu" in roles or "mocap_vehicle" in roles


def fixed_target(cfg: Config) -> bool:
    """A fixed landing pad was configured: ``[replay] target_position`` set by the user."""
    return cfg.origin("replay", "target_position") is not None


def choose_source(requested: str, roles: dict[str, str], log_path: str,
                  target_position: bool = False, flown: str | None = None) -> str:
    """Resolve ``auto`` and check the requested source against the log's topics.

    ``auto`` picks by the estimator the flight ran (``flown``, /sim/estimator:
    quadlog.replay.configs.flown_estimator) before looking at what the log has: a flight on
    ``noisy_truth`` replays its logged estimate (vision on its frames is another estimator, so
    its commands cannot match), one on ``vision`` its frames; else vision when images exist,
    then logged, detections, mocap."""
    if not has_attitude(roles):
        raise MissingTopicError(
            "replay needs the attitude and body rates: an IMU (role imu), or the vehicle's pose "
            "(role mocap_vehicle, whose orientation then stands in); the log has neither (map "
            "one with --topic imu=TOPIC or --topic mocap_vehicle=TOPIC)", path=log_path)
    avail = available_sources(roles, target_position)
    if requested in ("auto", "", None):
        if not avail:
            raise MissingTopicError(
                "no state source: the log has no images, relative_state, tag_pose or mocap of "
                "both vehicle and target (or a fixed pad, [replay] target_position)",
                path=log_path)
        if flown == "noisy_truth" and "logged" in avail:
            return "logged"
        if flown == "vision" and "vision" in avail:
            return "vision"
        return avail[0]
    if requested not in src.SOURCES:
        raise UsageError(f"unknown state source {requested!r}; choose one of "
                         + ", ".join(src.SOURCES))
    if requested not in avail:
        need = {"vision": "camera images (role image or image_compressed)",
                "logged": "the onboard estimate (role relative_state)",
                "detections": "tag poses (role tag_pose)",
                "mocap": "mocap poses of the vehicle and of the target (roles mocap_vehicle "
                         "and mocap_target), or the vehicle's and a fixed pad ([replay] "
                         "target_position)"}[requested]
        have = ", ".join(avail) if avail else "none"
        missing = [r for r in {"vision": ["image"], "logged": ["relative_state"],
                               "detections": ["tag_pose"],
                               "mocap": ["mocap_vehicle", "mocap_target"]}[requested]
                   if r not in roles]
        hint = (f" (map {' and '.join(missing)} with --topic ROLE=TOPIC, or see quadlog info)"
                if missing else "")
        raise MissingTopicError(f"state source {requested!r} needs {need}, which the log does "
                                f"not have{hint}; available state sources: {have}",
                                path=log_path)
    return requested


class _Streams:
    """The scalar streams one replay uses, read together in ONE pass over the log
    (``Log.read_many``: a log's chunks mix topics, so each per-role read decompressed and
    CRC-checked the whole file again). ``read(role, stamps)`` answers like ``Log.read``.

    ``essential`` roles (IMU, commands, the state source's) fail the replay as ``Log.read``
    would; ``optional`` ones (truth) must not: if the joint read fails, the essential roles
    are read together and the optional ones later one by one (their errors then reach the
    caller's handling, as before). Logs without ``read_many`` (test fakes) read per role."""

    def __init__(self, log: Any, which: str, essential: list[str], optional: list[str],
                 spill: Any = None) -> None:
        self.log, self.which, self.spill = log, which, spill
        self._got: dict[str, Any] = {}
        #: for report.html: the raw IMU's spectra and a decimated copy (quadlog.report.spectra),
        #: the vehicle's motor allocation, the camera frames at key moments
        self.report_extras: dict[str, Any] = {}
        many = getattr(log, "read_many", None)
        if many is None:
            return
        kw = {} if spill is None else {"spill": spill}
        try:
            self._got = many([*essential, *optional], stamps=which, missing="skip", **kw)
        except Exception:  # noqa: BLE001 - an optional stream's error is handled where it is used
            self._got = many(essential, stamps=which, missing="skip", **kw)

    def read(self, role: str, stamps: str | None = None) -> Any:
        got = self._got.get(role)
        if got is not None and (stamps is None or stamps == self.which):
            return got
        return self.log.read(role, stamps=stamps or self.which)

    def alloc(self, shape: Any, dtype: Any = np.float64) -> np.ndarray:
        """An array for a stream-length result: file-backed like the streams when they are."""
        return allocator(self.spill)(shape, dtype)

    def release(self, *roles: str) -> None:
        """Forget streams no longer needed (memory)."""
        for r in roles:
            self._got.pop(r, None)


def _stream_roles(source_name: str, roles: dict[str, str], cfg: Config
                  ) -> tuple[list[str], list[str]]:
    """(essential, optional) roles a replay on ``source_name`` reads (see _Streams)."""
    # without an IMU the vehicle's pose gives the attitude (src.attitude_from_pose)
    ess = (["imu"] if "imu" in roles else ["mocap_vehicle"]) + (
        ["command"] if "command" in roles else [])
    ess += {"logged": ["relative_state"],
            "mocap": ["mocap_vehicle"] + (["mocap_target"] if "mocap_target" in roles else []),
            "detections": ["tag_pose"]}.get(source_name, [])
    ess = list(dict.fromkeys(ess))
    if source_name in ("detections", "vision") and cfg.kalman.fuse_velocity \
            and "relative_velocity" in roles:
        ess.append("relative_velocity")
    if "truth_vehicle" in roles and "truth_target" in roles:
        opt = ["truth_vehicle", "truth_target"]
    elif "mocap_vehicle" in roles and "mocap_target" in roles:
        opt = ["mocap_vehicle", "mocap_target"]
    else:
        opt = []
    if "truth_eta_f" in roles:
        opt.append("truth_eta_f")
    from quadlog.replay.clock import fit_roles

    opt += [r for r in fit_roles(roles) if r not in opt]  # the mocap clock fit's
    return ess, [r for r in opt if r not in ess]


def _early_pipeline(log: Any, cfg: Config, which: str) -> Any:
    """The vision source's detection pipeline, started with its first frames in flight; None
    when the frames are not the encoded ones (raw images: built later, as before)."""
    if _encoded_frames(log, cfg, which) is None:
        return None
    camera = _camera(log, cfg)
    pipe = src.DetectionPipeline(_encoded_frames(log, cfg, which), cfg.vision, camera,
                                 workers=0, window=VISION_WINDOW, poses=True)
    pipe.prefetch(lambda: _encoded_frames(log, cfg, which))
    return pipe


def _camera(log: Any, cfg: Config) -> Any:
    """The log's camera model; the reader's fallback warning (no valid CameraInfo) reaches the
    summary through the log's warnings, and is not printed raw on stderr as well."""
    import warnings as _w

    with _w.catch_warnings():
        _w.simplefilter("ignore", UserWarning)
        return log.camera_model(cfg)


#: frames in flight in the vision replay: JPEG frames are small (~50 kB), and a deep window
#: lets the workers run ahead through the replay's setup and the consumer's bursts
VISION_WINDOW = 128


def _setup(log: Any, log_path: Path, cfg: Config, which: str, source_name: str,
           roles: dict[str, str], rate_hz: float | None, warnings: list[str],
           skipped: collections.Counter, stack_factory: Any, early: Any,
           streams: _Streams, *, report: bool = True) -> tuple:
    """The IMU, the step grid, the state source and the stack. ``report``: compute what only
    report.html uses (the raw IMU's spectra: 12 % of a 60 s in-memory replay's time)."""
    if "imu" in roles:
        imu = streams.read("imu")
        imu_ns, imu_R, imu_w, imu_acc, ooo = src.sorted_stream(_stamps(imu, which), imu.R,
                                                                imu.omega, imu.accel)
        if imu_ns.size == 0:
            raise MissingTopicError(lost_to_damage(
                "the IMU topic has no messages", getattr(log, "warnings", [])),
                path=str(log_path))
        skipped["imu_out_of_order"] += ooo
        # a sample whose orientation is unusable (a zero or NaN quaternion gives a NaN R) is
        # dropped on its own: the previous sample is held (ZOH), and the onboard estimator never
        # sees it (it stopped the replay: "predict: accel must be finite")
        bad = ~np.isfinite(imu_R.reshape(len(imu_R), -1)).all(axis=1)
        om_bad = ~np.isfinite(imu_w).all(axis=1)
        if om_bad.any() and not om_bad.all():  # a stream without rates (pose) keeps them NaN
            bad |= om_bad
        n_bad = int(bad.sum())
        if n_bad and n_bad < len(bad):
            keep = ~bad
            imu_ns, imu_R, imu_w, imu_acc = imu_ns[keep], imu_R[keep], imu_w[keep], imu_acc[keep]
            skipped["imu_bad_samples"] += n_bad
            warnings.append(f"{n_bad} IMU samples with a zero or non-finite orientation quaternion "
                            "or body rate dropped: the sample before each is held")
        del bad, om_bad
        # the pages of the file-backed IMU arrays the checks read, and their temporaries (a
        # 60 min log's IMU is 180 MB: held until the trim below, they were its memory peak)
        trim_heap()
    else:
        # no IMU: the vehicle pose's orientation, and rates differentiated from it
        pv = streams.read("mocap_vehicle")
        pv_ns = _stamps(pv, which)
        # a gap is longer than the time-jump limit and than 3 pose intervals (a 5 Hz pose is
        # not one gap after another)
        imu_ns, imu_R, imu_w, imu_acc, notes = src.attitude_from_pose(
            pv_ns, pv.R, max(cfg.replay.max_dt_s, 3.0 * src.median_interval_s(pv_ns)))
        if imu_ns.size == 0:
            raise MissingTopicError(lost_to_damage(
                "the vehicle pose topic has no messages", getattr(log, "warnings", [])),
                path=str(log_path))
        warnings.append(f"no IMU: attitude from the vehicle pose ({roles['mocap_vehicle']}), "
                        "body rates differentiated from it (log(R_k^T R_k+1) / dt), no "
                        "specific force")
        warnings.extend(notes)
        if cfg.kalman.imu_aided:
            import dataclasses

            cfg = cfg.replace(kalman=dataclasses.replace(cfg.kalman, imu_aided=False))
            warnings.append("[kalman] imu_aided ignored: without an IMU there is no specific "
                            "force to predict with (the paper's filter of Remark 1 runs)")
    try:  # vibration spectra from the raw IMU at its own rate (the per-step samples alias)
        from quadlog.report.spectra import imu_extras

        streams.report_extras = (imu_extras(imu_ns, imu_acc, imu_w) if "imu" in roles and report
                                 else {})
        from quadlog.sim.plant import QuadXMixer  # motor thrusts for the report, one mixer

        mixer = QuadXMixer(cfg.vehicle)
        streams.report_extras["mixer"] = {"allocation": mixer.A_inv,
                                          "motor_thrust_min": mixer.t_min,
                                          "motor_thrust_max": mixer.t_max}
    except Exception as err:  # noqa: BLE001 - the report's extras must not stop a replay
        warnings.append(f"IMU spectra not computed: {type(err).__name__}: {err}")
    from quadlog.report.logrecords import log_records  # the log's messages and battery

    streams.report_extras.update(log_records(log, roles))
    _report_pose_gaps(log, roles, streams, which, warnings)

    # ---- the step grid: the command stamps, or a fixed rate
    cmd = None
    f_log = tau_log = grid_log = None
    if "command" in roles:
        cmd = streams.read("command")
        if len(cmd.stamp_ns) == 0:
            cmd = None
    if cmd is not None:
        c_ns, c_f, c_tau, c_log, ooo = src.sorted_stream(_stamps(cmd, which), cmd.f, cmd.tau,
                                                         np.asarray(cmd.log_ns, dtype=np.int64))
        skipped["command_out_of_order"] += ooo
        keep = np.concatenate([[True], np.diff(c_ns) > 0])
        n_dup = int((~keep).sum())
        skipped["duplicate_stamps"] += n_dup
        grid, f_log, tau_log, grid_log = ((c_ns, c_f, c_tau, c_log) if n_dup == 0 else
                                          (c_ns[keep], c_f[keep], c_tau[keep], c_log[keep]))
        del keep
        # a log that carries no torque at all (mavros AttitudeTarget: thrust and body rates)
        # is compared on its thrust: its NaN torque is not a NaN command
        tau_ok = (np.all(np.isfinite(tau_log), axis=1) if np.isfinite(tau_log).any()
                  else np.ones(len(f_log), dtype=bool))
        nan_cmd = int(np.sum(~(np.isfinite(f_log) & tau_ok)))
        if nan_cmd:
            skipped["nan_commands"] += nan_cmd
            warnings.append(f"{nan_cmd} logged commands are NaN: left out of the comparison")
        if rate_hz:
            warnings.append(f"--rate {rate_hz:g} ignored: the log has commands, the replay runs "
                            "on their stamps")
        rate_used = None
    else:
        rate_used = float(rate_hz or cfg.replay.rate_hz or DEFAULT_RATE_HZ)
        warnings.append("the log has no commands (role command): no command comparison; "
                        f"replayed at a fixed {rate_used:g} Hz")
        period = int(round(1e9 / rate_used))
        start = int(imu_ns[0])
        end = int(imu_ns[-1])
        grid = np.arange(start, end + 1, period, dtype=np.int64)
        grid_log = grid

    # ---- the state source
    source = _make_source(source_name, log, cfg, which, imu_ns, imu_R, imu_acc, grid, warnings,
                          early, streams)
    streams.release("imu", "command", "relative_state", "tag_pose", "relative_velocity")
    trim_heap()  # what the read pass freed (decompressed chunks, record buffers)
    try:
        StackCls = stack_factory
        if StackCls is None:
            from quadlog.controllers.stack import ControllerStack as StackCls
        stack = StackCls(cfg)
    except BaseException:
        source.close()
        raise
    return imu_ns, imu_R, imu_w, grid, f_log, tau_log, grid_log, rate_used, source, stack


def _make_source(name: str, log: Any, cfg: Config, which: str, imu_ns: np.ndarray,
                 imu_R: np.ndarray, imu_acc: np.ndarray, grid: np.ndarray,
                 warnings: list[str], early: Any = None, streams: Any = None) -> Any:
    reads = streams if streams is not None else log  # .read(role, stamps=...)
    stale = cfg.kalman.stale_after_s
    if name == "logged":
        rs = reads.read("relative_state", stamps=which)
        return src.ZohSource("logged", _stamps(rs, which), rs.s, rs.e_v, stale)
    if name == "mocap":
        pv = reads.read("mocap_vehicle", stamps=which)
        drop: collections.Counter = collections.Counter()
        if "mocap_target" in log.roles:
            pt = reads.read("mocap_target", stamps=which)
            t_ns, t_p = _stamps(pt, which), pt.p
        else:  # a fixed pad, in the log's world frame converted like the poses
            t_ns = np.zeros(1, dtype=np.int64)
            t_p = pad_position(log, cfg)[None, :]
            warnings.append(f"no target pose: the target is the fixed pad [replay] "
                            f"target_position = {list(cfg.replay.target_position)} (log world "
                            f"frame), [{', '.join(f'{x:g}' for x in t_p[0])}] m in the paper's")
        ns, s, e_v = src.mocap_relative(_stamps(pv, which), pv.p, t_ns, t_p,
                                        MOCAP_DIFF_WINDOW_S, dropped=drop)
        for k, who in (("mocap_vehicle_nonfinite", "vehicle"),
                       ("mocap_target_nonfinite", "target")):
            if drop[k]:
                warnings.append(f"{drop[k]} mocap samples of the {who} with a non-finite "
                                "position (NaN/Inf) dropped one by one; the filtered derivative "
                                "e_v restarts after each")
        if ns.size == 0:
            raise MissingTopicError(lost_to_damage(
                "no mocap sample of both vehicle and target has a finite position",
                getattr(log, "warnings", [])))
        return src.ZohSource("mocap", ns, s, e_v, stale)
    # detections / vision: the onboard estimator pipeline, the simulator's own code
    from quadlog.estimation.onboard import ImuHistory, OnboardEstimator, make_pose

    imu = ImuHistory.from_arrays(imu_ns, imu_R, imu_acc,
                                 alloc=getattr(streams, "alloc", np.empty))
    flow = None
    if cfg.kalman.fuse_velocity and "relative_velocity" in log.roles:
        rv = reads.read("relative_velocity", stamps=which)
        flow = (_stamps(rv, which), rv.v)
    if name == "detections":
        tp = reads.read("tag_pose", stamps=which)
        tp_ns, tp_p = _stamps(tp, which), np.asarray(tp.p, dtype=float)
        ok = np.isfinite(tp_p).all(axis=1)
        if not ok.all():  # a non-finite tag position is skipped and counted, not fused
            warnings.append(f"{int((~ok).sum())} tag poses with a non-finite position "
                            "skipped")
            tp_ns, tp_p = np.asarray(tp_ns)[ok], tp_p[ok]
        if cfg.camera.info_file:  # a Kalibr camchain's mounting applies to the logged poses
            from quadlog.bagio.calibration import read_camera_info

            cfg = _with_mounting(cfg, read_camera_info(cfg.camera.info_file)[0], warnings)
        est = OnboardEstimator.from_config(cfg, imu, keep_fixes=False)
        warnings.append("detection rate and dropouts need the images (state source vision)")
        return src.OnboardSource(name, est, src.tag_pose_frames(tp_ns, tp_p), flow,
                                 tag_poses=True)
    from quadlog.vision import estimate_pose

    if early is not None:
        pipe, camera = early, early.camera
    else:
        camera = _camera(log, cfg)
        frames = _encoded_frames(log, cfg, which)
        if frames is None:
            frames = log.iter_images(stamps=which)
        pipe = src.DetectionPipeline(frames, cfg.vision, camera, workers=0, poses=True)
    # the target's pose comes solved from the detection workers (the estimator's own choice
    # and make_pose(estimate_pose), bit-identical), so the control loop's process does not
    # spend its time on it; any other detection is solved here by the same function
    cfg = _with_mounting(cfg, camera, warnings)
    # where the intrinsics came from, when not the log's CameraInfo (a file, the user's
    # [camera]): the reader's note, in the summary
    warnings.extend(n for n in getattr(log, "notes", []) if n.startswith("camera ")
                    and n not in warnings)
    est = OnboardEstimator.from_config(
        cfg, imu, pose=pipe.pose_callable(make_pose(estimate_pose, camera, cfg.vision)),
        keep_fixes=False)
    source = src.OnboardSource(name, est, iter(pipe), flow, closer=pipe.close)
    source.warnings = pipe.warnings  # the pipeline's warnings surface through the source
    source.pipeline = pipe  # its skipped frames are counted after the loop
    return source


@dataclass
class _EncodedFrame:
    stamp_ns: int
    log_ns: int
    gray: bytes  # JPEG/PNG bytes: the detection workers decode them


def _encoded_frames(log: Any, cfg: Config, which: str) -> Any:
    """CompressedImage frames as their encoded bytes, so that the detection workers decode them
    instead of the replaying process (it has the control loop to run). None when the log's
    images are raw, or when a clock offset applies to them (the reader's iter_images handles
    that case)."""
    roles = log.roles
    if "image" in roles or "image_compressed" not in roles or cfg.topics.clock_offsets_s:
        return None
    if not hasattr(log, "iter_messages"):
        return None
    topic = roles["image_compressed"]

    def gen() -> Any:
        for t, m in log.iter_messages(topic):
            st = m.header.stamp
            hdr = int(st.sec) * 1_000_000_000 + int(getattr(st, "nanosec", getattr(st, "nsec", 0)))
            data = m.data.tobytes() if hasattr(m.data, "tobytes") else bytes(m.data)
            yield _EncodedFrame(hdr if which == "header" else int(t), int(t), data)

    return gen()


def _with_mounting(cfg: Config, camera: Any, warnings: list[str]) -> Config:
    """``cfg`` with the camera mounting of the calibration (a Kalibr camchain's T_cam_imu),
    when it gives one; else ``cfg``."""
    R, t = getattr(camera, "R_C_B", None), getattr(camera, "t_C_B", None)
    if R is None or t is None:
        return cfg
    import dataclasses

    Rm = [[float(x) for x in r] for r in np.asarray(R, dtype=float)]
    tv = [float(x) for x in np.asarray(t, dtype=float)]
    cam = dataclasses.replace(
        cfg.camera, R_C_B=((Rm[0][0], Rm[0][1], Rm[0][2]), (Rm[1][0], Rm[1][1], Rm[1][2]),
                           (Rm[2][0], Rm[2][1], Rm[2][2])), t_C_B=(tv[0], tv[1], tv[2]))
    warnings.append("camera mounting (R_C_B, t_C_B) from the calibration file's T_cam_imu, "
                    "not [camera]")
    return cfg.replace(camera=cam)


def pad_position(log: Any, cfg: Config) -> np.ndarray:
    """[replay] target_position (the log's world frame) in the paper's world frame."""
    p = np.array(cfg.replay.target_position, dtype=float)
    if getattr(log, "frames", "enu_flu") == "enu_flu":
        from quadlog.geometry import so3

        return np.asarray(so3.enu_to_ned(p), dtype=float)
    return p


def _report_pose_gaps(log: Any, roles: dict[str, str], streams: Any, which: str,
                      warnings: list[str]) -> None:
    """Gaps and jumps of the pose streams the replay uses, as warnings (the state is held,
    zero-order, across a gap)."""
    for role in ("mocap_vehicle", "mocap_target"):
        got = getattr(streams, "_got", {}).get(role)
        if got is None or len(got) < 3:
            continue
        n, longest = src.pose_gaps(_stamps(got, which))
        diag = getattr(got, "diagnostics", None)
        jumps = int(getattr(diag, "jumps", 0) or 0)
        if n or jumps:
            rate = 1.0 / max(src.median_interval_s(_stamps(got, which)), 1e-9)
            warnings.append(f"{role} ({roles[role]}, {rate:.3g} Hz): {n} gaps (longest "
                            f"{longest:.3g} s){f', {jumps} time jumps' if jumps else ''}; the "
                            "state is held across them")
