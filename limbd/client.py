"""A small typed client for limbd's Zenoh output, for other Python processes.

Why: a subscriber should not need to know Zenoh's config traps (JSON5 strings, multicast,
the exit hang of callback subscribers left open) nor our JSON shapes. Three lines::

    import limbd.client
    with limbd.client.connect() as c:          # tcp/127.0.0.1:7447, retry 200 → 500 ms
        for pose in c.poses():
            print(pose.t, pose.knee, pose.knee_flexion_deg)

The session is a *peer* that listens nowhere and connects to the daemon's endpoint, so it opens
at once even when the daemon is not up yet and reconnects within ~0.5 s when it restarts.
Through a Zenoh router (a lab: ``docs/lab.md``) it must be a *client* instead (``mode="client"``):
a Zenoh 1.x router does not forward between two peers that only it connects, so a peer subscriber
of the router would see nothing. ``discover()`` lists the daemons reachable there, with their info.
Subscriptions hand samples from Zenoh's thread to a bounded queue (the oldest is dropped when a
consumer is slow: a pose stream is only worth its latest values), so no Zenoh call ever happens
inside a callback.
"""

from __future__ import annotations

import contextlib
import queue
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, TypeVar

import zenoh

from limbd.sinks import messages as m
from limbd.sinks.zenoh_session import (
    CLIENT_RETRY,
    DEFAULT_ENDPOINT,
    build_config,
    close_session,
    open_session,
)

__all__ = ["DEFAULT_ENDPOINT", "Client", "Daemon", "Pose", "Received", "Status", "Stride", "connect", "discover"]

#: ``peer``: connect to daemons directly (one or several endpoints); ``client``: through a router
MODES = ("peer", "client")

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
T = TypeVar("T")


def _vec(v: Any) -> Any:
    return None if v is None else tuple(float(c) for c in v)


@dataclass(frozen=True)
class Received:
    """One sample as it came over Zenoh (what ``limbd echo`` prints)."""

    key: str
    encoding: str
    payload: bytes
    attachment: m.Attachment | None
    kind: str = "put"  # or "delete" (liveliness: the token went away)

    def value(self) -> Any:
        """The payload as JSON if it is JSON, else as text, else as bytes."""
        if self.encoding.startswith("application/json") or self.payload[:1] in (b"{", b"["):
            try:
                return m.decode(self.payload)
            except ValueError:
                pass
        try:
            return self.payload.decode()
        except UnicodeDecodeError:
            return self.payload


@dataclass(frozen=True)
class Pose:
    """A ``limbd.LimbPose``; joint positions in m (world frame), angles in degrees."""

    key: str
    t: float
    seq: int
    stamp_ns: int
    ankle: Vec3 | None
    knee: Vec3 | None
    hip: Vec3 | None
    foot_position: Vec3 | None
    foot_velocity: Vec3 | None
    q: dict[str, Quat]  # segment -> [w, x, y, z], segment->world
    hip_flexion_deg: float | None
    knee_flexion_deg: float | None
    ankle_dorsiflexion_deg: float | None
    phase: str | None
    stance: bool
    stride: int
    replay: bool
    raw: dict[str, Any] = field(repr=False, compare=False)

    @classmethod
    def from_message(cls, msg: dict[str, Any], key: str = "") -> Pose:
        joints = msg.get("joints") or {}
        foot = msg.get("foot") or {}
        angles = msg.get("angles_deg") or {}
        segs = msg.get("segments") or {}
        return cls(
            key=key,
            t=float(msg.get("t", 0.0)),
            seq=int(msg.get("seq", 0)),
            stamp_ns=int(msg.get("stamp_ns", 0)),
            ankle=_vec(joints.get("ankle")),
            knee=_vec(joints.get("knee")),
            hip=_vec(joints.get("hip")),
            foot_position=_vec(foot.get("position")),
            foot_velocity=_vec(foot.get("velocity")),
            q={s: tuple(v["q"]) for s, v in segs.items() if isinstance(v, dict) and "q" in v},
            hip_flexion_deg=angles.get("hip_flexion"),
            knee_flexion_deg=angles.get("knee_flexion"),
            ankle_dorsiflexion_deg=angles.get("ankle_dorsiflexion"),
            phase=msg.get("phase"),
            stance=bool(msg.get("stance", False)),
            stride=int(msg.get("stride", 0)),
            replay=bool(msg.get("replay", False)),
            raw=msg,
        )


@dataclass(frozen=True)
class Stride:
    """A ``limbd.Stride``."""

    key: str
    index: int
    t_start: float
    t_end: float
    length_m: float
    length_3d_m: float | None
    height_change_m: float | None
    duration_s: float
    speed_mps: float | None
    clearance_m: float | None
    start: Vec3 | None
    end: Vec3 | None
    phases_s: dict[str, float]
    replay: bool
    raw: dict[str, Any] = field(repr=False, compare=False)

    @classmethod
    def from_message(cls, msg: dict[str, Any], key: str = "") -> Stride:
        return cls(
            key=key,
            index=int(msg.get("index", 0)),
            t_start=float(msg.get("t_start", 0.0)),
            t_end=float(msg.get("t_end", 0.0)),
            length_m=float(msg.get("length_m", 0.0)),
            length_3d_m=msg.get("length_3d_m"),
            height_change_m=msg.get("height_change_m"),
            duration_s=float(msg.get("duration_s", 0.0)),
            speed_mps=msg.get("speed_mps"),
            clearance_m=msg.get("clearance_m"),
            start=_vec(msg.get("start")),
            end=_vec(msg.get("end")),
            phases_s=dict(msg.get("phases_s") or {}),
            replay=bool(msg.get("replay", False)),
            raw=msg,
        )


@dataclass(frozen=True)
class Daemon:
    """A daemon found by :func:`discover`: its key prefix and its ``limbd.DeviceInfo`` (or ``None``)."""

    prefix: str
    info: dict[str, Any] | None

    def to_dict(self) -> dict[str, Any]:
        return {"prefix": self.prefix, "info": self.info}


@dataclass(frozen=True)
class Status:
    """A ``limbd.Status`` (the commonly used fields; everything else in ``raw``)."""

    key: str
    stamp_ns: int
    link: str
    recording: str
    lost_samples: int
    frames: int
    measured_rate_hz: float | None
    replay: bool
    raw: dict[str, Any] = field(repr=False, compare=False)

    @classmethod
    def from_message(cls, msg: dict[str, Any], key: str = "") -> Status:
        return cls(
            key=key,
            stamp_ns=int(msg.get("stamp_ns", 0)),
            link=str((msg.get("link") or {}).get("state", "")),
            recording=str((msg.get("recording") or {}).get("state", "")),
            lost_samples=int(msg.get("lost_samples", 0)),
            frames=int(msg.get("frames", 0)),
            measured_rate_hz=msg.get("measured_rate_hz"),
            replay=bool(msg.get("replay", False)),
            raw=msg,
        )


def _received(sample: zenoh.Sample) -> Received:
    att = sample.attachment
    return Received(
        key=str(sample.key_expr),
        encoding=str(sample.encoding),
        payload=sample.payload.to_bytes(),
        attachment=m.unpack_attachment(att.to_bytes()) if att is not None else None,
        kind="delete" if sample.kind == zenoh.SampleKind.DELETE else "put",
    )


class Client:
    """A Zenoh session subscribed to one or more limbd daemons under ``prefix``.

    ``prefix`` may hold wildcards: the default ``limbd/**`` follows every daemon on the endpoint.
    """

    def __init__(
        self,
        endpoint: str | Sequence[str] = DEFAULT_ENDPOINT,
        prefix: str = "limbd/**",
        *,
        queue_size: int = 256,
        multicast_scouting: bool = False,
        config_file: str = "",
        mode: str = "peer",
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, not {mode!r}")
        endpoints = [endpoint] if isinstance(endpoint, str) else list(endpoint)
        self.prefix = prefix.rstrip("/")
        self.queue_size = queue_size
        self.mode = mode
        cfg = build_config(
            mode=mode,
            listen=(),
            connect=endpoints,
            multicast_scouting=multicast_scouting,
            config_file=config_file,
            retry=CLIENT_RETRY,
        )
        self._session: zenoh.Session | None = open_session(cfg, f"a client of {', '.join(endpoints)}")
        self._subs: list[Any] = []

    # -------------------------------------------------------------- streams

    def subscribe(
        self,
        keyexpr: str,
        *,
        timeout: float | None = None,
        count: int | None = None,
        liveliness: bool = False,
    ) -> Iterator[Received]:
        """Every sample on ``keyexpr`` until ``count`` samples or ``timeout`` s without one.

        With ``liveliness=True`` the stream is the liveliness tokens on ``keyexpr`` (already
        present ones first): ``kind`` ``put`` when a daemon appears, ``delete`` when it goes.
        """
        session = self._require()
        q: queue.Queue[Received] = queue.Queue(maxsize=self.queue_size)

        def on_sample(sample: zenoh.Sample) -> None:  # Zenoh's thread: no Zenoh calls, no blocking
            item = _received(sample)
            while True:
                try:
                    q.put_nowait(item)
                    return
                except queue.Full:
                    with contextlib.suppress(queue.Empty):
                        q.get_nowait()

        if liveliness:
            sub = session.liveliness().declare_subscriber(keyexpr, on_sample, history=True)
        else:
            sub = session.declare_subscriber(keyexpr, on_sample)
        self._subs.append(sub)
        try:
            n = 0
            last = time.monotonic()
            while count is None or n < count:
                try:
                    item = q.get(timeout=0.2)
                except queue.Empty:
                    if self._session is None:
                        return
                    if timeout is not None and time.monotonic() - last >= timeout:
                        return
                    continue
                last = time.monotonic()
                n += 1
                yield item
        finally:
            with contextlib.suppress(Exception):
                self._subs.remove(sub)
            with contextlib.suppress(Exception):
                sub.undeclare()

    def _typed(
        self, suffix: str, make: Callable[[dict[str, Any], str], T], timeout: float | None, count: int | None
    ) -> Iterator[T]:
        for r in self.subscribe(f"{self.prefix}/{suffix}", timeout=timeout, count=count):
            try:
                msg = m.decode(r.payload)
            except ValueError:
                continue
            if isinstance(msg, dict):
                yield make(msg, r.key)

    def poses(self, timeout: float | None = None, count: int | None = None) -> Iterator[Pose]:
        """Live poses (100 Hz per daemon); ends after ``count`` or ``timeout`` s of silence."""
        return self._typed("pose", Pose.from_message, timeout, count)

    def strides(self, timeout: float | None = None, count: int | None = None) -> Iterator[Stride]:
        """Each completed stride."""
        return self._typed("stride", Stride.from_message, timeout, count)

    def statuses(self, timeout: float | None = None, count: int | None = None) -> Iterator[Status]:
        """The daemons' 1 Hz status."""
        return self._typed("status", Status.from_message, timeout, count)

    # -------------------------------------------------------------- queries

    def _get(self, selector: str, timeout: float) -> list[Received]:
        out = []
        for reply in self._require().get(selector, timeout=timeout):
            if reply.ok is not None:
                out.append(_received(reply.ok))
        return out

    def latest_pose(self, timeout: float = 2.0) -> Pose | None:
        """The newest pose of (one of) the daemons, by query; ``None`` if none answers."""
        for r in self._get(f"{self.prefix}/pose", timeout):
            return Pose.from_message(m.decode(r.payload), r.key)
        return None

    def info(self, timeout: float = 2.0) -> list[dict[str, Any]]:
        """The ``limbd.DeviceInfo`` of every daemon that answers."""
        return [m.decode(r.payload) for r in self._get(f"{self.prefix}/info", timeout)]

    def alive(self, timeout: float = 1.0) -> list[str]:
        """Prefixes of the daemons whose liveliness token is present now."""
        keys = []
        for reply in self._require().liveliness().get(f"{self.prefix}/alive", timeout=timeout):
            if reply.ok is not None:
                keys.append(str(reply.ok.key_expr).removesuffix("/alive"))
        return keys

    def discover(self, timeout: float = 2.0) -> list[Daemon]:
        """The daemons whose liveliness token is present now, each with its ``limbd.DeviceInfo``.

        Why by liveliness: it lists exactly who is up, through a router too, without scanning a
        LAN (no multicast, no gossip); the info is then asked of each prefix found (``None`` if
        that daemon did not answer within ``timeout``).
        """
        prefixes = sorted(set(self.alive(timeout=timeout)))
        infos: dict[str, dict[str, Any]] = {}
        if prefixes:
            for r in self._get(f"{self.prefix}/info", timeout):
                try:
                    msg = m.decode(r.payload)
                except ValueError:
                    continue
                if isinstance(msg, dict):
                    infos[r.key.removesuffix("/info")] = msg
        return [Daemon(p, infos.get(p)) for p in prefixes]

    def wait_alive(self, timeout: float = 5.0) -> list[str]:
        """Poll :meth:`alive` until a daemon is there (or ``timeout``); returns what was found."""
        deadline = time.monotonic() + timeout
        while True:
            found = self.alive(timeout=min(1.0, max(0.1, deadline - time.monotonic())))
            if found or time.monotonic() >= deadline:
                return found
            time.sleep(0.1)

    # -------------------------------------------------------------- lifetime

    def _require(self) -> zenoh.Session:
        if self._session is None:
            raise RuntimeError("client is closed")
        return self._session

    def close(self) -> None:
        """Undeclare the subscriptions and close the session (idempotent)."""
        session, self._session = self._session, None
        for sub in self._subs:
            with contextlib.suppress(Exception):
                sub.undeclare()
        self._subs.clear()
        close_session(session)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def connect(endpoint: str | Sequence[str] = DEFAULT_ENDPOINT, prefix: str = "limbd/**", **kwargs: Any) -> Client:
    """Open a :class:`Client` (use it as a context manager so the session is always closed)."""
    return Client(endpoint, prefix, **kwargs)


def discover(
    endpoint: str | Sequence[str] = DEFAULT_ENDPOINT,
    prefix: str = "limbd/**",
    *,
    timeout: float = 2.0,
    wait: float = 0.0,
    **kwargs: Any,
) -> list[Daemon]:
    """The daemons reachable at ``endpoint`` (a daemon, or a router with ``mode="client"``).

    ``wait`` > 0: keep looking that long for a first daemon (a session needs a moment to connect).
    """
    with Client(endpoint, prefix, **kwargs) as c:
        deadline = time.monotonic() + wait
        while True:
            found = c.discover(timeout=timeout)
            if found or time.monotonic() >= deadline:
                return found
            time.sleep(0.1)
