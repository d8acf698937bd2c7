"""The central recorder (issue 14 item 3): ``limbd record`` through a router, all real processes.

A router subprocess, waist daemons (``limbd run --port sim:straight``, connect-only configs) and
``limbd record --connect ROUTER --out OUT`` as subprocesses. Checked: one file per daemon
session, with the waist host's channels and schemas and the very pose messages the daemon
recorded itself; a daemon that appears later is picked up; one that stops has its file finished
while the recorder runs on; a recorder killed with SIGKILL leaves ``.part`` files that the next
start recovers; ``limbd info`` and ``limbd replay`` read the files.
"""

from __future__ import annotations

import itertools
import json
import signal
import subprocess
from pathlib import Path

import pytest
from _e2e import Daemon, free_port, limbd_cmd, processes, run_limbd, wait_until
from _lab import Router, Tap, daemon_config
from mcap.reader import make_reader

from limbd.sinks.mcap_reader import iter_messages, read_summary


def _prefix(i: int) -> str:
    return f"limbd/host{i}/right_leg"


def _dir(out: Path, i: int) -> Path:
    return out / "limbd" / f"host{i}" / "right_leg"


class Recorder:
    """``limbd record`` as a subprocess (its log in a file, its stdout: the finished files)."""

    def __init__(self, tmp: Path, endpoint: str, out: Path, name: str) -> None:
        self.log_path = tmp / f"{name}.log"
        self._log = open(self.log_path, "w")  # noqa: SIM115 - closed in stop()/kill()
        self.proc = subprocess.Popen(limbd_cmd("record", "--connect", endpoint, "--out", str(out)),
                                     stdout=subprocess.PIPE, stderr=self._log, text=True)

    def log(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def stop(self) -> tuple[int, str]:
        self.proc.send_signal(signal.SIGTERM)
        out, _ = self.proc.communicate(timeout=60)
        self._log.close()
        return self.proc.returncode, out

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)
        self._log.close()


def _schemas(path: Path) -> dict[str, tuple[str, str]]:
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    schemas = summary.schemas
    return {c.topic: (c.message_encoding, schemas[c.schema_id].name if c.schema_id else "")
            for c in summary.channels.values()}


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("record")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out = tmp / "central"
    res: dict = {"tmp": tmp, "out": out}
    with processes() as made:
        router = Router(tmp, endpoint)
        made.append(router)
        tap = Tap(endpoint)
        made.append(tap)
        r1 = Recorder(tmp, endpoint, out, "record1")
        made.append(r1)
        daemons = {}

        def start(i: int) -> Daemon:
            cfg = daemon_config(tmp / f"host{i}.toml", prefix=_prefix(i), connect=[endpoint],
                                record_dir=tmp / "rec" / f"host{i}")
            d = Daemon(tmp, "sim:straight", listen="default", config=cfg, name=f"host{i}")
            made.append(d)
            daemons[i] = d
            return d

        start(0)
        start(1)
        assert tap.wait_for(lambda: all(tap.count(_prefix(i), "stride") >= 1 for i in (0, 1)), 240), \
            (daemons[0].log()[-800:], r1.log()[-800:])
        # a daemon that appears later is picked up
        start(2)
        assert wait_until(lambda: list(_dir(out, 2).glob("*.mcap.part")), 120), r1.log()[-2000:]
        assert tap.wait_for(lambda: tap.count(_prefix(2), "pose") >= 100, 120)
        # who is there, by liveliness through the router: both verbs list the three, with their info
        res["lists"] = [run_limbd("echo", "--connect", endpoint, "--router", "--list", timeout=120),
                        run_limbd("record", "--connect", endpoint, "--list", timeout=120)]
        # one that stops has its file finished, while the recorder goes on
        rc, _ = daemons[0].stop()
        assert rc == 0
        res["finished_while_running"] = wait_until(lambda: list(_dir(out, 0).glob("*.mcap")), 60)
        res["recorder_alive_then"] = r1.proc.poll() is None
        # the recorder is killed: its .part files are recovered by the next start
        r1.proc.kill()
        r1.proc.wait(timeout=10)
        res["parts_after_kill"] = sorted(str(p.relative_to(out)) for p in out.rglob("*.mcap.part"))
        r2 = Recorder(tmp, endpoint, out, "record2")
        made.append(r2)
        assert wait_until(lambda: len(list(_dir(out, 1).glob("*.mcap.part"))) == 1
                          and list(_dir(out, 1).glob("*.mcap")), 120), r2.log()[-2000:]
        before = tap.count(_prefix(1), "pose")
        assert tap.wait_for(lambda: tap.count(_prefix(1), "pose") >= before + 100, 60)
        for i in (1, 2):
            rc, _ = daemons[i].stop()
            assert rc == 0
        rc, stdout = r2.stop()
        res["r2"] = (rc, stdout, r2.log())
        res["r1_log"] = r1.log()
    yield res


def test_one_finished_file_per_daemon_session(lab):
    rc, stdout, log = lab["r2"]
    assert rc == 0, log[-2000:]
    out = lab["out"]
    assert not list(out.rglob("*.part")), sorted(out.rglob("*"))
    assert lab["finished_while_running"] and lab["recorder_alive_then"], lab["r1_log"][-2000:]
    for i in (0, 1, 2):
        assert list(_dir(out, i).glob("*.mcap")), f"host{i}: no central recording"
    # the second recorder printed the files it finished (host1 and host2)
    printed = [Path(line) for line in stdout.split()]
    assert {p.parent for p in printed} == {_dir(out, 1), _dir(out, 2)}, stdout


def test_same_channels_schemas_and_poses_as_the_waist_host(lab):
    central = sorted(_dir(lab["out"], 0).glob("*.mcap"))
    waist = sorted((lab["tmp"] / "rec" / "host0").glob("*.mcap"))
    assert len(central) == 1 and waist
    assert _schemas(central[0]) == _schemas(waist[0])
    mine = [m.data for m in iter_messages(central[0], ["/limb/pose"])]
    theirs = {m.json()["seq"]: m.data for f in waist for m in iter_messages(f, ["/limb/pose"])}
    assert len(mine) > 100
    seqs = [json.loads(d)["seq"] for d in mine]
    assert seqs == sorted(set(seqs)), "central poses out of order"
    # The waist host keeps 25 poses a second (it can rebuild the rest from its raw frames); the
    # central recorder has no raw frames, so it keeps every pose it receives.
    both = [(theirs[s], d) for s, d in zip(seqs, mine, strict=True) if s in theirs]
    assert len(both) >= len(mine) // 5, (len(both), len(mine))
    assert all(a == b for a, b in both), "the central poses are the daemon's own bytes"
    # a pose that did not come through (DROP under load) is marked in the file, never silently missing
    holes = [b - a - 1 for a, b in itertools.pairwise(seqs) if b != a + 1]
    marked = [g["detail"]["poses"] for g in read_summary(central[0])["gaps"] if g["reason"] == "not received"]
    assert marked == holes, (holes, marked)
    assert len(seqs) + sum(holes) == seqs[-1] - seqs[0] + 1
    strides = [m.json()["index"] for m in iter_messages(central[0], ["/limb/stride"])]
    assert strides and strides == sorted(set(strides))


def test_limbd_info_reads_the_central_files(lab):
    f = sorted(_dir(lab["out"], 0).glob("*.mcap"))[0]
    r = run_limbd("info", "--json", str(f))
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["complete"] and s["poses"] > 100 and s["strides"] >= 1 and s["distance_m"] > 0
    assert len(s["devices"]) == 3, s["devices"]  # from the daemon's info, asked by the recorder
    assert "central" in s["metadata"] and "config" in s["metadata"]
    text = run_limbd("info", str(f))
    assert text.returncode == 0 and "strides" in text.stdout


def test_a_killed_recorders_files_are_recovered_at_the_next_start(lab):
    parts = lab["parts_after_kill"]
    assert any(p.startswith("limbd/host1/") for p in parts), parts
    recovered = [f for f in _dir(lab["out"], 1).glob("*.mcap") if read_summary(f)["recovered"]]
    assert len(recovered) == 1, sorted(_dir(lab["out"], 1).iterdir())
    assert read_summary(recovered[0])["poses"] > 0


def test_limbd_replay_republishes_a_central_file_under_its_prefix(lab):
    f = sorted(_dir(lab["out"], 0).glob("*.mcap"))[0]
    ep = f"tcp/127.0.0.1:{free_port()}"
    r = run_limbd("replay", "--speed", "0", "--listen", ep, str(f), timeout=120)
    assert r.returncode == 0, r.stderr
    assert f"messages on {_prefix(0)}" in r.stderr, r.stderr


def test_echo_and_record_list_the_daemons_reachable_through_the_router(lab):
    for r in lab["lists"]:
        assert r.returncode == 0, r.stderr
        found = [json.loads(line) for line in r.stdout.splitlines()]
        assert sorted(d["prefix"] for d in found) == [_prefix(i) for i in (0, 1, 2)], r.stdout
        assert all(d["info"]["body"]["side"] == "right" and d["info"]["prefix"] == d["prefix"] for d in found)
