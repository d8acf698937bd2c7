"""The emulated Xbus Master on a pty: a fake serial device limbd (or any client) opens by path.

``XbusMasterEmulator`` wraps the sans-IO ``limbd.sim.device.XbusMasterDevice`` with a pty and one
thread. Why a pty and not a socket: limbd's link code opens serial *paths*; a pty exercises the
very same open/termios/read path as ``/dev/rfcomm0`` (see ``shared/reference/ecosystem.md`` §5.3).

pty rules followed here (each one was a real failure):

* ``tty.setraw`` on the slave at creation — otherwise bytes written before the client opens are
  echoed back and ONLCR-mangled;
* the emulator keeps its own slave fd open, so a client closing and reopening the port does not
  hang up the master;
* the master is non-blocking: with no reader the kernel buffer fills at ~22 KB. In real time the
  emulator then *drops* samples (counted in ``stats.backpressure_dropped``, the counter moves on,
  like a device whose host stopped reading); in fast mode it waits for the reader;
* closing the master is what a USB unplug or an rfcomm hangup looks like to the client (EIO on
  read/write), so that is how a link drop is injected.

Paths: ``.path`` is the current pty slave (``/dev/pts/N``) and changes at every link drop;
``link`` (``--link PATH``) is a stable symlink to it, created atomically (``symlink`` to a
temporary name + ``rename``), **removed while the link is down** and re-pointed at the new pty
when it comes back — the ``rfcomm`` reconnect story: the client reopens the same path. The
symlink is removed on ``stop()``.

Pacing: in real time, sample k of a measurement goes out at ``t0 + k·period/speed`` (absolute
deadlines: no drift; when the thread falls behind it catches up in a burst). With
``realtime=False`` samples are produced as fast as the reader takes them (tests). While the link
is down the device keeps measuring in real time; those samples are lost (``samples_lost_link``).
"""

from __future__ import annotations

import collections
import contextlib
import errno
import fcntl
import logging
import os
import select
import struct
import termios
import threading
import time
import tty
from collections.abc import Callable
from pathlib import Path
from typing import Any

from limbd.host.proc_fds import open_files, pids
from limbd.sim.device import XbusMasterDevice
from limbd.sim.faults import FaultInjector, FaultSpec, Stats
from limbd.sim.sources import ReplaySource, SyntheticSource

__all__ = ["XbusMasterEmulator"]

log = logging.getLogger(__name__)

#: Real time: pending output above this (on top of the kernel's ~22 KB) means nobody reads.
#: 64 KiB is ~0.5 s of 3 MTx at 115200 baud — about what a Bluetooth stack buffers — so a reader
#: stalled for a moment by a busy machine loses nothing, and one that stopped reading loses samples.
BACKLOG_LIMIT = 65536
#: Fast mode: keep about this much queued ahead of the reader.
FAST_FILL = 4096
#: Upper bound of samples produced in one loop turn (keeps commands answered during catch-up).
MAX_SAMPLES_PER_TURN = 500
IDLE_WAKE_S = 0.05
#: Written bytes older than this are certainly out of the pty's buffers (~22 KB).
IN_FLIGHT_HORIZON = 1 << 18
#: How long stop() lets the client read what it was sent before it hangs up.
STOP_DRAIN_S = 1.0
#: ... and gives up sooner once the client has read nothing for this long and no longer has the port
#: open. A link drop gives up after this stall alone: rfcomm does not wait for a reader.
STOP_STALL_S = 0.15
#: A drop: how long the link is silent before the pty hangs up, for the reader to take what the
#: kernel already holds. An rfcomm tty hangs up only after Bluetooth's link supervision timeout
#: (seconds; the Core spec's default is 20 s), by when a reader that keeps up has read it all;
#: a reader that keeps up needs microseconds, so a quarter second is plenty and keeps tests quick.
DROP_SILENT_S = 0.25


class XbusMasterEmulator:
    """An Xbus Master with ``n_devices`` MTx on a pty, measuring ``source``.

    ``source``: a ``SyntheticSource``, a ``ReplaySource`` or a ``SimRecording`` (wrapped in a
    looping ``SyntheticSource``). ``link``: optional stable symlink path. ``speed`` scales the
    sample rate in real time. ``rate_hz`` sets the power-up period (default 100 Hz; the host can
    change it with SetPeriod). ``baudrate`` is what the device believes its link runs at (for
    the Error 0x29 budget). Use as a context manager, or ``start()`` / ``stop()``.
    """

    def __init__(
        self,
        source: Any,
        n_devices: int = 3,
        link: str | os.PathLike[str] | None = None,
        realtime: bool = True,
        faults: FaultSpec | None = None,
        *,
        speed: float = 1.0,
        rate_hz: float | None = None,
        baudrate: int = 115200,
        **device_options: Any,
    ) -> None:
        if speed <= 0:
            raise ValueError("speed must be > 0")
        if not isinstance(source, (SyntheticSource, ReplaySource)):
            source = SyntheticSource(source, loop=True)
        self.faults = faults or FaultSpec()
        self.injector = FaultInjector(self.faults)
        if rate_hz is not None:
            device_options.setdefault("period", max(1, round(115200 / rate_hz)))
        self.device = XbusMasterDevice(
            source, n_devices, faults=self.injector, baudrate=baudrate, **device_options
        )
        self.link = Path(link) if link is not None else None
        self.realtime = realtime
        self.speed = speed
        self.path: str | None = None
        self.error: BaseException | None = None
        self.link_up = threading.Event()
        self._master = -1
        self._slave = -1
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._wake_r, self._wake_w = -1, -1  # self-pipe: stop() and requests end a select() at once
        self._lock = threading.Lock()
        self._stop_lock = threading.Lock()
        self._requests: list[Callable[[float], bytes]] = []
        self._out = bytearray()
        self._burst: list[tuple[bytes, int | None]] = []  # (frame bytes, counter if a valid MTData)
        # delivery bookkeeping, in bytes since start: what was queued, what os.write took, and
        # the end offset + counter of each valid MTData still possibly unread by the client
        self._queued = 0
        self._written = 0
        self._in_flight: collections.deque[tuple[int, int]] = collections.deque()
        self._deadline: float | None = None
        self._drops_left = self.faults.drops if self.faults.drop_after else 0
        self._drop_at: float | None = None
        self._up_at: float | None = None

    # ------------------------------------------------------------------ lifecycle
    @property
    def stats(self) -> Stats:
        """Counters of what was sent and injected (see ``limbd.sim.faults.Stats``)."""
        return self.injector.stats

    def start(self) -> XbusMasterEmulator:
        """Create the pty (and link), power the device up, start the thread; returns self."""
        if self._thread is not None:
            raise RuntimeError("emulator already started")
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        try:
            self._open_pty(time.monotonic())
        except BaseException:
            self.stop()
            raise
        self._append(self.device.power_up(time.monotonic()))
        self._thread = threading.Thread(target=self._run, name="xbus-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self, drain_s: float = STOP_DRAIN_S) -> None:
        """Stop measuring, let the client read what it was sent, close the pty, remove the link.

        Why the drain: closing the master hangs the pty up, and Linux then flushes what the
        client had not read yet, whereas a device switched off at the end of a session, on a cable,
        never takes back bytes the host has received. The client gets up to ``drain_s`` s to read
        them (less once it reads nothing for ``STOP_STALL_S`` and has closed the port); what
        it still has not read then is counted in ``samples_lost_in_flight``, as at a link drop.
        ``drain_s=0`` hangs up at once. Idempotent, and safe from several threads at once.
        """
        self._stop.set()
        self._wake()
        with self._stop_lock:
            if self._thread is not None and self._thread is not threading.current_thread():
                self._thread.join(timeout=5.0)
            if self._master >= 0:
                self._drain(drain_s, while_open=True)
            self._close_pty()
            self.path = None
            for fd in (self._wake_r, self._wake_w):
                if fd >= 0:
                    with contextlib.suppress(OSError):
                        os.close(fd)
            self._wake_r = self._wake_w = -1

    def __enter__(self) -> XbusMasterEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        """True while the emulator thread runs."""
        return self._thread is not None and self._thread.is_alive()

    def power_cycle(self) -> None:
        """Switch the device off and on (WakeUp procedure again), from any thread."""
        self._request(lambda now: self.device.power_up(now))

    def hang_up(self, down_s: float = 1.0) -> None:
        """Drop the link now (as a ``drop_after`` fault would), back after ``down_s`` seconds.

        For tests that want the drop at a moment of their choosing; counted like a fault drop.
        """
        if down_s < 0:
            raise ValueError("down_s must be >= 0")

        def _now(now: float) -> bytes:
            if self._master >= 0:
                self._drop(down_s)
            return b""

        self._request(_now)

    def wait_for(self, predicate: Callable[[], bool], timeout: float = 5.0) -> bool:
        """Poll ``predicate`` until true or ``timeout``; a helper for tests and ``limbd sim``."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if predicate():
                return True
            if self.error is not None:
                raise RuntimeError("emulator thread failed") from self.error
            time.sleep(0.01)
        return predicate()

    def _request(self, fn: Callable[[float], bytes]) -> None:
        with self._lock:
            self._requests.append(fn)
        self._wake()

    def _wake(self) -> None:
        if self._wake_w >= 0:
            with contextlib.suppress(OSError):
                os.write(self._wake_w, b"!")

    # ------------------------------------------------------------------ pty
    def _open_pty(self, now: float) -> None:
        if self.link is not None and os.path.lexists(self.link) and not os.path.islink(self.link):
            # never replace a real file or device node (``--link /dev/rfcomm0`` by mistake)
            raise FileExistsError(f"{self.link} exists and is not a symlink; not replacing it")
        master, slave = os.openpty()
        self._master, self._slave = master, slave
        tty.setraw(slave)
        os.set_blocking(master, False)
        self.path = os.ttyname(slave)
        if self.link is not None:
            tmp = self.link.with_name(f".{self.link.name}.{os.getpid()}.tmp")
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            os.symlink(self.path, tmp)
            os.replace(tmp, self.link)
        self.link_up.set()
        if self._drops_left > 0:
            self._drop_at = now + float(self.faults.drop_after or 0.0)

    def _close_pty(self) -> None:
        self.link_up.clear()
        if self.link is not None:
            with contextlib.suppress(OSError):
                if os.path.islink(self.link) and os.readlink(self.link) == self.path:
                    self.link.unlink()
        for fd in (self._master, self._slave):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = -1

    def _unread(self) -> int:
        """Bytes written to the pty that the client has not read yet (the slave's FIONREAD).

        A write reaches the line discipline, which FIONREAD sees, a moment later, through the
        kernel's flip buffers: right after a write, FIONREAD came up short after 2,027 to 14,314
        of 20,000 writes here, and after none once polled (``tools/pty_fionread.py``). Polling
        the slave first makes the kernel finish that move when the line discipline is empty
        (n_tty_poll's tty_buffer_flush_work), so "0" means nothing is on its way. Behind a
        reader that lags by more than the line discipline's 4 KiB, the count is a lower bound.
        """
        try:
            select.select([self._slave], [], [], 0)
            return struct.unpack("i", fcntl.ioctl(self._slave, termios.FIONREAD, b"\0\0\0\0"))[0]
        except (OSError, ValueError):
            return 0

    def _drain(self, timeout: float, *, while_open: bool = False) -> None:
        """Write out what is queued and wait for the client to read it all: at most ``timeout`` s,
        and no longer than ``STOP_STALL_S`` without the client reading a byte, unless
        ``while_open`` and the port is still open elsewhere (a stop: a reader descheduled on a
        busy machine is slow, not gone). Then count as lost what is still unsent and what it left
        unread: the hang-up that follows discards both.

        The stall is judged on a fresh count after each pause, so a drainer that was itself
        descheduled past ``STOP_STALL_S`` does not take the client for stalled."""
        self._flush_burst()
        now = time.monotonic()
        end, stalled_at, left = now + timeout, now + STOP_STALL_S, -1
        while now < end:
            self._write()
            unread = len(self._out) + self._unread()
            if unread == 0:  # nothing queued, nothing in the pty nor on its way there
                break
            now = time.monotonic()
            if unread != left:
                left, stalled_at = unread, now + STOP_STALL_S
            elif now >= stalled_at:
                if not (while_open and self._open_elsewhere()):
                    break
                stalled_at = now + STOP_STALL_S
            time.sleep(0.005)
            now = time.monotonic()
        self._lose_unsent()
        self._count_in_flight()

    def _open_elsewhere(self) -> bool:
        """Whether any file descriptor but our own slave holds the pty slave open: a scan of
        ``/proc/*/fd``, done only when the client seems to have stopped reading.

        Why: the emulator keeps its slave open (see the module docstring), so the master never
        sees the client's close. A process whose fds we may not read counts as not holding it."""
        mine = (os.getpid(), self._slave)
        for pid in pids():
            for fd, target in open_files(pid):
                if target == self.path and (pid, fd) != mine:
                    return True
        return False

    def _drop(self, down_s: float | None = None) -> None:
        """Lose the link, as an rfcomm link does: it goes silent, then the pty hangs up (EIO).

        What we had not sent yet is lost at once. What the kernel already holds stays readable
        until the hang-up, ``DROP_SILENT_S`` later at most (sooner once the reader has taken it
        all, or has read nothing for ``STOP_STALL_S``); what the reader leaves is lost with the
        hang-up. Samples due while silent are lost with the link. The pty is then gone ``down_s``.
        """
        self.stats.drops += 1
        if down_s is None:  # a scheduled fault drop (not hang_up())
            self._drops_left -= 1
            down_s = self.faults.drop_for
        self._drop_at = None
        self._lose_unsent()
        self._drain(DROP_SILENT_S)
        self._close_pty()
        self._up_at = time.monotonic() + down_s
        log.info("emulator: link dropped, back in %.1f s", down_s)

    def _lose_unsent(self) -> None:
        """Discard our unsent output (held bursts too) and count the samples in it as lost in flight."""
        sent = [(end, c) for end, c in self._in_flight if end <= self._written]
        self.stats.samples_lost_in_flight += len(self._in_flight) - len(sent)
        self.stats.samples_lost_in_flight += sum(1 for _, c in self._burst if c is not None)
        self._in_flight = collections.deque(sent)
        self.stats.bytes_discarded += len(self._out) + sum(len(b) for b, _ in self._burst)
        self._queued -= len(self._out)  # never written: later offsets must line up with _written again
        self._out.clear()
        self._burst.clear()

    def _reconnect(self, now: float) -> None:
        self._up_at = None
        self._open_pty(now)
        self.stats.reconnects += 1
        log.info("emulator: link back on %s", self.path)

    # ------------------------------------------------------------------ thread
    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self._turn()
        except BaseException as exc:  # the thread must not die silently
            self.error = exc
            log.exception("emulator thread failed")
        finally:
            self.link_up.clear()

    def _turn(self) -> None:
        dev = self.device
        now = time.monotonic()
        with self._lock:
            requests, self._requests = self._requests, []
        for fn in requests:
            self._emit(fn(now))
        if self._drop_at is not None and now >= self._drop_at:
            self._drop()
        if self._up_at is not None and now >= self._up_at:
            self._reconnect(now)
        up = self._master >= 0
        if up:
            self._read_input(now)
        self._emit(dev.poll(now))
        self._produce(now, up)
        if up:
            self._write()
        self._wait(now, up)

    def _read_input(self, now: float) -> None:
        while True:
            try:
                data = os.read(self._master, 4096)
            except BlockingIOError:
                return
            except OSError as exc:
                if exc.errno == errno.EIO:
                    return
                raise
            if not data:
                return
            self._emit(self.device.receive(data, now))

    def _emit(self, data: bytes) -> None:
        """Queue non-sample output (replies, WakeUp, Configuration) after pending bursts.

        While the link is down there is nobody to hear it: it is discarded, not saved for later.
        """
        if data:
            if self._master < 0:
                self.stats.bytes_discarded += len(data)
                return
            self._flush_burst()
            self._append(data)

    def _produce(self, now: float, up: bool) -> None:
        dev = self.device
        if not dev.measuring or dev.ended:
            self._deadline = None
            self._flush_burst()
            return
        step = dev.sample_period_s / self.speed
        if self._deadline is None:
            self._deadline = now + step
            if self.realtime or not up:
                return
        produced = 0
        if self.realtime or not up:
            while self._deadline <= now and produced < MAX_SAMPLES_PER_TURN and dev.measuring:
                self._deadline += step
                produced += 1
                if not up:
                    dev.discard_sample()
                    self.stats.samples_lost_link += 1
                elif len(self._out) > BACKLOG_LIMIT:
                    dev.discard_sample()
                    self.stats.backpressure_dropped += 1
                else:
                    self._sample(dev.next_sample(), dev.valid_sample_counter)
        else:
            while len(self._out) < FAST_FILL and produced < MAX_SAMPLES_PER_TURN and dev.measuring:
                produced += 1
                self._sample(dev.next_sample(), dev.valid_sample_counter)
                if dev.ended:
                    break
            self._deadline = now
        if not dev.measuring:
            self._flush_burst()

    def _sample(self, frame: bytes, counter: int | None) -> None:
        if not frame:
            return
        burst = self.faults.burst
        if burst:
            self._burst.append((frame, counter))
            if len(self._burst) >= burst:
                self._flush_burst()
        else:
            self._append(frame, counter)

    def _flush_burst(self) -> None:
        if self._burst:
            self.stats.bursts += 1
            for frame, counter in self._burst:
                self._append(frame, counter)
            self._burst.clear()

    def _append(self, data: bytes, counter: int | None = None) -> None:
        self._out += data
        self._queued += len(data)
        if counter is not None:
            self._in_flight.append((self._queued, counter))

    def _count_in_flight(self) -> None:
        """At a hang-up, once ``_lose_unsent`` has counted our unsent output: the samples written
        but not yet read by the client are lost.

        What the client has not read is the slave's input queue (FIONREAD, see ``_unread``): exact
        while the reader keeps up, a lower bound when it lags by more than 4 KiB.
        """
        received = self._written - self._unread()
        lost = sum(1 for end, _ in self._in_flight if end > received)
        delivered = [c for end, c in self._in_flight if end <= received]
        if delivered:
            self.stats.last_delivered_at_drop = delivered[-1]
        self.stats.samples_lost_in_flight += lost
        self._in_flight.clear()

    def _write(self) -> None:
        while self._out:
            try:
                n = os.write(self._master, self._out)
            except BlockingIOError:
                return
            except OSError as exc:
                if exc.errno in (errno.EIO, errno.EAGAIN):
                    return
                raise
            del self._out[:n]
            self._written += n
            # forget samples far behind the write position: surely read (or dropped) by now
            horizon = self._written - IN_FLIGHT_HORIZON
            while self._in_flight and self._in_flight[0][0] <= horizon:
                self._in_flight.popleft()

    def _wait(self, now: float, up: bool) -> None:
        dev = self.device
        deadlines = [now + IDLE_WAKE_S]
        if self._deadline is not None and (self.realtime or not up):
            deadlines.append(self._deadline)
        if dev.timer_deadline is not None:
            deadlines.append(dev.timer_deadline)
        for t in (self._drop_at, self._up_at):
            if t is not None:
                deadlines.append(t)
        timeout = max(0.0, min(deadlines) - time.monotonic())
        if not up:
            with contextlib.suppress(OSError, ValueError):
                if select.select([self._wake_r], [], [], timeout)[0]:
                    os.read(self._wake_r, 64)
            return
        fast_hungry = not self.realtime and dev.measuring and not dev.ended
        writers = [self._master] if self._out or fast_hungry else []
        if fast_hungry and not self._out:
            timeout = 0.0
        try:
            readable, _, _ = select.select([self._master, self._wake_r], writers, [], timeout)
            if self._wake_r in readable:
                with contextlib.suppress(OSError):
                    os.read(self._wake_r, 64)
        except (OSError, ValueError):
            self._stop.wait(timeout)
