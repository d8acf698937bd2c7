"""``limbd run``: port -> bring-up -> pipeline -> Zenoh + MCAP, kept alive across link drops.

Why it is shaped like this:
- One thread at a time feeds the pipeline (the estimator is not thread-safe and need not be):
  while streaming it is the port-reader thread itself (``DeviceSession.stream_to``), so a sample
  costs one wake-up, not two (the reader's, then the hand-off to another thread: on a VM the
  work right after a wake-up costs several times what it costs back to back). Nothing on that
  path may block: Zenoh puts drop rather than wait, and the MCAP recorder only queues, its disk
  writes run in a thread of its own. The main thread keeps the 1 Hz status, the stale/silence
  checks and the decisions (reconnect, bring up again), and hands requests (realign) over as
  flags the reader side acts on.
- A Bluetooth link drops and comes back. The daemon owns reconnection (back-off 0.5 -> 5 s),
  brings the device up again and continues the *same* session recording with the gap marked;
  ``Restart=on-failure`` in systemd is only the backstop. A link that delivers nothing for
  ``stale_after_s`` is treated as lost too: an out-of-range rfcomm link often raises nothing.
- What the user can fix stops the daemon at once with exit 2 and one line: a port path that is
  not a serial device, a link budget that cannot fit, a config the bus contradicts. A port path
  that does not exist (yet) is waited for, with one log line per back-off step: after a reboot
  the rfcomm binding may come after the daemon.
- The watchdog is pinged only while frames arrive, so a wedged read trips it.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import stat
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from limbd import __version__
from limbd.config import Config
from limbd.errors import LimbdError, RuntimeFailure, UsageError
from limbd.host.gc_tuning import freeze_startup_objects
from limbd.host.sdnotify import Notifier
from limbd.outputs import EstimatorLogSink, PublisherSink, RecorderSink
from limbd.pipeline import Fanout, Pipeline, Sink
from limbd.xbus.mid import MID

log = logging.getLogger("limbd.daemon")

BACKOFF_START_S = 0.5
BACKOFF_MAX_S = 5.0
FIRST_CONNECT_TRIES = 3
STALE_RECONNECT_FACTOR = 4  # reconnect after this many stale_after_s without a frame
MISSING_PORT_BACKOFF_MAX_S = 60.0  # a missing port path is logged at most once a minute


class Daemon:
    """The live pipeline. ``run()`` blocks until ``stop()`` (or a signal) and returns an exit code."""

    def __init__(
        self,
        config: Config,
        *,
        port: str | None = None,
        extra_sinks: Sequence[Sink] = (),
        notifier: Notifier | None = None,
        on_status: Callable[[dict[str, Any]], None] | None = None,
        record_dir: str | None = None,
    ) -> None:
        self.config = config
        self.port_url = port or config.device.port
        self.notifier = notifier or Notifier()
        self.on_status = on_status
        self.extra_sinks = list(extra_sinks)
        self.record_dir = record_dir or config.recording.dir
        self._stop = threading.Event()
        self._realign = threading.Event()
        self._wake = threading.Event()  # set by the reader side: look now (restart, fatal, lost)
        self._restart: str | None = None  # why the device must be brought up again
        self._fatal: BaseException | None = None
        self.started_at = time.monotonic()
        self.link_state = "connecting"
        self.link_since = self.started_at
        self.reconnects = 0
        self.bus: Any = None
        self.pipeline: Pipeline | None = None
        self.recorder: Any = None
        self.publisher: Any = None
        self.live_view: Any = None  # limbd.sinks.foxglove_live.FoxgloveLiveSink when [foxglove] listen is set
        self._samples_at_tick = 0
        self._frames_at_tick = 0
        self._measured_rate = 0.0
        self._ready_sent = False
        self._session: Any = None
        self._host_dropped = 0  # inbox overflows of sessions already closed
        self.listen_fallback = False  # the demo sets it: a taken listen port is replaced by a free one
        self.listen: list[str] = []  # where the publisher listens (the real port when the OS picked it)
        self.on_sinks_open: Callable[[], None] | None = None  # called once Zenoh and the recording are open

    # -- control ---------------------------------------------------------------------------
    def stop(self) -> None:
        self._stop.set()

    def install_signal_handlers(self) -> None:
        """SIGTERM/SIGINT -> a clean stop: the MCAP finished, the Zenoh session closed."""
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: self.stop())

    def request_realign(self) -> None:
        """Re-align at the next standstill (the Zenoh ``realign`` command lands here)."""
        self._realign.set()

    def wait_stopped(self, timeout: float) -> bool:
        """True once ``stop()`` was called; waits at most ``timeout`` s (for a status printer)."""
        return self._stop.wait(timeout)

    # -- main ------------------------------------------------------------------------------
    def run(self) -> int:
        try:
            self._start_emulator_if_asked()
            self._open_sinks()
            self._loop()
        finally:
            self._close()
        return 0

    def _start_emulator_if_asked(self) -> None:
        """``--port sim:SCENARIO`` runs the emulated Xbus Master in this process (DESIGN's sim: URL)."""
        if not self.port_url.startswith("sim:"):
            return
        import tempfile

        from limbd.sim.emulator import XbusMasterEmulator
        from limbd.sim.sources import scenario_source

        scenario = self.port_url[4:] or "mixed"
        source = scenario_source(scenario, rate_hz=self.config.device.sample_rate_hz)
        link = os.path.join(tempfile.mkdtemp(prefix="limbd-sim-"), "xbus")
        self._emulator = XbusMasterEmulator(source, 3, link=link, baudrate=self.config.device.baudrate).start()
        log.info("emulated Xbus Master (scenario %s) on %s", scenario, self._emulator.path)
        self.port_url = link

    _emulator: Any = None

    def _open_sinks(self) -> None:
        cfg = self.config
        from limbd.link.port import is_url

        # A port that is missing at start is waited for (see _wait_for_port): after a reboot the
        # rfcomm binding or the USB converter can come after us. One that is there but is not a
        # serial device is a wrong path: the user's to fix (exit 2), before any file is created.
        if not is_url(self.port_url) and os.path.exists(self.port_url) and \
                not stat.S_ISCHR(os.stat(self.port_url).st_mode):
            kind = "a directory" if os.path.isdir(self.port_url) else "not a character device"
            raise UsageError(f"port {self.port_url}: {kind}, not a serial device (check [device] port / --port)")
        _check_budget(cfg)  # before anything is created: a plan that cannot fit is the user's to fix
        sinks: list[Sink] = []
        # Zenoh first: a listen endpoint that is malformed or taken must not leave a recording behind.
        if cfg.zenoh.enabled:
            self._open_publisher()
            cfg = self.config  # its listen may now be the port the OS picked (listen_fallback)
        if cfg.foxglove.listen:  # before the recording too: a port in use must not leave a file behind
            self._open_live_view(cfg)
        if cfg.recording.enabled:
            from msgspec.structs import replace

            from limbd.sinks.mcap_recorder import McapRecorder, recover

            _check_record_dir(self.record_dir)
            _recover(recover, self.record_dir)  # files a killed daemon left (it logs each)
            self.recorder = McapRecorder.from_config(
                replace(cfg.recording, dir=self.record_dir),
                {"config": {"json": json.dumps(cfg.to_dict())}, "limbd": {"version": __version__}},
                background=True,  # written from the port-reader thread: the disk work runs apart
            )
            if self.recorder.state == "stopped_disk_full":
                # A full disk stops the recording, never the live view: not at run time, and not at
                # a (re)start either (the recorder logged its one line; the status shows it).
                pass
            elif not self.recorder.ok:
                raise UsageError(f"recording dir {self.record_dir}: cannot record: {self.recorder.error}")
            else:
                log.info("recording to %s", self.recorder.path)
            sinks.append(RecorderSink(self.recorder, live=True, imu=cfg.recording.imu))
        if self.publisher is not None:
            log.info("publishing on %s (listening on %s)", self.publisher.prefix, ", ".join(self.listen) or "-")
            sinks.insert(0, PublisherSink(self.publisher))  # live first: the recording can wait 100 µs
        if self.live_view is not None:
            sinks.append(self.live_view)
        sinks.append(EstimatorLogSink())
        sinks.extend(self.extra_sinks)
        self.pipeline = Pipeline(cfg, Fanout(sinks), session_start_ns=time.time_ns(), keep_strides=False)
        if self.on_sinks_open is not None:
            self.on_sinks_open()

    def _open_publisher(self) -> None:
        """The Zenoh publisher on ``[zenoh] listen``; what its failure means decides the exit code.

        A taken port is a run-time failure (exit 1: another limbd, or a replay, holds it; it
        frees itself), said with what to do. An endpoint that does not parse, or an address that
        is not this host's, is the config's (exit 2). With ``listen_fallback`` (the demo: it is
        self-contained and must run on a shared machine) a taken port is replaced by one the OS
        picks, and ``listen`` tells which.
        """
        from limbd.sinks.zenoh_publisher import ZenohPublisher
        from limbd.sinks.zenoh_session import in_use, listening_tcp_ports

        cfg = self.config
        zc = cfg.zenoh
        endpoints = ", ".join(zc.listen) or "[]"
        before = listening_tcp_ports()
        try:
            self.publisher = ZenohPublisher(zc, zc.prefix(cfg.body.side), self._device_info(),
                                            on_command=self._on_command)
        except RuntimeFailure as exc:
            reason = str(exc).split(": ", 2)[-1]
            if not in_use(exc):
                # A peer session fails to open only for what the config says: an endpoint that
                # does not parse or cannot be bound (not an address of this host).
                raise UsageError(f"config {cfg.source}: [zenoh] listen {endpoints}: {reason}") from None
            if not self.listen_fallback:
                raise RuntimeFailure(
                    f"[zenoh] listen {endpoints}: address already in use (is another limbd or a replay "
                    f"running? stop it, or give this one a free port: --listen tcp/127.0.0.1:PORT or "
                    f"[zenoh] listen in {cfg.source})") from None
            from msgspec.structs import replace

            taken = endpoints
            zc = replace(zc, listen=("tcp/127.0.0.1:0",))
            self.config = cfg = replace(cfg, zenoh=zc)
            self.publisher = ZenohPublisher(zc, zc.prefix(cfg.body.side), self._device_info(),
                                            on_command=self._on_command)
            new = sorted(listening_tcp_ports() - before)
            self.listen = [f"tcp/127.0.0.1:{new[0]}"] if new else list(zc.listen)
            log.warning("[zenoh] listen %s is taken: listening on %s instead", taken, self.listen[0])
            return
        self.listen = list(zc.listen)
        if any(ep.endswith(":0") for ep in zc.listen):  # the OS picked: say which port it is
            new = sorted(listening_tcp_ports() - before)
            if len(new) == len([ep for ep in zc.listen if ep.endswith(":0")]):
                ports = iter(new)
                self.listen = [ep[:-1] + str(next(ports)) if ep.endswith(":0") else ep for ep in zc.listen]

    def _open_live_view(self, cfg: Config) -> None:
        """The Foxglove WebSocket server of ``[foxglove] listen`` (loopback, checked by the config)."""
        from limbd.config import parse_loopback_listen

        try:
            from limbd.sinks.foxglove_live import FoxgloveLiveSink
        except ImportError as exc:
            raise UsageError(f"config {cfg.source}: [foxglove] listen needs the foxglove-sdk package "
                             f"(pip install 'limbd[foxglove]'): {exc}") from None
        host, port = parse_loopback_listen(cfg.foxglove.listen)
        try:
            self.live_view = FoxgloveLiveSink(host, port, name=f"limbd {cfg.zenoh.prefix(cfg.body.side)}")
        except Exception as exc:  # the SDK's RuntimeError: a port in use (the address is checked above)
            raise RuntimeFailure(f"[foxglove] listen {cfg.foxglove.listen}: {exc} (is another limbd running? "
                                 f"give this one a free port in [foxglove] listen in {cfg.source})") from None

    def _on_command(self, name: str, args: dict[str, Any]) -> Any:
        if name == "realign":
            self.request_realign()
            return {"accepted": True}
        return {"accepted": False, "error": f"unknown command {name!r}"}

    def _loop(self) -> None:
        from limbd.link.reconnect import Backoff

        backoff = BACKOFF_START_S
        missing_backoff = Backoff(BACKOFF_START_S, MISSING_PORT_BACKOFF_MAX_S)
        attempts = 0
        lost_at: float | None = None
        while not self._stop.is_set():
            self._set_link("connecting")
            try:
                session = self._connect()
            except UsageError as exc:
                if _missing_port(exc):
                    self._wait_for_port(missing_backoff)
                    continue
                if self.bus is None and _user_must_fix(exc):
                    raise  # wrong from the start (path, permission, link budget): exit 2
                attempts += 1
                if self.bus is None and attempts >= FIRST_CONNECT_TRIES:
                    raise
                log.warning("%s; retrying in %.1f s", exc, backoff)
                session = None
            except LimbdError as exc:
                attempts += 1
                if self.bus is None and attempts >= FIRST_CONNECT_TRIES:
                    raise RuntimeFailure(f"port {self.port_url}: the Xbus Master did not come up: {exc}") from None
                log.warning("port %s: bring-up failed (%s); retrying in %.1f s", self.port_url, exc, backoff)
                session = None
            if session is None:
                # A vanished path (rfcomm in connect mode, USB unplugged) is watched during the
                # back-off: retry the moment it is back rather than sleep through its return.
                missing = not self._port_exists()
                self._sleep(backoff, wake=self._port_exists if missing else None)
                backoff = min(backoff * 2, BACKOFF_MAX_S)
                continue
            attempts = 0
            backoff = BACKOFF_START_S
            missing_backoff.reset()
            if lost_at is not None:
                self.reconnects += 1
                outage = time.monotonic() - lost_at
                log.warning("port %s: link back after %.2f s (reconnect %d)", self.port_url, outage, self.reconnects)
                if self.recorder is not None:
                    self.recorder.mark_gap(time.time_ns(), "link lost", outage_s=round(outage, 3),
                                           reconnects=self.reconnects)
            self._stream(session)
            session.close()
            self._host_dropped += session.stats.inbox_dropped
            self._session = None
            if self._stop.is_set():
                break
            lost_at = time.monotonic()
            self._set_link("lost")
            self._tick(force=True)
            log.warning("port %s: link lost; reconnecting", self.port_url)
            self._sleep(BACKOFF_START_S)

    def _wait_for_port(self, backoff: Any) -> None:
        """The port path is not there (yet): wait for it, however long, one log line per step.

        Why not exit: after a reboot ``/dev/xsens-bt`` exists only once the rfcomm binding is made
        (``limbd-rfcomm@.service``) and udev has named it; a USB converter may be plugged in later.
        Exiting made systemd restart the unit every few seconds until StartLimitBurst failed it.
        The path is watched every 0.1 s meanwhile, so the back-off (0.5 s doubling to 60 s) only
        spaces the log lines, never delays the start. Before READY, systemd's start timeout is
        extended at each step, and STATUS says what is awaited.
        """
        delay = backoff.next()
        log.warning("port %s: no such device yet; waiting for it (next look in %.1f s, watched meanwhile; "
                    "check [device] port if it should be there)", self.port_url, delay)
        if not self._ready_sent:
            self.notifier.notify(f"EXTEND_TIMEOUT_USEC={int((delay + 30.0) * 1e6)}")
        self.notifier.status(f"waiting for {self.port_url}")
        self._sleep(delay, wake=self._port_exists)

    def _connect(self) -> Any:
        from limbd.link.plan import OutputPlan
        from limbd.link.port import open_port
        from limbd.link.session import DeviceSession

        dev = self.config.device
        port = open_port(self.port_url, dev.baudrate, timeout=0.05)
        session = DeviceSession(port, timeout=dev.timeout_s)
        first = self.bus is None
        if not first and self._resume(session):
            # A Bluetooth link came back and the Xbus Master never stopped measuring with our
            # configuration: no bring-up, so no sample is thrown away, and the counter gap
            # tells exactly how many samples the outage cost.
            self._session = session
            assert self.pipeline is not None
            self.pipeline.link_restarted()
            self._set_link("connected")
            log.info("port %s: device still measuring; resumed without bring-up", self.port_url)
            if self.recorder is not None:
                self.recorder.write_log("info", "link back, device still measuring: resumed")
            return session
        try:
            bus = session.bring_up(dev.sample_rate_hz, OutputPlan.from_device_config(dev), baudrate=dev.baudrate)
        except BaseException:
            session.close()
            raise
        self.bus = bus
        self._session = session
        assert self.pipeline is not None
        self.pipeline.set_product_codes({d.device_id: d.product_code for d in bus.devices})
        if not first:
            self.pipeline.link_restarted()
        self._set_link("connected")
        info = bus.to_dict()
        if self.publisher is not None:
            self.publisher.set_info(self._device_info())
        if self.recorder is not None:
            self.recorder.set_metadata("bus", info)
            up = f"device up: {len(bus.devices)} sensors at {bus.rate_hz:g} Hz on {bus.port}"
            self.recorder.write_log("info", up)
        log.info("device up on %s: master 0x%08X, %d sensors at %g Hz", bus.port, bus.master_id, len(bus.devices),
                 bus.rate_hz)
        if first and not self._ready_sent:
            self._ready_sent = True
            freeze_startup_objects()  # before the live loop (limbd.host.gc_tuning)
            self.notifier.ready(self._status_line())
        return session

    def _resume(self, session: Any, listen_s: float = 0.4) -> bool:
        """Listen briefly: is the device streaming MTData of the layout we configured?"""
        from limbd.xbus.frame import Frame

        conf = self.bus.configuration if self.bus is not None else None
        if conf is None:
            return False
        expected = conf.mtdata_length()  # from the modes: devices may report a data length of 0
        seen: list[Any] = []
        end = time.monotonic() + listen_s
        while time.monotonic() < end:
            try:
                item = session.read(timeout=0.05)
            except LimbdError:
                return False
            if item is None:
                continue
            seen.append(item)
            if isinstance(item, Frame) and item.mid == MID.MTData:
                if len(item.data) != expected:
                    return False
                for it in reversed(seen):
                    session.push_front(it)
                return True
        return False

    def _stream(self, session: Any) -> None:
        """Stream until the link is lost, goes silent, or the device needs a new bring-up.

        The pipeline is fed from the reader thread (``_feed``); this thread wakes up only for the
        status tick and the stale/silence checks, or at once when the reader side sets ``_wake``
        (WakeUp, Error 0x29, a fatal error, the link lost).
        """
        pipeline = self.pipeline
        assert pipeline is not None
        stale_s = self.config.device.stale_after_s
        stale = False
        connected_at = time.monotonic()
        self._restart = None
        self._fatal = None
        self._wake.clear()
        session.on_lost = self._wake.set
        session.stream_to(self._feed)
        while not self._stop.is_set():
            if self._fatal is not None:
                raise self._fatal
            if self._restart is not None:
                log.warning("port %s: %s; bringing it up again", self.port_url, self._restart)
                return
            if session.lost:
                return
            now = time.monotonic()
            last = session.last_frame_at or connected_at
            if now - last > stale_s and not stale:
                stale = True
                log.warning("port %s: no frame for %.1f s", self.port_url, now - last)
            elif stale and now - last <= stale_s:
                stale = False
            if now - last > stale_s * STALE_RECONNECT_FACTOR:
                log.warning("port %s: silent for %.1f s: reconnecting", self.port_url, now - last)
                return
            self._tick(stale=stale)
            # Sleep until something can be due: the next tick, or the moment the link would turn
            # stale (or silent) if no frame came meanwhile. While frames flow that moment keeps
            # moving ahead, so this thread wakes ~2 times a second, not once per frame.
            due = last + (stale_s * STALE_RECONNECT_FACTOR if stale else stale_s)
            self._wake.wait(max(0.001, min(self._next_tick, due) - time.monotonic() + 0.001))
            self._wake.clear()

    def _feed(self, item: Any) -> None:
        """One item from the reader thread into the pipeline (``DeviceSession.stream_to``).

        Runs on the serial read path: it decides nothing that takes time. After a WakeUp or an
        Error 0x29 it feeds nothing more (this session is over; the main thread brings the
        device up again), and a pipeline bug is logged without costing the recording.
        """
        if self._restart is not None or self._fatal is not None:
            return
        if self._realign.is_set():
            self._realign.clear()
            self.pipeline.realign()  # type: ignore[union-attr]
            log.info("re-alignment requested: it happens at the next standstill")
        try:
            self.pipeline.feed_event(item, time.time_ns())  # type: ignore[union-attr]
        except LimbdError as exc:  # e.g. the bus contradicts [segments]: the main thread exits with it
            self._fatal = exc
            self._wake.set()
            return
        except Exception:  # a bug must not cost the recording: log it and keep going
            log.exception("pipeline failed on %s", type(item).__name__)
        if self.recorder is not None:
            self.recorder.between_samples()  # a due flush starts now, not on the next sample
        mid = getattr(item, "mid", None)
        if mid == MID.WakeUp:  # the Xbus Master restarted and now sits in Config
            self._restart = "the device restarted (WakeUp)"
            self._wake.set()
        elif mid == MID.Error and item.data[:1] == b"\x29":
            # "more data than the bus can handle": the XM fell back to Config; a new bring-up now
            # beats waiting for the silence timeout
            self._restart = "device overflow (Error 0x29)"
            self._wake.set()

    # -- status ----------------------------------------------------------------------------
    def _set_link(self, state: str) -> None:
        if state != self.link_state:
            self.link_state = state
            self.link_since = time.monotonic()

    _next_tick = 0.0

    def _tick(self, *, force: bool = False, stale: bool = False) -> None:
        now = time.monotonic()
        if not force and now < self._next_tick:
            return
        interval = 1.0 + (now - self._next_tick if self._next_tick and now > self._next_tick else 0.0)
        self._next_tick = now + 1.0
        pipeline = self.pipeline
        assert pipeline is not None
        st = pipeline.stats
        self._measured_rate = (st.samples - self._samples_at_tick) / interval
        frames_now = st.frames
        if frames_now > self._frames_at_tick and self.notifier.watchdog_interval_s is not None:
            self.notifier.watchdog()  # only while frames arrive
        self._samples_at_tick, self._frames_at_tick = st.samples, frames_now
        status = self.status(stale=stale)
        from limbd.sinks.messages import encode

        payload = encode(status)
        if self.publisher is not None:
            self.publisher.publish_status(status, payload)
        if self.recorder is not None:
            self.recorder.write_status(status, payload)
        if self.live_view is not None:
            self.live_view.status(status, payload)
        self.notifier.status(self._status_line())
        if self.on_status is not None:
            self.on_status(status)

    def status(self, *, stale: bool = False) -> dict[str, Any]:
        """The ``limbd.Status`` message."""
        pipeline = self.pipeline
        assert pipeline is not None
        st = pipeline.stats
        now = time.monotonic()
        bus = self.bus
        session_stats = self._session.reader_stats() if self._session is not None else {}
        return {
            "stamp_ns": time.time_ns(),
            "t": pipeline.last_pose["t"] if pipeline.last_pose else 0.0,
            "uptime_s": round(now - self.started_at, 3),
            "version": __version__,
            "link": {
                "state": self.link_state,
                "port": self.port_url,
                "since_s": round(now - self.link_since, 3),
                "reconnects": self.reconnects,
                "stale": stale,
            },
            "device": None
            if bus is None
            else {"master_id": f"0x{bus.master_id:08X}", "sensors": len(bus.devices), "battery_pct": bus.battery},
            "estimator": st.estimator_status("tracking" if pipeline.last_pose else "aligning"),
            "rate_hz": bus.rate_hz if bus is not None else self.config.device.sample_rate_hz,
            "measured_rate_hz": round(self._measured_rate, 2),
            "frames": st.frames,
            "samples": st.samples,
            "lost_samples": st.lost_samples,
            "gaps": st.gaps,
            "checksum_errors": st.checksum_errors,
            "garbage_bytes": st.garbage_bytes,
            "length_mismatches": st.length_mismatches,
            "device_errors": st.device_errors,
            "reader": session_stats,
            # frames the host could not take in time (inbox full): an overloaded host, not the link
            "host_dropped": self._host_dropped + (self._session.stats.inbox_dropped if self._session else 0),
            "reconnects": self.reconnects,
            "recording": self.recorder.status() if self.recorder is not None else {"state": "disabled", "file": None},
            "replay": False,
        }

    def _status_line(self) -> str:
        st = self.pipeline.stats if self.pipeline else None
        rec = self.recorder.status()["state"] if self.recorder is not None else "off"
        if st is None:
            return self.link_state
        return (f"link {self.link_state}, {self._measured_rate:.0f} Hz, {st.strides} strides, "
                f"{st.distance_m:.1f} m, lost {st.lost_samples}, rec {rec}")

    def _device_info(self) -> dict[str, Any]:
        return {
            "version": __version__,
            "port": self.port_url,
            "bus": self.bus.to_dict() if self.bus is not None else None,
            "segments": {k: v for k, v in self.config.segments.worn().items()},
            "body": {"side": self.config.body.side, "shank_length_m": self.config.body.shank_length_m,
                     "thigh_length_m": self.config.body.thigh_length_m},
            "config": self.config.to_dict(),
        }

    # -- helpers ---------------------------------------------------------------------------
    def _sleep(self, seconds: float, wake: Callable[[], bool] | None = None) -> None:
        """Wait, but keep the status going and wake at once on stop (or when ``wake()`` is true,
        checked every 0.1 s)."""
        end = time.monotonic() + seconds
        while not self._stop.is_set():
            left = end - time.monotonic()
            if left <= 0:
                return
            self._stop.wait(min(left, 0.1))
            self._tick()
            if wake is not None and wake():
                return

    def _port_exists(self) -> bool:
        from limbd.link.port import is_url

        return is_url(self.port_url) or os.path.exists(self.port_url)

    def _close(self) -> None:
        self.notifier.stopping()
        if self._session is not None:
            self._session.close()
        if self.pipeline is not None:
            self.pipeline.finish()
        if self.recorder is not None:
            self.recorder.close()
            for f in getattr(self.recorder, "files", []):
                log.info("recording finished: %s", f)
        if self.publisher is not None:
            self.publisher.close()
        if self.live_view is not None:
            self.live_view.close()
        if self._emulator is not None:
            self._emulator.stop(drain_s=0)  # the session is closed: nobody reads what is left
            with contextlib.suppress(OSError):
                os.rmdir(os.path.dirname(self.port_url))


def _missing_port(exc: BaseException) -> bool:
    """The port path does not exist (an rfcomm binding not made yet, a converter unplugged)."""
    from limbd.link.errors import PortOpenError

    return isinstance(exc, PortOpenError) and exc.reason.startswith("no such device")


def _user_must_fix(exc: UsageError) -> bool:
    """A port that exists but cannot be opened *now* (a Bluetooth peer out of range answers
    EHOSTDOWN, EIO, ...) is worth retrying; a wrong path, a permission, a budget is not."""
    from limbd.link.errors import PortOpenError

    return not (isinstance(exc, PortOpenError) and exc.reason.startswith("cannot open"))


def _check_budget(cfg: Config) -> None:
    """Refuse a plan that cannot fit the link even for the worn sensors alone (the bus has at
    least that many), so the refusal is one line before any file, session or port is opened."""
    from limbd.link.budget import link_budget
    from limbd.link.plan import OutputPlan
    from limbd.xbus.config import period_for_rate, rate_for_period

    dev = cfg.device
    plan = OutputPlan.from_device_config(dev)
    rate = rate_for_period(int(period_for_rate(dev.sample_rate_hz)))
    link_budget(plan, rate, dev.baudrate, n_devices=len(cfg.segments.worn())).raise_if_unfit(plan)


def _check_record_dir(directory: str) -> None:
    """The recording dir must exist (or be creatable) and be writable: exit 2 with one line."""
    try:
        os.makedirs(directory, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"recording dir {directory}: cannot create it: {exc.strerror}") from None
    if not os.access(directory, os.W_OK | os.X_OK):
        raise UsageError(f"recording dir {directory}: not writable")


def _recover(recover: Callable[[str], Any], directory: str) -> list[Any]:
    try:
        return list(recover(directory))
    except FileNotFoundError:
        return []
    except OSError as exc:
        raise UsageError(f"recording dir {directory}: {exc.strerror}") from None
