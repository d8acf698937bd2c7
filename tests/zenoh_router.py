"""A Zenoh router for the lab tests and the router bench: ``zenoh_router.py [--config F] EP...``.

Why not ``zenohd``: it is not on PyPI, npm or Debian, so it cannot be installed here; a
``zenoh`` session in *router* mode runs the same routing code (the Rust core behind the Python
binding). In production the lab runs ``zenohd -c systemd/lab/zenohd.json5`` (docs/lab.md).

``--config`` takes a zenoh JSON5 file (``systemd/lab/zenohd.json5``, or the TLS one); the
endpoints on the command line replace its ``listen`` list. Prints ``ready`` once listening, and
runs until SIGTERM/SIGINT.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading

import zenoh


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("endpoints", nargs="+")
    p.add_argument("--config")
    args = p.parse_args()
    cfg = zenoh.Config.from_file(args.config) if args.config else zenoh.Config()
    cfg.insert_json5("mode", json.dumps("router"))
    cfg.insert_json5("listen/endpoints", json.dumps(args.endpoints))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    try:
        session = zenoh.open(cfg)
    except Exception as exc:
        print(f"router: {str(exc).splitlines()[0]}", file=sys.stderr, flush=True)
        return 1
    print("ready", flush=True)
    stop.wait()
    session.close()
    sys.stdout.flush()
    os._exit(0)  # no interpreter finalisation racing zenoh's native threads


if __name__ == "__main__":
    sys.exit(main())
