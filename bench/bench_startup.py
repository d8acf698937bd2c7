"""Start-up: the CPU of ``limbd process``, ``info``, ``report`` and ``decode`` on a small input,
before the first byte of the input is read and for the whole command, beside the bare
interpreter (``python -c pass``) in the same run.

    python bench/bench_startup.py [--runs 5] [--seconds 2] [--compiled] [--baseline DIR] [--bytecode as-is]
                                  [--json OUT.json]

Why: a study re-processed file by file, or ``limbd info`` over a folder of sessions, pays the
start-up once per file; on the waist host's slow core it is most of what a short command costs.
Each verb's input is the first ``--seconds`` of ``fixtures/straight.mtb`` (its Configuration and
the MTData after it: 3 MTx at 100 Hz), so the work itself is small and what is measured is the
start-up: the interpreter, the imports the verb needs, reading the config. ``info`` and
``report`` read the same samples as a recording (made once with ``limbd process --out``,
untimed). Two figures a verb, each the median of ``--runs``:

* *before the first byte*, issue 25's start-up: the verb run through ``startup_probe.py``, which
  records ``time.process_time()`` (the whole process's CPU since exec) when the input file is
  first opened, and which heavy libraries were imported by then;
* *whole*: the child's own user + sys CPU (``wait4``) of ``python -m limbd VERB``, exit included.

Floors: ``import numpy`` (what ``process`` needs for the estimator, with one BLAS thread as the
CLI sets it) and ``import matplotlib.pyplot`` (what ``report`` draws its figures with); their
"before" figure is the CPU at the end of the import.
``--compiled``: each verb also run from limbd as ``pip install .`` installs it (the hot path
compiled by mypyc: ``bench/_common.compiled_limbd`` builds the wheel from this checkout once),
in the same rounds: what a user's install starts in; the checkout's pure Python is what a host
without a C compiler gets. ``--baseline DIR``: each verb also run from another limbd source tree
(``PYTHONPATH=DIR``), in the same rounds: the before/after of a change under the same load.
``--bytecode``: ``cached`` (default) runs every child with a bytecode cache in the bench's temp
folder (``PYTHONPYCACHEPREFIX``, filled by one untimed round first), as an installed limbd runs
(pip writes the ``.pyc`` files at install); ``as-is`` keeps this environment's setting, where
``PYTHONDONTWRITEBYTECODE=1`` makes every run compile limbd's own modules from source again.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Any, NamedTuple

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import (
    REPO,
    compiled_limbd,
    installed_limbd,
    machine_info,
    machine_line,
    median,
    timed_subprocess,
    write_json,
)

TARGET_S = 0.15
SOURCE = REPO / "fixtures" / "straight.mtb"


def small_input(dst: Path, seconds: float) -> Path:
    """The first ``seconds`` of the fixture: its frames up to the ``seconds * rate``-th MTData."""
    from limbd.xbus.frame import Frame, FrameReader
    from limbd.xbus.mid import MID

    frames = [f for f in FrameReader(patient=True).feed(SOURCE.read_bytes()) if isinstance(f, Frame)]
    out, samples = [], 0
    for f in frames:
        out.append(f.to_bytes())
        samples += f.mid == MID.MTData
        if samples >= seconds * 100:
            break
    dst.write_bytes(b"".join(out))
    return dst


PROBE = Path(__file__).resolve().parent / "startup_probe.py"
#: a floor's "before the first byte": the CPU when its import is done (``sys.argv[1]``: the result file)
_AT_END = "; import json, sys, time; open(sys.argv[1], 'w').write(json.dumps({'cpu_s': time.process_time()}))"
_ONE_BLAS = "from limbd.host.blas_threads import use_one_blas_thread; use_one_blas_thread(); "


def verbs(tmp: Path, mtb: Path, mcap: Path) -> dict[str, tuple[Path | None, list[str]]]:
    """Each measured command: (its input file, the arguments after ``python -m limbd``); a floor
    (``python -c ...``): (None, the arguments after ``python``)."""
    return {
        "python -c pass": (None, ["-c", "pass"]),
        "python -c 'import numpy'": (None, ["-c", _ONE_BLAS + "import numpy"]),
        "python -c 'import matplotlib.pyplot'": (None, ["-c", _ONE_BLAS + "import matplotlib.pyplot"]),
        "process": (mtb, ["process", str(mtb)]),
        "info": (mcap, ["info", str(mcap)]),
        "report": (mcap, ["report", str(mcap), "--out", str(tmp / "r.html")]),
        "decode": (mtb, ["decode", str(mtb), "--summary"]),
    }


class Build(NamedTuple):
    """Where a command runs: the interpreter, and the limbd it imports (``pythonpath``: ``None``,
    this checkout; a tree, that tree first on the path; ``""``, the interpreter's own install)."""

    python: str
    pythonpath: Path | str | None = None


CHECKOUT = Build(sys.executable)


def _child(args: list[str], work: Path, build: Build) -> float:
    """The child's CPU s, run as ``build`` says."""
    if build.pythonpath is None:
        return timed_subprocess([build.python, *args], work, "bench_startup")[1]
    saved = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = str(build.pythonpath)  # timed_subprocess passes the environment on
    try:
        return timed_subprocess([build.python, *args], work, "bench_startup")[1]
    finally:
        if saved is None:
            del os.environ["PYTHONPATH"]
        else:
            os.environ["PYTHONPATH"] = saved


def measure(cmd: tuple[Path | None, list[str]], work: Path, tree: Build) -> tuple[float, float, list[str]]:
    """(CPU s before the first byte of the input is read, CPU s of the whole command, the watched
    libraries imported by the first read) of one command, each from its own run."""
    src, args = cmd
    result = work / "probe.json"
    result.unlink(missing_ok=True)
    if src is None:  # a floor: its whole run, then its CPU at the end of the import
        whole = _child(args, work, tree)
        _child([args[0], args[1] + _AT_END, str(result)], work, tree)
    else:
        whole = _child(["-m", "limbd", *args], work, tree)
        _child([str(PROBE), str(result), str(src), *args], work, tree)
    if not result.exists():
        raise SystemExit(f"bench_startup: {' '.join(args)} never opened {src}")
    probe = json.loads(result.read_text())
    return probe["cpu_s"], whole, probe.get("loaded", [])


def _bytecode_env(mode: str, tmp: Path) -> None:
    """``cached``: every child writes and reads its ``.pyc`` files under ``tmp`` (an installed
    limbd has them); ``as-is``: the environment as it is."""
    if mode == "cached":
        os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
        os.environ["PYTHONPYCACHEPREFIX"] = str(tmp / "pycache")


def run(runs: int, seconds: float, extra: dict[str, Build] | None = None, bytecode: str = "cached") -> dict[str, Any]:
    """Every command ``runs`` times from this checkout, and each verb also as every build of
    ``extra`` says (the floors too where its interpreter is another), interleaved in the same rounds."""
    print(machine_line())
    extra = extra or {}
    saved_env = dict(os.environ)
    with tempfile.TemporaryDirectory(prefix="limbd-bench-startup-") as t:
        tmp = Path(t)
        _bytecode_env(bytecode, tmp)
        try:
            mtb = small_input(tmp / "small.mtb", seconds)
            size = mtb.stat().st_size
            mcap = tmp / "small.mcap"
            timed_subprocess([sys.executable, "-m", "limbd", "process", str(mtb), "--out", str(mcap)], tmp,
                             "bench_startup")
            cmds = verbs(tmp, mtb, mcap)
            trees: dict[str, Build] = {"checkout": CHECKOUT, **extra}
            first = {tn: {k: [] for k in cmds if b.python != CHECKOUT.python or not k.startswith("python")
                          or tn == "checkout"} for tn, b in trees.items()}
            for name, cmd in cmds.items():  # untimed: fills the bytecode cache (and the page cache)
                for tn, tree in trees.items():
                    if name in first[tn]:
                        measure(cmd, tmp, tree)
            whole = {tn: {k: [] for k in first[tn]} for tn in trees}
            loaded: dict[str, dict[str, list[str]]] = {tn: {} for tn in trees}
            for _ in range(runs):  # interleaved: a busy minute of the machine weighs on every verb alike
                for name, cmd in cmds.items():
                    for tn, tree in trees.items():
                        if name in first[tn]:
                            f, w, loaded[tn][name] = measure(cmd, tmp, tree)
                            first[tn][name].append(f)
                            whole[tn][name].append(w)
        finally:
            os.environ.clear()
            os.environ.update(saved_env)
    bare = median(whole["checkout"]["python -c pass"])
    builds = "".join(f"; {tn}: {b.python}" + (f" with {b.pythonpath}" if b.pythonpath else "")
                     for tn, b in extra.items())
    print(f"first {seconds:g} s of {SOURCE.name} ({size} B); CPU s of the child, median of {runs}; bytecode {bytecode}"
          + builds)
    print("| command | CPU s before the first byte | target ≤ 0.15 s | whole CPU s | whole min | whole − bare |"
          + "".join(f" {tn}: before the first byte | {tn}: whole |" for tn in extra))
    print("|---|---|---|---|---|---|" + "---|---|" * len(extra))
    rows = {}
    for name in cmds:
        f_med, w_med = median(first["checkout"][name]), median(whole["checkout"][name])
        met = "" if name.startswith("python") else ("yes" if f_med <= TARGET_S else "**no**")
        more = "".join(f" {median(first[tn][name]):.3f} | {median(whole[tn][name]):.3f} |" if name in first[tn]
                       else " | |" for tn in extra)
        print(f"| `{name}` | {f_med:.3f} | {met} | {w_med:.3f} | {min(whole['checkout'][name]):.3f} | "
              f"{w_med - bare:+.3f} |{more}")
        rows[name] = {
            "first_read_cpu_s_median": round(f_med, 4),
            "first_read_runs": [round(x, 4) for x in first["checkout"][name]],
            "cpu_s_median": round(w_med, 4), "cpu_s_min": round(min(whole["checkout"][name]), 4),
            "runs": [round(x, 4) for x in whole["checkout"][name]],
            **({"loaded_at_first_read": loaded["checkout"][name]} if not name.startswith("python") else {}),
            **{f"{tn}_first_read_cpu_s_median": round(median(first[tn][name]), 4) for tn in extra if name in first[tn]},
            **{f"{tn}_cpu_s_median": round(median(whole[tn][name]), 4) for tn in extra if name in first[tn]},
            **{f"{tn}_loaded_at_first_read": loaded[tn][name] for tn in extra if name in first[tn]},
        }
    print("imported when the input is first opened:")
    for name in cmds:
        if not name.startswith("python"):
            more = "".join(f"  ({tn}: {', '.join(loaded[tn][name]) or '-'})" for tn in extra)
            print(f"  {name:8s} {', '.join(loaded['checkout'][name]) or '-'}{more}")
    verbs_only = [k for k in rows if not k.startswith("python")]
    return {"bench": "startup", "machine": machine_info(), "seconds": seconds, "runs": runs, "bytecode": bytecode,
            "builds": {tn: {"python": b.python, "pythonpath": str(b.pythonpath)} for tn, b in extra.items()},
            "verbs": rows, "target_s": TARGET_S,
            "met": all(rows[k]["first_read_cpu_s_median"] <= TARGET_S for k in verbs_only),
            "met_whole": all(rows[k]["cpu_s_median"] <= TARGET_S for k in verbs_only),
            **{f"met_{tn}": all(rows[k][f"{tn}_first_read_cpu_s_median"] <= TARGET_S for k in verbs_only)
               for tn in extra}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=2.0, help="seconds of the fixture each verb reads")
    ap.add_argument("--installed", action="store_true",
                    help="also run every command in a fresh venv where the compiled wheel is installed with its "
                         "runtime dependencies only, as a user installs it (made once, cached)")
    ap.add_argument("--compiled", action="store_true",
                    help="also run each verb from limbd as pip install . installs it (the hot path compiled; "
                         "the wheel is built once from this checkout)")
    ap.add_argument("--baseline", metavar="DIR", type=Path, help="also run each verb from this limbd source tree")
    ap.add_argument("--bytecode", choices=("cached", "as-is"), default="cached",
                    help="cached: .pyc files in a cache of the bench's own (default); as-is: this environment's")
    ap.add_argument("--json", metavar="OUT.json")
    args = ap.parse_args(argv)
    from bench_process import cache_dir

    extra: dict[str, Build] = {}
    if args.installed:
        extra["installed"] = Build(str(installed_limbd(cache_dir())), "")
    if args.compiled:
        extra["compiled"] = Build(sys.executable, compiled_limbd(cache_dir()))
    if args.baseline:
        extra["baseline"] = Build(sys.executable, args.baseline)
    write_json(args.json, run(args.runs, args.seconds, extra, args.bytecode))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
