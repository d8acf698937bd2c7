"""Opening a port the way Xsens does, a reader thread that never busy-loops, a serialised writer.

Why each choice (xbus-protocol.md §1.1, ecosystem.md §5):

- 8 data bits, no parity, **2 stop bits**, no flow control, as Xsens' own MTComm/CMT code opens
  ports: pre-2008 MTx need two stop bits on what they *receive*, and an extra stop bit only adds
  idle time. Some Bluetooth serial drivers refuse 2 stop bits, so we fall back to 1, as CMT does.
  We also read the setting back: a driver that silently drops CSTOPB is reported as 1 stop bit.
- RTS and DTR high ("for Xbus Master use", "calibration sensors need DTR"). A pty has no modem
  lines and raises ``OSError(ENOTTY)``; that is tolerated so the emulator and tests work.
- Paths are opened with ``exclusive=True`` (an advisory flock): two readers on one rfcomm tty
  each get half the bytes, which looks exactly like a flaky link.
- ``socket://host:port`` (and any other pyserial URL) goes through ``serial.serial_for_url``;
  baud rate and stop bits mean nothing there.
- The reader reads ``read(in_waiting or 1)`` with a short timeout: lowest CPU for a given
  latency (measured in ecosystem.md §5.1). On a POSIX port (a tty path) it skips pyserial's
  read and does one ``select`` + one ``os.read`` per wake-up: pyserial's way costs two selects,
  two reads and an ioctl for each frame, which at 100 Hz was a third of the reader's CPU.
  On ``SerialException``/``OSError`` the link is gone (rfcomm hang-up, unplug, closed pty): it
  reports that **once** and stops, because re-reading a hung-up tty raises again immediately
  and would spin a core.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import queue
import select
import stat
import threading
from collections.abc import Callable

import serial

from limbd.link.errors import LinkLost, PortBusyError, PortOpenError

log = logging.getLogger(__name__)

#: What ``open_port`` tries first, as Xsens does.
PREFERRED_STOP_BITS = serial.STOPBITS_TWO


def is_url(url: str) -> bool:
    """pyserial URL handlers (``socket://``, ``loop://``, ``rfc2217://``) rather than a path."""
    return "://" in url


def open_port(url: str, baudrate: int = 115200, timeout: float = 0.05, *,
              exclusive: bool = True, write_timeout: float | None = 2.0) -> serial.Serial:
    """Open ``url`` (a device path or a pyserial URL) ready for the Xbus protocol.

    ``timeout`` is the *read* timeout of one ``read()`` call (keep it short: it bounds how fast
    the reader thread notices a stop request), not the request/ack timeout. Raises
    ``PortOpenError`` (exit 2) when the path is missing, not a tty or not permitted, and
    ``PortBusyError`` (exit 1) when another process holds it. ``line_stop_bits(port)`` says
    which stop bits the line really uses.
    """
    if is_url(url):
        try:
            port = serial.serial_for_url(url, baudrate=baudrate, timeout=timeout, write_timeout=write_timeout)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise PortOpenError(url, f"cannot open: {_reason(exc)}") from None
        _raise_modem_lines(port)
        return port

    _check_path(url)
    try:
        port = _open_path(url, baudrate, timeout, exclusive, write_timeout, PREFERRED_STOP_BITS)
    except _ConfigureRefused as first:
        log.info("port %s refuses 2 stop bits (%s); opening with 1, as Xsens does", url, first)
        try:
            port = _open_path(url, baudrate, timeout, exclusive, write_timeout, serial.STOPBITS_ONE)
        except _ConfigureRefused as exc:
            raise PortOpenError(url, f"cannot configure {baudrate} baud 8N1: {exc}") from None
    _raise_modem_lines(port)
    effective = line_stop_bits(port)
    if effective != port.stopbits:
        log.info("port %s: driver keeps %s stop bit(s) instead of %s", url, effective, port.stopbits)
    return port


def line_stop_bits(port: serial.SerialBase) -> float:
    """The stop bits the driver really uses (CSTOPB read back), else what was asked for.

    Some Bluetooth serial drivers accept 2 stop bits and silently keep 1; the link budget and
    ``limbd probe`` report what the line does, not what we asked.
    """
    effective = _effective_stop_bits(port)
    return effective if effective is not None else port.stopbits


class _ConfigureRefused(Exception):
    """The device opened but rejected the line settings (try again with other settings)."""


def _check_path(path: str) -> None:
    """A one-line error for the common mistakes, before pyserial's longer messages."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        hint = " (Bluetooth: is it bound? `rfcomm bind`)" if "rfcomm" in path else ""
        raise PortOpenError(path, f"no such device{hint}") from None
    except PermissionError:
        raise PortOpenError(path, "permission denied (add the user to the 'dialout' group)") from None
    except OSError as exc:
        raise PortOpenError(path, f"cannot open: {exc.strerror}") from None
    if stat.S_ISDIR(st.st_mode) or stat.S_ISREG(st.st_mode):
        kind = "a directory" if stat.S_ISDIR(st.st_mode) else "a regular file"
        raise PortOpenError(path, f"is {kind}, not a serial device")


def _open_path(path: str, baudrate: int, timeout: float, exclusive: bool,
               write_timeout: float | None, stopbits: float) -> serial.Serial:
    port = serial.Serial(
        port=None, baudrate=baudrate, bytesize=serial.EIGHTBITS, parity=serial.PARITY_NONE,
        stopbits=stopbits, timeout=timeout, write_timeout=write_timeout,
        xonxoff=False, rtscts=False, dsrdtr=False, exclusive=exclusive or None,
    )
    port.port = path
    try:
        port.open()
    except serial.SerialException as exc:
        code = exc.errno if isinstance(exc.errno, int) else None
        text = str(exc)
        if code == errno.ENOENT:
            raise PortOpenError(path, "no such device") from None
        if code in (errno.EACCES, errno.EPERM):
            raise PortOpenError(path, "permission denied (add the user to the 'dialout' group)") from None
        if code == errno.EBUSY or "exclusively lock" in text:
            raise PortBusyError(path, "in use by another process (exclusive lock held)") from None
        if code == errno.ENOTTY or "Inappropriate ioctl" in text:
            raise PortOpenError(path, "not a serial device") from None
        if "Could not configure port" in text:
            raise _ConfigureRefused(text) from None
        if code is not None:
            raise PortOpenError(path, f"cannot open: {os.strerror(code)}") from None
        raise PortOpenError(path, f"cannot open: {text}") from None
    except ValueError as exc:  # a baud rate or setting pyserial itself rejects
        raise _ConfigureRefused(str(exc)) from None
    return port


def _raise_modem_lines(port: serial.Serial) -> None:
    """RTS and DTR high; a pty (errno 25, ENOTTY) or a socket has no modem lines: fine."""
    for line in ("rts", "dtr"):
        try:
            setattr(port, line, True)
        except (OSError, serial.SerialException) as exc:
            code = getattr(exc, "errno", None)
            if code not in (errno.ENOTTY, errno.EINVAL, None):
                raise
            log.debug("port %s: cannot set %s (%s); ignored", port.name, line.upper(), exc)


def _effective_stop_bits(port: serial.Serial) -> float | None:
    """Read CSTOPB back from the driver: some Bluetooth drivers accept and ignore it."""
    fd = getattr(port, "fd", None)
    if fd is None:
        return None
    try:
        import termios

        cflag = termios.tcgetattr(fd)[2]
    except Exception:  # not a tty after all, or no termios (non-POSIX): nothing to learn
        return None
    return serial.STOPBITS_TWO if cflag & termios.CSTOPB else serial.STOPBITS_ONE


def _reason(exc: BaseException) -> str:
    code = getattr(exc, "errno", None)
    if isinstance(code, int):
        return os.strerror(code)
    return str(exc) or type(exc).__name__


# --------------------------------------------------------------------------------------------
class PortReader:
    """A dedicated thread reading ``port`` and handing each chunk of bytes to a callback or queue.

    Exactly one of ``on_data`` / ``out`` is normally given; with neither, chunks go to the
    ``queue`` attribute (an unbounded ``queue.Queue``). When the link is lost ``on_lost(exc)``
    is called once, a ``LinkLost`` is put on the queue (so a consumer blocked on it wakes up)
    and the thread ends; ``lost`` is then set and ``error`` holds the cause. ``stop()`` ends the
    thread without reporting a loss.

    Why a thread and not ``asyncio``: pyserial's blocking read is the only code path that
    behaves the same on ttys, rfcomm and sockets, and a thread keeps the GIL-free ``select``
    wait off the daemon's main loop.
    """

    def __init__(self, port: serial.SerialBase, on_data: Callable[[bytes], None] | None = None, *,
                 on_lost: Callable[[BaseException], None] | None = None,
                 out: queue.Queue[bytes | LinkLost] | None = None, name: str = "limbd-port-reader") -> None:
        self.port = port
        self.queue: queue.Queue[bytes | LinkLost] = out if out is not None else queue.Queue()
        self._on_data = on_data
        self._on_lost = on_lost
        self._use_queue = on_data is None or out is not None
        self._stop = threading.Event()
        self.lost = threading.Event()
        self.error: BaseException | None = None
        self.bytes_read = 0
        self.chunks = 0
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> PortReader:
        """Start the thread (returns self, so ``PortReader(port, cb).start()`` reads well)."""
        self._thread.start()
        return self

    def stop(self, timeout: float = 1.0) -> None:
        """Ask the thread to end and wait for it (at most ``timeout`` s); the port stays open."""
        self._stop.set()
        with contextlib.suppress(Exception):
            self.port.cancel_read()  # posix: wakes a blocked read at once; others: read timeout
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def join(self, timeout: float | None = None) -> None:
        self._thread.join(timeout)

    def _run(self) -> None:
        port = self.port
        fd, abort = getattr(port, "fd", None), getattr(port, "pipe_abort_read_r", None)
        if isinstance(fd, int) and isinstance(abort, int) and isinstance(port, serial.Serial):
            self._run_posix(fd, abort, port.timeout or 0.05)
            return
        while not self._stop.is_set():
            try:
                data = port.read(port.in_waiting or 1)
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                # TypeError/AttributeError: pyserial touching fd=None after a concurrent close.
                if self._stop.is_set():
                    break
                self._report_lost(exc)
                return
            if not data:
                continue
            self._deliver(data)

    def _run_posix(self, fd: int, abort: int, timeout: float) -> None:
        """The same loop on the raw fd: wait for data (or ``cancel_read``'s pipe), read all there is.

        Mirrors pyserial's posix ``read``: EAGAIN/EINTR are retried, and a readable fd that gives
        no bytes is a hang-up (the tty or pty peer is gone), reported as a lost link.
        """
        wait = [fd, abort]
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select(wait, [], [], timeout)
                if abort in ready:
                    os.read(abort, 1000)
                    continue  # cancel_read(): the loop condition decides
                if not ready:
                    continue
                data = os.read(fd, 4096)
                if not data:
                    raise serial.SerialException(
                        "device reports readiness to read but returned no data "
                        "(device disconnected or multiple access on port?)"
                    )
            except (BlockingIOError, InterruptedError):
                continue
            except (serial.SerialException, OSError, ValueError) as exc:  # ValueError: fd closed meanwhile
                if self._stop.is_set():
                    break
                self._report_lost(exc)
                return
            self._deliver(data)

    def _deliver(self, data: bytes) -> None:
        """Count a chunk and hand it on (queue and/or callback), whichever loop read it."""
        self.bytes_read += len(data)
        self.chunks += 1
        if self._use_queue:
            self.queue.put(data)
        if self._on_data is not None:
            try:
                self._on_data(data)
            except Exception:  # a consumer bug must not look like a lost link
                log.exception("port reader: data callback failed; reading on")

    def _report_lost(self, exc: BaseException) -> None:
        self.error = exc
        self.lost.set()
        log.warning("port %s: link lost: %s", getattr(self.port, "name", "?"), exc)
        self.queue.put(LinkLost(f"port {getattr(self.port, 'name', '?')}: link lost: {exc}"))
        if self._on_lost is not None:
            try:
                self._on_lost(exc)
            except Exception:
                log.exception("port reader: lost-link callback failed")


class PortWriter:
    """Serialises writes from several threads (the session, the WakeUp answer, the daemon).

    A write error means the link is gone: it is raised as ``LinkLost`` (one line, names the port).
    """

    def __init__(self, port: serial.SerialBase) -> None:
        self.port = port
        self._lock = threading.Lock()
        self.bytes_written = 0

    def write(self, data: bytes) -> None:
        """Write all of ``data`` (one frame) without interleaving with another thread's frame."""
        with self._lock:
            try:
                self.port.write(data)
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                name = getattr(self.port, "name", "?")
                raise LinkLost(f"port {name}: write failed: {_reason(exc)}") from None
            self.bytes_written += len(data)

    def reset_input(self) -> None:
        """Drop what the OS has buffered. Only while no ``PortReader`` reads this port: a
        ``tcflush`` racing a reader's ``select``/``read`` makes pyserial report a false hang-up."""
        with contextlib.suppress(serial.SerialException, OSError, TypeError, AttributeError):
            self.port.reset_input_buffer()
