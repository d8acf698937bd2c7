"""Each short verb imports only what it needs (issue 25: start-up ≤ 0.15 s CPU on a small file).

Why a test: one module-level import (a package ``__init__`` that re-exports everything, a helper
module that imports the config) puts numpy, the estimator or matplotlib back under ``limbd
info``, and nothing else would fail: the verb still works, only slower. Each case runs the CLI
for real in a fresh interpreter on a small file, with an audit hook that notes which modules were
imported when the input file is first opened (the issue's start-up ends there) and which by the
end of the verb's work. No timing here: the CPU figures are ``bench/bench_startup.py``'s.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REPO

from limbd.xbus.frame import Frame, FrameReader
from limbd.xbus.mid import MID

RECORDING = REPO / "fixtures" / "recordings" / "limbd-0.1.0-process.mcap"

# Runs ``limbd.cli.main(ARGS)`` with an audit hook on ``open``; prints {"first": [modules at the
# first open of INPUT], "end": [modules after the verb]}.
PROBE = r"""
import json, os, sys
target, *args = sys.argv[1:]
at_first = []
def hook(event, a):
    if not at_first and event == "open" and a[0] in (target, os.path.abspath(target)):
        at_first.append(sorted(sys.modules))
sys.addaudithook(hook)
from limbd.cli import main
code = main(args)
print(json.dumps({"code": code, "first": at_first[0] if at_first else None, "end": sorted(sys.modules)}))
"""

#: what no verb here needs: the Zenoh bindings, and scipy (only ``export`` and the simulator use it)
NEVER = ("zenoh", "scipy")


@pytest.fixture(scope="module")
def small_mtb(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The first 2 s of ``fixtures/straight.mtb`` (its Configuration and 200 MTData), as the bench."""
    frames = [f for f in FrameReader(patient=True).feed((REPO / "fixtures" / "straight.mtb").read_bytes())
              if isinstance(f, Frame)]
    out, samples = [], 0
    for f in frames:
        out.append(f.to_bytes())
        samples += f.mid == MID.MTData
        if samples >= 200:
            break
    path = tmp_path_factory.mktemp("startup") / "small.mtb"
    path.write_bytes(b"".join(out))
    return path


def _imports(src: Path, *args: str) -> tuple[set[str], set[str]]:
    """(modules imported when ``src`` is first opened, modules imported by the end) of ``limbd ARGS``."""
    r = subprocess.run([sys.executable, "-c", PROBE, str(src), *args], capture_output=True, text=True,
                       timeout=300, cwd=str(REPO))
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["code"] == 0, r.stderr
    assert out["first"] is not None, f"limbd {' '.join(args)} never opened {src}"
    return set(out["first"]), set(out["end"])


def _loaded(modules: set[str], names: tuple[str, ...]) -> list[str]:
    """Those of ``names`` (a package means any module of it) that are in ``modules``."""
    return [n for n in names if any(m == n or m.startswith(n + ".") for m in modules)]


def test_info_reads_a_recording_without_numpy_the_estimator_or_the_config() -> None:
    _first, end = _imports(RECORDING, "info", str(RECORDING))
    assert _loaded(end, ("mcap",)) == ["mcap"]  # the check sees what the verb does import
    unneeded = (*NEVER, "numpy", "matplotlib", "limbd.estimator", "limbd.config", "limbd.pipeline",
                "limbd.sinks.mcap_writer", "foxglove", "logging")
    assert _loaded(end, unneeded) == []


def test_decode_needs_only_the_protocol(small_mtb: Path) -> None:
    _first, end = _imports(small_mtb, "decode", str(small_mtb), "--summary")
    assert _loaded(end, ("limbd.xbus",)) == ["limbd.xbus"]
    unneeded = (*NEVER, "numpy", "matplotlib", "mcap", "msgspec", "limbd.estimator", "limbd.config", "logging")
    assert _loaded(end, unneeded) == []


def test_process_needs_the_estimator_but_no_mcap_writer_without_out(small_mtb: Path, tmp_path: Path) -> None:
    first, end = _imports(small_mtb, "process", str(small_mtb), "--summary", str(tmp_path / "s.json"))
    assert json.loads((tmp_path / "s.json").read_text())["samples"] == 200
    assert _loaded(first, ("numpy", "limbd.estimator.limb")) == ["numpy", "limbd.estimator.limb"]
    unneeded = (*NEVER, "matplotlib", "mcap", "foxglove", "limbd.sinks.mcap_writer", "limbd.sinks.mcap_recorder",
                "logging")  # nothing of it logs: the CLI leaves logging unconfigured (limbd.cli._configure_logging)
    assert _loaded(end, unneeded) == []


def test_process_out_loads_the_writer_it_needs(small_mtb: Path, tmp_path: Path) -> None:
    _first, end = _imports(small_mtb, "process", str(small_mtb), "--out", str(tmp_path / "o.mcap"),
                          "--summary", str(tmp_path / "s.json"))
    assert _loaded(end, ("limbd.sinks.mcap_recorder",)) == ["limbd.sinks.mcap_recorder"]
    assert _loaded(end, (*NEVER, "matplotlib")) == []


def test_report_imports_matplotlib_only_to_draw(tmp_path: Path) -> None:
    first, end = _imports(RECORDING, "report", str(RECORDING), "--out", str(tmp_path / "r.html"))
    assert (tmp_path / "r.html").stat().st_size > 0
    assert _loaded(first, ("matplotlib",)) == []  # not before the session is read and its strides found
    assert _loaded(end, ("matplotlib",)) == ["matplotlib"]  # the figures
    assert _loaded(end, NEVER) == []
