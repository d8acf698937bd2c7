"""RSS of `limbd run` from this checkout beside the same daemon from another checkout, side by side.

    git worktree add /tmp/before <commit>
    python bench/bench_memory_ab.py --against /tmp/before [--minutes 9] [--rotate-minutes 1]

Why a bench of its own: a memory slope moves with what the *process* did before (heap layout,
glibc's mmap threshold, the files rotated so far), not with machine load, so the fair comparison
is two daemons started at the same moment on the same input. Each gets its own emulator
(`limbd sim --scenario mixed`, real time, 100 Hz) and records with rotation every
``--rotate-minutes`` (default 1, so a short run crosses several file boundaries, where a
recording's memory is let go). Every 15 s: VmRSS of both. Reported: RSS at the first and last
sample and the least-squares slope in MB/min, per daemon.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import REPO, free_port, machine_line, proc_rss_mb, slope, write_json

INTERVAL_S = 15.0


def _start(tree: Path, tmp: Path, name: str, rotate_minutes: float) -> tuple[subprocess.Popen[str], ...]:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    d = tmp / name
    d.mkdir()
    (d / "limbd.toml").write_text(f"[recording]\nrotate_minutes = {rotate_minutes}\n")
    link = d / "xbus"
    sim = subprocess.Popen([sys.executable, "-m", "limbd", "sim", "--scenario", "mixed", "--link", str(link)],
                           cwd=tree, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    assert sim.stdout is not None
    if not sim.stdout.readline().startswith("/dev/"):
        raise SystemExit(f"bench_memory_ab: the emulator of {tree} did not start")
    daemon = subprocess.Popen([sys.executable, "-m", "limbd", "run", "--port", str(link), "--listen",
                               f"tcp/127.0.0.1:{free_port()}", "--record-dir", str(d / "rec"), "--config",
                               str(d / "limbd.toml")],
                              cwd=tree, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, text=True)
    return sim, daemon


def run(against: Path, minutes: float, rotate_minutes: float) -> dict[str, Any]:
    print(machine_line(), flush=True)
    trees = {"this checkout": REPO, f"{against}": against}
    with tempfile.TemporaryDirectory(prefix="limbd-bench-mem-") as t:
        tmp = Path(t)
        started = {name: _start(tree, tmp, f"d{i}", rotate_minutes) for i, (name, tree) in enumerate(trees.items())}
        rows: dict[str, list[tuple[float, float]]] = {name: [] for name in trees}
        t0 = time.monotonic()
        try:
            while time.monotonic() - t0 < minutes * 60.0 + INTERVAL_S:
                time.sleep(INTERVAL_S)
                for name, (_sim, daemon) in started.items():
                    if daemon.poll() is not None:
                        raise SystemExit(f"bench_memory_ab: limbd run of {name} exited ({daemon.returncode})")
                    rows[name].append((time.monotonic() - t0, proc_rss_mb(daemon.pid)))
                print(f"  {time.monotonic() - t0:5.0f} s: "
                      + ", ".join(f"{n} {r[-1][1]:.2f} MB" for n, r in rows.items()), flush=True)
        finally:
            for sim, daemon in started.values():
                for p in (daemon, sim):
                    p.terminate()
                    p.wait(30)
    result: dict[str, Any] = {"minutes": minutes, "rotate_minutes": rotate_minutes, "daemons": {}}
    print(f"{minutes:g} min, files rotated every {rotate_minutes:g} min; RSS (MB) first -> last, slope MB/min")
    for name, r in rows.items():
        xs, ys = [x / 60.0 for x, _ in r], [y for _, y in r]
        fig = {"rss_first_mb": ys[0], "rss_last_mb": ys[-1], "slope_mb_per_min": slope(xs, ys)}
        result["daemons"][name] = fig
        print(f"  {name:40s} {ys[0]:6.2f} -> {ys[-1]:6.2f}  {fig['slope_mb_per_min']:+.3f}")
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", required=True, type=Path, help="another limbd checkout (a git worktree)")
    ap.add_argument("--minutes", type=float, default=9.0)
    ap.add_argument("--rotate-minutes", type=float, default=1.0)
    ap.add_argument("--json", metavar="OUT.json")
    args = ap.parse_args(argv)
    if not (args.against / "limbd" / "__main__.py").exists():
        raise SystemExit(f"bench_memory_ab: {args.against} is not a limbd checkout (no limbd/__main__.py)")
    write_json(args.json, run(args.against.resolve(), args.minutes, args.rotate_minutes))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
