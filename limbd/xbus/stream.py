"""Frames → events: decode MTData with the last Configuration, unwrap the counter, find gaps.

Why a layer above ``FrameReader``: an MTData payload means nothing without the Configuration
that preceded it, and sample time comes from the 16-bit device counter, never from arrival
time (DESIGN.md). ``XbusStream`` holds exactly that state and nothing else (no I/O, no clock):

* the current ``Configuration`` (from a Configuration frame, or passed in by the caller);
* the unwrapped counter: 65535 → 0 is a wrap, not a gap; a jump of k > 1 means k − 1 lost
  samples, reported as a ``gap`` anomaly *and* as ``Sample.missing`` on the next sample; a new
  Configuration (re-entering measurement restarts the device counter) continues the unwrapped
  count at +1 without a gap; a repeated counter is counted in ``stats.duplicates``;
* everything else becomes a ``Message`` with ``decode_message`` fields; Error (0x42) a
  ``device_error`` anomaly; MTData2 (0x36, newer protocol) an undecoded ``Message``.

Nothing here raises on device input: a payload that does not fit is a ``length_mismatch``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Any, NamedTuple

from limbd.xbus.config import SET_TIMESTAMP_MASK, Configuration, DeviceSetup, UnsupportedLayout, rate_for_period
from limbd.xbus.frame import Anomaly, Frame
from limbd.xbus.messages import MessageError, decode_message, parse_configuration, parse_error
from limbd.xbus.mid import MID
from limbd.xbus.mtdata import LengthMismatch, MTDataCodec, SensorData, codec_for

_tuple_new = tuple.__new__
_MTDATA = int(MID.MTData)
_CONFIGURATION = int(MID.Configuration)
_ERROR = int(MID.Error)
_MTDATA2 = int(MID.MTData2)


class Sample(NamedTuple):
    """One decoded MTData.

    ``counter``: unwrapped sample counter (the first one = as on the wire); ``wire_counter``:
    the 16-bit value on the wire (``None`` for a lone MT without counter, where ``counter`` is
    then just the sample index); ``sensors`` by bus id; ``missing``: samples lost just before
    this one; ``offset``: stream offset of the frame.
    """

    counter: int
    wire_counter: int | None
    sensors: dict[int, SensorData]
    missing: int = 0
    offset: int = 0


class Message(NamedTuple):
    """Any non-MTData frame with its decoded ``fields`` (``mid``, ``bid``, ``name``, ...)."""

    frame: Frame
    fields: dict[str, Any]


Event = Sample | Message | Anomaly


class StreamStats:
    """Plain counters of an ``XbusStream`` (a plain class, as ``frame.ReaderStats`` says why)."""

    NAMES = ("samples", "messages", "gaps", "missing", "duplicates", "length_mismatches", "device_errors",
             "undecoded", "configurations")

    def __init__(self) -> None:
        self.samples = self.messages = self.gaps = self.missing = self.duplicates = 0
        self.length_mismatches = self.device_errors = self.undecoded = self.configurations = 0

    def as_dict(self) -> dict[str, int]:
        return {name: getattr(self, name) for name in self.NAMES}


class XbusStream:
    """Feed ``Frame``s (``Anomaly``s from the reader pass through); get events back.

    ``xbus``: ``True`` (leading XM counter), ``False`` (lone MT) or ``None`` = decide from the
    Configuration (``Configuration.xbus``). ``configuration`` or ``devices`` let MTData be
    decoded before any Configuration frame arrives (e.g. a recording that starts mid-stream).
    """

    def __init__(
        self,
        xbus: bool | None = None,
        configuration: Configuration | None = None,
        devices: Sequence[DeviceSetup] | None = None,
    ) -> None:
        self._xbus = xbus
        self.configuration: Configuration | None = None
        self._devices: tuple[DeviceSetup, ...] | None = None
        self._codec: MTDataCodec | None = None
        self._codec_error: str | None = None
        self._configured_length: int | None = None
        self._alt_codec: MTDataCodec | None = None
        self._last: int | None = None  # last wire counter
        self._unwrapped = -1
        self.stats = StreamStats()
        if configuration is not None:
            self._set_configuration(configuration)
        elif devices is not None:
            self._set_devices(tuple(devices), True if xbus is None else xbus)

    # -- properties -----------------------------------------------------------------------
    @property
    def period(self) -> int | None:
        """Sample period in ticks of 115200 Hz, from the Configuration."""
        return self.configuration.period if self.configuration else None

    @property
    def sample_rate_hz(self) -> float | None:
        c = self.configuration
        return rate_for_period(c.period * (c.skip_factor + 1)) if c and c.period else None

    @property
    def devices(self) -> tuple[DeviceSetup, ...] | None:
        return self._devices

    # -- state ----------------------------------------------------------------------------
    def _set_devices(self, devices: tuple[DeviceSetup, ...], xbus: bool) -> None:
        self._devices = devices
        # what the devices themselves report; None when any reports 0 (real legacy-mode devices
        # do): the layout computed from the modes is then all there is to go by
        self._configured_length = (
            (2 if xbus else 0) + sum(d.data_length for d in devices) if all(d.data_length for d in devices) else None
        )
        self._last = None
        self._alt_codec = None
        try:
            self._codec = codec_for(devices, xbus)
            self._codec_error = None
        except (UnsupportedLayout, KeyError) as exc:
            self._codec = None
            self._codec_error = str(exc)
            return
        if xbus and any(d.output_settings & SET_TIMESTAMP_MASK for d in devices):
            # §4.4 UNVERIFIED case: MTs on an Xbus with their own counter enabled. If the XM
            # drops those counters (the devices' DataLength says so), decode without them.
            stripped = tuple(replace(d, output_settings=d.output_settings & ~SET_TIMESTAMP_MASK)
                             for d in devices)
            alt = codec_for(stripped, xbus)
            if self._configured_length is not None and alt.expected == self._configured_length != self._codec.expected:
                self._alt_codec = alt

    def _set_configuration(self, cfg: Configuration) -> None:
        self.configuration = cfg
        self._set_devices(cfg.devices, cfg.xbus if self._xbus is None else self._xbus)

    def reset_counter(self) -> None:
        """Forget the last counter (e.g. after a reconnect): the next sample opens no gap."""
        self._last = None

    # -- feeding --------------------------------------------------------------------------
    def feed(self, frame: Frame | Anomaly) -> list[Event]:
        """Events for one frame, in order (a gap anomaly comes before its sample)."""
        if isinstance(frame, Anomaly):
            return [frame]
        mid = frame.mid
        if mid == _MTDATA:
            return self._mtdata(frame)
        if mid == _CONFIGURATION:
            try:
                cfg = parse_configuration(frame.data)
            except MessageError as exc:
                self.stats.length_mismatches += 1
                return [Anomaly("length_mismatch", frame.offset,
                                {"mid": mid, "got": len(frame.data), "reason": str(exc)})]
            self.stats.configurations += 1
            self._set_configuration(cfg)
        elif mid == _ERROR:
            try:
                err = parse_error(frame.data)
            except MessageError:
                err = None
            self.stats.device_errors += 1
            # ``bid``: the failing device when the master names one, else the sender
            detail: dict[str, Any] = {"code": None, "text": "malformed Error message", "bid": frame.bid,
                                      "frame_bid": frame.bid}
            if err is not None:
                detail.update(code=err.code, text=err.text, bid=frame.bid if err.bid is None else err.bid)
                if err.subcode is not None:
                    detail["subcode"] = err.subcode
            return [Anomaly("device_error", frame.offset, detail)]
        elif mid == _MTDATA2:
            self.stats.undecoded += 1
        self.stats.messages += 1
        return [Message(frame, decode_message(frame))]

    def _mtdata(self, frame: Frame) -> list[Event]:
        codec = self._codec
        data = frame.data
        if codec is not None and len(data) == codec.expected:
            counter, sensors = codec.decode(data)
            last = self._last
            if last is not None and counter is not None and (counter - last) & 0xFFFF == 1:
                # the steady state, kept short: one sample, no gap
                self._last = counter
                self._unwrapped += 1
                self.stats.samples += 1
                return [_tuple_new(Sample, (self._unwrapped, counter, sensors, 0, frame.offset))]
            return self._sample(counter, sensors, frame.offset)
        if codec is None:
            self.stats.length_mismatches += 1
            reason = self._codec_error or "MTData before any Configuration"
            return [Anomaly("length_mismatch", frame.offset,
                            {"expected": None, "got": len(frame.data), "reason": reason})]
        try:
            counter, sensors = codec.decode(frame.data)
        except LengthMismatch as exc:
            alt = self._alt_codec
            if alt is not None and len(frame.data) == alt.expected:
                counter, sensors = alt.decode(frame.data)
                return self._sample(counter, sensors, frame.offset)
            self.stats.length_mismatches += 1
            detail: dict[str, Any] = {"expected": exc.expected, "got": exc.got}
            if self._configured_length is not None and self._configured_length != exc.expected:
                # the devices' own DataLength disagrees with their modes: say so, it is the clue
                detail["configured"] = self._configured_length
            return [Anomaly("length_mismatch", frame.offset, detail)]
        return self._sample(counter, sensors, frame.offset)

    def _sample(self, counter: int | None, sensors: dict[int, SensorData], offset: int) -> list[Event]:
        stats = self.stats
        stats.samples += 1
        last = self._last
        if counter is None:  # lone MT without a counter: count samples
            self._unwrapped += 1
            return [Sample(self._unwrapped, None, sensors, 0, offset)]
        if last is None:
            self._unwrapped = counter if self._unwrapped < 0 else self._unwrapped + 1
            self._last = counter
            return [Sample(self._unwrapped, counter, sensors, 0, offset)]
        delta = (counter - last) & 0xFFFF
        self._last = counter
        if delta == 1:
            self._unwrapped += 1
            return [Sample(self._unwrapped, counter, sensors, 0, offset)]
        if delta == 0:
            stats.duplicates += 1
            return [Sample(self._unwrapped, counter, sensors, 0, offset)]
        missing = delta - 1
        stats.gaps += 1
        stats.missing += missing
        self._unwrapped += delta
        gap = Anomaly("gap", offset, {"before": last, "after": counter, "missing": missing})
        return [gap, Sample(self._unwrapped, counter, sensors, missing, offset)]
