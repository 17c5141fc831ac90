"""Pure functions from replay traces to the figures of summary.json (numpy/pandas only)."""

from quadlog.metrics.commands import ChannelComparison, compare_channel, compare_commands
from quadlog.metrics.observer import (
    filtered_derivative,
    moving_mean,
    observer_summary,
    reconstruct_eta_f,
)
from quadlog.metrics.safety import cbf_activity, clearance, h_of_s, safety_summary
from quadlog.metrics.tracking import detection_stats, settling_time, tracking_summary
from quadlog.metrics.verdicts import verdicts

__all__ = [
    "ChannelComparison", "compare_channel", "compare_commands", "filtered_derivative",
    "moving_mean", "observer_summary", "reconstruct_eta_f", "cbf_activity", "clearance",
    "h_of_s", "safety_summary", "detection_stats", "settling_time", "tracking_summary",
    "verdicts",
]
