"""Live output of the daemon on Eclipse Zenoh: poses, strides, IMU data, status, info, liveliness.

Why it looks like this (ecosystem.md §1):
- an in-process *peer* session, loopback only and no multicast by default: no router to install,
  nothing announced or reachable beyond the host unless the config says so;
- declared publishers with the schema name in the encoding, so a generic Zenoh tool can tell a
  ``limbd.LimbPose`` from a ``limbd.Status``; poses use DROP / REAL_TIME because a late pose is
  worthless and the 100 Hz loop must never block on a slow subscriber (every other key uses DROP
  too, for the same reason). Not *express*: an express pose takes a transmission batch of its own,
  so the burst of poses a starved host puts after a stall (10 frames waiting in the tty after
  100 ms) overflowed the queue and was dropped — with 8 daemons through a router on a loaded
  2-core host, 2-8 % of all poses (tests/test_lab_router.py). Batched, the burst shares a batch;
  Zenoh holds a message back for batching only while the link is busy, so an idle link sends
  each pose at once as before;
- the attachment starts like rmw_zenoh's (8 B seq, 8 B source stamp) so a bridge can reuse it;
- queryables are served from worker threads through channels, never from callbacks: calling
  Zenoh from a callback can deadlock (zenoh-python docs/concepts.rst), and callback entities
  hang the interpreter at exit;
- ``close()`` is idempotent and bounded: ``session.close()`` also ends the workers' ``recv()``.
"""

from __future__ import annotations

import atexit
import logging
import threading
import time
import weakref
from collections.abc import Callable, Mapping
from typing import Any

import zenoh

from limbd.config import ZenohConfig
from limbd.sinks import messages as m
from limbd.sinks.zenoh_session import build_config, close_session, open_session

log = logging.getLogger(__name__)

#: the only commands a remote peer may send, and only when ``[zenoh] accept_commands = true``
COMMANDS: dict[str, str] = {
    "realign": "restart the initial alignment (stand still for a few seconds); changes no device setting",
}

CommandHandler = Callable[[str, dict[str, Any]], Any]


class ZenohPublisher:
    """One daemon's presence on Zenoh under ``prefix`` (e.g. ``limbd/waist/right_leg``).

    ``info`` is the ``limbd.DeviceInfo`` served by ``<prefix>/info`` (update it with
    :meth:`set_info` once the bus is up). ``on_command(name, args)`` is called from a worker thread
    for an accepted command; it should only hand the request over (set a flag, put on a queue).
    ``replay=True`` marks everything published as a replay (attachment flag + ``"replay": true``).
    """

    def __init__(
        self,
        zenoh_config: ZenohConfig,
        prefix: str,
        info: Mapping[str, Any],
        *,
        on_command: CommandHandler | None = None,
        replay: bool = False,
    ) -> None:
        self.prefix = prefix.rstrip("/")
        self.replay = replay
        self.errors = 0  # failed puts (never raised into the caller's loop)
        self.published = 0
        self._closed = False
        self._close_lock = threading.Lock()
        self._on_command = on_command
        self._accept_commands = bool(zenoh_config.accept_commands)
        self._latest_pose: tuple[bytes, bytes] | None = None
        self._info: dict[str, Any] = {}
        self._info_payload = b"{}"
        self._imu: dict[str, Any] = {}
        self._imu_matching: dict[str, bool] = {}  # segment -> a subscriber matches (kept by a listener)
        self._imu_listeners: list[Any] = []
        self._workers: list[threading.Thread] = []
        self.keys = {
            "pose": f"{self.prefix}/pose",
            "stride": f"{self.prefix}/stride",
            "imu": f"{self.prefix}/imu/{{segment}}",
            "status": f"{self.prefix}/status",
            "info": f"{self.prefix}/info",
            "alive": f"{self.prefix}/alive",
        }
        if self._accept_commands:
            self.keys["command"] = f"{self.prefix}/command"
        self.set_info(info)
        _LIVE.add(self)

        cfg = build_config(
            mode="peer",
            listen=zenoh_config.listen,
            connect=zenoh_config.connect,
            multicast_scouting=zenoh_config.multicast_scouting,
            config_file=zenoh_config.config_file,
        )
        if not zenoh_config.config_file:  # a user's own file tunes the transport itself
            # The REAL_TIME queue holds 2 batches by default: a 2 ms CPU hiccup on a busy 2-core
            # host dropped ~2 % of poses (then express: a batch each). 8 batches of poses now.
            cfg.insert_json5("transport/link/tx/queue/size/real_time", "8")
        self._session = open_session(cfg, f"publishing on {self.prefix}")
        try:
            s = self._session
            self._pose_pub = s.declare_publisher(
                self.keys["pose"],
                encoding=self._encoding(m.LIMB_POSE),
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.REAL_TIME,
                express=False,  # bursts after a stall must share batches (see the module docstring)
            )
            self._stride_pub = s.declare_publisher(
                self.keys["stride"],
                encoding=self._encoding(m.STRIDE),
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.DATA,
            )
            self._status_pub = s.declare_publisher(
                self.keys["status"],
                encoding=self._encoding(m.STATUS),
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.DATA,
            )
            self._token = s.liveliness().declare_token(self.keys["alive"])
            self._serve(self.keys["info"], self._answer_info)
            self._serve(self.keys["pose"], self._answer_pose)
            if self._accept_commands:
                self._serve(self.keys["command"], self._answer_command)
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------ publishing (daemon loop)

    def publish_pose(self, msg: Mapping[str, Any], payload: bytes | None = None) -> bytes:
        """Publish a ``limbd.LimbPose``; returns the encoded bytes (reuse them for the recording)."""
        data = payload if payload is not None else self._encode(msg)
        att = m.pack_attachment(msg.get("seq", 0), msg.get("stamp_ns") or time.time_ns(), self.replay)
        self._latest_pose = (data, att)
        self._put(self._pose_pub, data, att)
        return data

    def publish_stride(self, msg: Mapping[str, Any], payload: bytes | None = None) -> bytes:
        """Publish a ``limbd.Stride``."""
        data = payload if payload is not None else self._encode(msg)
        att = m.pack_attachment(msg.get("index", 0), msg.get("stamp_ns") or time.time_ns(), self.replay)
        self._put(self._stride_pub, data, att)
        return data

    def publish_imu(self, segment: str, msg: Mapping[str, Any], payload: bytes | None = None) -> bytes:
        """Publish a ``limbd.ImuSample`` on ``<prefix>/imu/<segment>`` (publisher declared on first use)."""
        pub = self._imu.get(segment)
        if pub is None:
            pub = self._declare_imu(segment)
        if pub is None:
            return b""
        data = payload if payload is not None else self._encode(msg)
        att = m.pack_attachment(msg.get("seq", 0), msg.get("stamp_ns") or time.time_ns(), self.replay)
        self._put(pub, data, att)
        return data

    def publish_status(self, msg: Mapping[str, Any], payload: bytes | None = None) -> bytes:
        """Publish a ``limbd.Status`` (1 Hz)."""
        if self.replay and not msg.get("replay"):
            msg = {**msg, "replay": True}
            payload = None
        data = payload if payload is not None else self._encode(msg)
        att = m.pack_attachment(0, msg.get("stamp_ns") or time.time_ns(), self.replay)
        self._put(self._status_pub, data, att)
        return data

    def set_info(self, info: Mapping[str, Any]) -> None:
        """Replace the ``limbd.DeviceInfo`` answered by ``<prefix>/info`` (e.g. after bring-up)."""
        full = dict(info)
        full.setdefault("prefix", self.prefix)
        full.setdefault("keys", {k: v for k, v in self.keys.items()})
        full.setdefault("commands", sorted(COMMANDS) if self._accept_commands else [])
        if self.replay:
            full["replay"] = True
        if "version" not in full:
            from limbd import __version__

            full["version"] = __version__
        self._info = full
        self._info_payload = m.encode(full)

    def imu_wanted(self, segment: str) -> bool:
        """Whether a subscriber matches ``<prefix>/imu/<segment>`` right now.

        Why: 3 IMU messages per sample are most of what the daemon puts, and the usual consumer
        (a pose viewer, or nobody while the wearer walks) wants none of them. The answer is a
        flag kept by a matching listener (no native call per sample); the publisher is declared
        on the first question, so a subscriber that comes later is seen at once.
        """
        if segment not in self._imu and self._declare_imu(segment) is None:
            return False
        return self._imu_matching.get(segment, False)

    def _declare_imu(self, segment: str) -> Any:
        if self._closed:
            return None
        pub = self._session.declare_publisher(
            f"{self.prefix}/imu/{segment}",
            encoding=self._encoding(m.IMU_SAMPLE),
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.DATA_HIGH,
        )

        def on_matching(status: Any) -> None:
            self._imu_matching[segment] = bool(status.matching)

        try:
            self._imu_listeners.append(pub.declare_matching_listener(on_matching))
            self._imu_matching[segment] = bool(pub.matching_status.matching)
        except Exception as exc:  # no matching status: publish always, as before
            log.debug("imu/%s: no matching listener (%s); publishing always", segment, exc)
            self._imu_matching[segment] = True
        self._imu[segment] = pub
        return pub

    @property
    def matching_pose_subscribers(self) -> bool:
        """Whether anyone subscribes to poses right now (``matching_status`` is mistyped as bool)."""
        try:
            return bool(self._pose_pub.matching_status.matching)
        except Exception:
            return False

    def close(self) -> None:
        """Undeclare everything and close the session. Idempotent; never raises, never blocks long."""
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
        # The references stay: a late publish_*() finds ``_closed`` set and does nothing.
        for name in ("_token", "_pose_pub", "_stride_pub", "_status_pub"):
            entity = self.__dict__.get(name)
            if entity is not None:
                _undeclare(entity)
        for listener in self._imu_listeners:
            _undeclare(listener)
        for pub in self._imu.values():
            _undeclare(pub)
        # Queryables are borrowed by their workers' recv(); closing the session ends the recv
        # ("channel is empty and closed") and undeclares them.
        close_session(self.__dict__.get("_session"))
        for t in self._workers:
            t.join(timeout=1.0)

    def __enter__(self) -> ZenohPublisher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ internals

    def _encoding(self, schema: str) -> zenoh.Encoding:
        return zenoh.Encoding.APPLICATION_JSON.with_schema(schema)

    def _encode(self, msg: Mapping[str, Any]) -> bytes:
        if self.replay and not msg.get("replay"):
            msg = {**msg, "replay": True}
        return m.encode(msg)

    def _put(self, pub: Any, data: bytes, att: bytes) -> None:
        if self._closed:
            return
        try:
            pub.put(data, attachment=att)
            self.published += 1
        except Exception as exc:
            self.errors += 1
            if self.errors == 1 or self.errors % 1000 == 0:
                log.warning("zenoh put failed (%d so far): %s", self.errors, exc)

    def _serve(self, key: str, answer: Callable[[Any], None]) -> None:
        queryable = self._session.declare_queryable(key)  # default handler: a FIFO channel

        def work() -> None:
            while True:
                try:
                    query = queryable.recv()
                except Exception:  # closed: the session is gone
                    return
                try:
                    with query:
                        answer(query)
                except Exception as exc:
                    log.debug("query on %s: %s", key, exc)

        t = threading.Thread(target=work, name=f"zenoh-queryable {key}", daemon=True)
        t.start()
        self._workers.append(t)

    def _answer_info(self, query: Any) -> None:
        query.reply(self.keys["info"], self._info_payload, encoding=self._encoding(m.DEVICE_INFO))

    def _answer_pose(self, query: Any) -> None:
        latest = self._latest_pose
        if latest is None:
            return  # nothing yet (aligning): no reply, the get ends empty
        query.reply(self.keys["pose"], latest[0], encoding=self._encoding(m.LIMB_POSE), attachment=latest[1])

    def _answer_command(self, query: Any) -> None:
        if str(query.key_expr) != self.keys["command"]:
            return  # a wildcard get (e.g. limbd/**) is not a command: commands are addressed exactly
        name, args = _parse_command(query)
        enc = zenoh.Encoding.APPLICATION_JSON
        if name not in COMMANDS:
            known = ", ".join(sorted(COMMANDS))
            err = {"ok": False, "error": f"unknown command {name!r} (accepted: {known})"}
            query.reply_err(m.encode(err), encoding=enc)
            return
        if self._on_command is None:
            err = {"ok": False, "error": "commands are not handled by this process"}
            query.reply_err(m.encode(err), encoding=enc)
            return
        try:
            result = self._on_command(name, args)
        except Exception as exc:
            query.reply_err(m.encode({"ok": False, "command": name, "error": str(exc)}), encoding=enc)
            return
        body: dict[str, Any] = {"ok": True, "command": name}
        if result is not None:
            body["result"] = result
        query.reply(self.keys["command"], m.encode(body), encoding=enc)


def _parse_command(query: Any) -> tuple[str, dict[str, Any]]:
    """``get('<prefix>/command?command=realign')`` or a JSON payload ``{"command": "realign"}``."""
    args: dict[str, Any] = {}
    payload = query.payload
    if payload is not None:
        try:
            body = m.decode(payload.to_bytes())
            if isinstance(body, dict):
                args = body
        except ValueError:  # not JSON; maybe not even UTF-8 (to_string() would raise: no reply at all)
            args = {"command": payload.to_bytes().decode("utf-8", "replace").strip()}
    name = args.pop("command", None)
    if name is None:
        try:
            name = query.parameters.get("command")
        except Exception:
            name = None
    return str(name or ""), args


def _undeclare(entity: Any) -> None:
    try:
        entity.undeclare()
    except Exception as exc:  # already gone with the session
        log.debug("undeclare: %s", exc)


#: Publishers not closed yet. Their queryable workers sit in a native ``recv()``; if the
#: interpreter finalises while they do, glibc's forced unwind through Rust aborts the process
#: ("FATAL: exception not rethrown"). Registered after zenoh_session's hook, so it runs first.
_LIVE: weakref.WeakSet[ZenohPublisher] = weakref.WeakSet()


@atexit.register
def _close_live_publishers() -> None:
    for pub in list(_LIVE):
        pub.close()
