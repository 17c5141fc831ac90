"""tag36h11 bitmaps and the documented tag frame / corner order (quadlog.vision.tags)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from quadlog.vision.detect import ARUCO_TO_PUPIL, OpenCVDetector, PupilDetector
from quadlog.vision.tags import n_tags, tag_bitmap, tag_image, tag_object_points


def _upright(tag_id: int, k: int = 12) -> tuple[np.ndarray, tuple[int, int]]:
    """The official image, upright, pasted on white at (x0, y0) with k px per cell."""
    t = tag_image(tag_id, k, border_cells=2)
    img = np.full((360, 360), 255, np.uint8)
    y0, x0 = 40, 52
    img[y0:y0 + t.shape[0], x0:x0 + t.shape[1]] = t
    return img, (x0 + 2 * k, y0 + 2 * k)  # top-left pixel of the black square


def test_bitmap_is_opencv_marker_rotated_back() -> None:
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    for i in (0, 1, 17, 586):
        m = cv2.aruco.generateImageMarker(d, i, 8, borderBits=1)
        bm = tag_bitmap(i, border_cells=0)
        assert np.array_equal(np.rot90(bm, 2), m)
        # black border all round, data bits inside
        assert np.all(bm[0] == 0) and np.all(bm[-1] == 0)
        assert np.all(bm[:, 0] == 0) and np.all(bm[:, -1] == 0)
        assert 0 < np.count_nonzero(bm[1:-1, 1:-1]) < 36
    assert tag_bitmap(3).shape == (10, 10) and np.all(tag_bitmap(3)[0] == 255)
    assert n_tags() == 587


def test_bad_ids_rejected() -> None:
    with pytest.raises(ValueError):
        tag_bitmap(587)
    with pytest.raises(ValueError):
        tag_bitmap(0, "tag25h9")


def test_object_points_are_ippe_square_order() -> None:
    L = 0.2
    P = tag_object_points(L)
    # OpenCV's documented SOLVEPNP_IPPE_SQUARE object points
    h = L / 2
    ippe = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]])
    assert np.allclose(P, ippe)
    assert np.allclose(P.mean(axis=0), 0)


@pytest.mark.parametrize("tag_id", [0, 1, 42])
def test_pupil_corner_order_on_upright_official_image(tag_id: int) -> None:
    """Corner 0..3 = bottom-left, bottom-right, top-right, top-left of the official image, which
    with x right / y down is exactly the object-point order; pixel edges at OpenCV half-integers."""
    k = 12
    img, (x0, y0) = _upright(tag_id, k)
    dets = PupilDetector(corner_refine="none").detect(img)
    assert [d.tag_id for d in dets] == [tag_id]
    c = dets[0].corners
    left, right = x0 - 0.5, x0 + 8 * k - 0.5  # pixel boundaries in OpenCV coordinates
    top, bottom = y0 - 0.5, y0 + 8 * k - 0.5
    expect = np.array([[left, bottom], [right, bottom], [right, top], [left, top]])
    assert np.abs(c - expect).max() < 0.05
    # same orientation as the tag frame: image x ~ tag x, image y ~ tag y
    P = tag_object_points(1.0)[:, :2]
    assert np.allclose(np.sign(c - c.mean(axis=0)), np.sign(P))


def test_opencv_ids_and_corner_permutation() -> None:
    img, _ = _upright(5)
    p = PupilDetector(corner_refine="none").detect(img)[0]
    o = OpenCVDetector(corner_refine="none").detect(img)[0]
    assert o.tag_id == p.tag_id == 5
    assert ARUCO_TO_PUPIL == (1, 0, 3, 2)
    assert np.abs(o.corners - p.corners).max() < 1.0  # same physical corners after reordering
    assert o.decision_margin is None and o.hamming is None
    assert p.hamming == 0 and p.decision_margin > 50
