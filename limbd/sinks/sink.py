"""The sink protocol: what receives the pipeline's results, and ``Fanout`` to combine several.

Why here and not in ``limbd.pipeline``: the sinks (the Zenoh publisher's adapter, the MCAP
recorder's, the Foxglove live view, the report's collector) live in ``limbd.sinks`` and below
the pipeline in the layering; they implement this protocol, so it must sit where they can import
it without reaching up into the module that drives them. ``limbd.pipeline`` re-exports the names.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any


class Sink:
    """Receives what the pipeline produces. Subclasses override what they need; all no-ops here.

    ``wants_payload = False``: no JSON is encoded for this sink (it receives ``b""``);
    ``wants_poses = False``: no per-sample pose is built; ``wants_raw = False``: no frame bytes;
    ``wants_imu = False``: never an ``ImuSample`` (a :class:`Fanout` then neither asks this sink's
    ``imu_wanted`` nor calls its ``imu``: two Python calls per segment per sample saved).
    """

    wants_payload = True
    wants_poses = True  # False: the pipeline keeps only the last pose (``Pipeline.last_pose``)
    wants_raw = True
    wants_imu = True

    def raw(self, frame: bytes, recv_ns: int, seq: int) -> None:
        """Every checksum-valid frame as it arrived (so a session can be re-processed exactly)."""

    def pose(self, msg: dict[str, Any], payload: bytes) -> None:
        """A ``limbd.LimbPose`` every sample once aligned; ``payload`` = its JSON."""

    def pose_wanted(self, stamp_ns: int) -> bool:
        """Asked every tracked sample (when ``wants_poses``): ``False`` and the pipeline neither
        builds nor encodes this sample's pose (e.g. a recording that keeps 25 poses a second)."""
        return True

    def stride(self, msg: dict[str, Any], payload: bytes) -> None:
        """A ``limbd.Stride`` at the end of each stride."""

    def imu(self, segment: str, msg: dict[str, Any], payload: bytes) -> None:
        """A ``limbd.ImuSample`` per worn segment per sample."""

    def imu_wanted(self, segment: str) -> bool:
        """Asked every sample: ``False`` and the pipeline neither builds nor encodes that segment's
        ``ImuSample`` (nobody subscribes to it and it is not recorded)."""
        return True

    def event(self, kind: str, detail: dict[str, Any]) -> None:
        """Anomalies (``gap``, ``checksum``, ...), ``configuration``, ``link`` changes."""


class NullSink(Sink):
    """Wants nothing: an offline run that only needs the summary skips all per-sample output."""

    wants_payload = False
    wants_poses = False
    wants_raw = False


class Fanout(Sink):
    """Several sinks behind one.

    Each method calls only the sinks that override it (the base class's no-ops are skipped), and
    with one such sink the method *is* that sink's bound method: at 100 Hz the live daemon makes
    ~10 sink calls per sample, each a Python frame run cold right after the reader's wake-up.
    The sinks are fixed at construction.
    """

    # the per-method target lists, set in __init__ only where two or more sinks override a method
    _raw: list[Callable[..., None]]
    _pose: list[Callable[..., None]]
    _stride: list[Callable[..., None]]
    _imu: list[Callable[..., None]]
    _event: list[Callable[..., None]]

    def __init__(self, sinks: Sequence[Sink]) -> None:
        self.sinks = list(sinks)
        self.wants_payload = any(s.wants_payload for s in self.sinks)
        self.wants_poses = any(s.wants_poses for s in self.sinks)
        self.wants_raw = any(s.wants_raw for s in self.sinks)
        imu_sinks = [s for s in self.sinks if s.wants_imu]
        self.wants_imu = bool(imu_sinks)
        for name in ("raw", "pose", "stride", "imu", "event"):
            targets = _overriding(imu_sinks if name == "imu" else self.sinks, name)
            if len(targets) == 1:
                setattr(self, name, targets[0])
            elif not targets:
                setattr(self, name, _ignore)
            else:
                setattr(self, f"_{name}", targets)
        asks = _overriding(imu_sinks, "imu_wanted")
        if len(asks) < len(imu_sinks):  # a sink that does not override it wants every segment
            self.imu_wanted = _always  # type: ignore[method-assign,assignment]
        elif len(asks) == 1:
            self.imu_wanted = asks[0]  # type: ignore[method-assign,assignment]
        elif not asks:  # no sink takes IMU samples at all
            self.imu_wanted = _never  # type: ignore[method-assign,assignment]
        self._imu_wanted = asks
        posers = [s for s in self.sinks if s.wants_poses]
        filters = _overriding(posers, "pose_wanted")
        if len(filters) < len(posers):  # a pose sink that does not filter wants every pose
            self.pose_wanted = _always  # type: ignore[method-assign,assignment]
        elif len(filters) == 1:
            self.pose_wanted = filters[0]  # type: ignore[method-assign,assignment]
        self._pose_wanted = filters

    def raw(self, frame: bytes, recv_ns: int, seq: int) -> None:
        for f in self._raw:
            f(frame, recv_ns, seq)

    def pose(self, msg: dict[str, Any], payload: bytes) -> None:
        for f in self._pose:
            f(msg, payload)

    def stride(self, msg: dict[str, Any], payload: bytes) -> None:
        for f in self._stride:
            f(msg, payload)

    def imu(self, segment: str, msg: dict[str, Any], payload: bytes) -> None:
        for f in self._imu:
            f(segment, msg, payload)

    def imu_wanted(self, segment: str) -> bool:
        for f in self._imu_wanted:  # noqa: SIM110 - any() over a generator is one more frame per call
            if f(segment):
                return True
        return False

    def pose_wanted(self, stamp_ns: int) -> bool:
        for f in self._pose_wanted:  # noqa: SIM110 - as imu_wanted
            if f(stamp_ns):
                return True
        return False

    def event(self, kind: str, detail: dict[str, Any]) -> None:
        for f in self._event:
            f(kind, detail)


def _overriding(sinks: Sequence[Sink], name: str) -> list[Any]:
    """The bound ``name`` methods of the sinks whose class overrides ``Sink.name``."""
    base = getattr(Sink, name)
    return [getattr(s, name) for s in sinks if getattr(type(s), name, base) is not base]


def _ignore(*args: Any) -> None:
    return None


def _always(arg: Any) -> bool:
    return True


def _never(arg: Any) -> bool:
    return False
