"""frames -> samples -> estimator -> messages: the one path that ``run``, ``process`` and ``demo`` share.

Why one class: a recording re-processed with ``limbd process`` must give the very poses the
daemon published live, so the live daemon and the offline tools run the same code on the same
raw frames. The pipeline does no I/O itself; it hands every result, already encoded once, to a
``Sink`` (Zenoh publisher, MCAP recorder, terminal summary, a test's list).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from limbd.config import Config
from limbd.errors import ConfigError
from limbd.estimator.limb import LimbEstimator
from limbd.estimator.types import ImuReading
from limbd.host.gc_tuning import freeze_startup_objects
from limbd.sinks.messages import encode_rounded
from limbd.sinks.model import r6, r6v
from limbd.sinks.sink import Fanout, NullSink, Sink
from limbd.xbus.calibration import RawCalibration, raw_to_si
from limbd.xbus.config import MODE_RAW
from limbd.xbus.frame import Anomaly, Frame, FrameReader, encode_frame
from limbd.xbus.mid import MID
from limbd.xbus.product import SensorRanges, ranges_from_product_code
from limbd.xbus.stream import Message, Sample, StreamStats, XbusStream

__all__ = ["Fanout", "NullSink", "Pipeline", "PipelineStats", "Sink", "calibration_for", "map_segments",
           "not_aligned_hint"]

# a session that has not aligned after this much data is reported (event "not_aligned") once:
# alignment needs 0.5 s of standing still, so 10 s without it is a subject who never stood still
NOT_ALIGNED_WARN_S = 10.0


def not_aligned_hint(config: Config) -> str:
    """What a session that never aligned lacked, in the user's words (log line, ``process``)."""
    c = config.estimator
    walk = ", nor a foot-flat after a swing," if "foot" in config.segments.worn() else ""
    return (f"no standstill of {c.align_time_s:g} s (every sensor's gyro below {c.align_gyro_max:g} rad/s){walk} "
            "was seen: stand still at the start; no poses, no strides")


class PipelineStats:
    """Counters for the 1 Hz status and for ``process``'s summary.

    What the stream decoder counts (samples, lost samples, gaps, length mismatches, device
    errors) is read from its ``StreamStats``, not counted a second time. The reader's anomalies
    are tallied once, per kind, in ``anomalies`` (``checksum_errors`` and ``truncated`` read it):
    they come from the pipeline's own ``FrameReader`` or from a ``DeviceSession``'s, whose
    ``ReaderStats`` the pipeline does not own. What is left here is the pipeline's own: frames
    handed to it, poses, the stride tally, the alignment.
    """

    def __init__(self, stream: StreamStats | None = None) -> None:
        self._stream = stream if stream is not None else StreamStats()
        self.frames = 0
        self.poses = 0
        self.garbage_bytes = 0  # a byte count, not an event count: the anomalies' lengths summed
        self.strides = 0  # valid strides only (the contract: an invalid stride is never counted)
        self.strides_invalid = 0
        self.distance_m = 0.0  # over the valid strides
        self.distance_3d_m = 0.0
        self.aligned = False
        self.t_aligned_s: float | None = None
        self.aligned_by: str | None = None
        self.last_error = ""
        self.anomalies: dict[str, int] = {}

    # read-only views of the counts kept where they are counted: the stream's StreamStats and
    # the anomaly tally (explicit properties, not a descriptor factory: the compiled build
    # (setup.py) makes this a native class, where a class attribute cannot be a computed property)
    @property
    def samples(self) -> int:
        """stream: samples (samples decoded)."""
        return self._stream.samples

    @property
    def lost_samples(self) -> int:
        """stream: missing (samples the counter says were lost)."""
        return self._stream.missing

    @property
    def gaps(self) -> int:
        """stream: gaps (holes in the sample counter)."""
        return self._stream.gaps

    @property
    def length_mismatches(self) -> int:
        """stream: length_mismatches (MTData of the wrong length)."""
        return self._stream.length_mismatches

    @property
    def device_errors(self) -> int:
        """stream: device_errors (Error messages from the device)."""
        return self._stream.device_errors

    @property
    def checksum_errors(self) -> int:
        """anomalies: checksum (frames with a bad checksum)."""
        return self.anomalies.get("checksum", 0)

    @property
    def truncated(self) -> int:
        """anomalies: truncated (frames cut short)."""
        return self.anomalies.get("truncated", 0)

    @property
    def strides_all(self) -> int:
        """Every stride completed, valid or not (the status's ``estimator.strides``)."""
        return self.strides + self.strides_invalid

    def count_stride(self, stride: dict[str, Any]) -> None:
        """One ``limbd.Stride`` message: a valid one adds to the count and the distances."""
        if not stride["valid"]:
            self.strides_invalid += 1
            return
        self.strides += 1
        if _finite(stride.get("length_m")):
            self.distance_m += stride["length_m"]
        if _finite(stride.get("length_3d_m")):
            self.distance_3d_m += stride["length_3d_m"]

    def estimator_status(self, state: str) -> dict[str, Any]:
        """The ``estimator`` object of ``limbd.Status`` (state, alignment, stride tally)."""
        out: dict[str, Any] = {
            "state": state,
            "aligned": self.aligned,
            "strides": self.strides_all,
            "n_strides": self.strides,
            "n_strides_invalid": self.strides_invalid,
            "distance_m": round(self.distance_m, 3),
        }
        if self.aligned_by is not None:
            out["aligned_by"] = self.aligned_by
        if self.t_aligned_s is not None:
            out["t_aligned"] = self.t_aligned_s
        return out


class Pipeline:
    """Feed it bytes (or frames); it calls the sink. Not thread-safe: one feeder thread."""

    def __init__(
        self,
        config: Config,
        sink: Sink | None = None,
        *,
        session_start_ns: int = 0,
        publish_imu: bool = True,
        keep_strides: bool = True,
    ) -> None:
        self.config = config
        self.sink = sink or NullSink()
        # every message built here has its floats rounded already (6 decimals): the encoder alone
        self._encode = encode_rounded if self.sink.wants_payload else _no_payload
        self._wants_poses = self.sink.wants_poses
        self._wants_raw = self.sink.wants_raw
        self._keep_strides = keep_strides  # the live daemon must not grow a list for hours
        self.session_start_ns = session_start_ns
        self.publish_imu = publish_imu
        self._stream = XbusStream()
        self.stats = PipelineStats(self._stream.stats)
        self.strides: list[dict[str, Any]] = []
        self._last_pose: dict[str, Any] | None = None
        self._last_pose_est: tuple[LimbEstimator, int] | None = None  # (estimator, stamp_ns): built lazily
        self._reader = FrameReader()
        self._estimator: LimbEstimator | None = None
        self._estimator_key: tuple[tuple[str, ...], float, SensorRanges | None] = ((), 0.0, None)
        self._device_ranges: dict[int, SensorRanges] = {}  # device id -> what its product code says
        self._bid_to_segment: dict[int, str] = {}
        self._segment_to_bid: dict[str, int] = {}
        self._calibration: dict[int, RawCalibration] = {}
        self._counter0: int | None = None
        self._rate_hz = 0.0
        self._raw_seq = 0
        self._unaligned_warned = False

    # -- input -------------------------------------------------------------------------------
    def feed(self, data: bytes, recv_ns: int = 0) -> None:
        for ev in self._reader.feed(data):
            if isinstance(ev, Frame):
                self.feed_frame(ev, recv_ns)
            else:
                self._anomaly(ev)

    def finish(self) -> None:
        """End of input: a partial frame left over is reported as truncated."""
        for ev in self._reader.close():  # a last frame may come out with the truncation
            self.feed_event(ev)

    def set_product_codes(self, codes: Mapping[int, str | None]) -> None:
        """The product code each device (by device id) gave at bring-up, or a recording kept:
        the foot's, where it names its ranges, sets the estimator's ``acc_range`` and
        ``gyro_range_dps`` (``xbus.product``); for a device whose code names none, the config's
        apply. Takes effect at the next Configuration."""
        self._device_ranges = {}
        for dev, code in codes.items():
            r = ranges_from_product_code(code)
            if r is not None:
                self._device_ranges[int(dev)] = r

    def feed_recording(self, src: Path, is_mcap: bool) -> None:
        """A whole recorded file, as ``report`` and ``export`` re-run it: the sensors' ranges from
        its product codes (an MCAP's ``bus`` metadata), every raw frame, then ``finish``."""
        from limbd.sinks.recording_input import iter_raw_input, recorded_product_codes

        if is_mcap:
            self.set_product_codes(recorded_product_codes(src))
        freeze_startup_objects()  # the collector off the start-up's objects (limbd.host.gc_tuning)
        for data, _log_ns in iter_raw_input(src, is_mcap):
            self.feed(data)
        self.finish()

    def link_restarted(self) -> None:
        """A reconnect: a new byte stream (a partial frame of the old one must not glue on).

        Time needs no care here: the bring-up re-sends the Configuration first, and after a
        Configuration ``XbusStream`` continues its unwrapped counter from the last sample, so the
        session's time base stays continuous (the outage itself is marked by the daemon as a gap;
        the motion during it is lost and the trajectory continues from the last position).
        """
        self._reader = FrameReader()

    def feed_event(self, item: Frame | Anomaly, recv_ns: int = 0) -> None:
        """One item as a ``DeviceSession`` delivers it (its own FrameReader ran already)."""
        if isinstance(item, Frame):
            self.feed_frame(item, recv_ns)
        else:
            self._anomaly(item)

    @property
    def last_pose(self) -> dict[str, Any] | None:
        """The latest ``limbd.LimbPose`` message (``None`` while aligning)."""
        if self._last_pose_est is not None:
            est, stamp_ns = self._last_pose_est
            pose = est.last_pose()
            self._last_pose_est = None
            if pose is not None:
                self._last_pose = pose.to_message()
                self._last_pose["stamp_ns"] = stamp_ns
        return self._last_pose

    def feed_frame(self, frame: Frame, recv_ns: int = 0) -> None:
        self.stats.frames += 1
        if self._wants_raw:  # encode_frame, not the to_bytes method: a native call when compiled
            self.sink.raw(encode_frame(frame.bid, frame.mid, frame.data), recv_ns, self._raw_seq)
        self._raw_seq += 1
        for ev in self._stream.feed(frame):
            if isinstance(ev, Sample):
                self._sample(ev)
            elif isinstance(ev, Anomaly):
                self._anomaly(ev)
            elif (isinstance(ev, Message) and ev.frame.mid == MID.Configuration
                  and self._stream.configuration is not None):
                self._configured()

    # -- internals ---------------------------------------------------------------------------
    def _configured(self) -> None:
        conf = self._stream.configuration
        assert conf is not None
        self._bid_to_segment = map_segments(self.config, [d.device_id for d in conf.devices])
        self._segment_to_bid = {seg: bid for bid, seg in self._bid_to_segment.items()}
        self._rate_hz = self._stream.sample_rate_hz or 0.0
        # Raw or calibrated is read from what each device says it sends, not from our config:
        # an .mtb from another tool, or a recording made in raw mode, decodes either way.
        self._calibration = {
            bid: calibration_for(self.config, seg)
            for bid, seg in self._bid_to_segment.items()
            if conf.devices[bid - 1].output_mode & MODE_RAW
        }
        segs = tuple(self._bid_to_segment.values())
        foot_bid = self._segment_to_bid.get("foot")
        ranges = self._device_ranges.get(conf.devices[foot_bid - 1].device_id) if foot_bid else None
        key = (segs, self._rate_hz, ranges)
        if self._estimator is None or self._estimator_key != key:
            est_cfg = self.config.estimator
            if ranges is not None:
                est_cfg = msgspec.structs.replace(est_cfg, acc_range=ranges.acc_range,
                                                  gyro_range_dps=ranges.gyro_range_dps)
            self._estimator = LimbEstimator(
                est_cfg,
                segs,
                self._rate_hz,
                shank_length_m=self.config.body.shank_length_m,
                thigh_length_m=self.config.body.thigh_length_m,
            )
            self._estimator_key = key
        self.sink.event(
            "configuration",
            {
                "master_id": f"0x{conf.master_id:08X}",
                "rate_hz": self._rate_hz,
                "devices": [
                    {
                        "bid": i + 1,
                        "device_id": f"0x{d.device_id:08X}",
                        "segment": self._bid_to_segment.get(i + 1),
                        "output_mode": d.output_mode,
                        "output_settings": d.output_settings,
                        "data_length": d.data_length,
                    }
                    for i, d in enumerate(conf.devices)
                ],
            },
        )

    def _anomaly(self, a: Anomaly) -> None:
        st = self.stats
        st.anomalies[a.kind] = st.anomalies.get(a.kind, 0) + 1
        if a.kind == "garbage":
            st.garbage_bytes += int(a.detail.get("length", 1))
        elif a.kind == "device_error":
            st.last_error = str(a.detail.get("text", ""))
        self.sink.event(a.kind, {"offset": a.offset, **a.detail})

    def _sample(self, s: Sample) -> None:
        est = self._estimator
        if est is None or not self._rate_hz:
            return
        if self._counter0 is None:
            self._counter0 = s.counter
        readings = self._readings(s)
        if not readings:
            return
        t = (s.counter - self._counter0) / self._rate_hz
        stamp_ns = self.session_start_ns + round(t * 1e9)
        wants_poses = self._wants_poses and self.sink.pose_wanted(stamp_ns)
        tracking = est.state == "tracking"  # before the update: a tracked sample yields a pose
        out = est.update(t, readings, s.missing, build_pose=wants_poses)
        if not self.stats.aligned:
            self._check_alignment(est, t, tracking)
        pose = None
        if out.pose is not None:
            self.stats.poses += 1
            pose = out.pose.to_message()
            pose["stamp_ns"] = stamp_ns
            self._last_pose, self._last_pose_est = pose, None
            pose_payload = self._encode(pose)
        elif not wants_poses and tracking:
            self.stats.poses += 1
            self._last_pose_est = (est, stamp_ns)  # built on demand by ``last_pose``
        imus = self._imu_messages(t, stamp_ns, readings) if self.publish_imu else ()
        # Everything encoded first, then handed over back to back, the pose first (it is what
        # subscribers wait for): Zenoh's transmit thread, woken by the first put, then takes the
        # sample's messages in one or two wake-ups instead of sleeping between them.
        sink = self.sink
        if pose is not None:
            sink.pose(pose, pose_payload)
        for seg, msg, payload in imus:
            sink.imu(seg, msg, payload)
        if out.stride is not None:
            self._stride(out.stride.to_message())

    def _readings(self, s: Sample) -> dict[str, ImuReading]:
        """The sample's readings per worn segment, in SI units: raw counts calibrated here with the
        device's own parameters, calibrated data as the device sent it."""
        readings: dict[str, ImuReading] = {}
        sensors, calibrated = s.sensors, self._calibration
        for bid, seg in self._bid_to_segment.items():
            data = sensors.get(bid)
            if data is None:
                continue
            calib = calibrated.get(bid)
            if calib is not None:
                if data.raw is not None:
                    readings[seg] = _from_raw(data.raw, calib)
            elif data.acc is not None and data.gyr is not None:
                # tuple.__new__, not ImuReading(...): a NamedTuple's constructor is an interpreted
                # lambda, 2,400 instructions a sample from compiled code
                readings[seg] = _tuple_new(ImuReading, (data.acc, data.gyr, data.mag))
        return readings

    def _check_alignment(self, est: LimbEstimator, t: float, was_tracking: bool) -> None:
        """The ``aligned`` event on the sample that first aligns, ``not_aligned`` once if it takes
        too long (so a session without a standstill is never silent)."""
        st = self.stats
        if not was_tracking and est.state == "tracking" and not st.aligned:
            st.aligned, st.t_aligned_s, st.aligned_by = True, est.t_aligned, est.aligned_by
            self.sink.event("aligned", {"t": est.t_aligned, "by": est.aligned_by})
        elif not st.aligned and not self._unaligned_warned and t >= NOT_ALIGNED_WARN_S:
            self._unaligned_warned = True
            self.sink.event("not_aligned", {"t": t, "hint": not_aligned_hint(self.config)})

    def _imu_messages(
        self, t: float, stamp_ns: int, readings: dict[str, ImuReading]
    ) -> list[tuple[str, dict[str, Any], bytes]]:
        """``(segment, limbd.ImuSample, payload)`` for each segment some sink wants; floats at 6
        decimals, ``mag`` absent when not measured, a non-finite reading (``r6`` raises) left out."""
        out = []
        seq = self.stats.samples - 1
        wanted = self.sink.imu_wanted
        for seg, reading in readings.items():
            if not wanted(seg):
                continue
            try:
                msg = {
                    "segment": seg,
                    "bid": self._segment_to_bid[seg],
                    "t": r6(t),
                    "seq": seq,
                    "stamp_ns": stamp_ns,
                    "acc": r6v(reading.acc),
                    "gyr": r6v(reading.gyr),
                }
                if reading.mag is not None:
                    msg["mag"] = r6v(reading.mag)
            except (ValueError, OverflowError):
                continue
            out.append((seg, msg, self._encode(msg)))
        return out

    def _stride(self, stride: dict[str, Any]) -> None:
        """A completed stride: counted (valid ones only add distance), kept, handed over."""
        self.stats.count_stride(stride)
        if self._keep_strides:
            self.strides.append(stride)
        self.sink.stride(stride, self._encode(stride))

    def realign(self) -> None:
        if self._estimator is not None:
            self._estimator.realign()


_tuple_new = tuple.__new__


def _from_raw(raw: Any, calib: RawCalibration) -> ImuReading:
    """A raw-mode sample in SI units, as plain floats: numpy scalars would slow every scalar step
    of the estimator."""
    acc, gyr, mag, _temp = raw_to_si(raw, calib)
    return ImuReading(tuple(acc.tolist()), tuple(gyr.tolist()), tuple(mag.tolist()))


def _no_payload(msg: Any) -> bytes:
    return b""


def _finite(x: Any) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)


def map_segments(config: Config, device_ids: Sequence[int]) -> dict[int, str]:
    """[segments] (bus ids or device ids) -> {bid: segment} for the devices on this bus."""
    out: dict[int, str] = {}
    n = len(device_ids)
    for seg, ref in config.segments.worn().items():
        if isinstance(ref, int):
            if not 1 <= ref <= n:
                raise ConfigError(
                    f"config {config.source}: [segments] {seg} = {ref}, but the Xbus has {n} device(s) (bus ids 1..{n})"
                )
            out[ref] = seg
        else:
            did = int(ref, 16)
            if did not in device_ids:
                known = ", ".join(f"0x{d:08X}" for d in device_ids)
                raise ConfigError(f"config {config.source}: [segments] {seg} = {ref!r} is not on the bus ({known})")
            out[device_ids.index(did) + 1] = seg
    return dict(sorted(out.items()))


def calibration_for(config: Config, segment: str) -> RawCalibration:
    """The host-side raw calibration for a segment: config values over the documented defaults."""
    c = config.calibration.get(segment)
    if c is None:
        return RawCalibration()
    kwargs: dict[str, Any] = {}
    for name in c.__struct_fields__:
        v = getattr(c, name)
        if v:
            kwargs[name] = (tuple(v[0:3]), tuple(v[3:6]), tuple(v[6:9])) if name.endswith("misalignment") else tuple(v)
    try:
        return dataclasses.replace(RawCalibration(), **kwargs)
    except np.linalg.LinAlgError:
        where = f"config {config.source}: [calibration.{segment}]"
        raise ConfigError(f"{where} is singular (K = gain x misalignment)") from None
