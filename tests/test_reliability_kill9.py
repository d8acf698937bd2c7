"""``kill -9`` of a recording daemon loses at most the last second, and the next start recovers it.

Why: on a waist-worn computer the daemon dies the hard way (OOM killer, a watchdog SIGKILL, a
battery pulled). The recorder flushes a chunk every ``flush_s`` (1 s) and writes ``.part`` until
a file is finished; the next ``limbd run`` recovers every ``.part`` it finds before recording.
This test kills a real ``limbd run`` with SIGKILL mid-session and measures what was lost against
the emulator's counters and the host clock.
"""

from __future__ import annotations

import itertools
import json
import time
from pathlib import Path

from _e2e import Daemon, Sim, Subscriber, processes, raw_account, run_limbd

from limbd.sinks.mcap_reader import iter_messages, read_summary

SPEED = 2.0
RATE_HZ = 100.0 * SPEED
FLUSH_S = 1.0  # [recording] flush_s default
# The pipeline reads the pty from a thread and writes the recording from the main loop; on this
# shared 2-core machine it can trail the wire by a few tens of ms. That lag is on top of the
# flush interval: the bound below is flush interval + this slack.
LAG_SLACK_S = 0.35
KILL_PHASE_S = 0.85  # after a status tick (= a flush)


def test_kill9_loses_at_most_the_last_second_and_is_recovered(tmp_path: Path) -> None:
    rec = tmp_path / "rec"
    with processes() as made:
        sim = Sim(tmp_path, speed=SPEED)
        made.append(sim)
        sim.hold_in_config()
        daemon = Daemon(tmp_path, sim.link, record_dir=rec)
        made.append(daemon)
        sub = Subscriber(daemon.listen, ("limbd/**/status",))
        made.append(sub)
        assert sub.wait_for(lambda r: any(p["samples"] > 4 * RATE_HZ for _t, p in r.statuses()), 40), \
            daemon.log()[-2000:]
        # The 1 Hz status tick also flushes: killing right after it would lose nothing and prove
        # nothing. Kill late in the flush interval instead, where the loss is largest.
        t_status = sub.received.statuses()[-1][0]
        time.sleep(max(0.0, t_status + KILL_PHASE_S - time.time()))
        sub.close()
        parts = list(rec.glob("*.mcap.part"))
        assert len(parts) == 1, parts
        t_kill = time.time()
        daemon.kill9()
        assert daemon.returncode == -9
        # What had the emulator sent by then? It keeps measuring after the kill (nobody reads, the
        # pty buffers); stop it at once and subtract what it produced after the kill at its rate.
        t_stop = time.time()
        stats = sim.stop()
        after_kill = (t_stop - t_kill) * RATE_HZ
        # no faults: every generated sample is sent or (nobody reading) dropped by back-pressure
        sent_at_kill = stats["first_counter"] + stats["samples_sent"] + stats["backpressure_dropped"] - after_kill

        # --- limbd info on the .part: readable up to its last complete chunk --------------------
        info = run_limbd("info", "--json", str(parts[0]))
        assert info.returncode == 0, info.stderr
        part_summary = json.loads(info.stdout)
        assert part_summary["complete"] is False and part_summary["frames"] > 0
        part_acc = raw_account(parts[0])

        # --- the next start recovers it (a fresh emulator stands in for the re-paired link) -------
        sim2 = Sim(tmp_path, speed=SPEED, name="xbus2")
        made.append(sim2)
        sim2.hold_in_config()
        daemon2 = Daemon(tmp_path, sim2.link, record_dir=rec, name="daemon2")
        made.append(daemon2)
        assert daemon2.wait_log("device up", 40), daemon2.log()[-2000:]
        rc, _ = daemon2.stop()
        assert rc == 0, daemon2.log()[-2000:]
        log2 = daemon2.log()

    assert not parts[0].exists(), "the .part was recovered (and removed) at start-up"
    recovered = rec / parts[0].name.removesuffix(".part")
    assert recovered.exists(), sorted(rec.iterdir())
    assert f"recovered {parts[0].name}" in log2, log2[-2000:]
    assert len(list(rec.glob("*.mcap"))) == 2 and not list(rec.glob("*.part")), sorted(rec.iterdir())

    summary = read_summary(recovered)
    assert summary["complete"], "the recovered file is a finished MCAP (footer, summary)"
    acc = raw_account(recovered)
    # all raw frames of the .part are in the recovered file, in order, without a hole
    assert acc.counters == part_acc.counters
    assert acc.holes == 0 and acc.duplicates == 0 and acc.first == 0
    # ... and everything the emulator sent but the last flush interval
    lost_frames = sent_at_kill - (acc.last + 1)
    raw = list(iter_messages(recovered, ["/xbus/raw"]))
    lost_s = t_kill - raw[-1].log_time_ns / 1e9
    print(f"kill -9: {acc.mtdata} MTData frames recovered, {lost_frames:.0f} sent before the kill were not "
          f"({lost_frames / RATE_HZ:.2f} s at {RATE_HZ:g} Hz); last recorded frame {lost_s:.2f} s before the kill")
    assert lost_frames >= 0
    assert lost_frames <= (FLUSH_S + LAG_SLACK_S) * RATE_HZ
    assert lost_s <= FLUSH_S + LAG_SLACK_S
    # the other channels were recovered too (poses, statuses), consistent in time with the frames
    topics = summary["messages"]
    assert topics.get("/limb/pose", 0) > 0 and topics.get("/limb/status", 0) > 0
    recovered_meta = [m for m in iter_messages(recovered, ["/limb/pose"])]
    assert all(b.log_time_ns >= a.log_time_ns for a, b in itertools.pairwise(recovered_meta))
    info2 = run_limbd("info", str(recovered))
    assert info2.returncode == 0 and "(complete" in info2.stdout, info2.stdout
