"""Opening Zenoh sessions the limbd way, for the daemon, the client and the CLI verbs.

Why this exists: Zenoh's defaults suit a robot LAN, not a waist-worn host. A default peer listens
on every interface and announces itself by multicast; limbd's default is loopback only, no
multicast (ecosystem.md §1.2). Every key is set with ``insert_json5`` and a JSON-encoded value
(a bare Python string or bool raises). And a process that leaves a session open can hang at
interpreter exit (§1.10), so every session opened here is also closed by an ``atexit`` hook.
"""

from __future__ import annotations

import atexit
import contextlib
import json
import logging
import threading
from collections.abc import Sequence
from typing import Any

import zenoh

from limbd.errors import ConfigError, RuntimeFailure
from limbd.host.proc_fds import open_files

log = logging.getLogger(__name__)

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
#: connect retry for clients: catch a restarting daemon within ~0.5 s (ecosystem.md §1.8)
CLIENT_RETRY = {"period_init_ms": 200, "period_max_ms": 500, "period_increase_factor": 2}


def build_config(
    *,
    mode: str = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    multicast_scouting: bool = False,
    config_file: str = "",
    retry: dict[str, Any] | None = None,
) -> zenoh.Config:
    """A ``zenoh.Config``: the optional JSON5 file first (TLS, access control), our keys on top.

    ``listen=()`` really means "listen nowhere" (the list is set explicitly, so Zenoh's default
    ``tcp/[::]:0`` on all interfaces never applies).
    """
    if config_file:
        try:
            cfg = zenoh.Config.from_file(config_file)
        except Exception as exc:  # zenoh raises ZError for missing files and bad JSON5 alike
            raise ConfigError(f"[zenoh] config_file {config_file}: {_first_line(exc)}") from None
    else:
        cfg = zenoh.Config()
    items: list[tuple[str, str, Any]] = [
        ("mode", "mode", mode),
        ("scouting/multicast/enabled", "multicast_scouting", bool(multicast_scouting)),
        ("listen/endpoints", "listen", list(listen)),
        ("connect/endpoints", "connect", list(connect)),
    ]
    if retry:
        items.append(("connect/retry", "connect retry", retry))
    for key, name, value in items:
        try:
            cfg.insert_json5(key, json.dumps(value))
        except Exception as exc:  # e.g. an endpoint that is not <protocol>/<address>: name the key
            shown = ", ".join(map(str, value)) if isinstance(value, list) else value
            raise ConfigError(f"[zenoh] {name} {shown}: {_json5_reason(exc)}") from None
    return cfg


def _json5_reason(exc: BaseException) -> str:
    """zenoh's ``Json5Err(Message { msg: "Endpoints must be ...: bogus", ... })`` -> the message."""
    line = _first_line(exc)
    start = line.find('msg: "')
    if start < 0:
        return line
    msg = line[start + 6 :]
    end = msg.find('"')
    return (msg[:end] if end >= 0 else msg).strip()


_open_sessions: set[zenoh.Session] = set()
_lock = threading.Lock()


def open_session(cfg: zenoh.Config, what: str) -> zenoh.Session:
    """``zenoh.open`` with a one-line error (e.g. the port is taken) and an exit-time close."""
    try:
        session = zenoh.open(cfg)
    except Exception as exc:
        raise RuntimeFailure(f"zenoh: cannot open a session for {what}: {_first_line(exc)}") from None
    with _lock:
        _open_sessions.add(session)
    return session


def close_session(session: zenoh.Session | None) -> None:
    """Close and forget; never raises (closing twice is harmless in zenoh 1.10)."""
    if session is None:
        return
    with _lock:
        _open_sessions.discard(session)
    try:
        session.close()
    except Exception as exc:  # pragma: no cover - defensive
        log.debug("zenoh session close: %s", exc)


@atexit.register
def _close_all() -> None:
    """Whatever a caller forgot to close: a left-open callback subscriber hangs the exit."""
    with _lock:
        left = list(_open_sessions)
        _open_sessions.clear()
    for s in left:
        with contextlib.suppress(Exception):
            s.close()


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    line = text.splitlines()[0]
    # zenoh appends " at /root/.cargo/.../file.rs:NN." source locations: noise for a user
    cut = line.find(" at /")
    line = line[:cut] if cut > 0 else line
    return line.replace("[", "").replace("]", "")


def in_use(exc: BaseException) -> bool:
    """True if a session failed to open because its listen address is taken (EADDRINUSE)."""
    return "in use" in str(exc).lower()


def socket_inodes(pid: int | str = "self") -> set[str]:
    """The inodes of the sockets process ``pid`` holds open (its fds ``socket:[INODE]`` in
    ``/proc``; empty where that cannot be read): the key into ``/proc/<pid>/net/*``."""
    return {target[8:-1] for _fd, target in open_files(pid) if target.startswith("socket:[")}


def listening_tcp_ports(pid: int | str = "self") -> set[int]:
    """The TCP ports process ``pid`` listens on, read from ``/proc`` (Linux; empty elsewhere).

    Why: zenoh-python does not tell which port ``tcp/127.0.0.1:0`` got. The OS does: a
    listening socket of this process is one of its fds (``socket:[INODE]``) whose inode is in
    ``/proc/<pid>/net/tcp{,6}`` in state 0A (LISTEN). So a listener can take a port the OS picks,
    free by construction, instead of guessing one (bind-then-close races with anyone else).
    """
    inodes = socket_inodes(pid)
    if not inodes:
        return set()
    ports: set[int] = set()
    for table in ("tcp", "tcp6"):
        try:
            with open(f"/proc/{pid}/net/{table}") as f:
                rows = f.read().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            cols = row.split()
            if len(cols) > 9 and cols[3] == "0A" and cols[9] in inodes:
                ports.add(int(cols[1].rsplit(":", 1)[1], 16))
    return ports
