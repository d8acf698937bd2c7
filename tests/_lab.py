"""Shared parts of the lab tests (issue 14): a Zenoh router subprocess, daemon configs, a client.

Why a router *subprocess*: the router must be killed and started again on the same port (the
restart test), and its routing must not share a GIL with the subscriber. It is a zenoh session in
router mode (``tests/zenoh_router.py``; ``zenohd`` itself is not installable here) loaded with the
shipped ``systemd/lab/zenohd.json5``.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from _e2e import close_zenoh, readline, wait_until

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
ROUTER_CONFIG = REPO / "systemd" / "lab" / "zenohd.json5"


class Router:
    """``tests/zenoh_router.py`` on ``endpoint``; ``restart()`` kills it and starts it again there."""

    def __init__(self, tmp: Path, endpoint: str, config: Path | None = ROUTER_CONFIG) -> None:
        self.tmp = tmp
        self.endpoint = endpoint
        self.config = config
        self.proc: subprocess.Popen[str] | None = None
        self.starts = 0
        self.start()

    def start(self, tries: int = 20) -> None:
        args = [sys.executable, str(HERE / "zenoh_router.py"), self.endpoint]
        if self.config is not None:
            args += ["--config", str(self.config)]
        for _ in range(tries):  # the port may be held a moment by the kernel after a kill
            err = open(self.tmp / f"router-{self.starts}.err", "w+")  # noqa: SIM115 - closed below
            self.starts += 1
            proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=err, text=True)
            try:
                line = readline(proc, 60)
            except AssertionError:
                line = ""
            if line == "ready":
                self.proc = proc
                err.close()
                return
            proc.kill()
            proc.wait(timeout=10)
            err.close()
            time.sleep(0.2)
        raise AssertionError(f"the router never came up on {self.endpoint}")

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)

    def restart(self) -> None:
        self.kill()
        self.start()

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(timeout=10)
        self.kill()


def daemon_config(path: Path, *, prefix: str, side: str = "right", listen: list[str] | None = None,
                  connect: list[str] | None = None, record_dir: Path | None = None,
                  config_file: str = "") -> Path:
    """A limbd.toml for one emulated daemon (TOML written by hand: json strings are TOML strings)."""
    lines = ["[body]", f"side = {json.dumps(side)}", "", "[zenoh]", f"key_prefix = {json.dumps(prefix)}",
             f"listen = {json.dumps(listen or [])}", f"connect = {json.dumps(connect or [])}"]
    if config_file:
        lines.append(f"config_file = {json.dumps(config_file)}")
    if record_dir is not None:
        # every pose recorded (not the default 25 Hz): the tests compare what arrived with it
        lines += ["", "[recording]", f"dir = {json.dumps(str(record_dir))}", "pose_hz = 0"]
    path.write_text("\n".join(lines) + "\n")
    return path


class Tap:
    """A plain zenoh session (no limbd code) in *client* mode on a router, recording what it hears.

    Callbacks only append: (monotonic time, key, payload bytes) for data, (time, key, kind) for
    liveliness tokens. IMU samples are only counted (the daemons put 3 per pose).
    """

    def __init__(self, endpoint: str | list[str], keyexpr: str = "limbd/**", mode: str = "client",
                 config_file: str | None = None) -> None:
        import zenoh

        conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
        endpoints = [endpoint] if isinstance(endpoint, str) else endpoint
        for key, value in (("mode", mode), ("connect/endpoints", endpoints), ("listen/endpoints", []),
                           ("scouting/multicast/enabled", False),
                           ("connect/retry", {"period_init_ms": 200, "period_max_ms": 500})):
            conf.insert_json5(key, json.dumps(value))
        self.lock = threading.Lock()
        self.data: list[tuple[float, str, bytes]] = []
        self.tokens: list[tuple[float, str, str]] = []
        self.imu = 0
        self.counts: dict[str, int] = {}  # key -> messages so far (what the waits look at: no decoding)
        self.session = zenoh.open(conf)
        self._subs = [
            self.session.liveliness().declare_subscriber(keyexpr, self._on_token, history=True),
            self.session.declare_subscriber(keyexpr, self._on_data),
        ]

    def _on_data(self, sample: Any) -> None:
        key = str(sample.key_expr)
        if "/imu/" in key:
            self.imu += 1
            return
        item = (time.monotonic(), key, sample.payload.to_bytes())
        with self.lock:
            self.data.append(item)
            self.counts[key] = self.counts.get(key, 0) + 1

    def _on_token(self, sample: Any) -> None:
        kind = "delete" if str(sample.kind).endswith("DELETE") else "put"
        with self.lock:
            self.tokens.append((time.monotonic(), str(sample.key_expr), kind))

    def count(self, prefix: str, what: str) -> int:
        return self.counts.get(f"{prefix}/{what}", 0)

    def count_since(self, prefix: str, what: str, since: float) -> int:
        key = f"{prefix}/{what}"
        with self.lock:
            return sum(1 for t, k, _ in self.data[-20000:] if t >= since and k == key)

    def of(self, prefix: str, what: str, since: float = 0.0, until: float = float("inf")) -> list[dict[str, Any]]:
        """Decoded messages ``<prefix>/<what>`` received in [since, until)."""
        with self.lock:
            rows = [(t, p) for t, k, p in self.data if k == f"{prefix}/{what}" and since <= t < until]
        return [json.loads(p) for _, p in rows]

    def token_events(self, prefix: str) -> list[tuple[float, str]]:
        with self.lock:
            return [(t, kind) for t, k, kind in self.tokens if k == f"{prefix}/alive"]

    def wait_for(self, pred: Any, timeout: float) -> bool:
        return wait_until(pred, timeout, 0.05)

    def close(self) -> None:
        close_zenoh(self.session, self._subs)
        self._subs = []

    def kill(self) -> None:  # the name processes() calls
        self.close()
