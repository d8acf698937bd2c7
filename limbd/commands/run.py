"""The daemon: Xbus Master on PORT -> estimator -> live poses on Zenoh + the session in MCAP.

This is what the systemd unit starts. It runs until SIGTERM/SIGINT, reconnects a dropped link
by itself, and exits 2 with one line for anything the user must fix (port, config, link budget).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import sys

from limbd.config import load_config
from limbd.daemon import Daemon

LOG_LEVEL = logging.INFO


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", help="limbd.toml (default: built-in defaults)")
    p.add_argument("--port", metavar="PORT",
                   help="overrides [device] port: a tty path, socket://host:port, or sim:SCENARIO (built-in emulator)")
    p.add_argument("--record-dir", metavar="DIR", help="overrides [recording] dir")
    p.add_argument("--no-record", action="store_true", help="do not record (live publishing only)")
    p.add_argument("--listen", metavar="ENDPOINT", action="append",
                   help="overrides [zenoh] listen (repeatable), e.g. tcp/127.0.0.1:7447")
    add_foxglove_argument(p)


def add_foxglove_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--foxglove", metavar="HOST:PORT", nargs="?", const="127.0.0.1:8765",
                   help="serve the live Foxglove view (WebSocket, loopback only; default 127.0.0.1:8765); "
                        "overrides [foxglove] listen")


def build_config(args: argparse.Namespace):
    overrides: dict[str, dict] = {}
    if args.port:
        overrides.setdefault("device", {})["port"] = args.port
    if getattr(args, "record_dir", None):
        overrides.setdefault("recording", {})["dir"] = args.record_dir
    if getattr(args, "no_record", False):
        overrides.setdefault("recording", {})["enabled"] = False
    if getattr(args, "listen", None):
        overrides.setdefault("zenoh", {})["listen"] = list(args.listen)
    if getattr(args, "foxglove", None):
        overrides.setdefault("foxglove", {})["listen"] = args.foxglove
    return load_config(args.config, overrides)


def run(args: argparse.Namespace) -> int:
    config = build_config(args)
    daemon = Daemon(config)
    daemon.install_signal_handlers()
    code = daemon.run()
    exit_now(code)
    return code  # not reached


def exit_now(code: int) -> None:
    """End the process once the daemon has closed everything, without interpreter finalisation.

    Why: zenoh's runtime threads are native. One that takes the GIL while Python finalises
    (dropping a matching-listener callback just undeclared, say) is ended by CPython with
    ``pthread_exit``, whose forced unwind through Rust aborts the process ("FATAL: exception not
    rethrown", SIGABRT) after a clean shutdown: systemd would record a failure, the tests a
    crash. By now the recording is finished and the sessions closed, so nothing is left for
    finalisation to do but that race.
    """
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):
            stream.flush()
    os._exit(code)
