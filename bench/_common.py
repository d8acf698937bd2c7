"""Helpers shared by limbd's own benchmarks (pipeline, process, latency, daemon resources).

Why a shared module: every bench must (a) measure limbd and a peer in the same run so that the
ratio, not this noisy shared 2-core machine, is the result, (b) say how loaded the machine was,
and (c) hand its figures to ``run_all.py`` as JSON. Keeping those three habits in one place
keeps the benches comparable.
"""

from __future__ import annotations

import json
import math
import os
import socket
import statistics
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

BENCH_DIR = Path(__file__).resolve().parent
REPO = BENCH_DIR.parent
SEGMENTS = ("thigh", "shank", "foot")
#: A monotonic-ish sanity bound so that no bench loop can run away.
CLK_TCK = os.sysconf("SC_CLK_TCK")


def free_port() -> int:
    """A free TCP port on loopback (the zenoh endpoints of a bench never collide with a peer's)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def loadavg() -> tuple[float, float, float]:
    """1/5/15-minute load averages: a p99 on a machine with load > cores is not an idle figure."""
    return os.getloadavg()


def machine_line() -> str:
    """One line naming the conditions (Python, cores, load) printed at the top of every bench."""
    la = loadavg()
    n = os.cpu_count() or 1
    idle = "idle" if la[0] < 0.5 * n else "NOT idle"
    return (f"python {sys.version.split()[0]}, {n} cores, load average {la[0]:.2f} {la[1]:.2f} {la[2]:.2f} "
            f"({idle}: 1-min load {'<' if idle == 'idle' else '>='} {0.5 * n:g})")


def machine_info() -> dict[str, Any]:
    la = loadavg()
    n = os.cpu_count() or 1
    return {"python": sys.version.split()[0], "cores": n, "loadavg": [round(x, 2) for x in la],
            "idle": la[0] < 0.5 * n}


def median(xs: Sequence[float]) -> float:
    return float(statistics.median(xs)) if xs else float("nan")


def percentile(sorted_xs: Sequence[float], p: float) -> float:
    """Nearest-rank percentile of an already sorted list (no interpolation: a p99 is a real sample)."""
    if not sorted_xs:
        return float("nan")
    k = max(0, min(len(sorted_xs) - 1, math.ceil(p / 100.0 * len(sorted_xs)) - 1))
    return float(sorted_xs[k])


def write_json(path: str | None, result: dict[str, Any]) -> None:
    """The machine-readable result ``run_all.py`` collects (``--json PATH`` of every bench)."""
    if path:
        Path(path).write_text(json.dumps(result, indent=2) + "\n")


# -- input data -----------------------------------------------------------------------------

def mtb_bytes(rec: Any) -> list[bytes]:
    """A ``SimRecording`` as the frames a 3-MTx Xbus Master sends: [Configuration, MTData, ...].

    Calibrated float acc/gyr/mag (the daemon's default output, 115-byte MTData frames), built by
    ``limbd.sim.mtb`` so the bench exercises exactly the bytes the real protocol path sees.
    """
    from limbd.sim.mtb import mtb_frames

    return mtb_frames(rec)


def long_plan(seconds: float, seed: int = 0) -> Any:
    """A walk of at least ``seconds``: rectangle laps with stops and speed changes, no stairs.

    Why not 10 x ``mixed`` glued together: at each seam the sensors would jump in orientation
    and heading, which is no session a person records. One long ``Plan`` is one continuous walk
    (closed laps, so it stays near the origin); stairs are left out because flights are placed
    in space and repeated laps would walk through them.
    """
    import numpy as np

    from limbd.sim.gait import Move, Plan

    rng = np.random.default_rng([seed, 1])
    moves: list[Move] = [Move(length_m=0.65)]
    total = 6.0 + 2.0 + 1.2
    lap = 0
    while total < seconds:
        length, cycle = ((1.3, 1.2), (0.95, 1.35), (1.4, 1.08))[lap % 3]
        for side in (5, 2, 5, 2):
            for _ in range(side):
                j = float(np.clip(1 + 0.02 * rng.standard_normal(), 0.96, 1.04))
                moves.append(Move(length_m=length * j, cycle_s=cycle * j))
                total += cycle * j
            for _ in range(2):
                moves.append(Move(length_m=0.9, turn_deg=-45.0, cycle_s=1.2))
                total += 1.2
        moves[-1] = Move(length_m=0.9, turn_deg=-45.0, cycle_s=1.2, rest_s=3.0)
        total += 3.0
        lap += 1
    moves.append(Move(length_m=0.65))
    return Plan(moves=tuple(moves), initial_rest_s=6.0, final_rest_s=2.0)


def write_long_mtb(path: Path, seconds: float, seed: int = 0) -> dict[str, Any]:
    """Write a ≥ ``seconds`` 3-sensor calibrated session as ``.mtb``; returns its description.

    Cached by name in the target directory (the 10-minute one takes ~30 s to synthesise).
    """
    from limbd.sim.gait import generate

    meta_path = path.with_suffix(".json")
    if path.exists() and meta_path.exists():
        meta = json.loads(meta_path.read_text())
        if meta.get("seconds_asked") == seconds and meta.get("seed") == seed:
            return dict(meta)
    rec = generate(long_plan(seconds, seed), seed=seed)
    frames = mtb_bytes(rec)
    data = b"".join(frames)
    path.write_bytes(data)
    meta = {"seconds_asked": seconds, "seed": seed, "duration_s": round(float(rec.t[-1]), 2),
            "frames": len(frames) - 1, "bytes": len(data), "strides": len(rec.truth.strides)}
    meta_path.write_text(json.dumps(meta))
    return meta


# -- /proc ------------------------------------------------------------------------------------

def _stat_cpu_s(text: str) -> float:
    """utime + stime in seconds from the text of a ``stat`` file (stat(5): fields 14, 15, after
    the name in parentheses, which may itself hold spaces)."""
    fields = text[text.rindex(")") + 2:].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def proc_cpu_s(pid: int) -> float:
    """utime + stime of ``pid`` in seconds (all its threads), from ``/proc/PID/stat``."""
    with open(f"/proc/{pid}/stat") as f:
        return _stat_cpu_s(f.read())


def proc_rss_mb(pid: int) -> float:
    """VmRSS of ``pid`` in MB (10^6 bytes), from ``/proc/PID/status``."""
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024 / 1e6
    return float("nan")


def proc_threads(pid: int) -> dict[int, tuple[str, float, int]]:
    """Per thread of ``pid``: ``tid -> (name, utime + stime s, context switches)`` from
    ``/proc/PID/task`` (switches = voluntary + involuntary: how often the thread slept or was
    preempted, i.e. its wake-ups). Threads that end while being read are left out."""
    out: dict[int, tuple[str, float, int]] = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tids:
        base = f"/proc/{pid}/task/{tid}"
        try:
            with open(f"{base}/stat") as f:
                text = f.read()
            with open(f"{base}/status") as f:
                switches = sum(int(line.split()[1]) for line in f if "ctxt_switches" in line)
        except OSError:
            continue
        name = text[text.index("(") + 1:text.rindex(")")]
        out[int(tid)] = (name, _stat_cpu_s(text), switches)
    return out


def slope(xs: Sequence[float], ys: Sequence[float]) -> float:
    """Least-squares slope dy/dx (no numpy needed)."""
    n = len(xs)
    if n < 2:
        return float("nan")
    mx, my = sum(xs) / n, sum(ys) / n
    sxx = sum((x - mx) ** 2 for x in xs)
    if sxx == 0:
        return float("nan")
    return sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / sxx


def timed_subprocess(cmd: list[str], work: Path, who: str, pythonpath: Path | None = None) -> tuple[float, float]:
    """(wall s, CPU s of the child alone: user + sys from ``wait4``) of one subprocess run in
    ``work`` (stderr kept in ``work/stderr.txt``); exits with the child's last stderr on failure.
    ``pythonpath``: where the child imports limbd from (default: ``$PYTHONPATH``, else the checkout)."""
    import subprocess
    import time

    env = dict(os.environ)
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)
    env.setdefault("PYTHONPATH", str(REPO))
    err = work / "stderr.txt"
    t0 = time.perf_counter()
    with open(err, "wb") as ef:
        p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=ef, env=env, cwd=str(work))
    try:
        _pid, status, ru = os.wait4(p.pid, 0)  # wait4: the child's own rusage, not all children's
    finally:
        p.returncode = 0  # reaped here; keep Popen from waiting again
    wall = time.perf_counter() - t0
    rc = os.waitstatus_to_exitcode(status)
    if rc != 0:
        raise SystemExit(f"{who}: {' '.join(cmd)} exited {rc}: {err.read_text()[-2000:]}")
    return wall, ru.ru_utime + ru.ru_stime


def copy_build_sources(dst: Path) -> Path:
    """A copy of what a wheel of limbd is built from (``hot_path.BUILD_SOURCES``) in ``dst`` (made
    here), without bytecode caches or compiled modules: what ``pip install .`` of a clean checkout
    sees."""
    import shutil

    from limbd.hot_path import BUILD_SOURCES

    dst.mkdir()
    for name in BUILD_SOURCES:
        src = REPO / name
        if src.is_dir():
            shutil.copytree(src, dst / name, ignore=shutil.ignore_patterns("__pycache__", "*.so"))
        else:
            shutil.copy2(src, dst / name)
    return dst


def compiled_limbd(cache: Path) -> Path:
    """limbd as ``pip install .`` installs it (the hot path compiled by mypyc, ``setup.py``), for
    a bench to run beside the checkout's pure Python: the wheel built from this checkout and
    unpacked under ``cache``, reused while the sources are the same. Exits saying so when the
    build comes out pure (no C compiler)."""
    import hashlib
    import shutil
    import subprocess
    import zipfile

    from limbd.hot_path import BUILD_SOURCES

    digest = hashlib.sha256()
    for name in BUILD_SOURCES:
        src = REPO / name
        files = [f for f in sorted(src.rglob("*")) if f.is_file() and "__pycache__" not in f.parts
                 and f.suffix != ".so"] if src.is_dir() else [src]
        for f in files:  # every file, not only the .py: the protocol's schemas go into the wheel too
            digest.update(str(f.relative_to(REPO)).encode() + f.read_bytes())
    tree = cache / f"compiled-{digest.hexdigest()[:12]}"
    if (tree / "limbd").is_dir() and list(_wheel_dir(tree).glob("limbd-*.whl")):
        return tree
    build = cache / "compiled-build"
    shutil.rmtree(build, ignore_errors=True)
    build.mkdir(parents=True)
    copy_build_sources(build / "src")
    print("building the compiled hot path (pip wheel; about a minute) ...", file=sys.stderr)
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", str(build / "src"), "--no-deps", "-q", "-w",
                        str(build / "dist")], capture_output=True, text=True)
    wheels = list((build / "dist").glob("limbd-*.whl"))
    if r.returncode != 0 or not wheels:
        raise SystemExit(f"compiled_limbd: pip wheel failed: {r.stderr[-2000:]}")
    with zipfile.ZipFile(wheels[0]) as z:
        if not any(n.endswith(".so") for n in z.namelist()):
            raise SystemExit("compiled_limbd: the wheel came out pure Python (no C compiler?): " + r.stderr[-500:])
        z.extractall(tree)
    _wheel_dir(tree).mkdir(exist_ok=True)
    shutil.copy2(wheels[0], _wheel_dir(tree) / wheels[0].name)  # for installed_limbd
    shutil.rmtree(build, ignore_errors=True)
    return tree


def _wheel_dir(tree: Path) -> Path:
    """Where the wheel that ``tree`` was unpacked from is kept (beside it, not on its path)."""
    return tree.with_name(tree.name + "-wheel")


def installed_limbd(cache: Path) -> Path:
    """The interpreter of a fresh venv with limbd installed as a user installs it: the compiled
    wheel of :func:`compiled_limbd` and its runtime dependencies only (no test or dev packages,
    no editable-install finder), made once under ``cache`` for these sources; its ``bin/python``.
    Why: start-up is the user's install's, and the development venv adds to every interpreter's
    start (the editable install's import hook, packages only the tests need)."""
    import shutil
    import subprocess

    tree = compiled_limbd(cache)
    venv = cache / tree.name.replace("compiled-", "installed-")
    python = venv / "bin" / "python"
    if python.exists() and (venv / "ok").exists():
        return python
    shutil.rmtree(venv, ignore_errors=True)
    wheel = next(_wheel_dir(tree).glob("limbd-*.whl"))
    print(f"installing {wheel.name} into a fresh venv (its runtime dependencies; a minute or two) ...",
          file=sys.stderr)
    for cmd in ([sys.executable, "-m", "venv", str(venv)], [str(python), "-m", "pip", "install", "-q", str(wheel)]):
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            raise SystemExit(f"installed_limbd: {' '.join(cmd)} failed: {r.stderr[-2000:]}")
    (venv / "ok").write_text("")
    return python
