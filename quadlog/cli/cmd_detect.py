"""`quadlog detect INPUT... [--json] [--draw DIR] [--backend pupil|opencv] [--decimate F]
[--refine-edges/--no-refine-edges]`: AprilTag detection on image files or a log's camera topic.

Inputs: image files (png, jpg, bmp, tif, pgm, ...), folders of images, or logs (.mcap, ROS1
.bag, rosbag2 folder/.db3), whose image topic is decoded lazily and detected in parallel. Eight
or more image files in a row (without --draw) are detected in the process pool too, the workers
decoding the files' bytes.

``--json`` prints ONE JSON array on stdout, one object per detected tag::

    {"image": "path/to/frame.png" (the path as given, so that two inputs with the same file
              name are told apart) | "path/to/log.mcap",
     "log_ns": <log time [ns]>, "stamp_ns": <header stamp [ns]>,
     "t_s": <seconds since the log's first message> (these three for logs only),
     "family": "tag36h11", "id": 0, "corners": [[x, y] x 4], "center": [x, y],
     "decision_margin": float | null, "hamming": int | null,
     "pose": {"R_M_C", "t_M_C", "reproj_err_px", "alt_err_px", "ambiguous", "tag_size"} | absent}

Pixel coordinates are OpenCV's (pixel centres at integers; AprilTag's +0.5 removed), corners in
quadlog's documented order (official tag image bottom-left, bottom-right, top-right, top-left =
OpenCV IPPE_SQUARE object points). A pose is given when a camera is known: ``--camera-info
FILE``, intrinsics written in the config's [camera], or the log's CameraInfo (in this order;
quadlog.bagio.reader.Log.camera_model). Image files have no CameraInfo: they use
``--camera-info FILE``, else the [camera] of ``--config``; without either they get no pose, and
a ``--tag-size`` then says what is missing on stderr.
"""

from __future__ import annotations

import json
import sys
import warnings
from collections import deque
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any

import typer

from quadlog.cli.options import (
    CameraInfoOpt,
    ConfigBaseOpt,
    ConfigOpt,
    JsonOpt,
    QuietOpt,
    RecoverOpt,
    TopicOpt,
    load_with_flags,
)
from quadlog.errors import EXIT_OK, QuadlogError, UsageError

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".pnm",
                  ".webp"}
LOG_SUFFIXES = {".mcap", ".bag", ".db3", ".ulg"}


def _classify(p: Path) -> str:
    if not p.exists():
        raise QuadlogError("no such file or folder", path=p)
    if p.is_dir():
        if (p / "metadata.yaml").exists() or any(p.glob("*.db3")) or any(p.glob("*.mcap")):
            return "log"
        return "dir"
    suf = p.suffix.lower()
    if suf in IMAGE_SUFFIXES:
        return "image"
    if suf in LOG_SUFFIXES:
        return "log"
    raise QuadlogError(f"not an image ({', '.join(sorted(IMAGE_SUFFIXES))}) or a log "
                       f"({', '.join(sorted(LOG_SUFFIXES))}, rosbag2 folder)", path=p)


def _read_image(p: Path) -> Any:
    """Grey pixels of one image file. A file libjpeg warns about ("Corrupt JPEG data ...": it
    decodes into wrong pixels) is refused with libjpeg's words, which never reach stderr."""
    import numpy as np

    from quadlog.bagio.images import decode_bytes

    try:
        data = np.fromfile(str(p), dtype=np.uint8)
    except OSError as err:
        raise QuadlogError(f"cannot read image: {err.strerror or err}", path=p) from None
    try:
        return decode_bytes(data)
    except ValueError as err:
        raise QuadlogError(f"cannot read image ({err})", path=p) from None


def _draw(gray: Any, dets: list, poses: list, camera: Any, out: Path) -> None:
    import cv2
    import numpy as np

    img = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    for d, p in zip(dets, poses, strict=True):
        c = np.asarray(d.corners, dtype=np.float64)
        pts = np.round(c * 16).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [pts], True, (0, 255, 0), 1, cv2.LINE_AA, shift=4)
        c0 = tuple(int(round(v)) for v in c[0])
        cv2.circle(img, c0, 4, (0, 0, 255), 1, cv2.LINE_AA)  # corner 0 (bottom-left)
        ctr = tuple(int(round(v)) for v in d.center)
        cv2.putText(img, str(d.tag_id), (ctr[0] + 4, ctr[1] - 4), cv2.FONT_HERSHEY_SIMPLEX,
                    0.6, (0, 200, 255), 2, cv2.LINE_AA)
        if p is not None and camera is not None:
            rvec, _ = cv2.Rodrigues(np.asarray(p.R_M_C, dtype=np.float64))
            cv2.drawFrameAxes(img, np.asarray(camera.K, np.float64),
                              np.asarray(camera.D, np.float64), rvec,
                              np.asarray(p.t_M_C, np.float64).reshape(3, 1), 0.5 * p.tag_size, 2)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), img):
        raise QuadlogError("cannot write annotated frame", path=out)


#: this many image files in a row (and no --draw) are detected in the process pool
PARALLEL_IMAGES = 8


def _images_parallel(paths: list[Path], vision: Any, workers: int, camera: Any,
                     emit: Any, bad: list[str]) -> list[Path]:
    """Detect many image files in the pool: the parent reads the file bytes, the workers decode
    them (the parent never holds decoded frames). An unreadable file is reported in ``bad``
    (one line each) and skipped; returns the files not done after a damaged one stopped the
    pool's stream (the caller detects them one by one)."""
    from quadlog.vision.parallel import DetectPool

    sent: list[Path] = []

    def blobs() -> Iterator[bytes]:
        for q in paths:
            try:
                data = q.read_bytes()
            except OSError as err:
                bad.append(f"{q}: cannot read image: {err.strerror or err}")
                continue
            if not data:
                bad.append(f"{q}: cannot read image (empty file)")
                continue
            sent.append(q)
            yield data

    if camera is not None and paths:  # the calibration's size, checked on the first file
        first = _read_image(paths[0])
        _check_size(first, camera, paths[0])
    done = 0
    with DetectPool(vision, workers, camera=camera) as pool:
        results = pool.map(blobs())
        while True:
            try:
                dets = next(results)
            except StopIteration:
                return []
            except ValueError as err:
                q = sent[done]
                bad.append(f"{q}: cannot read image ({err})")
                rest = paths[paths.index(q) + 1:]
                return rest
            q = sent[done]
            done += 1
            emit(str(q), None, dets, camera, None, f"{q.stem}_det.png")


def _record(image: Any, det: Any, pose: Any, stamps: tuple[int, int, float] | None) -> dict:
    rec: dict[str, Any] = {"image": image}
    if stamps is not None:
        rec["log_ns"], rec["stamp_ns"], rec["t_s"] = int(stamps[0]), int(stamps[1]), stamps[2]
    rec.update(det.to_dict())
    if pose is not None:
        rec["pose"] = pose.to_dict()
    return rec


def register(app: typer.Typer) -> None:
    @app.command("detect")
    def detect(
        inputs: Annotated[list[Path], typer.Argument(
            help="Image files, folders of images, or logs (.mcap, .bag, rosbag2 folder, "
                 ".ulg).")],
        as_json: JsonOpt = False,
        draw: Annotated[Path | None, typer.Option(
            "--draw", metavar="DIR", help="Save annotated frames (corners, id, axes).")] = None,
        backend: str | None = typer.Option(None, "--backend",
                                           help="pupil (AprilTag 3, default) or opencv."),
        decimate: float | None = typer.Option(None, "--decimate", min=1.0, max=8.0,
                                              help="pupil quad_decimate (small tags are lost "
                                                   "at 2; default: the config's, 1)."),
        refine_edges: bool | None = typer.Option(None, "--refine-edges/--no-refine-edges",
                                                 help="pupil refine_edges (default: the "
                                                      "config's, off)."),
        corner_refine: str | None = typer.Option(
            None, "--corner-refine",
            help="edges: sub-pixel corners from the tag's edge lines (config default); "
                 "none: the detector's corners as they are (AprilTag's own output)."),
        config: ConfigOpt = None,
        config_base: ConfigBaseOpt = "flown",
        camera_info: CameraInfoOpt = None,
        topic: TopicOpt = None,
        tag_size: float | None = typer.Option(None, "--tag-size", min=1e-6,
                                              help="Tag side [m] for every id (pose)."),
        workers: int = typer.Option(0, "--workers", "-w", min=0,
                                    help="Detection processes for logs (0: one per core)."),
        quiet: QuietOpt = False,
        recover: RecoverOpt = False,
    ) -> int:
        """Detect AprilTags (tag36h11) in images or a log's camera frames. Exit 2 when an input
        cannot be read."""
        import dataclasses

        from quadlog.vision.detect import make_detector
        from quadlog.vision.parallel import DetectPool
        from quadlog.vision.pose import estimate_pose

        if backend is not None and backend not in ("pupil", "opencv"):
            raise UsageError(f"--backend {backend!r}: allowed: pupil, opencv")
        if corner_refine is not None and corner_refine not in ("edges", "none"):
            raise UsageError(f"--corner-refine {corner_refine!r}: allowed: edges, none")
        from quadlog.config_overlay import check_base

        check_base(config_base)
        cfg = load_with_flags(config, topic, camera_info)

        def vision_of(c: Any) -> Any:
            """The config's [vision] with the flags on it."""
            v = dataclasses.replace(
                c.vision, backend=backend or c.vision.backend,
                quad_decimate=float(decimate) if decimate is not None else c.vision.quad_decimate,
                refine_edges=(bool(refine_edges) if refine_edges is not None
                              else c.vision.refine_edges),
                corner_refine=corner_refine or c.vision.corner_refine)
            if tag_size is not None:
                v = dataclasses.replace(v, tag_size=float(tag_size), tag_sizes=())
            return v

        vision = vision_of(cfg)

        kinds = [(p, _classify(p)) for p in inputs]  # fail fast on a bad path, before work
        jobs: list[tuple[Path, str]] = []
        for p, k in kinds:
            if k == "dir":
                imgs = sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES)
                if not imgs:
                    raise QuadlogError("folder has no images and is not a rosbag2 folder", path=p)
                jobs.extend((q, "image") for q in imgs)
            else:
                jobs.append((p, k))

        records: list[dict] = []
        n_frames = 0

        def emit(image: Any, gray: Any, dets: list, camera: Any,
                 stamps: tuple[int, int, float] | None, draw_name: str) -> None:
            nonlocal n_frames
            n_frames += 1
            poses = [estimate_pose(d, camera, vision.size_of(d.tag_id),
                                   ambiguity_ratio=vision.ambiguity_ratio)
                     if camera is not None else None for d in dets]
            if camera is not None and gray is not None:
                _check_size(gray, camera, image)
            for d, p in zip(dets, poses, strict=True):
                records.append(_record(image, d, p, stamps))
                if not as_json and not quiet:
                    rng = f"  range {p.range_m:.3f} m" if p is not None else ""
                    dm = "-" if d.decision_margin is None else f"{d.decision_margin:.1f}"
                    where = image if stamps is None else f"{image} at {stamps[2]:.3f} s"
                    typer.echo(f"{where}: id {d.tag_id}  centre ({d.center[0]:.2f}, "
                               f"{d.center[1]:.2f})  margin {dm}{rng}")
            if draw is not None:
                _draw(gray, dets, poses, camera, draw / draw_name)

        cfg_camera = _file_camera(cfg, config is not None)
        if cfg_camera is None and tag_size is not None and any(k != "log" for _p, k in jobs):
            print("quadlog: warning: --tag-size: image files have no camera calibration, so "
                  "no pose is computed; give --camera-info FILE, or -c FILE with the "
                  "intrinsics in its camera section (fx, fy, cx, cy, width, height)",
                  file=sys.stderr)
        image_det = None
        bad: list[str] = []  # images that could not be read: reported, then exit 2
        done: set[int] = set()
        for j, (p, k) in enumerate(jobs):
            if j in done:
                continue
            if k == "image":
                run_ = [j]  # this and the following image files
                while run_[-1] + 1 < len(jobs) and jobs[run_[-1] + 1][1] == "image":
                    run_.append(run_[-1] + 1)
                done.update(run_)
                files = [jobs[i][0] for i in run_]
                if len(run_) >= PARALLEL_IMAGES and draw is None and workers != 1:
                    files = _images_parallel(files, vision, workers, cfg_camera, emit, bad)
                if files and image_det is None:
                    image_det = make_detector(vision, camera=cfg_camera)
                for q in files:  # a bad image is reported and skipped; the others go on
                    try:
                        gray = _read_image(q)
                    except QuadlogError as err:
                        bad.append(str(err))
                        continue
                    assert image_det is not None
                    emit(str(q), gray, image_det.detect(gray), cfg_camera, None,
                         f"{q.stem}_det.png")
                continue
            from quadlog.bagio.reader import open_log

            with open_log(p, topics=cfg.topics, recover=recover,
                          origins=cfg.user_set("topics")) as lg:
                if not (lg.has("image") or lg.has("image_compressed")):
                    raise QuadlogError("the log has no camera image topic", path=p)
                # the flown config (the log's /sim/config: tags, detector, camera) with the
                # -c file and the flags on it, as the replay takes it
                from quadlog.cli.options import apply_flags
                from quadlog.replay.configs import resolve_config

                lcfg, lnotes = resolve_config(lg, p, config, config_base=config_base)
                lcfg = apply_flags(lcfg, topic, camera_info)
                vision = vision_of(lcfg)
                for n in lnotes:
                    if not quiet and not as_json:
                        print(f"quadlog: note: {p}: {n}", file=sys.stderr)
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always")
                    camera = lg.camera_model(lcfg)
                for wm in caught:  # one plain line each (unless the log lists it below)
                    if not any(str(wm.message).endswith(x) for x in lg.warnings):
                        print(f"quadlog: warning: {wm.message}", file=sys.stderr)
                t0 = lg.start_ns or 0
                pending: deque = deque()

                def frames(lg: Any = lg, pending: deque = pending) -> Iterator[Any]:
                    for fr in lg.iter_images():
                        pending.append(fr)
                        yield fr.gray

                with DetectPool(vision, workers, camera=camera) as pool:
                    for dets in pool.map(frames()):
                        fr = pending.popleft()
                        emit(str(p), fr.gray, dets, camera,
                             (int(fr.log_ns), int(fr.stamp_ns), (int(fr.log_ns) - t0) * 1e-9),
                             f"{p.stem}_{int(fr.log_ns)}.png")
                for msg in lg.warnings:
                    print(f"quadlog: warning: {p}: {msg}", file=sys.stderr)

        if as_json:
            typer.echo(json.dumps(records))
        elif not quiet:
            typer.echo(f"{len(records)} tags in {n_frames} frames")
        for b in bad[:-1]:
            print(f"quadlog: warning: {b}", file=sys.stderr)
        if bad:  # the good images' detections are out; the run still had bad input
            more = f" ({len(bad)} images could not be read)" if len(bad) > 1 else ""
            raise QuadlogError(f"{bad[-1]}{more}")
        return EXIT_OK


def _check_size(gray: Any, camera: Any, image: Any) -> None:
    if (gray.shape[1], gray.shape[0]) != (camera.width, camera.height):
        raise QuadlogError(
            f"the image is {gray.shape[1]}x{gray.shape[0]} but the camera calibration is "
            f"{camera.width}x{camera.height}; give the matching calibration (--camera-info "
            "FILE or [camera] width/height/fx/fy/cx/cy)", path=image)


def _file_camera(cfg: Any, config_given: bool) -> Any:
    """The camera for image files: ``--camera-info`` / ``[camera] info_file``, else the
    config's [camera] when a config was given; None without either (no pose)."""
    from quadlog.camera import CameraModel

    if cfg.camera.info_file:
        from quadlog.bagio.calibration import read_camera_info

        return read_camera_info(cfg.camera.info_file)[0]
    if config_given:
        return CameraModel.from_config(cfg.camera)
    return None
