"""The daemon on a Pi-class host: ``limbd run`` under a CPU quota of 1/4, 1/8 and 1/16 of a core,
recording on and off side by side.

    python bench/bench_small_host.py [--seconds 30] [--fractions 4,8,16] [--quota-ms 1] [--baseline DIR]
                                     [--compiled] [--json OUT.json]

Why a quota: the waist computer is 3–8× slower than this VM's core, and what matters there is
whether a burst of work (the recorder's flush, once a second) delays a pose. A cgroup's CFS
bandwidth limit (``quota`` µs of CPU per ``period`` µs, for all the group's threads together)
gives the daemon exactly that little CPU: ``--quota-ms 1`` and 1/8 of a core is 1 ms of CPU per
8 ms period, as issue 25 measured. cgroup v1 (``cpu.cfs_quota_us``, ``cpu.cfs_period_us``) or v2
(``cpu.max``), whichever this machine mounts; it needs root.

Per case, three processes, only the daemon inside the quota:

1. ``limbd sim --scenario straight --link LINK`` (the emulated Xbus Master, outside the quota: a
   real device does not share the waist host's CPU);
2. ``python -m limbd run --port LINK --listen tcp/127.0.0.1:PORT [--record-dir D | --no-record]``,
   moved into the cgroup before it execs (so its imports and bring-up are paced too);
3. two plain-zenoh subscribers outside (``bench_latency``'s ``--role sub``): every pose, noting
   its arrival on ``CLOCK_MONOTONIC``, and the 1 Hz status (the daemon's ``lost_samples``).

Printed per case: the pose rate over the measured window (in the poses' own sample time, against
the device's 100 Hz), poses missing at the subscriber, the daemon's lost samples, and the jitter
p50/p99/max: each pose's arrival minus its sample time (``stamp_ns``), less the smallest such
difference of the case (the best case), so the constant offset between the clocks cancels. The
first ``--warmup`` seconds after the device is up (alignment, first joint solve) are not measured.
Also the daemon's CPU (% of one core, from ``/proc``) and the group's throttled periods (``nr_throttled``
of ``cpu.stat``): how much of the quota the daemon used, and how often it ran out. ``--baseline DIR``
adds, per quota, the daemon of another source tree (e.g. ``git archive`` of an older commit) with
recording on, in the same run: the A/B of a change, under the same load. ``--compiled``: the
target is judged on limbd as ``pip install .`` installs it on the waist host (the hot path
compiled by mypyc: ``setup.py``; the wheel built once from this checkout), not on the checkout's
pure Python.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import select
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import REPO, compiled_limbd, free_port, machine_info, machine_line, percentile, proc_cpu_s, write_json
from bench_latency import _read_rows, _spawn_sub, _stop

RATE_HZ = 100.0
#: issue 25's target at 1/8 of a core with recording on
TARGET = {"fraction": 8, "rate": 0.99, "p99_ms": 10.0, "lost": 0}


class CpuQuota:
    """A cgroup of its own with a CFS bandwidth limit: ``quota_us`` of CPU per ``period_us``
    (``None``: no limit), and ``weight`` times a default group's CPU weight.

    v2 when ``/sys/fs/cgroup`` is a unified hierarchy with the cpu controller, else v1's cpu
    controller; removed again by :meth:`close` (once its processes have ended). The weight only
    decides who runs first when the machine is busy; it never lifts the quota.
    """

    def __init__(self, name: str, quota_us: int | None, period_us: int, weight: float = 1.0) -> None:
        v2 = Path("/sys/fs/cgroup/cgroup.controllers")
        if v2.exists() and "cpu" in v2.read_text().split():
            self.dir = Path("/sys/fs/cgroup") / name
            self.dir.mkdir()
            (self.dir / "cpu.max").write_text(f"{quota_us or 'max'} {period_us}\n")
            (self.dir / "cpu.weight").write_text(f"{min(10_000, max(1, round(100 * weight)))}\n")
        else:
            root = Path("/sys/fs/cgroup/cpu")
            if not (root / "cpu.cfs_quota_us").exists():
                raise SystemExit("bench_small_host: no cgroup cpu controller (v1 or v2) is mounted")
            self.dir = root / name
            self.dir.mkdir()
            (self.dir / "cpu.cfs_period_us").write_text(f"{period_us}\n")
            (self.dir / "cpu.cfs_quota_us").write_text(f"{quota_us or -1}\n")
            (self.dir / "cpu.shares").write_text(f"{max(2, round(1024 * weight))}\n")
        self.procs = self.dir / "cgroup.procs"

    def enter(self) -> None:
        """Move the calling process into the group (a ``preexec_fn``: runs in the child, before exec)."""
        self.procs.write_text(f"{os.getpid()}\n")

    def add(self, pid: int) -> None:
        """Move a running process (all its threads) into the group."""
        self.procs.write_text(f"{pid}\n")

    def throttled(self) -> int:
        """How many periods the group ran out of quota (``nr_throttled`` of ``cpu.stat``)."""
        for line in (self.dir / "cpu.stat").read_text().splitlines():
            key, _, value = line.partition(" ")
            if key == "nr_throttled":
                return int(value)
        return 0

    def close(self) -> None:
        for _ in range(50):  # the daemon's exit is reaped by now; the kernel may take a moment
            try:
                self.dir.rmdir()
                return
            except OSError:
                time.sleep(0.1)


def _wait_for_line(path: Path, needle: str, proc: subprocess.Popen[Any], timeout: float) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if needle in path.read_text(errors="replace"):
            return
        if proc.poll() is not None:
            break
        time.sleep(0.1)
    raise SystemExit(f"bench_small_host: no {needle!r} from {proc.args}: {path.read_text()[-2000:]}")


def _start_sim(tmp: Path, link: Path) -> subprocess.Popen[str]:
    sim = subprocess.Popen([sys.executable, "-m", "limbd", "sim", "--scenario", "straight", "--link", str(link)],
                           stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=_env())
    assert sim.stdout is not None
    r, _, _ = select.select([sim.stdout], [], [], 60)
    if not r or not sim.stdout.readline().strip():
        raise SystemExit("bench_small_host: limbd sim printed no pty path")
    return sim


def _env(tree: Path | None = None) -> dict[str, str]:
    """The children's environment; ``tree``: the limbd source tree the daemon runs from."""
    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = str(tree)
    else:
        env.setdefault("PYTHONPATH", str(REPO))
    return env


def measure(tmp: Path, fraction: int, record: bool, seconds: float, warmup: float, quota_us: int,
            tree: Path | None = None, weight: float = 1.0) -> dict[str, Any]:
    """One case: sim outside, daemon (of ``tree``, default this checkout) inside a 1/``fraction``
    quota, subscribers outside."""
    case = tmp / f"{fraction}-{'rec' if record else 'norec'}{'-' + tree.name if tree else ''}"
    case.mkdir()
    link, endpoint = case / "xbus", f"tcp/127.0.0.1:{free_port()}"
    quota = CpuQuota(f"limbd-small-host-{os.getpid()}-{case.name}", quota_us, quota_us * fraction, weight)
    outside = CpuQuota(f"limbd-small-host-{os.getpid()}-{case.name}-outside", None, 100_000, weight)
    sim = daemon = poses = status = None
    err = case / "daemon.err"
    try:
        sim = _start_sim(case, link)
        poses = _spawn_sub(endpoint, "limbd/**/pose", seconds + warmup + 600, case / "poses.txt")
        status = _spawn_sub(endpoint, "limbd/**/status", seconds + warmup + 600, case / "status.txt")
        for p in (sim, poses, status):
            outside.add(p.pid)
        where = ["--record-dir", str(case / "rec")] if record else ["--no-record"]
        with open(err, "w") as ef:
            daemon = subprocess.Popen([sys.executable, "-m", "limbd", "run", "--port", str(link), "--listen", endpoint,
                                       *where], stdout=subprocess.DEVNULL, stderr=ef, env=_env(tree),
                                      preexec_fn=quota.enter,
                                      cwd=str(tree or REPO))  # -m puts the cwd first: run the tree asked for
        _wait_for_line(err, "device up on", daemon, 120 + 10 * fraction)
        throttled0, cpu0, t0 = quota.throttled(), proc_cpu_s(daemon.pid), time.monotonic()
        time.sleep(warmup + seconds)  # the bench paces the run; what is measured waits on nothing
        throttled = quota.throttled() - throttled0
        cpu_pct = 100 * (proc_cpu_s(daemon.pid) - cpu0) / (time.monotonic() - t0)
    finally:
        _stop(daemon)
        for p in (poses, status):
            _stop(p, sig_first=False)
        _stop(sim)
        quota.close()
        outside.close()
    res = analyse(_read_rows(case / "poses.txt"), _read_rows(case / "status.txt"), warmup)
    res.update({"fraction": fraction, "record": record, "tree": str(tree) if tree else None,
                "throttled_periods": throttled, "cpu_pct": round(cpu_pct, 2),
                "period_ms": quota_us * fraction / 1000})
    return res


def analyse(pose_rows: list[tuple[int, bytes]], status_rows: list[tuple[int, bytes]], warmup: float) -> dict[str, Any]:
    """Rate, missing poses and jitter of the poses after ``warmup`` s of sample time."""
    poses = [(recv, json.loads(p)) for recv, p in pose_rows]
    if not poses:
        return {"n": 0}
    t0 = poses[0][1]["t"] + warmup
    kept = [(recv, p) for recv, p in poses if p["t"] >= t0]
    if len(kept) < 2:
        return {"n": len(kept)}
    ts = [p["t"] for _, p in kept]
    span = ts[-1] - ts[0]
    expected = round(span * RATE_HZ) + 1
    delay = [recv - p["stamp_ns"] for recv, p in kept]
    best = min(delay)
    jitter = sorted((d - best) / 1e6 for d in delay)
    statuses = [json.loads(s) for _, s in status_rows]
    lost = max((int(s.get("lost_samples") or 0) for s in statuses), default=None)
    return {"n": len(kept), "expected": expected, "span_s": round(span, 2),
            "rate_hz": round((len(kept) - 1) / span, 2) if span else None,
            "rate_share": round(len(kept) / expected, 4), "missing": expected - len(kept), "lost_samples": lost,
            "p50": round(percentile(jitter, 50), 2), "p99": round(percentile(jitter, 99), 2),
            "max": round(jitter[-1], 2)}


def _cell(r: dict[str, Any]) -> str:
    if not r.get("n"):
        return "no poses"
    return (f"{r['rate_hz']:6.2f} Hz {100 * r['rate_share']:6.2f} % miss {r['missing']:3d} lost "
            f"{r['lost_samples']!s:>3s}  {r['p50']:6.2f} {r['p99']:7.2f} {r['max']:7.2f}  "
            f"cpu {r['cpu_pct']:.2f} % thr {r['throttled_periods']}")


def met(results: list[dict[str, Any]]) -> bool | None:
    for r in results:
        if r["fraction"] == TARGET["fraction"] and r["record"] and r.get("main") and r.get("n"):
            return bool(r["rate_share"] >= TARGET["rate"] and r["p99"] <= TARGET["p99_ms"]
                        and r["missing"] == 0 and (r["lost_samples"] or 0) == TARGET["lost"])
    return None


def _label(r: dict[str, Any]) -> str:
    return ("on" if r["record"] else "off") + (f" ({r['tree']})" if r.get("tree") else "")


def run(seconds: float, fractions: list[int], quota_ms: float, warmup: float, baselines: list[Path] | None = None,
        weight: float = 1.0, main_tree: Path | None = None) -> dict[str, Any]:
    """Every case; ``main_tree``: the limbd the target is judged on (default: this checkout)."""
    print(machine_line())
    if os.geteuid() != 0:
        raise SystemExit("bench_small_host: a cgroup CPU quota needs root")
    quota_us = round(quota_ms * 1000)
    results: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="limbd-bench-small-host-") as t:
        cases = [(True, main_tree, True), (False, main_tree, True), *((True, b, False) for b in baselines or [])]
        for fraction in fractions:
            for record, tree, main in cases:
                r = measure(Path(t), fraction, record, seconds, warmup, quota_us, tree, weight)
                r["main"] = main
                results.append(r)
                print(f"  1/{fraction:<2d} of a core ({quota_ms:g} ms per {r['period_ms']:g} ms), recording "
                      f"{_label(r)}: {_cell(r)}", flush=True)
    print(f"\n{seconds:g} s measured per case after {warmup:g} s; jitter = arrival - sample time - best case (ms); "
          f"load average now {os.getloadavg()[0]:.2f}")
    print("| CPU quota | recording | pose rate | lost samples (daemon) / poses missing | jitter p50 / p99 / max "
          "| daemon CPU | throttled periods |")
    print("|---|---|---|---|---|---|---|")
    for r in results:
        if r.get("n"):
            print(f"| 1/{r['fraction']} of a core | {_label(r)} | {r['rate_hz']:.2f} Hz "
                  f"({100 * r['rate_share']:.2f} %) | {r['lost_samples']} / {r['missing']} | "
                  f"{r['p50']:.2f} / {r['p99']:.2f} / {r['max']:.2f} ms | {r['cpu_pct']:.2f} % | "
                  f"{r['throttled_periods']} |")
    verdict = met(results)
    if verdict is not None:
        print(f"target (1/8 of a core, recording on: no sample lost, poses >= 99 %, p99 <= 10 ms): "
              f"{'met' if verdict else 'MISSED'}")
    return {"bench": "small_host", "machine": machine_info(), "seconds": seconds, "warmup": warmup, "weight": weight,
            "quota_ms": quota_ms, "results": results, "met": verdict}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="measured seconds per case")
    ap.add_argument("--warmup", type=float, default=5.0, help="seconds after bring-up not measured")
    ap.add_argument("--fractions", default="4,8,16", help="1/N of a core, comma-separated N")
    ap.add_argument("--quota-ms", type=float, default=1.0, help="CPU per period; the period is N times it")
    ap.add_argument("--baseline", metavar="DIR", type=Path, action="append",
                    help="also run the daemon of this limbd source tree (recording on), for an A/B in one run; "
                         "repeatable")
    ap.add_argument("--weight", type=float, default=10.0,
                    help="CPU weight of the bench's groups, in default groups (the daemon's and the one of the "
                         "emulator and subscribers): other tenants of a shared machine disturb less")
    ap.add_argument("--compiled", action="store_true",
                    help="judge limbd as `pip install .` installs it (the hot path compiled; the wheel built once "
                         "from this checkout), not the checkout's pure Python (--baseline CHECKOUT adds that)")
    ap.add_argument("--json", metavar="OUT.json")
    args = ap.parse_args(argv)
    fractions = [int(x) for x in args.fractions.split(",") if x.strip()]
    main_tree = None
    if args.compiled:
        from bench_process import cache_dir

        main_tree = compiled_limbd(cache_dir())
    write_json(args.json, run(args.seconds, fractions, args.quota_ms, args.warmup, args.baseline, args.weight,
                              main_tree))
    return 0


if __name__ == "__main__":
    with contextlib.suppress(KeyboardInterrupt):
        raise SystemExit(main())
