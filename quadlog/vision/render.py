"""Synthetic downward-camera frames of an AprilTag lying on the target's top plane.

The simulator renders at 20 Hz and must run several times faster than real time, so a frame is
built from two homographies (``cv2.warpPerspective``), not ray tracing:

1. a textured floor (a horizontal world plane ``floor_depth_m`` below the tag plane; the texture
   is periodic, so it tiles the whole floor);
2. the target plate: the tag's black square, its white ring and a grey plate around it, as one
   texture in the tag frame, warped into the bounding box of its image only;
3. optional occlusion, plumb_bob lens distortion (one precomputed ``cv2.remap``), blur, exposure
   (gain and offset) and sensor noise (read + shot noise), all drawn from the caller's
   ``numpy.random.Generator`` so that a seed reproduces a frame exactly.

Sub-pixel geometry. The tag texture is chosen from a pyramid of exact images (``n`` texels per
tag cell, ``n`` a power of two) so that one texel is at most about one image pixel: then bilinear
sampling of the texture is close to area sampling, and a black/white edge crosses 50 % grey
exactly where the true edge projects. Texel centres are at integer texture coordinates and image
pixel centres at integer image coordinates (OpenCV's convention), and the homography is built in
those coordinates, so :attr:`RenderedFrame.corners_px` -- the true corners projected with the
camera model -- is where an ideal detector must find them.

Frames: ``R_W_C`` maps camera optical-frame vectors to the world (paper frames, z down),
``p_W_C`` is the optical centre in the world; the tag pose is ``(R_W_M, p_W_M)`` in the tag frame
of :mod:`quadlog.vision.tags` (z into the tag; face up on a level target that is world +z).

Limits (documented, not hidden): the floor is one infinite plane; at tilts where the horizon
enters the image (more than about 55 degrees for the default lens) the part above it is a flat
``sky_dn`` grey. A plate crossing the camera's z = 0 plane (within ``near_m``) is not drawn.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import cv2
import numpy as np

from quadlog.camera import CameraModel
from quadlog.vision.tags import BLACK_CELLS, tag_bitmap, tag_object_points


@dataclass(frozen=True)
class RenderParams:
    """Appearance of a rendered frame. Grey levels are 8-bit digital numbers [DN]."""

    white_cells: int = 2  #: white ring around the black square [tag cells]
    plate_cells: int = 2  #: grey target plate beyond the white ring [tag cells]
    black_dn: float = 25.0
    white_dn: float = 215.0
    plate_dn: float = 120.0
    floor_depth_m: float = 0.3  #: floor below the tag plane [m] (the target's height)
    floor_period_m: float = 8.0  #: the floor texture repeats every this many metres
    floor_seed: int = 0  #: which floor texture (the floor does not change between frames)
    floor_half_res: bool = True  #: warp the floor at half resolution (4x cheaper; it is smooth)
    sky_dn: float = 200.0  #: grey of whatever is above the horizon (large tilts only)
    blur_sigma_px: float = 0.6  #: Gaussian optical blur std [px]; jittered by +-20 % per frame
    motion_blur_px: float = 0.0  #: max length of a linear motion blur [px] (random direction)
    exposure_gain: float = 0.15  #: gain drawn uniformly in [1 - g, 1 + g]
    exposure_offset_dn: float = 10.0  #: offset drawn uniformly in [-o, o] [DN]
    read_noise_dn: float = 2.0  #: Gaussian read-noise std [DN]
    shot_noise: float = 0.0  #: shot-noise variance per DN of signal [DN]
    occlusion_prob: float = 0.0  #: probability that a frame has an occluder over the tag
    occlusion_max_frac: float = 0.35  #: occluder side as a fraction of the tag side, at most
    near_m: float = 0.02  #: plate corners closer than this to the camera plane: not drawn

    @classmethod
    def clean(cls) -> RenderParams:
        """No blur, no noise, no exposure change: for geometry tests."""
        return cls(blur_sigma_px=0.0, exposure_gain=0.0, exposure_offset_dn=0.0,
                   read_noise_dn=0.0)


class RenderedFrame(NamedTuple):
    """A rendered frame and its ground truth. Unpacks as ``gray, corners_px, visible``."""

    gray: np.ndarray  #: (H, W) uint8
    corners_px: np.ndarray  #: (4, 2) true tag corners, OpenCV px, tags.py order; NaN if behind
    visible: bool  #: all four corners in front of the camera and inside the image


_TEXTURE_FLOOR_PX = 1024
_MAX_TEXELS_PER_CELL = 64


def flat_tag_pose(p_W_M: np.ndarray, yaw_rad: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Pose ``(R_W_M, p_W_M)`` of a tag lying face up on a level target, rotated by ``yaw_rad``
    about the world z axis (down). At yaw 0 the tag's x is world x and its y world y."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return R, np.asarray(p_W_M, dtype=float).reshape(3)


@lru_cache(maxsize=32)
def _plate_texture(tag_id: int, family: str, n: int, white_cells: int, plate_cells: int,
                   black: float, white: float, plate: float) -> np.ndarray:
    bm = tag_bitmap(tag_id, family, border_cells=0)
    cells = np.where(bm > 0, white, black).astype(np.float32)
    cells = np.pad(cells, white_cells, constant_values=white)
    cells = np.pad(cells, plate_cells, constant_values=plate)
    tex = np.kron(cells, np.ones((n, n), dtype=np.float32))
    out = np.clip(np.rint(tex), 0, 255).astype(np.uint8)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=8)
def _floor_texture(seed: int, size: int = _TEXTURE_FLOOR_PX, period_m: float = 8.0) -> np.ndarray:
    """A periodic floor: smooth blotches, concrete grain and tile joints every 0.5 m."""
    rng = np.random.default_rng(seed)
    white = rng.standard_normal((size, size))
    fy = np.fft.fftfreq(size)[:, None]
    fx = np.fft.rfftfreq(size)[None, :]
    f2 = fx * fx + fy * fy
    blot = np.fft.irfft2(np.fft.rfft2(white) * np.exp(-f2 / (2 * 0.01**2)), s=(size, size))
    grain = np.fft.irfft2(np.fft.rfft2(white) * np.exp(-f2 / (2 * 0.12**2)), s=(size, size))
    tex = 125.0 + 30.0 * blot / (blot.std() + 1e-12) + 8.0 * grain / (grain.std() + 1e-12)
    joints = int(round(period_m / 0.5))
    step = size / joints
    coords = np.arange(size)
    on_joint = (np.mod(coords, step) < max(1.0, size / (period_m * 100.0)))  # ~1 cm wide
    tex[on_joint, :] -= 35.0
    tex[:, on_joint] -= 35.0
    out = np.clip(tex, 0, 255).astype(np.uint8)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=8)
def _distortion_maps(K_bytes: bytes, D_bytes: bytes, width: int, height: int,
                     model: str = "plumb_bob") -> tuple[np.ndarray, np.ndarray, int, int]:
    """For every distorted pixel, where it lies in a padded ideal (undistorted) canvas
    (cv2.undistortPoints, or cv2.fisheye.undistortPoints for the equidistant model)."""
    K = np.frombuffer(K_bytes).reshape(3, 3)
    D = np.frombuffer(D_bytes)
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    pts = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-9)
    if model == "equidistant":
        D4 = np.concatenate([D, np.zeros(4)])[:4].reshape(4, 1)
        und = cv2.fisheye.undistortPoints(pts, K, D4, R=np.eye(3), P=K, criteria=crit
                                          ).reshape(height, width, 2)
    else:
        und = cv2.undistortPoints(pts, K, D, R=None, P=K, criteria=crit).reshape(height, width, 2)
    # the iteration may not converge at the far corners of a strongly distorted image: those
    # pixels (and anything beyond half a frame outside) are drawn from the canvas border
    lim = np.array([width, height], dtype=np.float64)
    bad = ~np.all(np.isfinite(und), axis=-1)
    und = np.clip(np.where(bad[..., None], -lim / 2, und), -lim / 2, 1.5 * lim)
    pad_x = int(np.ceil(max(0.0, -und[..., 0].min(), und[..., 0].max() - (width - 1)))) + 2
    pad_y = int(np.ceil(max(0.0, -und[..., 1].min(), und[..., 1].max() - (height - 1)))) + 2
    map_x = (und[..., 0] + pad_x).astype(np.float32)
    map_y = (und[..., 1] + pad_y).astype(np.float32)
    return map_x, map_y, pad_x, pad_y


def _paint_above_horizon(canvas: np.ndarray, line: np.ndarray, value: int) -> None:
    """Fill the part of the image where ``line @ [u, v, 1] <= eps`` (rays not going down)."""
    h, w = canvas.shape
    nrm = float(np.linalg.norm(line[:2])) + 1e-300
    eps = 1e-3 * nrm * max(w, h)  # a hair below the horizon: grazing rays hit the floor far away
    rect = [(-0.5, -0.5), (w - 0.5, -0.5), (w - 0.5, h - 0.5), (-0.5, h - 0.5)]
    val = [float(line @ [x, y, 1.0]) - eps for x, y in rect]
    if min(val) > 0:
        return
    poly = []  # Sutherland-Hodgman: keep the part with val <= 0
    for i in range(4):
        (x0, y0), (x1, y1) = rect[i], rect[(i + 1) % 4]
        v0, v1 = val[i], val[(i + 1) % 4]
        if v0 <= 0:
            poly.append((x0, y0))
        if (v0 <= 0) != (v1 <= 0):
            a = v0 / (v0 - v1)
            poly.append((x0 + a * (x1 - x0), y0 + a * (y1 - y0)))
    if len(poly) >= 3:
        pts = np.round((np.array(poly) + 0.5) * 16).astype(np.int32)
        cv2.fillConvexPoly(canvas, pts, int(value), lineType=cv2.LINE_AA, shift=4)


def _motion_kernel(length: float, angle: float) -> np.ndarray:
    k = int(np.ceil(length)) | 1
    ker = np.zeros((k, k), np.float32)
    c = (k - 1) / 2.0
    dx, dy = np.cos(angle), np.sin(angle)
    for t in np.linspace(-length / 2, length / 2, 4 * k):
        x, y = c + t * dx, c + t * dy
        ker[int(round(y)), int(round(x))] += 1.0
    return ker / ker.sum()


def render_tag_frame(
    camera: CameraModel,
    R_W_C: np.ndarray,
    p_W_C: np.ndarray,
    tag_pose_world: tuple[np.ndarray, np.ndarray],
    tag_id: int,
    tag_size: float,
    rng: np.random.Generator,
    params: RenderParams | None = None,
    *,
    family: str = "tag36h11",
) -> RenderedFrame:
    """Render one grey frame of the camera ``(R_W_C, p_W_C)`` looking at a tag.

    Args:
        camera: intrinsics, image size and optional plumb_bob distortion.
        R_W_C: (3, 3) rotation optical frame -> world (paper frames, z down).
        p_W_C: (3,) optical centre in the world [m].
        tag_pose_world: ``(R_W_M, p_W_M)``: tag frame -> world and the tag centre [m]
            (:func:`flat_tag_pose` for a tag lying on a level target).
        tag_id: tag36h11 id.
        tag_size: side of the black square [m].
        rng: drives every random choice (noise, blur, exposure, occlusion).
        params: appearance; defaults to :class:`RenderParams` ().

    Returns:
        :class:`RenderedFrame` ``(gray uint8 (H, W), corners_px (4, 2), visible)``.
    """
    p = params or RenderParams()
    W, H = int(camera.width), int(camera.height)
    K = np.asarray(camera.K, dtype=float)
    R_W_C = np.asarray(R_W_C, dtype=float)
    p_W_C = np.asarray(p_W_C, dtype=float).reshape(3)
    R_W_M, p_W_M = (np.asarray(a, dtype=float) for a in tag_pose_world)
    p_W_M = p_W_M.reshape(3)
    R_C_W = R_W_C.T
    R_C_M = R_C_W @ R_W_M
    t_M_C = R_C_W @ (p_W_M - p_W_C)

    distorted = camera.has_distortion
    if distorted:
        map_x, map_y, pad_x, pad_y = _distortion_maps(
            np.ascontiguousarray(K).tobytes(), np.asarray(camera.D, dtype=float).tobytes(), W, H,
            getattr(camera, "distortion_model", "plumb_bob"))
        Wc, Hc = W + 2 * pad_x, H + 2 * pad_y
        Kc = K.copy()
        Kc[0, 2] += pad_x
        Kc[1, 2] += pad_y
    else:
        Wc, Hc, Kc = W, H, K

    # 1. floor: a horizontal plane floor_depth_m below the tag (world z down => larger z)
    z_floor = p_W_M[2] + p.floor_depth_m
    floor = _floor_texture(int(p.floor_seed), _TEXTURE_FLOOR_PX, float(p.floor_period_m))
    if z_floor - p_W_C[2] > 1e-3:
        s_f = p.floor_period_m / floor.shape[0]  # metres per texel
        origin = np.array([0.5 * s_f, 0.5 * s_f, z_floor])  # texel centres at integer coords
        Hf = Kc @ np.column_stack([R_C_W[:, 0] * s_f, R_C_W[:, 1] * s_f,
                                   R_C_W @ (origin - p_W_C)])
        if p.floor_half_res:
            # the floor is smooth background: warp at half resolution and upsample (4x fewer
            # warped pixels). Half-res pixel i is centred on full-res 2 i + 0.5.
            S_inv = np.array([[0.5, 0.0, -0.25], [0.0, 0.5, -0.25], [0.0, 0.0, 1.0]])
            wh, hh = (Wc + 1) // 2, (Hc + 1) // 2
            half = cv2.warpPerspective(floor, S_inv @ Hf, (wh, hh), flags=cv2.INTER_LINEAR,
                                       borderMode=cv2.BORDER_WRAP)
            canvas = cv2.resize(half, None, fx=2.0, fy=2.0,
                                interpolation=cv2.INTER_LINEAR)[:Hc, :Wc].copy()
        else:
            canvas = cv2.warpPerspective(floor, Hf, (Wc, Hc), flags=cv2.INTER_LINEAR,
                                         borderMode=cv2.BORDER_WRAP)
        # pixels whose ray does not go down hit no floor (above the horizon): the homography
        # would show the floor mirrored there, so paint them as a bright, flat "sky"
        _paint_above_horizon(canvas, R_W_C[2] @ np.linalg.inv(Kc), int(p.sky_dn))
    else:  # camera at or below the floor plane: nothing sensible to show
        canvas = np.full((Hc, Wc), int(p.plate_dn), np.uint8)

    # 2. the plate with the tag
    cell = float(tag_size) / BLACK_CELLS
    n_cells = BLACK_CELLS + 2 * (p.white_cells + p.plate_cells)
    half_plate = 0.5 * n_cells * cell
    hp = half_plate
    plate_corners_M = np.array([[-hp, -hp, 0.0], [hp, -hp, 0.0], [hp, hp, 0.0], [-hp, hp, 0.0]])
    plate_C = plate_corners_M @ R_C_M.T + t_M_C
    tag_C = tag_object_points(tag_size) @ R_C_M.T + t_M_C
    in_front = bool(np.all(plate_C[:, 2] > p.near_m))
    if in_front:
        px_per_cell = float(K[0, 0]) * cell / float(np.min(plate_C[:, 2]))
        n = 1
        while n < px_per_cell and n < _MAX_TEXELS_PER_CELL:
            n *= 2
        tex = _plate_texture(int(tag_id), family, n, p.white_cells, p.plate_cells,
                             p.black_dn, p.white_dn, p.plate_dn)
        s_t = cell / n
        r1, r2 = R_C_M[:, 0], R_C_M[:, 1]
        # texel (u, v) centre -> tag frame ((u + 0.5) s_t - hp, (v + 0.5) s_t - hp, 0)
        Hp = Kc @ np.column_stack([r1 * s_t, r2 * s_t,
                                   r1 * (0.5 * s_t - hp) + r2 * (0.5 * s_t - hp) + t_M_C])
        uv = plate_C[:, :2] / plate_C[:, 2:3] * [Kc[0, 0], Kc[1, 1]] + [Kc[0, 2], Kc[1, 2]]
        x0 = max(0, int(np.floor(uv[:, 0].min())) - 1)
        y0 = max(0, int(np.floor(uv[:, 1].min())) - 1)
        x1 = min(Wc, int(np.ceil(uv[:, 0].max())) + 2)
        y1 = min(Hc, int(np.ceil(uv[:, 1].max())) + 2)
        if x1 > x0 and y1 > y0:
            T = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
            roi = np.ascontiguousarray(canvas[y0:y1, x0:x1])
            cv2.warpPerspective(tex, T @ Hp, (x1 - x0, y1 - y0), dst=roi,
                                flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_TRANSPARENT)
            canvas[y0:y1, x0:x1] = roi

        # 3. occluder: a random quadrilateral over part of the tag
        if p.occlusion_prob > 0 and rng.random() < p.occlusion_prob:
            L = float(tag_size)
            a = rng.uniform(0.15, max(0.16, p.occlusion_max_frac)) * L
            b = rng.uniform(0.15, 1.0) * L
            cx, cy = rng.uniform(-0.5, 0.5, size=2) * L
            ang = rng.uniform(0, np.pi)
            ca, sa = np.cos(ang), np.sin(ang)
            loc = np.array([[-a, -b], [a, -b], [a, b], [-a, b]]) * 0.5
            pts_M = np.column_stack([cx + loc[:, 0] * ca - loc[:, 1] * sa,
                                     cy + loc[:, 0] * sa + loc[:, 1] * ca,
                                     np.full(4, -0.01)])  # 1 cm above the tag
            pts_C = pts_M @ R_C_M.T + t_M_C
            if np.all(pts_C[:, 2] > p.near_m):
                q = pts_C[:, :2] / pts_C[:, 2:3] * [Kc[0, 0], Kc[1, 1]] + [Kc[0, 2], Kc[1, 2]]
                shade = int(rng.uniform(10, 245))
                cv2.fillConvexPoly(canvas, np.round(q * 16).astype(np.int32), shade,
                                   lineType=cv2.LINE_AA, shift=4)

    if distorted:
        img = cv2.remap(canvas, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    else:
        img = canvas

    # 4. optics and sensor
    if p.blur_sigma_px > 0:
        sigma = p.blur_sigma_px * rng.uniform(0.8, 1.2)
        img = cv2.GaussianBlur(img, (0, 0), sigma)
    if p.motion_blur_px > 0:
        length = rng.uniform(0.0, p.motion_blur_px)
        if length >= 1.0:
            img = cv2.filter2D(img, -1, _motion_kernel(length, rng.uniform(0, np.pi)))
    gain = 1.0 + (rng.uniform(-p.exposure_gain, p.exposure_gain) if p.exposure_gain > 0 else 0.0)
    offset = rng.uniform(-p.exposure_offset_dn, p.exposure_offset_dn) \
        if p.exposure_offset_dn > 0 else 0.0
    if p.shot_noise <= 0 and (p.read_noise_dn > 0 or gain != 1.0 or offset != 0.0):
        # fast path, all in 8 bits: out = sat(gain * img + (noise + 128) + offset - 128); the
        # noise is drawn as uint8 around 128 (cv2.randn, ~4x faster than numpy's normal),
        # seeded from rng so that a seed reproduces the frame
        if p.read_noise_dn > 0:
            noise = np.empty((H, W), np.uint8)
            cv2.setRNGSeed(int(rng.integers(0, 2**31 - 1)))
            cv2.randn(noise, np.array([128.0]), np.array([float(p.read_noise_dn)]))
            img = cv2.addWeighted(img, gain, noise, 1.0, offset - 128.0)
        else:
            img = cv2.addWeighted(img, gain, img, 0.0, offset)
    elif p.shot_noise > 0:
        f = img.astype(np.float32)
        f *= gain
        f += offset + 0.5  # + 0.5: round to nearest on the truncating cast below
        noise = np.empty((H, W), np.float32)
        cv2.setRNGSeed(int(rng.integers(0, 2**31 - 1)))
        cv2.randn(noise, np.array([0.0]), np.array([1.0]))
        noise *= np.sqrt(p.read_noise_dn**2 + p.shot_noise * np.maximum(f, 0.0))
        f += noise
        np.clip(f, 0.0, 255.0, out=f)
        img = f.astype(np.uint8)

    corners = camera.project(tag_C) if np.all(tag_C[:, 2] > p.near_m) \
        else np.full((4, 2), np.nan)
    visible = bool(in_front and np.all(np.isfinite(corners))
                   and np.all(corners >= -0.5) and np.all(corners[:, 0] <= W - 0.5)
                   and np.all(corners[:, 1] <= H - 0.5))
    return RenderedFrame(np.ascontiguousarray(img), corners, visible)
