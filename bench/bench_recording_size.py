"""What a recording costs on disk, per channel, against the raw frames it was made from.

    python bench/bench_recording_size.py [--seconds 600] [--file REC.mcap] [--json OUT.json]

Input: the 10-minute 3-sensor bench session (``bench_process.py``'s cached ``.mtb``), recorded
with ``python -m limbd process FILE --out OUT.mcap`` (the same recorder and channel layout as a
live ``limbd run``), or an existing recording given with ``--file``. Reported per channel:
messages, payload bytes, and the channel's **compressed** cost (that channel alone re-written into
an MCAP with the recorder's own chunk size and compression, minus an empty file's size: what the
channel adds to the file), each scaled to MB per hour; then the file's total, its summary section
(message indexes, chunk indexes, statistics) and the ratio file / raw frame bytes, whose target
(issue 15) is <= 2.
"""

from __future__ import annotations

import argparse
import io
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import REPO, machine_line, write_json, write_long_mtb
from bench_process import cache_dir

TARGET_RATIO = 2.0


def _rewrite_size(msgs: list[tuple[Any, Any, Any]], chunk_size: int) -> int:
    """Bytes of an MCAP holding only ``msgs`` (schema, channel, message), zstd chunks of ``chunk_size``,
    no message indexes (the channel's payload cost, not the file layout's)."""
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=chunk_size, compression=CompressionType.ZSTD, use_chunking=True,
               index_types=IndexType.NONE)
    w.start()
    ids: dict[int, int] = {}
    sids: dict[int, int] = {}
    for schema, channel, m in msgs:
        if channel.id not in ids:
            sid = 0
            if schema is not None:
                sid = sids.get(schema.id) or w.register_schema(schema.name, schema.encoding, schema.data)
                sids[schema.id] = sid
            ids[channel.id] = w.register_channel(channel.topic, channel.message_encoding, sid, channel.metadata)
        w.add_message(ids[channel.id], m.log_time, m.data, m.publish_time, m.sequence)
    w.finish()
    return len(buf.getvalue())


def analyse(path: Path, chunk_size: int = 1024 * 1024) -> dict[str, Any]:
    """Per-channel and total sizes of one recording (see the module docstring)."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        by_topic: dict[str, list[tuple[Any, Any, Any]]] = {}
        for schema, channel, m in reader.iter_messages():
            by_topic.setdefault(channel.topic, []).append((schema, channel, m))
        f.seek(0, os.SEEK_END)
        footer_start = size - 8 - 29  # magic + footer record (opcode 1, len 8, 20 bytes)
        f.seek(footer_start + 9)
        summary_start = int.from_bytes(f.read(8), "little")
    empty = _rewrite_size([], chunk_size)
    t0 = min(m.log_time for ms in by_topic.values() for _s, _c, m in ms)
    t1 = max(m.log_time for ms in by_topic.values() for _s, _c, m in ms)
    hours = max((t1 - t0) / 3.6e12, 1e-9)
    raw = sum(len(m.data) for _s, _c, m in by_topic.get("/xbus/raw", []))
    channels = {}
    for topic, ms in sorted(by_topic.items()):
        channels[topic] = {
            "messages": len(ms),
            "payload_bytes": sum(len(m.data) for _s, _c, m in ms),
            "compressed_bytes": _rewrite_size(ms, chunk_size) - empty,
        }
    return {
        "file": str(path),
        "duration_s": round((t1 - t0) / 1e9, 2),
        "file_bytes": size,
        "summary_bytes": size - summary_start if summary_start else 0,
        "raw_frame_bytes": raw,
        "ratio": size / raw if raw else float("nan"),
        "channels": channels,
        "n_chunks": len(summary.chunk_indexes) if summary else 0,
        "hours": hours,
    }


def report(r: dict[str, Any]) -> None:
    h = r["hours"]
    size = r["file_bytes"]
    print(f"{r['file']}: {r['duration_s']:.0f} s, {size / 1e6:.2f} MB = {size / 1e6 / h:.1f} MB/h, "
          f"{r['n_chunks']} chunks")
    print(f"  {'channel':<14s} {'messages':>9s} {'payload MB/h':>13s} {'alone, zstd MB/h':>17s} {'share':>6s}")
    for topic, c in r["channels"].items():
        print(f"  {topic:<14s} {c['messages']:9d} {c['payload_bytes'] / 1e6 / h:13.1f} "
              f"{c['compressed_bytes'] / 1e6 / h:17.1f} {100 * c['compressed_bytes'] / size:5.1f}%")
    print(f"  summary section (indexes, statistics): {r['summary_bytes'] / 1e6 / h:.1f} MB/h "
          f"({100 * r['summary_bytes'] / size:.1f}%)")
    raw = r["raw_frame_bytes"]
    met = r["ratio"] <= TARGET_RATIO
    print(f"  raw frames {raw / 1e6 / h:.1f} MB/h; file / raw frames = {r['ratio']:.2f} "
          f"(target <= {TARGET_RATIO:g}: {'met' if met else 'MISSED'})")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--file", help="analyse this recording instead of making one")
    ap.add_argument("--json", metavar="OUT.json")
    args = ap.parse_args(argv)
    print(machine_line())
    if args.file:
        result = analyse(Path(args.file))
    else:
        src = cache_dir() / f"session_{int(args.seconds)}s.mtb"
        write_long_mtb(src, args.seconds)
        with tempfile.TemporaryDirectory(prefix="limbd-bench-size-") as tmp:
            out = Path(tmp) / "out.mcap"
            env = dict(os.environ)
            env.setdefault("PYTHONPATH", str(REPO))
            subprocess.run([sys.executable, "-m", "limbd", "process", str(src), "--out", str(out),
                            "--summary", str(Path(tmp) / "s.json")], check=True, env=env)
            result = analyse(out)
            result["file"] = f"limbd process {src.name} --out"
    report(result)
    result["met"] = result["ratio"] <= TARGET_RATIO
    write_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
