"""Shared helpers for the reliability and security tests: real subprocesses, real sessions.

Why a module of its own: the fault soak, the ``kill -9`` test, the full-disk test and the security
tests all wire the same three parts — ``limbd sim`` on a real pty, ``limbd run`` as a subprocess
and a plain zenoh subscriber (no limbd code on the receiving side) — and every one of them must
bound every wait and kill what it started, whatever assertion fails first. The pattern is the one
of ``tests/test_e2e_daemon.py`` (which stays untouched); the additions are what a reliability
test needs to *measure*: the emulator's final counters, the wall-clock instants at which the
emulated link went down and came back, every ``/xbus/raw`` MTData counter of a recording, and
the kernel's pty buffer size (the bound of what a hang-up can flush).
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from limbd.sinks.mcap_reader import iter_messages
from limbd.xbus import messages as xm
from limbd.xbus.frame import Frame, FrameReader
from limbd.xbus.mid import MID

HERE = Path(__file__).resolve().parent

#: one MTData frame of 3 MTx, calibrated float (acc, gyr, mag): 5 + 2 + 3 x 36 = 115 bytes
MTDATA_FRAME_3MTX = 115
DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now (racy: only where nothing is to
    listen on it, e.g. a port that must refuse; a listener takes port 0, see conftest)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def limbd_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "limbd", *args]


def wait_until(pred: Callable[[], Any], timeout: float = 5.0, poll_s: float = 0.02) -> bool:
    """Poll ``pred`` until it is true or ``timeout`` s have passed; its last answer, as a bool."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(poll_s)
    return bool(pred())


def readline(proc: subprocess.Popen[str], timeout: float) -> str:
    """One stdout line of ``proc`` within ``timeout`` s, else AssertionError (never hangs)."""
    assert proc.stdout is not None
    r, _, _ = select.select([proc.stdout], [], [], timeout)
    if not r:
        raise AssertionError(f"no output from {proc.args} within {timeout} s")
    return proc.stdout.readline().strip()


def kill(proc: subprocess.Popen[Any] | None) -> None:
    """SIGKILL and reap (finalizers); harmless if it already ended."""
    if proc is not None and proc.poll() is None:
        proc.kill()
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=10)


def run_limbd(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    """``limbd ARGS`` to completion (bounded)."""
    return subprocess.run(limbd_cmd(*args), capture_output=True, text=True, timeout=timeout)


def stderr_lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.strip()]


# ---------------------------------------------------------------------------- emulator


class Sim:
    """``limbd sim`` as a subprocess with a stable ``--link`` symlink.

    ``hold_in_config()`` plays the host for the first 500 ms: it answers the power-up WakeUp
    window with GoToConfig, so the emulated Xbus Master waits in Config instead of starting to
    measure on its own. Then every sample the emulator counts belongs to the daemon's session
    and its counters compare one to one with the daemon's.
    """

    def __init__(self, tmp: Path, *, scenario: str = "straight", speed: float = 1.0, faults: str = "",
                 extra: tuple[str, ...] = (), name: str = "xbus") -> None:
        self.link = tmp / name
        self.stats: dict[str, Any] | None = None
        args = ["sim", "--scenario", scenario, "--link", str(self.link), "--speed", str(speed), *extra]
        if faults:
            args += ["--faults", faults]
        self._err = open(tmp / f"{name}.sim.err", "w+")  # noqa: SIM115 - closed in stop()/kill()
        self.proc = subprocess.Popen(limbd_cmd(*args), stdout=subprocess.PIPE, stderr=self._err, text=True)
        self.path = readline(self.proc, 30)
        assert self.path.startswith("/dev/pts/"), self.path

    def hold_in_config(self, timeout: float = 5.0) -> None:
        """GoToConfig until acked (the emulator's own slave fd keeps the pty up when we close)."""
        fd = os.open(self.path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            reader = FrameReader()
            end = time.monotonic() + timeout
            next_send = 0.0
            while time.monotonic() < end:
                if time.monotonic() >= next_send:
                    os.write(fd, xm.go_to_config())
                    next_send = time.monotonic() + 0.1
                r, _, _ = select.select([fd], [], [], 0.05)
                if not r:
                    continue
                for item in reader.feed(os.read(fd, 4096)):
                    if isinstance(item, Frame) and item.mid == MID.GoToConfigAck:
                        return
            raise AssertionError("the emulator never acked GoToConfig")
        finally:
            os.close(fd)

    def stop(self, timeout: float = 30.0) -> dict[str, Any]:
        """SIGINT; returns the ``stats: {json}`` it prints last."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        out, _ = self.proc.communicate(timeout=timeout)
        line = next((ln for ln in reversed(out.splitlines()) if ln.startswith("stats: ")), None)
        assert line is not None, f"no stats line from limbd sim: {out[-500:]!r} {self.stderr()[-2000:]}"
        self.stats = json.loads(line[len("stats: "):])
        self._err.close()
        return self.stats

    def stderr(self) -> str:
        with contextlib.suppress(ValueError, OSError):
            self._err.flush()
            self._err.seek(0)
            return self._err.read()
        return ""

    def kill(self) -> None:
        kill(self.proc)
        with contextlib.suppress(Exception):
            self._err.close()


# ---------------------------------------------------------------------------- daemon


class Daemon:
    """``limbd run`` as a subprocess; stderr (its log) goes to a file so no pipe can fill."""

    def __init__(self, tmp: Path, port: str | Path, *, record_dir: str | Path | None = None,
                 listen: str | None = None, config: str | Path | None = None,
                 extra: tuple[str, ...] = (), name: str = "daemon",
                 preexec_fn: Callable[[], None] | None = None) -> None:
        # listen="default": no --listen at all (the built-in default, tcp/127.0.0.1:7447). Without
        # listen the daemon takes a port the OS picks (tcp/127.0.0.1:0), read back from /proc when
        # a test needs it (``listen``/``port``): never a guessed "free" port that another process
        # on this shared machine can take in between.
        self._listen = DEFAULT_LISTEN if listen == "default" else listen or "tcp/127.0.0.1:0"
        self.log_path = tmp / f"{name}.log"
        args = ["run", "--port", str(port)] + ([] if listen == "default" else ["--listen", self._listen])
        if record_dir is not None:
            args += ["--record-dir", str(record_dir)]
        if config is not None:
            args += ["--config", str(config)]
        args += list(extra)
        self._log = open(self.log_path, "w")  # noqa: SIM115 - closed in stop()/kill()
        self.proc = subprocess.Popen(limbd_cmd(*args), stdout=subprocess.DEVNULL, stderr=self._log, text=True,
                                     preexec_fn=preexec_fn)
        self.returncode: int | None = None

    @property
    def listen(self) -> str:
        """The endpoint the daemon listens on (once it does, if the OS picked the port)."""
        if self._listen.endswith(":0"):
            from conftest import listening_port

            self._listen = f"{self._listen[:-2]}:{listening_port(self.proc.pid)}"
        return self._listen

    @property
    def port(self) -> int:
        return int(self.listen.rsplit(":", 1)[1])

    def alive(self) -> bool:
        return self.proc.poll() is None

    def log(self) -> str:
        with contextlib.suppress(OSError, ValueError):
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def wait_log(self, needle: str, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if needle in self.log():
                return True
            if not self.alive():
                return needle in self.log()
            time.sleep(0.05)
        return False

    def stop(self, timeout: float = 20.0) -> tuple[int, float]:
        """SIGTERM; (exit code, seconds it took)."""
        t0 = time.monotonic()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        self.returncode = self.proc.wait(timeout=timeout)
        self._log.close()
        return self.returncode, time.monotonic() - t0

    def kill9(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.returncode = self.proc.wait(timeout=10)
        self._log.close()

    def kill(self) -> None:
        kill(self.proc)
        with contextlib.suppress(Exception):
            self._log.close()


# ---------------------------------------------------------------------------- subscriber


@dataclass
class Received:
    """What a plain zenoh subscriber got: (wall time received, key, decoded JSON payload)."""

    rows: list[tuple[float, str, Any]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def of(self, suffix: str) -> list[tuple[float, Any]]:
        with self.lock:
            return [(t, p) for t, k, p in self.rows if k.endswith(suffix)]

    def statuses(self) -> list[tuple[float, Any]]:
        return self.of("/status")


class Subscriber:
    """A zenoh peer of its own (no limbd code) connected to the daemon's endpoint, in this process.

    Callbacks only append (ecosystem.md §1.10); ``close()`` always runs in the finalizer so the
    interpreter cannot hang at exit on a left-open callback subscriber.
    """

    def __init__(self, endpoint: str, keys: tuple[str, ...] = ("limbd/**",)) -> None:
        import zenoh

        conf = zenoh.Config.from_json5(json.dumps({
            "mode": "peer",
            "connect": {"endpoints": [endpoint], "timeout_ms": -1,
                        "retry": {"period_init_ms": 200, "period_max_ms": 500}},
            "listen": {"endpoints": []},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        }))
        self.received = Received()
        self.session = zenoh.open(conf)
        self._subs = [self.session.declare_subscriber(k, self._on_sample) for k in keys]

    def _on_sample(self, sample: Any) -> None:
        try:
            payload = json.loads(sample.payload.to_bytes())
        except ValueError:
            payload = None
        with self.received.lock:
            self.received.rows.append((time.time(), str(sample.key_expr), payload))

    def get(self, selector: str, payload: bytes | None = None, timeout: float = 3.0) -> list[Any]:
        """A zenoh ``get``: list of ("ok"|"err", key or None, decoded body)."""
        out: list[Any] = []
        kw: dict[str, Any] = {"timeout": timeout}
        if payload is not None:
            kw["payload"] = payload
        for reply in self.session.get(selector, **kw):
            if reply.ok is not None:
                out.append(("ok", str(reply.ok.key_expr), _json_or_text(reply.ok.payload.to_bytes())))
            else:
                out.append(("err", None, _json_or_text(reply.err.payload.to_bytes())))
        return out

    def put(self, key: str, payload: bytes) -> None:
        self.session.put(key, payload)

    def wait_for(self, predicate: Callable[[Received], bool], timeout: float) -> bool:
        return wait_until(lambda: predicate(self.received), timeout, 0.05)

    def close(self) -> None:
        close_zenoh(self.session, self._subs)
        self._subs = []


def close_zenoh(session: Any, subscribers: list[Any]) -> None:
    """Undeclare a test peer's subscribers and close its session, whatever state each is in (a
    finalizer's job: a left-open callback subscriber can hang the interpreter at exit)."""
    for s in subscribers:
        with contextlib.suppress(Exception):
            s.undeclare()
    with contextlib.suppress(Exception):
        session.close()


def _json_or_text(b: bytes) -> Any:
    try:
        return json.loads(b)
    except ValueError:
        return b.decode("utf-8", "replace")


# ---------------------------------------------------------------------------- link watcher


class LinkWatcher:
    """Polls the emulator's ``--link`` symlink every 5 ms and notes when it appears/vanishes.

    The emulator removes the symlink at a drop and re-creates it (atomically) when the link is
    back, so these wall-clock instants are when the link really went down / came back — the
    reference for "reconnected within 2 s of the link coming back".
    """

    def __init__(self, link: Path) -> None:
        self.link = link
        self.events: list[tuple[float, bool]] = []  # (time.time(), up)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="link-watcher", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        last: bool | None = None
        while not self._stop.is_set():
            up = os.path.lexists(self.link)
            if up != last:
                self.events.append((time.time(), up))
                last = up
            self._stop.wait(0.005)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)

    def ups(self) -> list[float]:
        """Instants the link came back (not the first appearance)."""
        return [t for i, (t, up) in enumerate(self.events) if up and i > 0]

    def downs(self) -> list[float]:
        return [t for t, up in self.events if not up]


# ---------------------------------------------------------------------------- recordings


@dataclass
class RawAccount:
    """The MTData counters of a recording's ``/xbus/raw`` channel, holes counted per measurement.

    A Configuration frame (a fresh bring-up: the device counter restarts) separates measurements,
    so a jump across one is not a hole — the same rule ``XbusStream`` applies.
    """

    mtdata: int = 0
    holes: int = 0
    configurations: int = 0
    errors: int = 0
    first: int | None = None
    last: int | None = None
    duplicates: int = 0
    counters: list[int] = field(default_factory=list)


def raw_account(*paths: str | Path) -> RawAccount:
    """The account of one recording, or of a session's rotated files taken in order."""
    acc = RawAccount()
    prev: int | None = None
    for m in (msg for path in paths for msg in iter_messages(path, ["/xbus/raw"])):
        mid = m.data[2]
        if mid == MID.Configuration:
            acc.configurations += 1
            prev = None
        elif mid == MID.Error:
            acc.errors += 1
        elif mid == MID.MTData:
            hdr = 6 if m.data[3] == 0xFF else 4
            c = int.from_bytes(m.data[hdr: hdr + 2], "big")
            acc.mtdata += 1
            acc.counters.append(c)
            if acc.first is None:
                acc.first = c
            if prev is not None:
                d = (c - prev) & 0xFFFF
                if d == 0:
                    acc.duplicates += 1
                else:
                    acc.holes += d - 1
            prev = c
            acc.last = c
    return acc


def pty_capacity() -> int:
    """Bytes a pty accepts with nobody reading (what a hang-up can flush from the kernel side)."""
    import tty

    master, slave = os.openpty()
    try:
        tty.setraw(slave)
        os.set_blocking(master, False)
        total = 0
        chunk = b"\x00" * 4096
        while True:
            try:
                n = os.write(master, chunk)
            except BlockingIOError:
                break
            if n <= 0:
                break
            total += n
            if total > 1 << 22:
                break
        return total
    finally:
        os.close(master)
        os.close(slave)


def ipv4_addresses() -> list[str]:
    """This host's non-loopback IPv4 addresses (``ip -4 -o addr``, else the UDP-socket trick)."""
    found: list[str] = []
    with contextlib.suppress(OSError, subprocess.SubprocessError):
        out = subprocess.run(["ip", "-4", "-o", "addr", "show"], capture_output=True, text=True,
                             timeout=10).stdout
        for line in out.splitlines():
            parts = line.split()
            if "inet" in parts:
                addr = parts[parts.index("inet") + 1].split("/")[0]
                if not addr.startswith("127."):
                    found.append(addr)
    if not found:
        with contextlib.suppress(OSError), socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect(("192.0.2.1", 9))  # no packet is sent: this only picks the outgoing address
            addr = s.getsockname()[0]
            if not addr.startswith("127.") and addr != "0.0.0.0":
                found.append(addr)
    return sorted(set(found))


@contextlib.contextmanager
def processes() -> Iterator[list[Any]]:
    """Collects Sim/Daemon/Subscriber objects and kills/closes all of them on the way out."""
    made: list[Any] = []
    try:
        yield made
    finally:
        for p in reversed(made):
            with contextlib.suppress(Exception):
                if isinstance(p, Subscriber):
                    p.close()
                else:
                    p.kill()
