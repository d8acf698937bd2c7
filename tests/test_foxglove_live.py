"""The live Foxglove view end to end: a real ``limbd run --port sim:straight --foxglove`` subprocess,
and a WebSocket client that speaks the Foxglove protocol itself (``websockets``, no Foxglove code).

Why no Foxglove library on the client side: the test must catch what the Foxglove app would
see — the subprotocol the server accepts, the advertised channels with their schema text, and
the binary ``MessageData`` frames (opcode 1, subscription id, log time, payload) of the protocol
spec — not what the SDK thinks it sends.
"""

from __future__ import annotations

import json
import re
import socket
import struct
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest
from _e2e import Daemon, limbd_cmd
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from limbd.sinks import messages as m
from limbd.sinks.foxglove_live import TOPICS

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01


def _live_port(d: Daemon) -> int:
    assert d.wait_log("foxglove live view on ws://", 60), d.log()
    found = re.search(r"foxglove live view on ws://127\.0\.0\.1:(\d+)", d.log())
    assert found, d.log()
    return int(found.group(1))


def _advertised(ws: Any, topics: set[str], timeout: float = 20.0) -> dict[str, dict[str, Any]]:
    chans: dict[str, dict[str, Any]] = {}
    end = time.monotonic() + timeout
    while not topics <= set(chans):
        msg = ws.recv(timeout=max(0.1, end - time.monotonic()))
        if isinstance(msg, str):
            op = json.loads(msg)
            if op["op"] == "advertise":
                chans.update({c["topic"]: c for c in op["channels"]})
    return chans


def test_live_view_serves_tf_and_pose_of_a_running_daemon(tmp_path: Path) -> None:
    d = Daemon(tmp_path, "sim:straight", extra=("--no-record", "--foxglove", "127.0.0.1:0"))
    try:
        port = _live_port(d)
        with connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], open_timeout=20) as ws:
            assert ws.subprotocol == SUBPROTOCOL
            info = json.loads(ws.recv(timeout=20))
            assert info["op"] == "serverInfo" and info["name"].startswith("limbd ")
            chans = _advertised(ws, set(TOPICS))
            assert set(chans) == set(TOPICS)  # /xbus/raw and /limb/imu stay off the live view
            for topic, schema in TOPICS.items():
                c = chans[topic]
                assert (c["encoding"], c["schemaName"], c["schemaEncoding"]) == ("json", schema, "jsonschema")
                assert c["schema"] == m.schema_text(schema).decode()  # the very text of a recording
            subs = {1: "/tf", 2: "/limb/pose", 3: "/limb/status"}
            ws.send(json.dumps({"op": "subscribe",
                                "subscriptions": [{"id": i, "channelId": chans[t]["id"]} for i, t in subs.items()]}))
            got: dict[str, list[tuple[int, Any]]] = {t: [] for t in subs.values()}
            end = time.monotonic() + 60
            while (len(got["/tf"]) < 50 or len(got["/limb/pose"]) < 50 or not got["/limb/status"]) \
                    and time.monotonic() < end:
                msg = ws.recv(timeout=max(0.1, end - time.monotonic()))
                if isinstance(msg, bytes):
                    op, sub_id, log_time = struct.unpack_from("<BIQ", msg)
                    assert op == MESSAGE_DATA
                    got[subs[sub_id]].append((log_time, json.loads(msg[13:])))
        assert len(got["/tf"]) >= 50 and len(got["/limb/pose"]) >= 50 and got["/limb/status"], d.log()
    finally:
        code, _ = d.stop()
    assert code == 0, d.log()

    validators = {t: m.validator(TOPICS[t]) for t in got}
    for topic, rows in got.items():
        for _t, body in rows:
            validators[topic].validate(body)
    poses = [p for _t, p in got["/limb/pose"]]
    seqs = [p["seq"] for p in poses]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)  # every pose once, in order
    assert all(t == p["stamp_ns"] for t, p in got["/limb/pose"])  # log time = the sample's host time
    by_stamp = {p["stamp_ns"]: p for p in poses}
    matched = 0
    for t, tf in got["/tf"]:
        links = [(x["parent_frame_id"], x["child_frame_id"]) for x in tf["transforms"]]
        assert links == [("world", "thigh"), ("thigh", "shank"), ("shank", "foot"), ("world", "walker")]
        first, walker = tf["transforms"][0], tf["transforms"][-1]
        assert first["timestamp"]["sec"] * 1_000_000_000 + first["timestamp"]["nsec"] == t
        assert walker["rotation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}  # it never turns
        pose = by_stamp.get(t)
        if pose is not None:  # world -> thigh and world -> walker: the hip of the same sample
            hip = pose["joints"]["hip"]
            tr, wt = first["translation"], walker["translation"]
            assert [tr["x"], tr["y"], tr["z"]] == pytest.approx(hip, abs=2e-6)
            assert [wt["x"], wt["y"], wt["z"]] == pytest.approx(hip, abs=2e-6)
            matched += 1
    assert matched >= 40


def test_live_view_refuses_the_old_subprotocol_name_and_a_non_loopback_address(tmp_path: Path) -> None:
    """What the SDK serves decides what a client must ask for; a wider address is the user's to fix."""
    r = subprocess.run(limbd_cmd("run", "--port", "sim:straight", "--no-record", "--foxglove", "0.0.0.0:8765"),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "loopback" in r.stderr, r.stderr
    d = Daemon(tmp_path, "sim:straight", extra=("--no-record", "--foxglove", "127.0.0.1:0"))
    try:
        port = _live_port(d)
        with pytest.raises(InvalidStatus):
            connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.websocket.v1"], open_timeout=20)
    finally:
        code, _ = d.stop()
    assert code == 0


def test_live_view_port_in_use_is_one_line_and_leaves_no_recording(tmp_path: Path) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        rec = tmp_path / "rec"
        r = subprocess.run(limbd_cmd("run", "--port", "sim:straight", "--record-dir", str(rec), "--listen",
                                     "tcp/127.0.0.1:0", "--foxglove", f"127.0.0.1:{port}"),
                           capture_output=True, text=True, timeout=60)
    # a taken port is a run-time failure (exit 1, as for [zenoh] listen): it frees itself
    assert r.returncode == 1, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if "Traceback" in ln or ln.startswith("limbd run:")]
    assert lines == [lines[0]] and "[foxglove] listen" in lines[0], r.stderr
    assert not rec.exists() or not any(rec.iterdir())
