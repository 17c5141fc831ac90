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
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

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


class PupilDetector:
    """pupil-apriltags (AprilTag 3). Corners are shifted by -0.5 px to OpenCV's convention."""

    backend = "pupil"

    def __init__(self, family: str = "tag36h11", *, quad_decimate: float = 1.0, threads: int = 1,
                 refine_edges: bool = False, decode_sharpening: float = 0.25,
                 quad_sigma: float = 0.0) -> None:
        import pupil_apriltags

        self.family = family
        self.quad_decimate = float(quad_decimate)
        self.threads = int(threads)
        self.refine_edges = bool(refine_edges)
        self._det = pupil_apriltags.Detector(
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
        return out

    def __getstate__(self) -> dict:  # the C detector is not picklable: rebuild it
        return {"family": self.family, "quad_decimate": self.quad_decimate,
                "threads": self.threads, "refine_edges": self.refine_edges}

    def __setstate__(self, st: dict) -> None:
        self.__init__(st["family"], quad_decimate=st["quad_decimate"], threads=st["threads"],
                      refine_edges=st["refine_edges"])


_ARUCO_DICTS = {"tag36h11": cv2.aruco.DICT_APRILTAG_36h11}
_REFINE = {"subpix": cv2.aruco.CORNER_REFINE_SUBPIX, "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
           "contour": cv2.aruco.CORNER_REFINE_CONTOUR, "none": cv2.aruco.CORNER_REFINE_NONE}


class OpenCVDetector:
    """OpenCV aruco with DICT_APRILTAG_36h11. ``refine``: subpix (default, fast), apriltag (the
    AprilTag quad fit: slower; its corners use the +0.5 origin and are shifted back), contour,
    none."""

    backend = "opencv"

    def __init__(self, family: str = "tag36h11", *, refine: str = "subpix") -> None:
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
        return out

    def __getstate__(self) -> dict:
        return {"family": self.family, "refine": self.refine}

    def __setstate__(self, st: dict) -> None:
        self.__init__(st["family"], refine=st["refine"])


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
                  threads: int | None = None) -> Detector:
    """Build the detector ``vision.backend`` (or ``backend``) with the config's parameters;
    keyword arguments override single parameters (CLI flags)."""
    b = backend or vision.backend
    if b == "pupil":
        return PupilDetector(
            vision.family,
            quad_decimate=vision.quad_decimate if quad_decimate is None else quad_decimate,
            threads=vision.threads if threads is None else threads,
            refine_edges=vision.refine_edges if refine_edges is None else refine_edges)
    if b == "opencv":
        return OpenCVDetector(vision.family)
    raise ConfigError(f"unknown detector backend {b!r}; allowed: 'pupil', 'opencv'",
                      key="vision.backend")
