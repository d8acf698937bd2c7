"""Which thread feeds the live pipeline, and what the main thread still decides.

Why: ``limbd run`` feeds the pipeline from the port-reader thread (one wake-up per sample instead
of two), and the estimator is not thread-safe. So the pipeline must be fed by one thread at a
time (the reader, after the daemon thread handed it the frames queued during bring-up), a
re-alignment asked for from another thread (a Zenoh command) must happen on the reader side, and
what used to end the main loop's read — a WakeUp while streaming — must still bring the device up
again. In-process daemon, the emulated Xbus Master on a real pty, real Zenoh, a real MCAP file.
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).parent))
from _e2e import wait_until

from limbd.config import load_config
from limbd.daemon import Daemon
from limbd.pipeline import Sink
from limbd.sim.emulator import XbusMasterEmulator
from limbd.sim.sources import scenario_source
from limbd.sinks.mcap_reader import read_summary

BAUD = 460800


class ThreadWatch(Sink):
    """Notes the thread of every call, and any call made while another thread is inside."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, threading.Thread]] = []  # (what, the calling thread)
        self.overlaps = 0
        self._inside = threading.Lock()

    def _note(self, what: str) -> None:
        if not self._inside.acquire(blocking=False):
            self.overlaps += 1
            return
        try:
            self.calls.append((what, threading.current_thread()))
            time.sleep(0)  # widen the window a concurrent feeder would hit
        finally:
            self._inside.release()

    def raw(self, frame: bytes, recv_ns: int, seq: int) -> None:
        self._note("raw")

    def pose(self, msg: dict[str, Any], payload: bytes) -> None:
        self._note("pose")

    def event(self, kind: str, detail: dict[str, Any]) -> None:
        self._note(kind)

    def count(self, what: str) -> int:
        return sum(1 for w, _ in self.calls if w == what)


def test_reader_thread_feeds_the_pipeline_and_a_wakeup_brings_the_device_up_again(tmp_path: Path) -> None:
    rec = tmp_path / "rec"
    link = tmp_path / "xbus"
    emu = XbusMasterEmulator(scenario_source("mixed"), 3, link=link, realtime=True, speed=2.0, baudrate=BAUD)
    emu.start()
    config = load_config(None, {"device": {"port": str(link), "baudrate": BAUD},
                                "recording": {"dir": str(rec)},
                                "zenoh": {"listen": ["tcp/127.0.0.1:0"]}})
    watch = ThreadWatch()
    daemon = Daemon(config, extra_sinks=[watch])
    result: dict[str, Any] = {}
    runner = threading.Thread(target=lambda: result.update(rc=daemon.run()), name="daemon-main")
    try:
        runner.start()
        assert wait_until(lambda: watch.count("pose") > 100, 30), "streaming and tracking"
        pipeline = daemon.pipeline
        assert pipeline is not None
        realigned: list[str] = []
        real_realign = pipeline.realign

        def spy_realign() -> None:
            realigned.append(threading.current_thread().name)
            real_realign()

        pipeline.realign = spy_realign  # type: ignore[method-assign]
        daemon.request_realign()  # as the Zenoh command does, from a thread that is not the reader
        assert wait_until(lambda: bool(realigned), 5)
        raw_before = watch.count("raw")
        emu.power_cycle()  # the Xbus Master restarts: WakeUp, then it sits in Config
        assert wait_until(lambda: watch.count("configuration") >= 2, 20), "brought up again after the WakeUp"
        assert wait_until(lambda: watch.count("raw") > raw_before + 200, 20), "and streaming again"
        assert daemon.reconnects == 1
    finally:
        daemon.stop()
        runner.join(30)
        emu.stop()
    assert result.get("rc") == 0
    assert watch.overlaps == 0, "the pipeline was fed from two threads at once"
    feeders = {thread for _, thread in watch.calls}
    readers = {t for t in feeders if t.name.startswith("limbd-reader")}
    assert len(readers) == 2, feeders  # one per session: before and after the WakeUp
    assert {t.name for t in feeders - readers} <= {"daemon-main"}, feeders  # it hands over the bring-up's queue
    by_reader = sum(1 for what, thread in watch.calls if what == "raw" and thread in readers)
    assert by_reader > 0.95 * watch.count("raw")
    assert realigned and realigned[0].startswith("limbd-reader"), realigned
    [f] = rec.glob("*.mcap")
    s = read_summary(f)
    assert s["frames"] == watch.count("raw") and len(s["gaps"]) == 1
