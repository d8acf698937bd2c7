"""Fault injection for the emulated Xbus Master: what can go wrong on a Bluetooth Xbus link.

limbd has to survive a flaky rfcomm link, a noisy line and a bus that reports errors. The
emulator injects each of those on purpose and *counts* what it injected, so a test can compare
``emulator.stats`` with what limbd's ``FrameReader`` / ``XbusStream`` counted.

Grammar of a fault spec (``limbd sim --faults SPEC``): comma-separated ``key[=value]`` items,
whitespace ignored, each key at most once; the empty string means no faults.

==================  ===========  ============================================================
key                 value        effect
==================  ===========  ============================================================
``drop_after``      seconds > 0  close the pty master (= rfcomm hangup / USB unplug) after this
                                 long on one link; with ``--link`` a *new* pty appears at the
                                 same symlink ``drop_for`` seconds later
``drop_for``        seconds ≥ 0  how long the link stays down (default 1.0)
``drops``           int ≥ 0      how many drops in total (default 1 when ``drop_after`` is set)
``garbage``         probability  before an MTData frame, insert 1..8 random bytes (never 0xFA,
                                 so a reader's garbage count matches exactly)
``bad_checksum``    probability  send an MTData frame with a corrupted checksum byte
``skip``            probability  skip a sample: the counter advances, no frame is sent
``wrap_at``         0..65535     first XM sample counter (e.g. 65500 to see the wrap soon);
                                 a replay keeps its recorded counters
``bus_error``       probability  replace a sample by Error 0x42 [0x1D, BID] (the XM's "no correct
                                 response from Motion Tracker"); the counter advances
``burst``           int ≥ 2      write MTData in bursts of this many frames at once after a
                                 pause (Bluetooth buffering); pacing stays right on average
``overflow``        [seconds]    after this long in Measurement (default 0: at once) the XM
                                 reports Error 0x29 (more data than the link can carry) and
                                 falls back to Config, once per emulator run
``seed``            int          seed of the fault random generator (default 0)
==================  ===========  ============================================================

Probabilities are per sample, in [0, 1]. Each drop comes ``drop_after`` seconds into the life
of the current link. While the link is down the symlink is absent and the XM keeps measuring:
samples due meanwhile are lost (``samples_lost_link``). A drop silences the link first, then
hangs the pty up (``DROP_SILENT_S`` later at most, as rfcomm does after the supervision timeout):
what was not sent yet, and what the client had not read by the hang-up, is lost in flight
(``samples_lost_in_flight``). ``drop_for`` counts from the hang-up. ``XbusMasterEmulator.hang_up(s)``
drops on demand.
"""

from __future__ import annotations

import random
from dataclasses import asdict, dataclass, field, fields

__all__ = ["FaultInjector", "FaultSpec", "FaultSpecError", "SampleFault", "Stats"]


class FaultSpecError(ValueError):
    """A fault spec string that cannot be parsed; the message is one line naming the item."""


_PROBABILITIES = ("garbage", "bad_checksum", "skip", "bus_error")


@dataclass(frozen=True)
class FaultSpec:
    """What to inject; the default injects nothing."""

    drop_after: float | None = None
    drop_for: float = 1.0
    drops: int = 0
    garbage: float = 0.0
    bad_checksum: float = 0.0
    skip: float = 0.0
    wrap_at: int | None = None
    bus_error: float = 0.0
    burst: int = 0
    overflow: float | None = None
    seed: int = 0

    @classmethod
    def parse(cls, spec: str) -> FaultSpec:
        """Parse ``"drop_after=5,drop_for=1,garbage=0.01,overflow"``; raise ``FaultSpecError``."""
        values: dict[str, object] = {}
        for raw in spec.split(","):
            item = raw.strip()
            if not item:
                continue
            key, sep, value = item.partition("=")
            key, value = key.strip(), value.strip()
            if key in values:
                raise FaultSpecError(f"fault {key!r} given twice")
            if key not in _KEYS:
                raise FaultSpecError(f"unknown fault {key!r} (known: {', '.join(_KEYS)})")
            if key == "overflow" and not sep:
                values[key] = 0.0
                continue
            if not sep or not value:
                raise FaultSpecError(f"fault {key!r} needs a value, e.g. {key}={_EXAMPLES[key]}")
            values[key] = _convert(key, value)
        if "drop_after" in values and "drops" not in values:
            values["drops"] = 1
        if values.get("drops", 0) and "drop_after" not in values:
            raise FaultSpecError("fault 'drops' needs drop_after=SECONDS")
        return cls(**values)  # type: ignore[arg-type]

    def __str__(self) -> str:
        """The spec string that parses back to this spec (empty when nothing is injected)."""
        default = FaultSpec()
        items = []
        for f in fields(self):
            v = getattr(self, f.name)
            if v != getattr(default, f.name):
                items.append(f"{f.name}={v}")
        return ",".join(items)

    @property
    def active(self) -> bool:
        """Whether anything at all is injected."""
        return self != FaultSpec(seed=self.seed)


_EXAMPLES = {
    "drop_after": "5",
    "drop_for": "1",
    "drops": "3",
    "garbage": "0.01",
    "bad_checksum": "0.005",
    "skip": "0.01",
    "wrap_at": "65500",
    "bus_error": "0.001",
    "burst": "5",
    "overflow": "2",
    "seed": "1",
}
_KEYS = tuple(_EXAMPLES)


def _convert(key: str, value: str) -> object:
    try:
        if key in ("drops", "wrap_at", "burst", "seed"):
            number: float = int(value, 0)
        else:
            number = float(value)
    except ValueError:
        raise FaultSpecError(f"fault {key}={value!r}: not a number") from None
    if number != number or number in (float("inf"), float("-inf")):
        raise FaultSpecError(f"fault {key}={value!r}: not a finite number")
    if key in _PROBABILITIES and not 0.0 <= number <= 1.0:
        raise FaultSpecError(f"fault {key}={value}: a probability must be in [0, 1]")
    if key == "drop_after" and number <= 0:
        raise FaultSpecError(f"fault drop_after={value}: must be > 0 seconds")
    if key in ("drop_for", "overflow", "drops") and number < 0:
        raise FaultSpecError(f"fault {key}={value}: must be >= 0")
    if key == "wrap_at" and not 0 <= number <= 0xFFFF:
        raise FaultSpecError(f"fault wrap_at={value}: must be a 16-bit counter value 0..65535")
    if key == "burst" and number < 2:
        raise FaultSpecError(f"fault burst={value}: must be >= 2 frames")
    return number


@dataclass
class Stats:
    """Plain counters of what the emulator sent and injected (compare with limbd's counters).

    ``samples_lost`` is the sum of every way a sample can fail to reach a reader intact:
    skipped, bad checksum, bus error, lost while the link was down or in flight at a hang-up,
    or dropped because the reader did not read (real-time back-pressure). A reader's gap count
    should equal it — except for what a client throws away itself: pyserial flushes the input
    when it opens a port, so samples written to a new pty before the client reopens it are lost
    on the client's side, uncounted here.
    """

    frames_sent: int = 0  # every frame written: replies, WakeUp, Configuration, MTData, Error
    bytes_sent: int = 0
    samples_sent: int = 0  # MTData frames written, bad checksums included
    commands: int = 0  # host frames with a valid checksum
    commands_ignored: int = 0  # host bytes the device could not frame (bad checksum, noise)
    replies: int = 0
    error_replies: int = 0  # Error 0x42 sent as the answer to a command
    samples_skipped: int = 0
    garbage_bytes: int = 0
    garbage_runs: int = 0
    bad_checksums: int = 0
    bus_errors: int = 0  # Error 0x42 injected into the stream
    overflows: int = 0  # Error 0x29 injected in the stream (a GoToMeasurement refusal is an error_reply)
    drops: int = 0
    reconnects: int = 0
    samples_lost_link: int = 0  # samples due while the link was down
    samples_lost_in_flight: int = 0  # sent before a hang-up but not yet read by the client
    bytes_discarded: int = 0  # unsent output thrown away at a drop
    bursts: int = 0
    backpressure_dropped: int = 0  # real-time MTData frames dropped: nobody was reading
    first_counter: int | None = None
    last_counter: int | None = None
    last_delivered_at_drop: int | None = None  # counter of the last sample the client had read

    @property
    def samples_lost(self) -> int:
        """Samples a reader cannot decode: what its gap counter should report in total."""
        return (
            self.samples_skipped
            + self.bad_checksums
            + self.bus_errors
            + self.samples_lost_link
            + self.samples_lost_in_flight
            + self.backpressure_dropped
        )

    @property
    def errors(self) -> int:
        """Error 0x42 frames the device put in the stream by itself (bus errors + overflows)."""
        return self.bus_errors + self.overflows

    def as_dict(self) -> dict[str, int | None]:
        """All counters plus ``samples_lost``, for printing and JSON."""
        d = asdict(self)
        d["samples_lost"] = self.samples_lost
        d["errors"] = self.errors
        return d


class SampleFault:
    """What happens to one sample (the values of ``FaultInjector.sample_fault``)."""

    NONE = "none"
    SKIP = "skip"
    BUS_ERROR = "bus_error"
    BAD_CHECKSUM = "bad_checksum"


@dataclass
class FaultInjector:
    """The random decisions of a ``FaultSpec``, made reproducible by its seed, plus ``Stats``.

    Sans-IO: the device asks it per sample; the emulator asks it for link-level timing.
    """

    spec: FaultSpec = field(default_factory=FaultSpec)
    stats: Stats = field(default_factory=Stats)

    def __post_init__(self) -> None:
        self._rng = random.Random(self.spec.seed)
        self.overflow_done = False

    def sample_fault(self) -> str:
        """Decide the fate of the next sample (one random draw per enabled fault)."""
        s = self.spec
        if s.skip and self._rng.random() < s.skip:
            return SampleFault.SKIP
        if s.bus_error and self._rng.random() < s.bus_error:
            return SampleFault.BUS_ERROR
        if s.bad_checksum and self._rng.random() < s.bad_checksum:
            return SampleFault.BAD_CHECKSUM
        return SampleFault.NONE

    def garbage(self) -> bytes:
        """Random bytes to put before the next frame, or ``b""``; never 0xFA (a preamble)."""
        s = self.spec
        if not s.garbage or self._rng.random() >= s.garbage:
            return b""
        n = self._rng.randint(1, 8)
        out = bytes(self._rng.choice(_NOT_PREAMBLE) for _ in range(n))
        self.stats.garbage_bytes += n
        self.stats.garbage_runs += 1
        return out

    def random_bid(self, n_devices: int) -> int:
        """The bus id a bus error blames."""
        return self._rng.randint(1, max(1, n_devices))

    @staticmethod
    def corrupt_checksum(frame: bytes) -> bytes:
        """The frame with its checksum byte changed (so the sum is no longer 0 mod 256)."""
        return frame[:-1] + bytes([(frame[-1] + 0x5A) & 0xFF])


_NOT_PREAMBLE = bytes(b for b in range(256) if b != 0xFA)
