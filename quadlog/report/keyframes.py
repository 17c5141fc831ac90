"""Camera frames at key moments for report.html, taken from the log after the replay.

Two moments: the minimum clearance (the summary's ``safety.min_clearance_time_s``) and the
worst vision error (the step where ||s - s_true|| is largest, estimate against mocap /
simulator truth). For each, the frame whose stamp is nearest is taken from the log, the tags are
detected on it again with the replay's detector settings (``[vision]``), and the frame goes to
the report with the detected corners (quadlog.report.frames). Encoded frames (JPEG / PNG) are
embedded as they are in the log; raw frames are encoded as PNG, halved when wider than 480 px.

Only the image messages up to the later of the two moments are read (frames arrive in time
order), and only the two chosen frames are decoded.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd


def _targets(traces: pd.DataFrame, summary: Mapping[str, Any]) -> list[tuple[str, int, str]]:
    """(label, stamp [ns], note) of the key moments."""
    from quadlog.report.html import get

    if "stamp_ns" not in traces.columns or not len(traces):
        return []
    stamp = traces["stamp_ns"].to_numpy()
    t0 = int(stamp[0])
    out: list[tuple[str, int, str]] = []
    tmin = get(summary, "safety.min_clearance_time_s")
    if isinstance(tmin, (int, float)) and math.isfinite(tmin):
        c = get(summary, "safety.min_clearance_m")
        note = f"clearance {c:.3f} m (estimate)" if isinstance(c, (int, float)) else ""
        out.append(("Minimum clearance", t0 + int(round(float(tmin) * 1e9)), note))
    cols = [f"s_{a}" for a in "xyz"] + [f"s_true_{a}" for a in "xyz"]
    if all(c in traces.columns for c in cols):
        s = traces[cols[:3]].to_numpy(dtype=float)
        st = traces[cols[3:]].to_numpy(dtype=float)
        err = np.sqrt(((s - st) ** 2).sum(axis=1))
        if np.isfinite(err).any():
            i = int(np.nanargmax(err))
            out.append(("Worst vision error", int(stamp[i]),
                        f"||s - s_true|| = {err[i]:.3f} m"))
    return out


def key_frames(log: Any, traces: pd.DataFrame, summary: Mapping[str, Any], cfg: Any,
               stamps: str = "header") -> tuple[list[dict[str, Any]], str | None]:
    """(frames for :func:`quadlog.report.frames.frames_html`, why none) of a replayed log."""
    roles = getattr(log, "roles", {}) or {}
    if "image" not in roles and "image_compressed" not in roles:
        return [], "no camera images in this log"
    targets = _targets(traces, summary)
    if not targets:
        return [], ("no key moment to show (no minimum clearance time and no vision error "
                    "against truth)")
    last = max(t for _, t, _ in targets) + 1_000_000_000
    best: list[tuple[int, Any, str]] = [(1 << 62, None, "") for _ in targets]  # (|dt|, data)
    compressed = "image" not in roles
    if compressed:
        def frames() -> Any:
            for t, m in log.iter_messages(roles["image_compressed"]):
                st = m.header.stamp
                hdr = int(st.sec) * 1_000_000_000 + int(getattr(st, "nanosec",
                                                                getattr(st, "nsec", 0)))
                yield (hdr if stamps == "header" else int(t)), m
    else:
        def frames() -> Any:
            for fr in log.iter_images(stamps=stamps, role="image"):
                yield fr.stamp_ns, fr
    for ts, item in frames():
        for k, (_, target, _) in enumerate(targets):
            d = abs(ts - target)
            if d < best[k][0]:
                best[k] = (d, item, str(ts))
        if ts > last:
            break
    from quadlog.bagio.images import compressed_to_gray
    from quadlog.vision.detect import make_detector

    detector = None
    out: list[dict[str, Any]] = []
    t0 = int(traces["stamp_ns"].iloc[0])
    for (label, _target, note), (d, item, ts) in zip(targets, best, strict=True):
        if item is None:
            continue
        if compressed:
            data = item.data.tobytes() if hasattr(item.data, "tobytes") else bytes(item.data)
            gray = compressed_to_gray(data, getattr(item, "format", ""))
            image: Any = data
        else:
            gray = item.gray
            image = gray
        try:
            if detector is None:
                detector = make_detector(cfg.vision)
            corners = [np.asarray(det.corners, dtype=float) for det in detector.detect(gray)]
        except Exception as err:  # noqa: BLE001 - the frame is still worth showing
            corners = []
            note += f"; detection failed: {type(err).__name__}: {err}"
        if not compressed and gray.shape[1] > 480:
            image = gray[::2, ::2]
            corners = [c / 2.0 for c in corners]
        out.append({"label": label, "t_s": (int(ts) - t0) * 1e-9, "image": image,
                    "corners": corners,
                    "note": f"{note}; nearest frame {d / 1e6:.0f} ms from the moment".lstrip("; ")})
    return out, None if out else "no frame near the key moments"
