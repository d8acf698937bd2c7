"""Session recording to MCAP: raw Xbus frames, limbd messages and Foxglove views in one file.

This module is the recorder's *when*: its queue, its writer thread, the flush pacing, rotation and
the failure state. What happens to one file (``.part``, lock, head, flush, fsync, finish) is
:mod:`limbd.sinks.mcap_file`; the recovery of a killed recorder's files at the next start is
:mod:`limbd.sinks.mcap_recovery` (both re-exported here).

Why it is built this way (ecosystem.md §2):
- ``/xbus/raw`` keeps every received frame, so a session can be re-processed exactly later;
  the JSON channels carry the schema text from ``protocol/schemas/`` so any MCAP tool decodes them.
- Crash safety: the writer ``flush()``es (closes the chunk) every ``flush_s`` and fsyncs every
  ``fsync_s`` (in a background thread, on a duplicate fd: the loop never waits for the disk);
  a killed daemon leaves ``NAME.mcap.part`` that :func:`recover` rewrites into a readable
  ``NAME.mcap`` losing at most the last flush interval. Only a finished file is renamed
  to ``.mcap``, so a ``.mcap`` is always complete.
- Rotation by size or time keeps files small enough to copy and bounds the loss on a corrupt
  file; every file repeats schemas, channels and metadata so it stands alone.
- A full disk (or any ``OSError``) stops the recording, logs one line and shows in
  :meth:`McapRecorder.status`; no write method raises after that, because live publishing must
  go on. All writes take one lock: the raw frames may come from the port-reader thread.
- Writes are batched: a ``write_*`` call only queues the message (and a pose's ``/tf`` and
  ``/leg/scene`` are built later), and the queue goes into the MCAP writer right before each
  flush. At 100 Hz a live daemon wakes up once per sample; every bit of code run in that wake-up
  runs cold (caches, branch predictors, on a VM an idle vCPU), so ~6 ``add_message`` calls per
  sample cost several times what the same calls cost back to back once a second. The crash
  bound is unchanged: queued messages are exactly the ones the open chunk held before, and both
  reach the disk at the same flush (at most ``flush_s`` is lost on a kill -9).
- ``background=True`` (the live daemon) moves the flush itself — ``/tf`` and ``/leg/scene``
  built, ``add_message``, zstd, the write, rotation — into a writer thread of its own, and the
  ``write_*`` calls only ever append to the queue under a lock that no disk operation holds. The
  daemon writes from the port-reader thread, and a UART or rfcomm tty buffers only ≈ 0.3 s: a
  slow or stalled disk must cost the recording, never the serial read. While the disk does not
  take the queue, it is bounded (``max_pending`` messages; beyond that new ones are dropped and
  counted in ``dropped``). Without it (``limbd process``, the tests) the caller flushes in
  :meth:`poll`, as before.
- Paced flushes (the live daemon calls :meth:`between_samples` after each sample): the writer
  thread starts a flush in the lull after a sample and works at most ``LULL_BUDGET_S`` there,
  then waits for the next lull; the chunk finish gets one of its own. The pipeline thread needs
  the GIL for the next sample and would wait for the flush's longest unbroken piece: one piece
  of 2.7 ms (a live daemon here; several times that on a Pi-class core) became drain slices of
  0.4 ms and the chunk finish of 1.1 ms (``tools/recorder_pieces.py``). The crash bound moves by
  the lulls a flush now spans (~50 ms; on a silent link up to ``LULL_WAIT_S`` per slice).
- ``writer="foxglove"`` (``limbd process --out``): foxglove-sdk's compiled MCAP writer
  (``mcap_writer.FoxgloveWriter``) instead of the ``mcap`` library's, and no queue: in the
  foreground each write goes straight into the writer (the batching above is for the live
  daemon's cold wake-ups; an offline run is one hot loop). The compiled writer sets no
  ``publish_time`` or ``sequence`` of its own (both follow ``log_time`` and a per-channel count), so
  the live recorder keeps the ``mcap`` writer.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from limbd import __version__
from limbd.sinks import messages as m
from limbd.sinks import raw_frames
from limbd.sinks.foxglove import log_message
from limbd.sinks.mcap_file import METADATA, POSE_VIEWS, RecordingFile
from limbd.sinks.mcap_layout import GAP_LOG_NAME, JSON_TOPICS, PART, RAW_ENCODING, RAW_TOPIC
from limbd.sinks.mcap_recovery import Recovered, recover, recover_file
from limbd.sinks.pose_gate import PoseGate

log = logging.getLogger(__name__)

#: queued messages a foreground recorder writes out at once (about a second of a 3-sensor session
#: with every derived channel; the mcap writer then holds at most one chunk in memory)
DRAIN_AT = 1024

__all__ = [  # the file layout and recovery, re-exported: where the recorder's users always found them
    "DISABLED", "DISK_FULL", "ERROR", "GAP_LOG_NAME", "JSON_TOPICS", "OK", "PART", "RAW_ENCODING", "RAW_TOPIC",
    "DisabledRecorder", "McapRecorder", "Recovered", "layout_kwargs", "recover", "recover_file",
]
_POSE, _META = POSE_VIEWS, METADATA
CLOSE_WAIT_S = 10.0  # close(): how long to wait for a writer thread stuck on the disk
LULL_WAIT_S = 0.05  # a due flush waits this long at most for between_samples() (5 samples at 100 Hz)
#: a paced flush works at most this long (wall clock) in one lull after a sample, then waits for
#: the next. A live daemon's flush of a second (~158 entries, then the chunk finish) was one piece
#: of 2.7 ms of Python here (tools/recorder_pieces.py); now it spreads over ~6 lulls (~50 ms),
#: its longest piece the chunk finish (~1.1 ms), which the mcap writer does in one call. A large
#: value gives the one-piece flush back (README, "A Pi-class waist host": under a CPU quota the
#: slices' extra CPU costs about what their shorter GIL hold saves)
LULL_BUDGET_S = 0.0003
DRAIN_STEP = 16  # entries between two looks at the clock
#: the class records every pose it is given and a scene a second; the default recording layout
#: ([recording] pose_hz = 25, scene_s = 10: docs/recording-layout.md) comes in through from_config
POSE_PERIOD_S = 0.0
SCENE_PERIOD_S = 1.0

OK, DISABLED, DISK_FULL, ERROR = "ok", "disabled", "stopped_disk_full", "error"


class McapRecorder:
    """Writes one session into ``directory`` as ``limbd-<UTC start>-<NNN>.mcap`` files.

    ``metadata``: ``{record name: {key: value}}`` written into every file (values that are not
    strings are stored as JSON), e.g. ``{"device": {...}, "config": {...}}``. Sizes/times:
    rotate after ``rotate_bytes`` or ``rotate_s``; ``flush_s`` bounds the loss on a crash.
    The constructor never raises for I/O problems either: check :meth:`status`.
    """

    def __init__(
        self,
        directory: str | os.PathLike[str],
        metadata: Mapping[str, Mapping[str, Any]] | None = None,
        rotate_bytes: int = 64 * 1024 * 1024,
        rotate_s: float = 600.0,
        flush_s: float = 1.0,
        fsync_s: float = 5.0,
        *,
        name: str = "limbd",
        foxglove: bool = True,
        chunk_size: int = 1024 * 1024,
        compression: str = "zstd",
        clock_ns: Callable[[], int] = time.time_ns,
        monotonic: Callable[[], float] = time.monotonic,
        background: bool = False,
        max_pending: int = 50_000,
        pose_period_s: float = POSE_PERIOD_S,
        scene_period_s: float = SCENE_PERIOD_S,
        writer: str = "mcap",
        log_failure: bool = True,
    ) -> None:
        self.directory = Path(directory)
        #: log a failure as it happens (the daemon: its publishing goes on); False where the owner
        #: reports it in its own one line (``limbd process --out``), from :meth:`status`
        self._log_failure = log_failure
        if writer not in ("mcap", "foxglove"):
            raise ValueError(f"writer must be 'mcap' or 'foxglove', not {writer!r}")
        if writer == "foxglove" and background:
            raise ValueError("the foxglove writer is for the foreground (offline) recorder only")
        self._writer_kind = writer
        #: foreground + compiled writer: topic -> the channel's bare ``log(data, log_time=)``
        self._direct: dict[str, Any] | None = None
        #: the same writer's /xbus/raw channel for RecorderSink.raw to write into (None: use write_encoded)
        self.direct_raw: raw_frames.DirectRawWriter | None = None
        #: record one pose (and its /tf) per period of its stamp (0: every pose); the rest are not
        #: stored: ``limbd process`` rebuilds every pose from /xbus/raw (docs/recording-layout.md)
        #: which poses are recorded (``write_pose`` takes them; ``RecorderSink.pose_wanted`` asks it,
        #: so that a pose nobody keeps is not built)
        self.pose_gate = PoseGate(max(0, round(pose_period_s * 1e9)))
        self._scene_period_ns = max(0, round(scene_period_s * 1e9))
        self.rotate_bytes = int(rotate_bytes)
        self.rotate_s = float(rotate_s)
        self.flush_s = float(flush_s)
        self.fsync_s = float(fsync_s)
        self.foxglove = foxglove
        self._name = name
        self._chunk_size = chunk_size
        if compression not in ("zstd", "lz4", "none"):
            raise KeyError(compression)
        self._compression = compression
        self._clock_ns = clock_ns
        self._mono = monotonic
        #: the queue and the counters; in background mode never held across a disk operation
        self._lock = threading.RLock()
        #: the writer, the file, rotation (held across disk writes); the same lock when the caller
        #: flushes itself. Order: ``_io_lock`` before ``_lock``, never the other way round.
        self._io_lock = threading.RLock() if background else self._lock
        self._background = background
        self.max_pending = int(max_pending)
        self.dropped = 0  # messages not queued because the disk did not keep up (background mode)
        self._dropping = False  # inside such an episode: said once when it starts, once when it ends
        self._metadata: dict[str, dict[str, str]] = {}
        for key, value in (metadata or {}).items():
            self._metadata[key] = _strings(value)
        self._session = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(clock_ns() / 1e9))
        self._index = 0
        self.state = OK
        self.error: str | None = None
        self.messages = 0
        self.files: list[Path] = []  # finished files
        self.gaps = 0
        self.last_gap: dict[str, Any] | None = None
        #: the open file (None when stopped); ``_path`` stays for the status and the failure's line
        self._rf: RecordingFile | None = None
        self._path: Path | None = None
        #: queued writes, drained into the writer at each flush: (topic | _POSE, data | msg, log, publish, seq)
        self._pending: list[tuple[str, Any, int, int, int]] = []
        self._bytes = 0
        self._closed = False
        self._opened = self._next_flush = self._next_fsync = 0.0
        self._kick = threading.Event()  # wakes the writer thread: a flush is due or asked for
        # Flushes paced to the sample stream (background mode, once between_samples() is called):
        # the writer thread waits for the lull after a sample before it takes the GIL for the drain.
        self._paced = False
        self._awaiting_lull = False
        self._lull = threading.Event()
        self._flush_asap = False
        self._stopping = False
        self._writer_thread: threading.Thread | None = None
        with self._io_lock:
            self._open()
        if background and self.state == OK:
            self._writer_thread = threading.Thread(target=self._writer_loop, name="limbd-mcap-writer", daemon=True)
            self._writer_thread.start()

    @classmethod
    def from_config(
        cls, rc: Any, metadata: Mapping[str, Mapping[str, Any]] | None = None, **kwargs: Any
    ) -> McapRecorder | DisabledRecorder:
        """From a ``limbd.config.RecordingConfig``; a :class:`DisabledRecorder` if not enabled."""
        if not rc.enabled:
            return DisabledRecorder()
        return cls(
            rc.dir,
            metadata,
            rotate_bytes=int(rc.rotate_mb * 1024 * 1024),
            rotate_s=rc.rotate_minutes * 60.0,
            flush_s=rc.flush_s,
            fsync_s=rc.fsync_s,
            **{**layout_kwargs(rc), **kwargs},
        )

    # ------------------------------------------------------------------ public writes

    @property
    def path(self) -> Path | None:
        """The file being written (``.mcap.part``), ``None`` when stopped."""
        return self._path

    @property
    def ok(self) -> bool:
        return self.state == OK

    def write_raw(
        self, frame_bytes: bytes, log_time_ns: int, sequence: int, publish_time_ns: int | None = None
    ) -> None:
        """One received Xbus frame: ``log_time`` host receive time, ``publish_time`` sensor time."""
        self.write_encoded(
            RAW_TOPIC,
            bytes(frame_bytes),
            log_time_ns,
            log_time_ns if publish_time_ns is None else publish_time_ns,
            sequence,
        )

    def write_pose(self, msg: Mapping[str, Any], payload: bytes | None = None, log_time_ns: int | None = None) -> None:
        """A ``limbd.LimbPose`` on ``/limb/pose``, plus ``/tf`` and (every ``scene_period_s``)
        ``/leg/scene``; with a pose period, only the first pose of each period is recorded."""
        if self.state != OK:
            return
        stamp = int(msg.get("stamp_ns") or 0) or self._clock_ns()
        if not self.pose_gate.take(stamp):
            return
        t = log_time_ns if log_time_ns is not None else stamp
        seq = int(msg.get("seq", 0))
        data = payload if payload is not None else m.encode(msg)
        direct = self._direct
        if direct is not None:  # offline, compiled writer: straight in, /tf and /leg/scene with it
            direct["/limb/pose"](data, log_time=t)
            self.messages += 1
            if self.foxglove and self._rf is not None:
                self.messages += self._rf.add_views(msg, t, stamp, seq)
            return
        with self._lock:
            if self.state != OK or self._closed or not self._room(2):
                return
            self._pending.append(("/limb/pose", data, t, stamp, seq & 0xFFFFFFFF))
            self.messages += 1
            if self.foxglove:
                self._pending.append((_POSE, msg, t, stamp, seq))  # /tf and /leg/scene, built at the flush
        if not self._background:
            self._foreground_due()

    def write_stride(
        self, msg: Mapping[str, Any], payload: bytes | None = None, log_time_ns: int | None = None
    ) -> None:
        """A ``limbd.Stride`` on ``/limb/stride``."""
        self._json("/limb/stride", msg, payload, log_time_ns, int(msg.get("index", 0)))

    def write_imu(
        self,
        segment: str,
        msg: Mapping[str, Any],
        payload: bytes | None = None,
        log_time_ns: int | None = None,
    ) -> None:
        """A ``limbd.ImuSample`` of ``segment`` on ``/limb/imu`` (one channel, ``segment`` field)."""
        if "segment" not in msg:
            msg, payload = {**msg, "segment": segment}, None
        self._json("/limb/imu", msg, payload, log_time_ns, int(msg.get("seq", 0)))

    def write_status(
        self, msg: Mapping[str, Any], payload: bytes | None = None, log_time_ns: int | None = None
    ) -> None:
        """A ``limbd.Status`` on ``/limb/status``; also the 1 Hz tick for flush/fsync/rotation."""
        self._json("/limb/status", msg, payload, log_time_ns, 0)
        self.poll()

    def write_log(
        self,
        level: int | str,
        message: str,
        t_ns: int | None = None,
        name: str = "limbd",
        file: str = "",
        line: int = 0,
    ) -> None:
        """A ``foxglove.Log`` line on ``/log`` (calibration, link events, ...)."""
        t = t_ns if t_ns is not None else self._clock_ns()
        self.write_encoded("/log", m.encode(log_message(t, level, message, name, file, line)), t, t, 0)

    def mark_gap(self, t_ns: int, reason: str, **detail: Any) -> None:
        """Mark a link drop (or any hole in the data) inside the session's recording.

        Written as a ``/log`` warning named ``limbd.gap`` (``message = "gap: <reason> {json}"``),
        counted in :meth:`status`, and listed by ``limbd info``.
        """
        with self._lock:
            self.gaps += 1
            self.last_gap = {"t_ns": int(t_ns), "reason": reason, **detail}
        text = f"gap: {reason}" + (f" {json.dumps(detail, sort_keys=True, default=str)}" if detail else "")
        self.write_log("warning", text, t_ns, name=GAP_LOG_NAME)
        # a gap is exactly when a crash is likely next: flush now (the writer thread, if any)
        if self._background:
            self._flush_asap = True
            self._kick.set()
            return
        with self._io_lock:
            self._flush_now()

    def set_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """Add a metadata record now (e.g. the device configuration after bring-up) and to every
        later file."""
        strings = _strings(data)
        if self._background:  # may come from the reader thread: queued like a message
            with self._lock:
                self._metadata[name] = strings
                if self.state == OK and not self._closed:
                    self._pending.append((_META, name, 0, 0, 0))
            return
        with self._io_lock:
            self._metadata[name] = strings
            rf = self._rf
            if self.state == OK and rf is not None and rf.writer is not None:
                self._guard(lambda: rf.writer.add_metadata(name, self._metadata[name]))

    def status(self) -> dict[str, Any]:
        """The ``recording`` object of ``limbd.Status``."""
        return {
            "state": self.state,
            "file": str(self._path) if self._path else None,
            "bytes": self._bytes,
            "messages": self.messages,
            "files": len(self.files),
            "gaps": self.gaps,
            "last_gap": self.last_gap,
            # messages not recorded because the disk did not take the queue in time (background)
            "dropped": self.dropped,
            "error": self.error,
        }

    def poll(self) -> None:
        """Periodic duties (flush, fsync, rotation); called by every write, call it when idle too."""
        if self.state != OK:
            return
        now = self._mono()
        if now < self._next_flush:
            return
        if self._background:  # the writer thread's job: only tell it (it also wakes by itself)
            self._kick.set()
            return
        with self._io_lock:
            self._duties(now)

    def _duties(self, now: float) -> None:
        """Flush, fsync and rotation when due (under ``_io_lock``)."""
        if self.state != OK or self._rf is None or now < self._next_flush:
            return
        self._flush_now(paced=self._background)
        if self.state != OK:
            return
        if now >= self._next_fsync:
            self._guard(self._rf.fsync_soon)
            self._next_fsync = now + self.fsync_s
        if self.state == OK and (self._bytes >= self.rotate_bytes or now - self._opened >= self.rotate_s):
            self.rotate()

    def between_samples(self) -> None:
        """The live caller has finished a sample: the best moment for a due flush to start.

        Why: the flush's drain is a few ms of Python (``/tf``, the mcap records) that holds the
        GIL. Started at a random moment, it lands on a sample's arrival once a second, and that
        sample's pose waits: a 1 % tail at 100 Hz, exactly the p99. Started right after a
        sample, and cut into slices of ``LULL_BUDGET_S`` (one per lull), each is over long before
        the next sample comes (10 ms later). Costs the caller two attribute accesses per sample;
        once called, the writer thread waits for it (at most ``LULL_WAIT_S`` per slice, so a
        silent link does not hold a flush back).
        """
        self._paced = True
        if self._awaiting_lull:
            self._awaiting_lull = False
            self._lull.set()

    def _wait_for_lull(self) -> None:
        if not self._paced or self._stopping:
            return
        self._lull.clear()
        self._awaiting_lull = True
        self._lull.wait(LULL_WAIT_S)
        self._awaiting_lull = False

    def _writer_loop(self) -> None:
        """Background mode: every ``flush_s`` (or when kicked) take the queue to the disk.

        Runs until :meth:`close` or until the recording stops (a full disk: nothing more to do).
        """
        while not self._stopping and self.state == OK:
            delay = self._next_flush - self._mono()
            if delay > 0 and not self._flush_asap:
                self._kick.wait(delay)
                self._kick.clear()
                continue
            if not self._flush_asap:
                self._wait_for_lull()  # close() cuts it short
            with self._io_lock:
                if self._stopping or self._closed:
                    return
                if self._flush_asap:
                    self._flush_asap = False
                    self._flush_now()
                self._duties(self._mono())

    def rotate(self) -> None:
        """Finish the current file and start the next one of the same session."""
        with self._io_lock:
            if self.state != OK or self._closed:
                return
            self._finish()
            if self.state == OK:
                self._index += 1
                self._open()

    def close(self) -> None:
        """Finish the file (``.part`` → ``.mcap``). Idempotent; never raises.

        In background mode the writer thread is stopped first; a disk that does not answer within
        ``CLOSE_WAIT_S`` leaves the ``.part`` for :func:`recover` rather than hang the exit.
        """
        thread = self._writer_thread
        if thread is not None:
            self._stopping = True
            self._kick.set()
            self._lull.set()
            thread.join(CLOSE_WAIT_S)
        if not self._io_lock.acquire(timeout=CLOSE_WAIT_S):
            log.error("recording: the disk did not answer for %.0f s; %s left for recovery", CLOSE_WAIT_S, self._path)
            self._closed = True
            return
        try:
            if self.state == OK and not self._closed:
                self._finish()
            self._closed = True
            self._drop_file()
        finally:
            self._io_lock.release()

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ internals

    def _json(
        self, topic: str, msg: Mapping[str, Any], payload: bytes | None, log_time_ns: int | None, seq: int
    ) -> None:
        if self.state != OK:
            return
        stamp = int(msg.get("stamp_ns") or 0) or self._clock_ns()
        self.write_encoded(
            topic,
            payload if payload is not None else m.encode(msg),
            log_time_ns if log_time_ns is not None else stamp,
            stamp,
            seq,
        )

    def write_encoded(self, topic: str, data: bytes, log_time: int, publish_time: int, seq: int) -> None:
        """A message already encoded, on one of the recorder's topics (``RAW_TOPIC``, ``/limb/imu``, ...).

        The live sink's shortcut: what ``write_raw`` / ``write_imu`` do after their checks, in one
        call instead of three (each a Python frame run cold, several times per sample).
        """
        if self.state != OK:
            return
        direct = self._direct
        if direct is not None:  # offline, compiled writer: straight in (no lock: one thread)
            if topic == RAW_TOPIC and self.direct_raw is not None:
                self.direct_raw.write(data, log_time)
                return
            direct[topic](data, log_time=log_time)
            self.messages += 1
            if not self.messages & 1023:
                self._check_direct()
            return
        with self._lock:
            if self._closed or self.state != OK or not self._room(1):
                return
            self._pending.append((topic, data, int(log_time), int(publish_time), int(seq) & 0xFFFFFFFF))
            self.messages += 1
        if not self._background:
            self._foreground_due()

    def _check_direct(self) -> None:
        """A failed write of the compiled writer (it does not raise at ``log``) stops the recording."""
        rf = self._rf
        failed = rf.failed() if rf is not None else None
        if failed is not None:
            self._fail(failed)

    def _foreground_due(self) -> None:
        """Foreground mode (``limbd process --out``): flush when due, and write the queue out every
        ``DRAIN_AT`` messages in between, so that memory stays bounded however much faster than
        real time the input comes (a wall-clock flush alone let a long file queue up gigabytes)."""
        if self._mono() >= self._next_flush:
            self.poll()
        elif len(self._pending) >= DRAIN_AT:
            with self._io_lock:
                self._drain()

    def _room(self, n: int) -> bool:
        """Whether the queue may take ``n`` more (under ``_lock``); background mode bounds it."""
        if not self._background or len(self._pending) + n <= self.max_pending:
            return True
        if not self._dropping:
            self._dropping = True
            log.error("recording: the disk has not taken the last %d messages; dropping new ones until it does",
                      len(self._pending))
        self.dropped += n
        return False

    def _drain(self, paced: bool = False) -> float:
        """Write the queued messages (under ``_io_lock``, before a flush or the file's end).

        The queue is taken under ``_lock`` in one swap; the writing itself holds only ``_io_lock``,
        so in background mode the callers go on queueing meanwhile. ``paced`` (the writer thread's
        flush): at most ``LULL_BUDGET_S`` of it per lull after a sample (see :meth:`_flush_now`).
        Returns when the current lull began (``perf_counter``).
        """
        lull = time.perf_counter()
        with self._lock:
            pending, self._pending = self._pending, []
        rf = self._rf
        if not pending or rf is None or rf.writer is None or self.state != OK:
            return lull
        views = rf.views
        step = DRAIN_STEP if paced else len(pending)
        try:
            for start in range(0, len(pending), step):
                if paced and time.perf_counter() - lull > LULL_BUDGET_S:
                    self._wait_for_lull()
                    lull = time.perf_counter()
                rf.write_queue(pending[start : start + step], self._metadata)
        except Exception as exc:
            self._fail(exc)
        if rf.views != views:
            with self._lock:
                self.messages += rf.views - views
        if self._dropping and self.state == OK:
            self._dropping = False
            log.warning("recording: the disk keeps up again (%d messages dropped so far)", self.dropped)
        return lull

    def _guard(self, fn: Callable[[], Any]) -> None:
        try:
            fn()
        except Exception as exc:
            self._fail(exc)

    def _flush_now(self, paced: bool = False) -> None:
        """Drain the queue and close the chunk (the crash bound: what is flushed survives a kill).

        ``paced`` (the live daemon's writer thread): the drain and then the chunk finish (zstd,
        the message indexes) in slices of at most ``LULL_BUDGET_S``, each in a lull after a
        sample. Why: all of it is Python holding the GIL, ~0.75 ms a second here and several
        times that on a Pi-class core; in one piece it overlaps the next sample's arrival, and
        on a host with 1/8 of a core it takes a CPU period's whole quota, so the sample waits for
        the next period. In slices, each ends long before the next sample (10 ms) comes.
        """
        if self._rf is None or self.state != OK:
            return
        lull = self._drain(paced)
        rf = self._rf
        if rf is None or self.state != OK:
            return
        if paced and time.perf_counter() - lull > LULL_BUDGET_S:
            self._wait_for_lull()
        try:
            self._bytes = rf.flush()
        except Exception as exc:
            self._fail(exc)
            return
        self._next_flush = self._mono() + self.flush_s

    def _open(self) -> None:
        stem = f"{self._name}-{self._session}-{self._index:03d}"
        own = {
            "version": __version__,
            "session": self._session,
            "file_index": str(self._index),
        }
        try:
            rf = RecordingFile(self.directory, stem, self._scene_period_ns)
            self._rf, self._path = rf, rf.path
            rf.start(writer=self._writer_kind, chunk_size=self._chunk_size, compression=self._compression,
                     metadata=self._metadata, own={**own, "started_ns": str(self._clock_ns())})
            if not self._background:
                self._direct = rf.loggers()
                if self._direct:
                    self.direct_raw = raw_frames.DirectRawWriter(self._direct[RAW_TOPIC], self._raw_written)
            self._bytes = rf.tell()
        except Exception as exc:
            self._fail(exc)
            return
        now = self._mono()
        self._opened = now
        self._next_flush = now + self.flush_s
        self._next_fsync = now + self.fsync_s

    def _finish(self) -> None:
        rf = self._rf
        if rf is None or rf.writer is None:
            return
        rf.wait_fsync()
        self._drain()
        if self.state != OK:
            return
        try:
            final = rf.finish()
        except Exception as exc:
            self._fail(exc)
            return
        self._rf, self._path = None, None
        self._retire_direct()
        self.files.append(final)
        log.info("recording finished: %s", final)

    def _fail(self, exc: BaseException) -> None:
        if self.state != OK or self._closed:
            return
        full = isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)
        self.state = DISK_FULL if full else ERROR
        self.error = f"{type(exc).__name__}: {exc}"
        where = self._path or self.directory
        if self._log_failure:
            if full:
                log.error("recording stopped, disk full: %s (%s); live publishing continues", where, exc)
            else:
                log.error("recording stopped: %s: %s; live publishing continues", where, self.error)
        self._drop_file()

    def _drop_file(self) -> None:
        """Let go of the file without finishing it; a ``.part`` left behind is for :func:`recover`."""
        with self._lock:
            self._pending = []
        rf = self._rf
        self._rf = None
        self._retire_direct()
        if rf is not None:
            rf.drop()

    def _raw_written(self, n: int) -> None:
        """``n`` more frames went straight in through ``direct_raw``: count them, check the writer."""
        self.messages += n
        self._check_direct()

    def _retire_direct(self) -> None:
        """The compiled writer is closed or dropped: no more direct writes; count the last ones."""
        self._direct = None
        dw, self.direct_raw = self.direct_raw, None
        if dw is not None:
            self.messages += dw.unreported
            dw.unreported = 0


class DisabledRecorder:
    """Same methods as :class:`McapRecorder`, doing nothing: ``[recording] enabled = false``."""

    state = DISABLED
    ok = False
    path = None

    def status(self) -> dict[str, Any]:
        return {
            "state": DISABLED,
            "file": None,
            "bytes": 0,
            "messages": 0,
            "files": 0,
            "gaps": 0,
            "dropped": 0,
            "error": None,
        }

    def _noop(self, *args: Any, **kwargs: Any) -> None:
        return None

    #: no compiled writer behind it (``RecorderSink.raw`` then calls ``write_encoded``), no pose
    #: gate (``RecorderSink.pose_wanted``: no pose is wanted)
    direct_raw = None
    pose_gate = None

    write_raw = write_pose = write_stride = write_imu = write_status = write_log = write_encoded = _noop
    mark_gap = set_metadata = poll = rotate = close = between_samples = _noop


def layout_kwargs(rc: Any) -> dict[str, Any]:
    """The channel-layout arguments of :class:`McapRecorder` from a ``RecordingConfig``."""
    return {
        "pose_period_s": 1.0 / rc.pose_hz if rc.pose_hz > 0 else 0.0,
        "scene_period_s": rc.scene_s,
    }


def _strings(data: Mapping[str, Any]) -> dict[str, str]:
    return {str(k): v if isinstance(v, str) else json.dumps(v, sort_keys=True, default=str) for k, v in data.items()}
