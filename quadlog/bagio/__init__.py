"""Reading and writing flight logs (MCAP, ROS1 .bag, rosbag2 folders). The I/O edge.

Public names are imported lazily so that ``import quadlog.bagio`` is cheap.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "open_log": "quadlog.bagio.reader",
    "Log": "quadlog.bagio.reader",
    "LogWriter": "quadlog.bagio.writer",
    "TopicInfo": "quadlog.bagio.reader",
    "sample": "quadlog.bagio.timing",
    "Sampled": "quadlog.bagio.timing",
    "StampDiagnostics": "quadlog.bagio.timing",
    "ImageFrame": "quadlog.bagio.streams",
}


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'quadlog.bagio' has no attribute {name!r}")
