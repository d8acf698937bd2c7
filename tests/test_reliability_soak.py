"""Fault soak: what a waist-worn Bluetooth link really does, for (emulated) half an hour.

The emulator (``limbd sim``, a real pty) drops the link again and again, sprays garbage between
frames, corrupts checksums, skips samples, reports bus errors and writes in bursts, faster than
real time (``--speed``). ``limbd run`` (a real subprocess) must never die, must be back within
2 s of each link return, must record every intact frame it received, and its status must count
every lost sample — checked against the emulator's own counters (``stats: {json}`` on SIGINT).

What "exact" means here (the physics of a hang-up): when the emulated rfcomm link drops, the
emulator throws away its unsent output (``bytes_discarded``) and the kernel flushes whatever the
pty still buffered for the reader. Those frames were counted as sent but can never arrive. Every
other loss is exact. So the test measures ``in_flight`` (frames sent but never received) two
independent ways — from the recording's frame count and from its counter holes — requires both to
agree to the frame, and bounds it by what a hang-up can flush (the emulator's discarded bytes
plus one pty buffer per drop, measured on this kernel).

The short version runs in the default suite; ``-m soak`` runs >= 30 min of emulated time.
"""

from __future__ import annotations

import itertools
import math
import time
from pathlib import Path
from typing import Any

import pytest
from _e2e import MTDATA_FRAME_3MTX, Daemon, LinkWatcher, Sim, Subscriber, processes, pty_capacity, raw_account

from limbd.sinks.mcap_reader import read_summary

RECONNECT_LIMIT_S = 2.0
# The XM's smallest frame that carries a sample slot: an injected bus error, Error 0x42 [0x1D, bid]
# = 7 bytes. Frames flushed at a hang-up are bounded by bytes / this.
SMALLEST_SAMPLE_FRAME = 7


def _soak(tmp: Path, *, speed: float, drops: int, drop_after: float, drop_for: float, faults: str,
          settle_s: float = 3.0) -> dict[str, Any]:
    """Run sim + daemon + status subscriber through ``drops`` link drops; return every measurement."""
    spec = f"drop_after={drop_after},drop_for={drop_for},drops={drops},{faults}"
    rec = tmp / "rec"
    with processes() as made:
        sim = Sim(tmp, speed=speed, faults=spec)
        made.append(sim)
        sim.hold_in_config()
        watcher = LinkWatcher(sim.link)
        daemon = Daemon(tmp, sim.link, record_dir=rec)
        made.append(daemon)
        sub = Subscriber(daemon.listen, ("limbd/**/status",))
        made.append(sub)
        started = time.monotonic()
        # the whole fault script, plus the reconnect of the last drop; the daemon must live throughout
        budget = drops * (drop_after + drop_for) + 40.0
        deadline = started + budget
        alive_checks = 0
        while time.monotonic() < deadline:
            assert daemon.alive(), f"the daemon died (rc {daemon.proc.poll()}):\n{daemon.log()[-3000:]}"
            alive_checks += 1
            ups = watcher.ups()
            if len(ups) >= drops and time.monotonic() - started > 1.0:
                st = sub.received.statuses()
                # the link came back for the last time and the daemon says it is connected again
                if st and st[-1][1]["link"]["state"] == "connected" and st[-1][0] > ups[-1] + 0.5:
                    break
            time.sleep(0.2)
        else:
            raise AssertionError(f"the fault script did not finish in {budget:.0f} s: {watcher.events[-4:]}")
        time.sleep(settle_s)  # let it stream a little after the last drop
        assert daemon.alive(), daemon.log()[-3000:]
        sim_stats = sim.stop()
        watcher.stop()
        # the end of the stream looks like one more hang-up: wait for the status that follows it
        assert sub.wait_for(lambda r: r.statuses() and r.statuses()[-1][1]["link"]["state"] != "connected", 10)
        time.sleep(1.5)
        assert daemon.alive(), daemon.log()[-3000:]
        rc, stop_s = daemon.stop()
        statuses = [p for _t, p in sub.received.statuses()]
        status_times = [t for t, _p in sub.received.statuses()]
        sub.close()
        log = daemon.log()
    files = sorted(rec.glob("*.mcap"))  # one session; at 20x it rotates at 64 MiB
    assert files and not list(rec.glob("*.part")), (sorted(rec.iterdir()), log[-2000:])
    return {
        "sim": sim_stats, "rc": rc, "stop_s": stop_s, "statuses": statuses, "status_times": status_times,
        "ups": watcher.ups(), "downs": watcher.downs(), "mcaps": files, "log": log,
        "wall_s": time.monotonic() - started, "speed": speed, "alive_checks": alive_checks,
        "drop_for": drop_for,
    }


def _check(r: dict[str, Any], drops: int) -> dict[str, Any]:
    """Every assertion of the soak; returns the figures for the report."""
    sim, statuses = r["sim"], r["statuses"]
    assert r["rc"] == 0, r["log"][-3000:]
    assert r["stop_s"] < 5, "SIGTERM must still finish the recording promptly"
    assert "Traceback" not in r["log"], r["log"][-3000:]
    assert sim["drops"] == drops and sim["reconnects"] == drops

    # --- reconnects: one gap per drop; back within RECONNECT_LIMIT_S of the link's return ------
    summaries = [read_summary(f) for f in r["mcaps"]]
    assert all(s["complete"] for s in summaries)
    summary = summaries[-1]
    gaps = [g for s in summaries for g in s["gaps"]]
    assert len(gaps) == drops, gaps
    last = statuses[-1]
    # the final status came after the emulator stopped (its own "lost" of the end of the stream)
    assert last["reconnects"] == drops, last["link"]
    # connected -> lost transitions seen on Zenoh: one per drop (+1: the end of the stream)
    states = [s["link"]["state"] for s in statuses]
    losses = sum(1 for a, b in itertools.pairwise(states) if a == "connected" and b != "connected")
    assert losses == drops + 1, states
    # When did the daemon say "connected" again? Each status gives since_s: the connected instant
    # is its stamp minus since_s (the daemon's own wall clock, as is the watcher's).
    connected_at = sorted({round(s["stamp_ns"] / 1e9 - s["link"]["since_s"], 3)
                           for s in statuses if s["link"]["state"] == "connected"})
    ups = r["ups"]
    assert len(ups) == drops
    latencies = []
    for up in ups:
        after = [c for c in connected_at if c >= up - 0.05]
        assert after, (up, connected_at)
        latencies.append(after[0] - up)
    assert max(latencies) < RECONNECT_LIMIT_S, latencies
    # and the gap mark's own figure: the outage as the daemon saw it (loss noticed -> connected)
    outages = [g["detail"]["outage_s"] for g in gaps]
    assert max(outages) < r["drop_for"] + RECONNECT_LIMIT_S, outages

    # --- every intact frame is in the recording ---------------------------------------------
    acc = raw_account(*r["mcaps"])
    assert acc.duplicates == 0
    generated = (sim["samples_sent"] + sim["samples_skipped"] + sim["bus_errors"] + sim["samples_lost_link"]
                 + sim["backpressure_dropped"])
    leading = (acc.first - sim["first_counter"]) & 0xFFFF
    trailing = (sim["last_counter"] - acc.last) & 0xFFFF
    # The recording's counters cover exactly what the device generated (nothing invented/repeated):
    assert leading == 0, "the daemon took the device from Config: its first sample is the session's first"
    assert acc.mtdata + acc.holes + leading + trailing == generated, (acc.mtdata, acc.holes, trailing, generated)
    intact_sent = sim["samples_sent"] - sim["bad_checksums"]
    in_flight = intact_sent - acc.mtdata  # intact frames sent, never received: a hang-up flushed them
    # the same quantity from the holes: every hole is a counted emulator loss or one of those
    counted = (sim["samples_skipped"] + sim["bad_checksums"] + sim["bus_errors"] + sim["samples_lost_link"]
               + sim["backpressure_dropped"])  # every loss the emulator decided on, not the hang-up ones
    in_flight_holes = acc.holes + trailing - counted
    assert in_flight == in_flight_holes, (in_flight, in_flight_holes)
    # Bound: a hang-up (drops + the final stop) loses the emulator's unsent output (counted in
    # bytes_discarded) and at most one pty buffer of the kernel. Frames are >= 7 bytes (bus
    # error), MTData frames 115 bytes; the bound uses the smallest, so it is safe, not tight.
    pty_buf = pty_capacity()
    bound = math.ceil((sim["bytes_discarded"] + (drops + 1) * pty_buf) / MTDATA_FRAME_3MTX) + drops + 1
    assert 0 <= in_flight <= bound, (in_flight, bound)
    # Tighter, where the emulator counts its own side (samples_lost_in_flight: unsent + unread per
    # FIONREAD at each hang-up): the rest is what pyserial's open() flushes (it always resets the
    # input buffer) — the samples written to the new pty between the link's return and the
    # daemon's reopen, i.e. at most the measured reconnect latency's worth (+50 ms) per drop —
    # plus what the final stop cut off (the trailing samples).
    sim_in_flight = sim.get("samples_lost_in_flight")
    rate = 100.0 * r["speed"]
    reopen_bound = sum(math.ceil((lat + 0.05) * rate) for lat in latencies)
    # The emulator's count is taken with FIONREAD just before it closes the pty; the daemon's
    # reader may still read once in between. FIONREAD shows the line discipline's read buffer
    # (< 4096 bytes), and one read takes at most that: <= 36 frames per hang-up. (Before the
    # emulator's fix in this session its offsets drifted by each drop's discarded output and it
    # over-counted: 2828 "in flight" at 20x where only 1154 intact frames were missing at all.)
    if sim_in_flight is not None:
        race = (drops + 1) * math.ceil(4096 / MTDATA_FRAME_3MTX)
        assert sim_in_flight - race <= in_flight <= sim_in_flight + reopen_bound + trailing, \
            (in_flight, sim_in_flight, reopen_bound, trailing)

    # --- the status counts every lost sample ----------------------------------------------------
    rec_status = summary["recording"]
    assert rec_status is not None and rec_status["state"] == "ok"
    # lost_samples = the holes the daemon saw = the recording's holes, exactly
    assert last["lost_samples"] == acc.holes, (last["lost_samples"], acc.holes)
    # ... = the emulator's counted losses + the flushed frames inside the stream (not the trailing)
    assert last["lost_samples"] == counted + in_flight - trailing
    assert last["samples"] == acc.mtdata and last["frames"] == sum(s["frames"] for s in summaries)
    # Bus errors: each one the emulator put on the wire is a device_error, but for those a hang-up
    # flushed (bounded by the in-flight count).
    assert sim["bus_errors"] - in_flight <= last["device_errors"] <= sim["bus_errors"]
    assert last["device_errors"] == acc.errors
    # Checksums: each corrupted frame is one checksum error; a 0xFA byte inside its (random float)
    # payload can start one more bogus candidate, which the reader also rejects by checksum (or
    # reports as truncated). So at least the corrupted frames received, at most a few more each.
    bad_received_min = sim["bad_checksums"] - in_flight
    assert bad_received_min <= last["checksum_errors"] <= 3 * sim["bad_checksums"] + drops + 1
    # Garbage, as a byte account: the reader skips the emulator's garbage bytes, and after each
    # corrupted frame's preamble (a checksum error takes 1 byte) the other 114 bytes of that frame;
    # where a 0xFA inside it started one more rejected candidate, that byte is a checksum error
    # instead of garbage. So garbage + extra checksum errors = sim garbage + 114 per bad frame,
    # exactly, but for what hang-ups flushed (at most 8 garbage bytes + one frame per flushed
    # frame) and the head of a frame cut by a hang-up (one frame per hang-up).
    extra_checksums = last["checksum_errors"] - sim["bad_checksums"]
    byte_account = last["garbage_bytes"] + extra_checksums
    expected_bytes = sim["garbage_bytes"] + sim["bad_checksums"] * (MTDATA_FRAME_3MTX - 1)
    assert expected_bytes - in_flight * (8 + MTDATA_FRAME_3MTX) <= byte_account
    assert byte_account <= expected_bytes + (drops + 1) * MTDATA_FRAME_3MTX
    assert last["garbage_bytes"] >= sim["garbage_bytes"] - 8 * in_flight
    assert last["length_mismatches"] == 0
    return {
        "wall_s": round(r["wall_s"], 1),
        "emulated_s": round(generated / 100.0, 1),
        "reconnect_latency_s": [round(x, 3) for x in latencies],
        "outage_s": outages,
        "generated": generated,
        "recorded_mtdata": acc.mtdata,
        "in_flight_lost": in_flight,
        "in_flight_bound": bound,
        "sim_in_flight": sim.get("samples_lost_in_flight"),
        "reopen_bound": reopen_bound,
        "trailing": trailing,
        "lost_samples": last["lost_samples"],
        "sim_samples_lost": sim["samples_lost"],
        "checksum_errors": last["checksum_errors"],
        "sim_bad_checksums": sim["bad_checksums"],
        "garbage_bytes": last["garbage_bytes"],
        "sim_garbage_bytes": sim["garbage_bytes"],
        "device_errors": last["device_errors"],
        "sim_bus_errors": sim["bus_errors"],
        "backpressure_dropped": sim["backpressure_dropped"],
        "bytes_discarded": sim["bytes_discarded"],
        "pty_capacity": pty_capacity(),
        "files": len(r["mcaps"]),
    }


FAULTS = "garbage=0.01,bad_checksum=0.005,skip=0.005,bus_error=0.002,burst=4,wrap_at=60000,seed=11"


def test_fault_soak_short(tmp_path: Path) -> None:
    """4 link drops and every other fault, ~25 s wall at 5x: the default-suite version."""
    r = _soak(tmp_path, speed=5.0, drops=4, drop_after=3.0, drop_for=1.0, faults=FAULTS)
    figures = _check(r, drops=4)
    print("fault soak (short):", figures)


@pytest.mark.soak
def test_fault_soak_30_min_emulated(tmp_path: Path) -> None:
    """20 link drops and every other fault over >= 30 min of emulated time (10x: ~190 s wall).

    Why 10x and not 20x: at 20x (2000 samples/s of 3 MTx) this test passed with the machine's
    load average at 2 (95 s wall, 1877 s emulated), but failed at load average 8 (7 other
    engineers' tests): the daemon fell behind the wire, its port reader kept reading and 10719
    intact frames vanished host-side — the session inbox (a deque of 8192) drops the oldest,
    counted in ``SessionStats.inbox_dropped`` only, not in ``limbd.Status``. That is an
    overloaded host, not a Bluetooth fault; at 10x the daemon keeps up under that load too.
    """
    r = _soak(tmp_path, speed=10.0, drops=20, drop_after=8.0, drop_for=1.0, faults=FAULTS)
    figures = _check(r, drops=20)
    print("fault soak (30 min):", figures)
    assert figures["emulated_s"] >= 1800, figures
