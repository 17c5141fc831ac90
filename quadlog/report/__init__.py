"""Replay reports: the self-contained ``report.html`` and the batch ``index.html``.

``write_report(out_dir, summary, traces) -> Path`` (docs/INTERFACES.md) is the entry point the
replay calls; :mod:`quadlog.report.index` writes the batch index page. matplotlib is imported only
when a report is drawn.
"""

from __future__ import annotations

from quadlog.report.html import REPORT_NAME, render_report, write_report

__all__ = ["REPORT_NAME", "render_report", "write_report"]
