"""Pipeline sinks that forward to the real outputs: the Zenoh publisher and the MCAP recorder.

Kept apart from both so that ``limbd.sinks`` knows nothing of the pipeline and the pipeline
knows nothing of Zenoh or MCAP; the daemon and ``process`` just pick which adapters to plug in.
"""

from __future__ import annotations

import logging
import time
from typing import Any

from limbd.sinks.recording_names import RAW_TOPIC
from limbd.sinks.sink import Sink

IMU_TOPIC = "/limb/imu"
log = logging.getLogger("limbd.estimator")


class RecorderSink(Sink):
    """Everything into one MCAP session: raw frames, poses (+ /tf, /leg/scene), strides, IMU, events.

    Live, the log time is host time; offline (``live=False``, re-processing) it is the message's
    own ``stamp_ns``, a raw frame keeps the log time it had in the source (``recv_ns``), and
    anything before the first stamped message gets ``start_ns`` (the source's time base).
    """

    def __init__(self, recorder: Any, *, live: bool = True, imu: bool = True, start_ns: int = 0) -> None:
        self.recorder = recorder
        self.live = live
        self.imu_enabled = imu
        self.wants_imu = imu  # [recording] imu = false (the default): the Fanout skips this sink for IMU
        self._last_stamp_ns = start_ns

    def _log_time(self, stamp_ns: int | None = None) -> int:
        if self.live:
            return time.time_ns()
        return stamp_ns if stamp_ns is not None else self._last_stamp_ns

    def raw(self, frame: bytes, recv_ns: int, seq: int) -> None:
        t = recv_ns or self._log_time()
        direct = self.recorder.direct_raw  # offline, compiled writer: one call less per frame
        if direct is not None:
            direct.write(frame, t)
        else:
            self.recorder.write_encoded(RAW_TOPIC, frame, t, self._last_stamp_ns or t, seq)

    def pose(self, msg: dict[str, Any], payload: bytes) -> None:
        self._last_stamp_ns = int(msg["stamp_ns"])
        self.recorder.write_pose(msg, payload, self._log_time(self._last_stamp_ns))

    def pose_wanted(self, stamp_ns: int) -> bool:
        self._last_stamp_ns = stamp_ns  # the raw frames' publish time, also between recorded poses
        gate = self.recorder.pose_gate  # compiled (sinks/pose_gate.py): no Python call per sample
        return gate is not None and gate.wanted(stamp_ns)

    def stride(self, msg: dict[str, Any], payload: bytes) -> None:
        self.recorder.write_stride(msg, payload, self._log_time())

    def imu(self, segment: str, msg: dict[str, Any], payload: bytes) -> None:
        if self.imu_enabled:
            stamp = self._last_stamp_ns = int(msg["stamp_ns"])
            if payload and stamp and msg.get("segment") == segment:  # the pipeline's: straight to the queue
                self.recorder.write_encoded(IMU_TOPIC, payload, self._log_time(stamp), stamp, msg["seq"])
            else:
                self.recorder.write_imu(segment, msg, payload, self._log_time(stamp))

    def imu_wanted(self, segment: str) -> bool:
        return self.imu_enabled

    def event(self, kind: str, detail: dict[str, Any]) -> None:
        if kind == "configuration":
            self.recorder.set_metadata("device", detail)
        elif kind in ("gap", "device_error", "length_mismatch"):
            # a counter gap is "samples lost"; "limbd.gap" is reserved for link outages (mark_gap)
            name = "limbd.samples_lost" if kind == "gap" else f"limbd.{kind}"
            level = "error" if kind == "device_error" else "warning"
            text = f"{kind}: " + ", ".join(f"{k}={v}" for k, v in detail.items())
            self.recorder.write_log(level, text, self._log_time(), name=name)
        elif kind in ("aligned", "not_aligned"):
            if kind == "aligned":  # what `limbd info` shows of the alignment (a recording may have no status)
                self.recorder.set_metadata("estimator", {"aligned_by": detail.get("by"), "t_aligned": detail["t"]})
            level = "info" if kind == "aligned" else "warning"
            text = f"estimator {kind.replace('_', ' ')} at t = {detail['t']:.2f} s" + (
                f": {detail['hint']}" if "hint" in detail else ""
            )
            self.recorder.write_log(level, text, self._log_time(), name=f"limbd.{kind}")


class EstimatorLogSink(Sink):
    """The estimator's alignment in the daemon's log: when it aligned, or that it has not yet."""

    wants_payload = False
    wants_poses = False
    wants_raw = False
    wants_imu = False

    def imu_wanted(self, segment: str) -> bool:
        return False  # (a sink that does not say so would make the pipeline build every ImuSample)

    def event(self, kind: str, detail: dict[str, Any]) -> None:
        if kind == "aligned":
            log.info("estimator aligned at t = %.2f s", detail["t"])
        elif kind == "not_aligned":
            log.warning("estimator not aligned after %.0f s: %s", detail["t"], detail["hint"])


class PublisherSink(Sink):
    """Live messages onto Zenoh (raw frames stay local: they go to the recording only)."""

    def __init__(self, publisher: Any, *, imu: bool = True) -> None:
        self.publisher = publisher
        self.imu_enabled = imu

    def pose(self, msg: dict[str, Any], payload: bytes) -> None:
        self.publisher.publish_pose(msg, payload)

    def stride(self, msg: dict[str, Any], payload: bytes) -> None:
        self.publisher.publish_stride(msg, payload)

    def imu(self, segment: str, msg: dict[str, Any], payload: bytes) -> None:
        if self.imu_enabled and self.publisher.imu_wanted(segment):
            self.publisher.publish_imu(segment, msg, payload)

    def imu_wanted(self, segment: str) -> bool:
        """Only while a subscriber matches ``imu/<segment>`` (the recording asks on its own)."""
        return self.imu_enabled and self.publisher.imu_wanted(segment)
