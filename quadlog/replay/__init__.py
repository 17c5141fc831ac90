"""Replay a flight log through the paper's controller stack and compare with what flew.

``replay(log_path, config=None, state_source="auto", out_dir=None, ...) -> ReplayResult`` with
``.traces`` (pandas DataFrame) and ``.summary`` (:class:`Summary`, ``.to_dict()`` is
summary.json). Heavy modules are imported on first use.
"""

from __future__ import annotations

from typing import Any

__all__ = ["replay", "ReplayResult", "Summary", "SCHEMA"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from quadlog.replay import api

        return getattr(api, name)
    raise AttributeError(f"module 'quadlog.replay' has no attribute {name!r}")
