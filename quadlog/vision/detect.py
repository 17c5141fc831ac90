"""AprilTag detectors behind one small interface.

Both backends return :class:`Detection` objects in one convention:

* pixel coordinates are OpenCV's (pixel centres at integer coordinates; the AprilTag library puts
  them at +0.5, so 0.5 is subtracted from its corners and centre);
* corners in the order of :mod:`quadlog.vision.tags` (official image bottom-left, bottom-right,
  top-right, top-left = OpenCV IPPE_SQUARE object points). pupil-apriltags already uses this order;
  OpenCV's aruco corners are the same physical corners as pupil's ``[1, 0, 3, 2]``, and that
  permutation is its own inverse.

``PupilDetector`` (pupil-apriltags, the AprilTag 3 C library) is the reference and the default;
``OpenCVDetector`` uses ``cv2.aruco.ArucoDetector`` with DICT_APRILTAG_36h11 (OpenCV 5 has no free
``detectMarkers``). OpenCV gives neither a decision margin nor a hamming distance: those are None.

Corner refinement (``vision.corner_refine = "edges"``, the default): both backends' corners are
re-estimated from the four outer edges of the black square (:func:`refine_corners`). On rendered
640x480 frames (f = 600 px, 0.2 m tag, 0.7-3 m, mild noise) this cuts the corner RMS error of
pupil-apriltags from about 0.1 px to about 0.02 px and the median rotation error from about
0.7 to 0.2 degrees (tests/test_vision_pose.py). ``"none"`` returns AprilTag's corners unchanged
(what an onboard AprilTag pipeline used; it reproduces AprilTag's reference output).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import cv2
import numpy as np

from quadlog.config import VisionConfig
from quadlog.errors import ConfigError

#: AprilTag's pixel origin minus OpenCV's [px]
APRILTAG_PIXEL_OFFSET = 0.5
#: OpenCV aruco corner i is pupil corner ARUCO_TO_PUPIL[i] (and vice versa)
ARUCO_TO_PUPIL = (1, 0, 3, 2)


@dataclass(frozen=True)
class Detection:
    """One detected tag. Pixel coordinates in OpenCV's convention, corners in tags.py order."""

    family: str
    tag_id: int
    corners: np.ndarray  #: (4, 2) [px]
    center: np.ndarray  #: (2,) [px]
    decision_margin: float | None = None  #: AprilTag's decode margin (higher is better)
    hamming: int | None = None  #: bits corrected

    def to_dict(self) -> dict:
        """JSON-ready dict (the ``quadlog detect --json`` object, without "image" and pose)."""
        return {
            "family": self.family,
            "id": int(self.tag_id),
            "corners": [[float(x), float(y)] for x, y in np.asarray(self.corners)],
            "center": [float(self.center[0]), float(self.center[1])],
            "decision_margin": (None if self.decision_margin is None
                                else float(self.decision_margin)),
            "hamming": None if self.hamming is None else int(self.hamming),
        }


@runtime_checkable
class Detector(Protocol):
    """Anything with ``detect(gray) -> list[Detection]``; ``backend`` names it."""

    backend: str
    family: str

    def detect(self, gray: np.ndarray) -> list[Detection]:
        """Detect tags in one grey uint8 (H, W) image."""
        ...


def _as_gray(img: np.ndarray) -> np.ndarray:
    a = np.asarray(img)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    elif a.ndim == 3 and a.shape[2] in (3, 4):
        a = cv2.cvtColor(a, cv2.COLOR_BGR2GRAY if a.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if a.ndim != 2:
        raise ValueError(f"expected a grey (H, W) image, got shape {a.shape}")
    if a.dtype != np.uint8:
        a = np.clip(a, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(a)


_SAFE_PUPIL: type | None = None


def _safe_pupil_class() -> type:
    """pupil_apriltags.Detector with its destructor fixed.

    pupil-apriltags 1.0.4 frees the tag family before the detector that still references it
    (pupil-labs/apriltags PR #65, unmerged), which corrupts the heap when a second detector is
    deleted: seen here as "malloc(): mismatching next->prev_size" and segfaults at exit. The
    subclass destroys the detector first, then the families, as AprilTag's own example does.
    """
    global _SAFE_PUPIL
    if _SAFE_PUPIL is None:
        import pupil_apriltags

        class _SafeDetector(pupil_apriltags.Detector):
            def __del__(self) -> None:
                ptr = getattr(self, "tag_detector_ptr", None)
                if ptr is None:
                    return
                self.tag_detector_ptr = None
                libc = self.libc
                libc.apriltag_detector_destroy.restype = None
                libc.apriltag_detector_destroy(ptr)
                for family, tf in self.tag_families.items():
                    destroy = getattr(libc, f"{family}_destroy")
                    destroy.restype = None
                    destroy(tf)

        _SAFE_PUPIL = _SafeDetector
    return _SAFE_PUPIL


class PupilDetector:
    """pupil-apriltags (AprilTag 3). Corners are shifted by -0.5 px to OpenCV's convention."""

    backend = "pupil"

    def __init__(self, family: str = "tag36h11", *, quad_decimate: float = 1.0, threads: int = 1,
                 refine_edges: bool = False, decode_sharpening: float = 0.25,
                 quad_sigma: float = 0.0, corner_refine: str = "none",
                 camera: Any | None = None) -> None:
        _check_refine(corner_refine)
        self.corner_refine = corner_refine
        self.camera = camera
        self.family = family
        self.quad_decimate = float(quad_decimate)
        self.threads = int(threads)
        self.refine_edges = bool(refine_edges)
        self._det = _safe_pupil_class()(
            families=family, nthreads=self.threads, quad_decimate=self.quad_decimate,
            quad_sigma=quad_sigma, refine_edges=int(self.refine_edges),
            decode_sharpening=decode_sharpening)

    def detect(self, gray: np.ndarray) -> list[Detection]:
        g = _as_gray(gray)
        out = []
        for r in self._det.detect(g):
            out.append(Detection(
                family=(r.tag_family.decode() if isinstance(r.tag_family, bytes)
                        else str(r.tag_family)),
                tag_id=int(r.tag_id),
                corners=np.asarray(r.corners, dtype=float) - APRILTAG_PIXEL_OFFSET,
                center=np.asarray(r.center, dtype=float) - APRILTAG_PIXEL_OFFSET,
                decision_margin=float(r.decision_margin),
                hamming=int(r.hamming),
            ))
        if self.corner_refine == "edges":
            out = [refine_corners(g, d, self.camera) for d in out]
        return out

    def __getstate__(self) -> dict:  # the C detector is not picklable: rebuild it
        return {"family": self.family, "quad_decimate": self.quad_decimate,
                "threads": self.threads, "refine_edges": self.refine_edges,
                "corner_refine": self.corner_refine, "camera": self.camera}

    def __setstate__(self, st: dict) -> None:
        PupilDetector.__init__(self, st["family"], quad_decimate=st["quad_decimate"],
                               threads=st["threads"], refine_edges=st["refine_edges"],
                               corner_refine=st["corner_refine"], camera=st["camera"])


_ARUCO_DICTS = {"tag36h11": cv2.aruco.DICT_APRILTAG_36h11}
_REFINE = {"subpix": cv2.aruco.CORNER_REFINE_SUBPIX, "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
           "contour": cv2.aruco.CORNER_REFINE_CONTOUR, "none": cv2.aruco.CORNER_REFINE_NONE}


class OpenCVDetector:
    """OpenCV aruco with DICT_APRILTAG_36h11. ``refine``: subpix (default, fast), apriltag (the
    AprilTag quad fit: slower; its corners use the +0.5 origin and are shifted back), contour,
    none."""

    backend = "opencv"

    def __init__(self, family: str = "tag36h11", *, refine: str = "subpix",
                 corner_refine: str = "none", camera: Any | None = None) -> None:
        _check_refine(corner_refine)
        self.corner_refine = corner_refine
        self.camera = camera
        if family not in _ARUCO_DICTS:
            raise ConfigError(f"OpenCV backend does not support family {family!r}",
                              key="vision.family")
        if refine not in _REFINE:
            raise ValueError(f"refine must be one of {', '.join(_REFINE)}")
        self.family = family
        self.refine = refine
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = _REFINE[refine]
        dictionary = cv2.aruco.getPredefinedDictionary(_ARUCO_DICTS[family])
        self._det = cv2.aruco.ArucoDetector(dictionary, params)
        self._offset = APRILTAG_PIXEL_OFFSET if refine == "apriltag" else 0.0

    def detect(self, gray: np.ndarray) -> list[Detection]:
        g = _as_gray(gray)
        corners, ids, _rejected = self._det.detectMarkers(g)
        if ids is None or len(corners) == 0:
            return []
        out = []
        for c, i in zip(corners, np.asarray(ids).reshape(-1), strict=True):
            c4 = np.asarray(c, dtype=float).reshape(4, 2)[list(ARUCO_TO_PUPIL)] - self._offset
            out.append(Detection(family=self.family, tag_id=int(i), corners=c4,
                                 center=_quad_center(c4), decision_margin=None, hamming=None))
        if self.corner_refine == "edges":
            out = [refine_corners(g, d, self.camera) for d in out]
        return out

    def __getstate__(self) -> dict:
        return {"family": self.family, "refine": self.refine,
                "corner_refine": self.corner_refine, "camera": self.camera}

    def __setstate__(self, st: dict) -> None:
        OpenCVDetector.__init__(self, st["family"], refine=st["refine"],
                                corner_refine=st["corner_refine"], camera=st["camera"])


def _check_refine(corner_refine: str) -> None:
    if corner_refine not in ("none", "edges"):
        raise ConfigError(f"corner_refine = {corner_refine!r}; allowed: 'edges', 'none'",
                          key="vision.corner_refine")


def _quad_center(c: np.ndarray) -> np.ndarray:
    """Centre of a quadrilateral as AprilTag defines it: the intersection of its diagonals
    (the projection of the tag centre under any homography)."""
    p0, p1, p2, p3 = c
    l1 = np.cross(np.r_[p0, 1.0], np.r_[p2, 1.0])
    l2 = np.cross(np.r_[p1, 1.0], np.r_[p3, 1.0])
    x = np.cross(l1, l2)
    if abs(x[2]) < 1e-12:
        return c.mean(axis=0)
    return x[:2] / x[2]


def make_detector(vision: VisionConfig, *, backend: str | None = None,
                  quad_decimate: float | None = None, refine_edges: bool | None = None,
                  threads: int | None = None, corner_refine: str | None = None,
                  camera: Any | None = None) -> Detector:
    """Build the detector ``vision.backend`` (or ``backend``) with the config's parameters;
    keyword arguments override single parameters (CLI flags). ``camera`` (a CameraModel) lets
    the edge refinement account for lens distortion."""
    b = backend or vision.backend
    cr = vision.corner_refine if corner_refine is None else corner_refine
    if b == "pupil":
        return PupilDetector(
            vision.family,
            quad_decimate=vision.quad_decimate if quad_decimate is None else quad_decimate,
            threads=vision.threads if threads is None else threads,
            refine_edges=vision.refine_edges if refine_edges is None else refine_edges,
            corner_refine=cr, camera=camera)
    if b == "opencv":
        return OpenCVDetector(vision.family, corner_refine=cr, camera=camera)
    raise ConfigError(f"unknown detector backend {b!r}; allowed: 'pupil', 'opencv'",
                      key="vision.backend")


def refine_corners(gray: np.ndarray, det: Detection, camera: Any | None = None, *,
                   half_window_px: float = 2.5, step_px: float = 0.25) -> Detection:
    """Sub-pixel corners from the tag's four outer edges (optional; ``vision.corner_refine``).

    For every edge of the black square, intensity profiles are sampled (bilinear) across it at
    about one point per pixel of its length, away from the corners; each profile's edge is the
    centroid of its intensity gradient (unbiased for a symmetric blur, exact for a linear ramp);
    a line is fitted to the edge points by total least squares after rejecting outliers
    (> 3 median deviations), and adjacent lines are intersected. With ``camera`` and lens
    distortion, the edge points are undistorted before the fit and the corners distorted back,
    since straight edges are curved in a distorted image.

    Returns a new Detection (the input when an edge has too few usable points). The window is
    limited to 0.4 cells so that data-bit edges inside the border are not picked up.
    """
    full = _as_gray(gray)
    c = np.asarray(det.corners, dtype=np.float64)
    # work on the tag's bounding box only (a few hundred pixels, not the frame)
    x0 = max(0, int(np.floor(c[:, 0].min() - half_window_px - 3)))
    y0 = max(0, int(np.floor(c[:, 1].min() - half_window_px - 3)))
    x1 = min(full.shape[1], int(np.ceil(c[:, 0].max() + half_window_px + 4)))
    y1 = min(full.shape[0], int(np.ceil(c[:, 1].max() + half_window_px + 4)))
    if x1 - x0 < 4 or y1 - y0 < 4:
        return det
    g = full[y0:y1, x0:x1].astype(np.float32)
    side = np.mean(np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1))
    w = min(half_window_px, 0.4 * side / 8.0)
    if w < 0.75:
        return det
    offs = np.arange(-w, w + 1e-9, step_px)
    centroid = c.mean(axis=0)
    distort = camera is not None and getattr(camera, "has_distortion", False)
    lines = []
    for i in range(4):
        a, b = c[i], c[(i + 1) % 4]
        L = float(np.linalg.norm(b - a))
        if L < 4:
            return det
        d = (b - a) / L
        n = np.array([-d[1], d[0]])
        if np.dot(centroid - a, n) > 0:  # make n point outwards (towards the white ring)
            n = -n
        ts = np.linspace(0.12, 0.88, max(6, int(L * 0.76)))
        base = a[None, :] + ts[:, None] * (b - a)[None, :]
        pts = base[:, None, :] + offs[None, :, None] * n[None, None, :]
        mx = (pts[..., 0] - x0).astype(np.float32)
        my = (pts[..., 1] - y0).astype(np.float32)
        prof = cv2.remap(g, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        grad = np.diff(prof.astype(np.float64), axis=1)  # rising from black (in) to white (out)
        mid = 0.5 * (offs[1:] + offs[:-1])
        grad = np.clip(grad, 0.0, None)
        wsum = grad.sum(axis=1)
        contrast = prof[:, -1].astype(np.float64) - prof[:, 0]
        ok = (wsum > 1e-6) & (contrast > 0.25 * max(1.0, float(np.median(contrast))))
        if ok.sum() < 4:
            return det
        s = (grad[ok] * mid[None, :]).sum(axis=1) / wsum[ok]
        ep = base[ok] + s[:, None] * n[None, :]
        if distort:
            ep = _undistort_px(ep, camera)
        line = _fit_line(ep)
        if line is None:
            return det
        lines.append(line)
    new = np.empty((4, 2))
    for i in range(4):  # corner i is the end of edge i-1 and the start of edge i
        p = np.cross(lines[i - 1], lines[i])
        if abs(p[2]) < 1e-12:
            return det
        new[i] = p[:2] / p[2]
    if distort:
        new = _distort_px(new, camera)
    if not np.all(np.isfinite(new)) or np.max(np.abs(new - c)) > max(2.0, 0.6 * w + 1.0):
        return det  # refinement wandered off: keep the detector's corners
    return Detection(det.family, det.tag_id, new, _quad_center(new), det.decision_margin,
                     det.hamming)


def _fit_line(pts: np.ndarray) -> np.ndarray | None:
    """Homogeneous line (a, b, c) with a x + b y + c = 0 fitted by TLS with outlier rejection."""
    keep = np.ones(len(pts), bool)
    for _ in range(3):
        p = pts[keep]
        if len(p) < 4:
            return None
        m = p.mean(axis=0)
        _, _, vt = np.linalg.svd(p - m, full_matrices=False)
        nrm = vt[1]
        r = (pts - m) @ nrm
        mad = np.median(np.abs(r[keep] - np.median(r[keep]))) + 1e-6
        new_keep = np.abs(r) <= 3.0 * 1.4826 * mad + 0.02
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
    return np.array([nrm[0], nrm[1], -float(nrm @ m)])


def _undistort_px(p: np.ndarray, camera: Any) -> np.ndarray:
    from quadlog.vision.lens import undistort_px

    return undistort_px(p, camera)


def _distort_px(p: np.ndarray, camera: Any) -> np.ndarray:
    K = np.asarray(camera.K, dtype=np.float64)
    xn = np.column_stack([(p[:, 0] - K[0, 2]) / K[0, 0], (p[:, 1] - K[1, 2]) / K[1, 1],
                          np.ones(len(p))])
    return camera.project(xn)
