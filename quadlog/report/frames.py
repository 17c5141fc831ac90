"""Camera frames for the report: an image with the detected tag corners drawn over it.

A frame is a mapping ``{"label": str, "t_s": float, "image": bytes | ndarray, "corners":
[(4, 2) array of pixel coordinates, ...], "note": str}``: ``image`` is the log's JPEG / PNG
bytes as they are (embedded unchanged) or a grey / RGB uint8 array (encoded here as PNG with
zlib, no imaging library). The corners are an SVG overlay in image pixels, so they stay sharp at
any zoom. Corner 0 (the detector's first corner) gets a dot, so a flipped corner order shows.
"""

from __future__ import annotations

import base64
import struct
import zlib
from collections.abc import Mapping, Sequence
from html import escape
from typing import Any

import numpy as np


def png_bytes(img: np.ndarray) -> bytes:
    """A PNG of a (h, w) grey or (h, w, 3) RGB uint8 image."""
    a = np.asarray(img)
    if a.dtype != np.uint8:
        a = np.clip(a, 0, 255).astype(np.uint8)
    if a.ndim == 2:
        ctype, ch = 0, 1
    elif a.ndim == 3 and a.shape[2] == 3:
        ctype, ch = 2, 3
    else:
        raise ValueError(f"image must be (h, w) or (h, w, 3), got {a.shape}")
    h, w = a.shape[:2]
    raw = np.concatenate([np.zeros((h, 1), np.uint8), a.reshape(h, w * ch)], axis=1).tobytes()

    def chunk(tag: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + tag + data
                + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF))

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, ctype, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))


def _image_uri(image: Any) -> tuple[str, int, int] | None:
    if isinstance(image, (bytes, bytearray)):
        data = bytes(image)
        if data[:8] == b"\x89PNG\r\n\x1a\n":
            w, h = struct.unpack(">II", data[16:24])
            return "data:image/png;base64," + base64.b64encode(data).decode(), w, h
        if data[:2] == b"\xff\xd8":
            size = _jpeg_size(data)
            if size is None:
                return None
            return "data:image/jpeg;base64," + base64.b64encode(data).decode(), size[0], size[1]
        return None
    a = np.asarray(image)
    if a.ndim not in (2, 3):
        return None
    return ("data:image/png;base64," + base64.b64encode(png_bytes(a)).decode(), a.shape[1],
            a.shape[0])


def _jpeg_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from the first SOF marker of a JPEG."""
    i = 2
    while i + 9 < len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        seg = struct.unpack(">H", data[i + 2:i + 4])[0]
        if marker in (0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE,
                      0xCF):
            h, w = struct.unpack(">HH", data[i + 5:i + 9])
            return w, h
        i += 2 + seg
    return None


def frames_html(frames: Sequence[Mapping[str, Any]]) -> str:
    """The frames as figures: each image with an SVG overlay of its tag corners."""
    out = ['<div class="frames">']
    for fr in frames:
        got = _image_uri(fr.get("image"))
        label = escape(str(fr.get("label", "frame")))
        t = fr.get("t_s")
        tt = f" at t = {float(t):.3f} s" if isinstance(t, (int, float)) else ""
        note = escape(str(fr.get("note") or ""))
        if got is None:
            out.append(f'<div class="frame"><div class="placeholder">{label}: image not '
                       f'decodable</div><p class="framecap">{label}{tt}. {note}</p></div>')
            continue
        uri, w, h = got
        polys = []
        for quad in fr.get("corners") or []:
            q = np.asarray(quad, dtype=float).reshape(-1, 2)
            if not np.isfinite(q).all():
                continue
            pts = " ".join(f"{x:.1f},{y:.1f}" for x, y in q)
            polys.append(f'<polygon points="{pts}" fill="none" stroke="#00d26a" '
                         f'stroke-width="{max(w, h) / 300:.1f}"/>'
                         f'<circle cx="{q[0, 0]:.1f}" cy="{q[0, 1]:.1f}" r="{max(w, h) / 120:.1f}"'
                         ' fill="#00d26a"/>')
        n = len(polys)
        out.append(
            f'<div class="frame"><div class="framebox"><img src="{uri}" alt="{label}" '
            f'width="{w}" height="{h}"><svg viewBox="0 0 {w} {h}" preserveAspectRatio="none">'
            f'{"".join(polys)}</svg></div><p class="framecap"><strong>{label}</strong>{tt}: {n} '
            f'detection{"s" if n != 1 else ""} drawn. {note}</p></div>')
    out.append("</div>")
    return "".join(out)
