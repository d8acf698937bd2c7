"""Republish a recording's poses, strides, IMU data and status on Zenoh at the recorded pace.

Messages go out on the same key expressions as from the daemon, marked as a replay: the
attachment's replay flag is set and every JSON payload carries "replay": true (payload times
stay as recorded). The key prefix comes from --prefix, else --config, else the recording's own
config metadata. The replay listens on [zenoh] listen (default tcp/127.0.0.1:7447; use --listen
when a daemon already holds that port). Ctrl-C or SIGTERM stops it cleanly.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import time
from typing import Any

from msgspec.structs import replace

from limbd.errors import RuntimeFailure, UsageError

log = logging.getLogger(__name__)

TOPICS = ("/limb/pose", "/limb/stride", "/limb/imu", "/limb/status")


class _Terminated(BaseException):
    """Raised from the SIGTERM handler so a sleep ends at once.

    A BaseException, as KeyboardInterrupt: an ``except Exception`` on the way (the MCAP
    reader takes any Exception for the end of the good data) must not swallow it, which made
    ``replay --loop`` start the next pass instead of stopping."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="an MCAP recording (.mcap, or a .part left by a killed daemon)")
    p.add_argument(
        "--speed", type=float, default=1.0, metavar="X", help="playback speed factor (0: as fast as possible)"
    )
    p.add_argument("--loop", action="store_true", help="start over at the end, until interrupted")
    p.add_argument("--config", metavar="CFG", help="limbd TOML config for [zenoh] and [body] side")
    p.add_argument("--prefix", help="key prefix to publish under (default: from the config or the recording)")
    p.add_argument("--listen", action="append", metavar="EP", help="Zenoh listen endpoint (repeatable)")
    p.add_argument("--connect", action="append", metavar="EP", help="Zenoh endpoint to connect to (repeatable)")
    p.add_argument(
        "--wait",
        type=float,
        default=0.0,
        metavar="S",
        help="wait up to S seconds for a pose subscriber before starting",
    )


def _recorded_prefix(meta: dict[str, dict[str, str]]) -> str | None:
    """The prefix the recording daemon used, from its config metadata.

    The daemon stores the whole config as ``config.json``; tables stored one per key
    (``config.zenoh``, ``config.body``) are read too. ``{hostname}`` expands to this host's name:
    the replay is what publishes now.
    """
    central = meta.get("central", {}).get("prefix")  # a `limbd record` file: the prefix it heard
    if central:
        return central
    rec = meta.get("config", {})
    try:
        if "json" in rec:
            whole = json.loads(rec["json"])
            zen, body = whole.get("zenoh"), whole.get("body")
        else:
            zen = json.loads(rec["zenoh"]) if "zenoh" in rec else None
            body = json.loads(rec["body"]) if "body" in rec else None
    except (ValueError, AttributeError):
        return None
    if isinstance(zen, dict) and zen.get("key_prefix"):
        from limbd.config import ZenohConfig

        try:
            return ZenohConfig(key_prefix=zen["key_prefix"]).prefix((body or {}).get("side", "right"))
        except (ValueError, KeyError):
            return None
    return None


def _zenoh_and_prefix(args: argparse.Namespace, meta: dict[str, dict[str, str]]) -> tuple[Any, str]:
    """The ``[zenoh]`` table to publish with (--listen/--connect over --config's; never taking
    commands) and the key prefix: --prefix, else --config's, else the recording's own."""
    from limbd.config import ZenohConfig, load_config

    if args.config:
        cfg = load_config(args.config)
        zc, side = cfg.zenoh, cfg.body.side
    else:  # only [zenoh] and the side matter here: don't build (and validate) the whole config
        zc, side = ZenohConfig(), "right"
    if args.listen:
        zc = replace(zc, listen=tuple(args.listen))
    if args.connect:
        zc = replace(zc, connect=tuple(args.connect))
    zc = replace(zc, accept_commands=False)  # a replay takes no commands
    if args.prefix:
        return zc, args.prefix
    if args.config:
        return zc, zc.prefix(side)
    return zc, _recorded_prefix(meta) or zc.prefix(side)


def _replay_info(path: Any, meta: dict[str, dict[str, str]]) -> dict[str, Any]:
    """The replay's ``limbd.DeviceInfo``: marked as a replay of ``path``, with the recording's device."""
    from limbd.sinks.mcap_reader import metadata_value

    info: dict[str, Any] = {"replay": True, "recording": str(path)}
    for name in ("device", "info"):
        for k, v in meta.get(name, {}).items():
            info.setdefault(k, metadata_value(v))
    return info


def _wait_for_a_pose_subscriber(pub: Any, wait_s: float) -> None:
    deadline = time.monotonic() + wait_s
    while not pub.matching_pose_subscribers and time.monotonic() < deadline:
        time.sleep(0.05)


def run(args: argparse.Namespace) -> int:
    if args.speed < 0:
        raise UsageError("--speed must be >= 0")
    from limbd.sinks.mcap_reader import check_file, iter_messages, read_metadata
    from limbd.sinks.zenoh_publisher import ZenohPublisher

    path = check_file(args.file)
    meta = read_metadata(path)
    zc, prefix = _zenoh_and_prefix(args, meta)
    info = _replay_info(path, meta)

    def on_term(signum: int, frame: Any) -> None:
        raise _Terminated()

    previous = signal.signal(signal.SIGTERM, on_term)
    pub = None
    sent = [0]  # counted as they go: a SIGTERM mid-pass still reports what was sent
    started = time.monotonic()
    try:
        try:
            pub = ZenohPublisher(zc, prefix, info, replay=True)
        except RuntimeFailure as exc:
            if "in use" in str(exc):
                raise RuntimeFailure(
                    f"{exc} (a daemon already listens there? use --listen with another port)"
                ) from None
            raise
        if args.wait > 0:
            _wait_for_a_pose_subscriber(pub, args.wait)
        while True:
            _play(pub, path, args.speed, iter_messages, sent)
            if not args.loop:
                break
    except (KeyboardInterrupt, _Terminated):
        pass
    finally:
        if pub is not None:
            pub.close()
        signal.signal(signal.SIGTERM, previous)
    print(f"limbd replay: {sent[0]} messages on {prefix} in {time.monotonic() - started:.1f} s", file=sys.stderr)
    return 0


def _play(pub: Any, path: Any, speed: float, iter_messages: Any, sent: list[int] | None = None) -> int:
    """One pass over the file, paced by the recorded log times; ``sent[0]`` counts the messages."""
    sent = sent if sent is not None else [0]
    t0_rec = None
    t0 = time.monotonic()
    n = 0
    for rec in iter_messages(path, TOPICS):
        if speed > 0:
            if t0_rec is None:
                t0_rec = rec.log_time_ns
            due = t0 + (rec.log_time_ns - t0_rec) / 1e9 / speed
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        try:
            msg = json.loads(rec.data)
        except ValueError:
            continue
        if not isinstance(msg, dict):
            continue
        msg["replay"] = True
        if rec.topic == "/limb/pose":
            pub.publish_pose(msg)
        elif rec.topic == "/limb/stride":
            pub.publish_stride(msg)
        elif rec.topic == "/limb/imu":
            pub.publish_imu(str(msg.get("segment", "unknown")), msg)
        else:
            pub.publish_status(msg)
        n += 1
        sent[0] += 1
    return n
