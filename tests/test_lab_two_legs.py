"""Both legs on one host (issue 14 item 1): the shipped left/right configs side by side.

Two real ``limbd run --port sim:straight`` subprocesses with ``systemd/left_leg.toml`` and
``systemd/right_leg.toml`` (only their listen ports swapped for free ones, so the test never
takes 7447), each with its own ``STATE_DIRECTORY`` exactly as ``limbd@.service`` gives it
(``StateDirectory=limbd/%i``) and no recording dir on the command line. One plain zenoh
subscriber connected to both endpoints must see both legs' poses under distinct keys, and the
two sessions must land in two folders, each recording its own side.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
from pathlib import Path

import pytest
from _e2e import free_port, kill, limbd_cmd, processes, stderr_lines
from _lab import Tap

from limbd.config import load_config
from limbd.sinks.mcap_reader import iter_messages, read_metadata

REPO = Path(__file__).resolve().parents[1]
CONFIGS = {side: REPO / "systemd" / f"{side}_leg.toml" for side in ("left", "right")}
HOST = socket.gethostname().split(".")[0] or "host"


def _for_test(tmp: Path, side: str, port: int) -> Path:
    text = CONFIGS[side].read_text()
    shipped = {"left": "tcp/127.0.0.1:7447", "right": "tcp/127.0.0.1:7448"}[side]
    assert f'listen = ["{shipped}"]' in text
    out = tmp / f"{side}_leg.toml"
    out.write_text(text.replace(shipped, f"tcp/127.0.0.1:{port}"))
    return out


def test_the_two_shipped_configs_differ_only_in_port_side_and_endpoint():
    left, right = (load_config(CONFIGS[s]).to_dict() for s in ("left", "right"))
    assert (left["device"]["port"], right["device"]["port"]) == ("/dev/rfcomm0", "/dev/rfcomm1")
    assert (left["body"]["side"], right["body"]["side"]) == ("left", "right")
    assert left["zenoh"]["listen"] != right["zenoh"]["listen"]
    for d in (left, right):
        d["device"].pop("port"), d["body"].pop("side"), d["zenoh"].pop("listen"), d.pop("source")
    assert left == right


class Leg:
    def __init__(self, tmp: Path, side: str) -> None:
        self.side = side
        self.port = free_port()
        self.state = tmp / "state" / f"{side}_leg"  # what StateDirectory=limbd/%i gives the instance
        self.state.mkdir(parents=True)
        self.log = tmp / f"{side}.log"
        env = {**os.environ, "STATE_DIRECTORY": str(self.state)}
        with open(self.log, "w") as err:
            self.proc = subprocess.Popen(limbd_cmd("run", "--config", str(_for_test(tmp, side, self.port)),
                                                   "--port", "sim:straight"),
                                         stdout=subprocess.DEVNULL, stderr=err, env=env)

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    def kill(self) -> None:
        kill(self.proc)


@pytest.fixture(scope="module")
def legs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("legs")
    with processes() as made:
        left, right = Leg(tmp, "left"), Leg(tmp, "right")
        made += [left, right]
        tap = Tap([left.endpoint, right.endpoint], mode="peer")
        made.append(tap)
        prefixes = {s: f"limbd/{HOST}/{s}_leg" for s in ("left", "right")}
        ok = tap.wait_for(lambda: all(tap.count(p, "pose") >= 100 and tap.count(p, "status") >= 1
                                      for p in prefixes.values()), 180)
        assert ok, (tap.counts, left.log.read_text()[-1500:], right.log.read_text()[-1500:])
        # a third daemon on the left leg's endpoint is refused with one line, and harms neither
        clash = subprocess.run(limbd_cmd("run", "--config", str(tmp / "left_leg.toml"), "--port", "sim:straight",
                                         "--no-record"), capture_output=True, text=True, timeout=120)
        before = {s: tap.count(p, "pose") for s, p in prefixes.items()}
        assert tap.wait_for(lambda: all(tap.count(p, "pose") > before[s] + 20 for s, p in prefixes.items()), 60)
        for leg in (left, right):
            leg.proc.terminate()
            assert leg.proc.wait(timeout=30) == 0, leg.log.read_text()[-1500:]
        yield {"tap": tap, "prefixes": prefixes, "legs": {"left": left, "right": right}, "clash": clash}


def test_one_subscriber_sees_both_legs_under_distinct_keys(legs):
    tap, prefixes = legs["tap"], legs["prefixes"]
    for prefix in prefixes.values():
        poses = tap.of(prefix, "pose")
        assert len(poses) >= 100
        seqs = [p["seq"] for p in poses]
        assert seqs == sorted(set(seqs))
        status = tap.of(prefix, "status")[-1]
        assert status["link"]["state"] == "connected"
    keys = {k for k in tap.counts if k.endswith("/pose")}
    assert keys == {f"{p}/pose" for p in prefixes.values()}


def test_each_leg_records_into_its_own_folder(legs):
    for side, leg in legs["legs"].items():
        files = sorted((leg.state / "sessions").glob("*.mcap"))
        assert len(files) == 1, sorted(leg.state.rglob("*"))
        cfg = json.loads(read_metadata(files[0])["config"]["json"])
        assert cfg["body"]["side"] == side
        # every raw frame is recorded; poses at the default layout's 25 Hz (docs/recording-layout.md)
        assert sum(1 for _ in iter_messages(files[0], ["/xbus/raw"])) >= 100
        assert sum(1 for _ in iter_messages(files[0], ["/limb/pose"])) >= 25


def test_a_daemon_on_a_taken_endpoint_is_refused_with_one_line(legs):
    clash = legs["clash"]
    assert clash.returncode == 1, clash.stderr  # a taken port is a run-time failure: it frees itself
    lines = stderr_lines(clash.stderr)
    assert "listen" in lines[-1] and "Traceback" not in clash.stderr, clash.stderr
