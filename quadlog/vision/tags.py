"""tag36h11 bitmaps and the tag frame convention used everywhere in quadlog.

Tag frame ``M`` (the paper's F_m, eq. 5), the same as pupil-apriltags' pose convention and as
OpenCV's ``SOLVEPNP_IPPE_SQUARE`` object points:

* origin at the centre of the tag (the centre of the black square);
* x to the right and y down when the tag is viewed as printed (the official image upright),
  z = x cross y pointing *into* the tag, i.e. away from a viewer who sees it printed;
* the tag size ``L`` is the side of the black square (8 of the 10 cells of the official image;
  the outer white ring is not part of the size).

Corner order (index 0..3), in the tag frame and in every :class:`~quadlog.vision.detect.Detection`:

====  ======================  ==================
idx   tag frame (x, y, 0)     official image
====  ======================  ==================
0     (-L/2, +L/2, 0)         bottom-left
1     (+L/2, +L/2, 0)         bottom-right
2     (+L/2, -L/2, 0)         top-right
3     (-L/2, -L/2, 0)         top-left
====  ======================  ==================

This is pupil-apriltags' own corner order and exactly OpenCV's IPPE_SQUARE object-point order,
so detections go to ``cv2.solvePnP`` without any reordering. A tag lying face up on the target's
top plane therefore has z_M pointing down into the target, which is the world's +z (paper frames,
z down): with the default downward camera and a level vehicle at yaw 0 and tag yaw 0,
``R_M^C = I`` and ``t_M^C = -s``.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

#: families quadlog can render and detect with both backends
FAMILIES = {"tag36h11": (cv2.aruco.DICT_APRILTAG_36h11, 587)}

#: cells across the black square (6 data cells + 1 black border cell each side) for tag36h11
BLACK_CELLS = 8


def tag_object_points(tag_size: float) -> np.ndarray:
    """The 4 corners (4, 3) [m] of a tag of side ``tag_size`` [m] in the tag frame, in the
    documented order (= OpenCV IPPE_SQUARE object points)."""
    h = 0.5 * float(tag_size)
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


def n_tags(family: str = "tag36h11") -> int:
    """Number of ids in ``family``."""
    return FAMILIES[_family(family)][1]


def _family(family: str) -> str:
    if family not in FAMILIES:
        raise ValueError(f"unknown tag family {family!r}; supported: {', '.join(FAMILIES)}")
    return family


@lru_cache(maxsize=64)
def _bits(family: str, tag_id: int) -> np.ndarray:
    dict_id, count = FAMILIES[_family(family)]
    if not 0 <= tag_id < count:
        raise ValueError(f"tag id {tag_id} out of range for {family} (0..{count - 1})")
    dictionary = cv2.aruco.getPredefinedDictionary(dict_id)
    img = cv2.aruco.generateImageMarker(dictionary, int(tag_id), BLACK_CELLS, borderBits=1)
    # OpenCV draws the official AprilTag image rotated by 180 degrees (measured; see
    # ../shared/data/README.md): rotate it back so that corner 0 is the official bottom-left.
    bits = np.ascontiguousarray(np.rot90(img, 2))
    bits.setflags(write=False)
    return bits


def tag_bitmap(tag_id: int, family: str = "tag36h11", *, border_cells: int = 1) -> np.ndarray:
    """The official tag image, one pixel per cell, uint8 (0 black, 255 white).

    ``border_cells`` white cells surround the 8x8 black square (the official image has 1).
    """
    bits = _bits(family, int(tag_id))
    if border_cells < 0:
        raise ValueError("border_cells must be >= 0")
    return np.pad(bits, border_cells, constant_values=255)


def tag_image(tag_id: int, px_per_cell: int, family: str = "tag36h11", *,
              border_cells: int = 1) -> np.ndarray:
    """The official tag image scaled up by an integer factor (nearest neighbour: exact cells)."""
    bm = tag_bitmap(tag_id, family, border_cells=border_cells)
    k = int(px_per_cell)
    if k < 1:
        raise ValueError("px_per_cell must be >= 1")
    return np.kron(bm, np.ones((k, k), dtype=np.uint8))
