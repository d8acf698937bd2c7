"""limbd.client: typed poses/strides/status in a few lines, against a live ZenohPublisher.

Why: the client is what other programs copy; it must connect before or after the daemon, give
typed values, and never leave a session (or a hang at exit) behind.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

import limbd.client
from limbd.client import Client, Pose, Status, Stride
from limbd.config import ZenohConfig
from limbd.sinks.zenoh_publisher import ZenohPublisher

sys.path.insert(0, str(Path(__file__).parent))  # the sample messages live in _samples
from _samples import sample_pose, sample_status, sample_stride

PREFIX = "limbd/clienttest/left_leg"
PUBLISHER_STATUS = {"devices": []}  # the static status its publisher fixture (conftest) serves




def feed(pub: ZenohPublisher, stop: threading.Event, kind: str = "pose") -> threading.Thread:
    def run() -> None:
        i = 0
        while not stop.is_set() and i < 2000:
            if kind == "pose":
                pub.publish_pose(sample_pose(i))
            elif kind == "stride":
                pub.publish_stride(sample_stride(i))
            else:
                pub.publish_status(sample_status())
            i += 1
            time.sleep(0.01)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def test_three_line_usage_gives_typed_poses(publisher: ZenohPublisher, endpoint: str) -> None:
    stop = threading.Event()
    t = feed(publisher, stop)
    try:
        got: list[Pose] = []
        with limbd.client.connect(endpoint) as c:
            for pose in c.poses(timeout=5, count=5):
                got.append(pose)
        assert len(got) == 5
        p = got[0]
        assert p.key == f"{PREFIX}/pose" and isinstance(p.knee, tuple) and len(p.knee) == 3
        assert p.hip is not None and p.ankle is not None and p.foot_position is not None
        assert set(p.q) == {"thigh", "shank", "foot"} and len(p.q["foot"]) == 4
        assert p.knee_flexion_deg == 30.0 and p.phase in ("heel_strike", "foot_flat", "heel_off", "swing")
        assert not p.replay and p.raw["seq"] == p.seq
        assert [g.seq for g in got] == sorted(g.seq for g in got)
    finally:
        stop.set()
        t.join(5)


@pytest.mark.parametrize(("kind", "cls"), [("stride", Stride), ("status", Status)])
def test_strides_and_statuses(publisher: ZenohPublisher, endpoint: str, kind: str, cls: type) -> None:
    stop = threading.Event()
    t = feed(publisher, stop, kind)
    try:
        with Client(endpoint, prefix="limbd/*/*") as c:
            stream = c.strides(timeout=5, count=2) if kind == "stride" else c.statuses(timeout=5, count=2)
            items = list(stream)
        assert len(items) == 2 and all(isinstance(x, cls) for x in items)
        if kind == "stride":
            assert items[0].length_m == pytest.approx(1.3) and items[0].phases_s["swing"] == 0.5
        else:
            assert items[0].link == "connected" and items[0].recording == "ok" and items[0].lost_samples == 2
    finally:
        stop.set()
        t.join(5)


def test_client_started_before_the_daemon_catches_up(endpoint: str) -> None:
    """connect/retry 200 → 500 ms: a client waiting for a daemon that starts later still gets it."""
    with Client(endpoint) as c:
        assert c.alive(timeout=0.3) == []
        pub = ZenohPublisher(ZenohConfig(listen=(endpoint,)), PREFIX, {})
        stop = threading.Event()
        t = feed(pub, stop)
        try:
            t0 = time.monotonic()
            assert c.wait_alive(5) == [PREFIX]
            first = next(iter(c.poses(timeout=5)))
            assert first.key == f"{PREFIX}/pose"
            assert time.monotonic() - t0 < 3
        finally:
            stop.set()
            t.join(5)
            pub.close()


def test_timeout_ends_the_stream_without_a_daemon(endpoint: str) -> None:
    t0 = time.monotonic()
    with Client(endpoint) as c:
        assert list(c.poses(timeout=0.5)) == []
        assert c.latest_pose(timeout=0.3) is None and c.info(timeout=0.3) == []
    assert time.monotonic() - t0 < 3


def test_closed_client_refuses_and_process_exits() -> None:
    c = Client("tcp/127.0.0.1:9")
    c.close()
    c.close()
    with pytest.raises(RuntimeError):
        c.latest_pose()
    code = textwrap.dedent(
        """
        import limbd.client
        c = limbd.client.connect("tcp/127.0.0.1:9")
        it = c.poses(timeout=0.2)
        print(list(it))
        """
    )  # no close(): must still exit (atexit closes the session)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=20)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stderr
