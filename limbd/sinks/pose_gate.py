"""Which poses a recording keeps: the first of each period of their stamps.

Its own small module, compiled with the hot path (``limbd/hot_path.py``), because the pipeline
asks it for every sample (``Sink.pose_wanted``: a pose nobody keeps is not built); as a method
of the interpreted recorder that question was one Python call per sample, 3 % of
``limbd process --out``'s loop on a real 200 Hz foot walk.
"""

from __future__ import annotations


class PoseGate:
    """The first pose of each ``period_ns`` of stamp time passes (``period_ns`` 0: every pose)."""

    def __init__(self, period_ns: int) -> None:
        self.period_ns = period_ns
        self.bucket = -1  # the period of the last pose let through

    def wanted(self, stamp_ns: int) -> bool:
        """Whether a pose stamped ``stamp_ns`` would pass (nothing is changed)."""
        period = self.period_ns
        return period == 0 or stamp_ns // period != self.bucket

    def take(self, stamp_ns: int) -> bool:
        """Let a pose stamped ``stamp_ns`` through if it is the first of its period."""
        period = self.period_ns
        if period == 0:
            return True
        bucket = stamp_ns // period
        if bucket == self.bucket:
            return False
        self.bucket = bucket
        return True
