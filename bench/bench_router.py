"""Through a Zenoh router vs peer to peer, in the same run: latency, throughput, liveliness delay.

    python bench/bench_router.py [--seconds 10] [--json OUT.json]

What runs (all on loopback, one clock: ``time.monotonic_ns()`` is system-wide):

- **emulated daemons** (``--role pub``): processes of 8 daemons each, every daemon a zenoh
  session of its own with the daemon's streams and QoS at 100 Hz — ``pose`` (REAL_TIME, DROP,
  not express, like the daemon; ``--express``: as it was before; 1000 B), three
  ``imu/<segment>`` (DATA_HIGH, 280 B), ``status`` at 1 Hz and a liveliness token ``alive``. The
  attachment carries (seq, monotonic_ns just before ``put``). Real ``limbd run`` daemons cost ~5
  % of a core each (README), so 32 of them cannot run on these 2 cores beside a router and a
  subscriber: the message streams are what the router sees, and that is what is emulated.
  (tests/test_lab_router.py runs 8 real daemons.)
- **the router**: ``tests/zenoh_router.py`` (a zenoh router-mode session, the same Rust routing
  as ``zenohd``) with ``systemd/lab/zenohd.json5``; its CPU time is read from /proc.
- **one subscriber** (``--role sub``) on ``limbd/**``: through the router as a zenoh *client*
  (what ``limbd record`` and ``limbd echo --router`` are), or, for the peer figures, a peer
  connected to every daemon's own endpoint (what a subscriber does without a router).

Figures: pose latency p50/p99 (put → callback) with 1 and with 8 daemons; received messages/s,
poses lost and router CPU with 8 and 32 daemons; the delay from ``kill -9`` of a daemon process
to the liveliness DELETE at the subscriber. Each "router" figure is printed beside its "peer"
figure from the same run; "router+x" is 8 daemons with express poses (the daemon's QoS before
this bench found the burst drops, see limbd/sinks/zenoh_publisher.py).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import REPO, free_port, machine_info, machine_line, percentile, proc_cpu_s, write_json

ROUTER = REPO / "tests" / "zenoh_router.py"
ROUTER_CONFIG = REPO / "systemd" / "lab" / "zenohd.json5"
PER_PROCESS = 8
RATE_HZ = 100
ATT = struct.Struct("<qq")


def _session(mode: str, listen: list[str], connect: list[str]) -> Any:
    import zenoh

    conf = zenoh.Config()
    for key, value in (("mode", mode), ("listen/endpoints", listen), ("connect/endpoints", connect),
                       ("scouting/multicast/enabled", False)):
        conf.insert_json5(key, json.dumps(value))
    if mode == "peer":
        conf.insert_json5("transport/link/tx/queue/size/real_time", "8")  # as the daemon sets it
    return zenoh.open(conf)


# ---------------------------------------------------------------------------- roles


def role_pub(args: argparse.Namespace) -> int:
    """``args.n`` daemons from ``args.first``; peer endpoints (listen) or a router (connect)."""
    import zenoh

    daemons = []
    for i in range(args.first, args.first + args.n):
        listen = [f"tcp/127.0.0.1:{args.ports[i - args.first]}"] if args.ports else []
        s = _session("peer", listen, [args.router] if args.router else [])
        prefix = f"limbd/bench{i}/right_leg"
        pose = s.declare_publisher(f"{prefix}/pose", congestion_control=zenoh.CongestionControl.DROP,
                                   priority=zenoh.Priority.REAL_TIME, express=args.express)
        imu = [s.declare_publisher(f"{prefix}/imu/{seg}", congestion_control=zenoh.CongestionControl.DROP,
                                   priority=zenoh.Priority.DATA_HIGH) for seg in ("thigh", "shank", "foot")]
        status = s.declare_publisher(f"{prefix}/status", congestion_control=zenoh.CongestionControl.DROP)
        token = s.liveliness().declare_token(f"{prefix}/alive")
        daemons.append((s, pose, imu, status, token))
    print("ready", flush=True)
    pose_payload, imu_payload, status_payload = b"p" * 1000, b"i" * 280, b"s" * 600
    period = 1_000_000_000 // RATE_HZ
    next_t = time.monotonic_ns()
    end = next_t + int(args.seconds * 1e9)
    seq = 0
    while time.monotonic_ns() < end:
        for _, pose, imu, status, _ in daemons:
            pose.put(pose_payload, attachment=ATT.pack(seq, time.monotonic_ns()))
            for p in imu:
                p.put(imu_payload, attachment=ATT.pack(seq, 0))
            if seq % RATE_HZ == 0:
                status.put(status_payload)
        seq += 1
        next_t += period
        delay = (next_t - time.monotonic_ns()) / 1e9
        if delay > 0:
            time.sleep(delay)
    if args.hold:  # keep the tokens until killed (the liveliness measurement)
        signal.pause()
    # no session.close(): with 32 links under load it can time out (a ZError); the process ends
    # here anyway, and the links close with it
    os._exit(0)


def role_sub(args: argparse.Namespace) -> int:
    """Collect until a line on stdin; then print one JSON object (latencies, counts, token events)."""
    mode = "client" if args.router else "peer"
    s = _session(mode, [], [args.router] if args.router else [f"tcp/127.0.0.1:{p}" for p in args.ports])
    lock = threading.Lock()
    lat: list[int] = []
    seqs: dict[str, list[int]] = {}
    counts = {"pose": 0, "imu": 0, "status": 0}
    deletes: list[tuple[int, str]] = []

    def on_data(sample: Any) -> None:
        now = time.monotonic_ns()
        key = str(sample.key_expr)
        if key.endswith("/pose"):
            seq, stamp = ATT.unpack(sample.attachment.to_bytes())
            with lock:
                counts["pose"] += 1
                lat.append(now - stamp)
                seqs.setdefault(key, []).append(seq)
        elif "/imu/" in key:
            counts["imu"] += 1
        else:
            counts["status"] += 1

    def on_token(sample: Any) -> None:
        if str(sample.kind).endswith("DELETE"):
            deletes.append((time.monotonic_ns(), str(sample.key_expr)))

    subs = [s.declare_subscriber("limbd/**", on_data),
            s.liveliness().declare_subscriber("limbd/**", on_token, history=True)]
    print("ready", flush=True)
    sys.stdin.readline()
    with lock:
        lost = sum((v[-1] - v[0] + 1) - len(v) for v in seqs.values() if v)
        out = {"lat_ns": lat, "counts": dict(counts), "lost": lost, "daemons_heard": len(seqs),
               "deletes": deletes}
    sys.stdout.write(json.dumps(out) + "\n")
    sys.stdout.flush()
    del subs
    os._exit(0)


# ---------------------------------------------------------------------------- orchestration


def _spawn(*args: str) -> subprocess.Popen[str]:
    p = subprocess.Popen([sys.executable, __file__, *args], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                         text=True)
    line = p.stdout.readline().strip() if p.stdout else ""
    if line != "ready":
        p.kill()
        raise SystemExit(f"bench_router: {args[:2]} did not start ({line!r})")
    return p


def _router(endpoint: str) -> subprocess.Popen[str]:
    p = subprocess.Popen([sys.executable, str(ROUTER), endpoint, "--config", str(ROUTER_CONFIG)],
                         stdout=subprocess.PIPE, text=True)
    if p.stdout is None or p.stdout.readline().strip() != "ready":
        raise SystemExit("bench_router: the router did not start")
    return p


def _finish(sub: subprocess.Popen[str]) -> dict[str, Any]:
    out, _ = sub.communicate("stop\n", timeout=120)
    return json.loads(out.strip().splitlines()[-1])


def run_streams(n: int, seconds: float, via_router: bool, express: bool = False) -> dict[str, Any]:
    """n emulated daemons for ``seconds``; the subscriber's figures (+ router CPU)."""
    router = None
    ports = [free_port() for _ in range(n)]
    ep = f"tcp/127.0.0.1:{free_port()}"
    procs: list[subprocess.Popen[str]] = []
    try:
        if via_router:
            router = _router(ep)
            sub = _spawn("--role", "sub", "--router", ep)
        pubs = []
        for first in range(0, n, PER_PROCESS):
            k = min(PER_PROCESS, n - first)
            extra = ["--router", ep] if via_router else ["--ports", *map(str, ports[first:first + k])]
            pubs.append(_spawn("--role", "pub", "--first", str(first), "--n", str(k), "--seconds", str(seconds),
                               *extra, *(["--express"] if express else [])))
        procs += pubs
        if not via_router:
            sub = _spawn("--role", "sub", "--ports", *map(str, ports))
            time.sleep(1.0)  # the peer subscriber connects to every endpoint; its first second is set-up
        cpu0, t0 = (proc_cpu_s(router.pid) if router else 0.0), time.monotonic()
        for p in pubs:
            p.wait(timeout=seconds + 120)
        cpu1, t1 = (proc_cpu_s(router.pid) if router else 0.0), time.monotonic()
        res = _finish(sub)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
        if router is not None:
            router.kill()
            router.wait()
    lat = sorted(x / 1e6 for x in res["lat_ns"])
    total = sum(res["counts"].values())
    return {
        "daemons": n, "via_router": via_router, "express": express, "seconds": round(t1 - t0, 2),
        "p50_ms": round(percentile(lat, 50), 3), "p99_ms": round(percentile(lat, 99), 3),
        "received_per_s": round(total / max(t1 - t0, 1e-9)), "poses": res["counts"]["pose"],
        "poses_lost": res["lost"], "daemons_heard": res["daemons_heard"],
        "router_cpu_pct": round(100 * (cpu1 - cpu0) / max(t1 - t0, 1e-9), 1) if router else None,
    }


def run_liveliness(repeats: int, via_router: bool) -> list[float]:
    """kill -9 of a process holding one daemon's token -> DELETE at the subscriber, in ms."""
    delays = []
    for _ in range(repeats):
        router = None
        ep = f"tcp/127.0.0.1:{free_port()}"
        port = free_port()
        try:
            if via_router:
                router = _router(ep)
                sub = _spawn("--role", "sub", "--router", ep)
                pub = _spawn("--role", "pub", "--first", "0", "--n", "1", "--seconds", "0.5", "--hold",
                             "--router", ep)
            else:
                pub = _spawn("--role", "pub", "--first", "0", "--n", "1", "--seconds", "0.5", "--hold",
                             "--ports", str(port))
                sub = _spawn("--role", "sub", "--ports", str(port))
            time.sleep(1.5)  # token declared and seen; the publishing half-second is over
            t_kill = time.monotonic_ns()
            pub.send_signal(signal.SIGKILL)
            pub.wait()
            time.sleep(3.0 if via_router else 12.0)  # a peer link may only go at the lease (10 s)
            res = _finish(sub)
            after = [t for t, _ in res["deletes"] if t >= t_kill]
            delays.append(round((after[0] - t_kill) / 1e6, 1) if after else float("nan"))
        finally:
            if router is not None:
                router.kill()
                router.wait()
    return delays


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--role", choices=("pub", "sub"))
    p.add_argument("--router")
    p.add_argument("--ports", nargs="*", type=int, default=[])
    p.add_argument("--first", type=int, default=0)
    p.add_argument("--n", type=int, default=1)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--hold", action="store_true")
    p.add_argument("--express", action="store_true", help="(pub) express poses, as the daemon had them")
    p.add_argument("--repeats", type=int, default=5, help="liveliness measurements per mode")
    p.add_argument("--json", metavar="OUT")
    args = p.parse_args()
    if args.role == "pub":
        return role_pub(args)
    if args.role == "sub":
        return role_sub(args)

    print(machine_line())
    result: dict[str, Any] = {"machine": machine_info(), "streams": [], "liveliness_ms": {}}
    print(f"{'daemons':>7} {'path':>6} {'p50 ms':>8} {'p99 ms':>8} {'msg/s':>8} {'poses':>7} {'lost':>5} "
          f"{'router CPU':>10}")
    for n, via, express in ((1, True, False), (1, False, False), (8, True, False), (8, False, False),
                            (8, True, True), (32, True, False), (32, False, False)):
        r = run_streams(n, args.seconds, via, express)
        result["streams"].append(r)
        cpu = f"{r['router_cpu_pct']:.1f} %" if r["router_cpu_pct"] is not None else "-"
        path = ("router" if via else "peer") + ("+x" if express else "")
        print(f"{n:>7} {path:>6} {r['p50_ms']:>8.2f} {r['p99_ms']:>8.2f} "
              f"{r['received_per_s']:>8} {r['poses']:>7} {r['poses_lost']:>5} {cpu:>10}", flush=True)
    for via in (True, False):
        d = run_liveliness(args.repeats, via)
        result["liveliness_ms"]["router" if via else "peer"] = d
        finite = sorted(x for x in d if x == x)
        med = f"{percentile(finite, 50):.1f} ms" if finite else "never"
        print(f"liveliness kill -9 -> DELETE ({'router' if via else 'peer'}): median {med}, all {d}", flush=True)
    print(machine_line())
    result["machine_after"] = machine_info()
    write_json(args.json, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
