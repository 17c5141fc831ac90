"""Replay reports: the self-contained ``report.html``, the what-if comparison page and the batch
``index.html``.

``write_report(out_dir, summary, traces) -> Path`` (docs/INTERFACES.md) is the entry point the
replay calls; ``render_comparison_report(path, title, runs, tables)`` overlays several runs on
the same panels; :mod:`quadlog.report.index` writes the batch index page.
"""

from __future__ import annotations

from quadlog.report.compare import render_comparison_report
from quadlog.report.html import REPORT_NAME, render_report, write_report

__all__ = ["REPORT_NAME", "render_comparison_report", "render_report", "write_report"]
