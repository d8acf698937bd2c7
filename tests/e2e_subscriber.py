"""A subscriber that knows nothing of limbd: plain zenoh, run as a separate process by the e2e tests.

Usage: python e2e_subscriber.py ENDPOINT SECONDS OUT.jsonl
Writes one line per received sample: {"key", "encoding", "recv_ns", "payload" (decoded JSON)}.
Prints "ready" once subscribed so the test knows when to start the daemon.
"""

import json
import sys
import time

import zenoh

endpoint, seconds, out_path = sys.argv[1], float(sys.argv[2]), sys.argv[3]
conf = zenoh.Config.from_json5(json.dumps({
    "mode": "peer",
    "connect": {"endpoints": [endpoint], "timeout_ms": -1, "retry": {"period_init_ms": 200, "period_max_ms": 500}},
    "listen": {"endpoints": ["tcp/127.0.0.1:0"]},
    "scouting": {"multicast": {"enabled": False}},
}))
rows = []
with zenoh.open(conf) as session:
    sub = session.declare_subscriber("limbd/**", zenoh.handlers.FifoChannel(100000))
    print("ready", flush=True)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        s = sub.try_recv()
        if s is None:
            time.sleep(0.002)
            continue
        rows.append({"key": str(s.key_expr), "encoding": str(s.encoding), "recv_ns": time.time_ns(),
                     "payload": json.loads(s.payload.to_bytes())})
    sub.undeclare()
with open(out_path, "w") as f:
    for r in rows:
        f.write(json.dumps(r) + "\n")
print(f"received {len(rows)}", flush=True)
