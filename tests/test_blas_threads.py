"""The CLI runs numpy with one BLAS thread (``limbd.host.blas_threads``), unless the user says otherwise.

Each case is a fresh interpreter (the pool is sized once, at numpy's import) that runs the CLI
for real (``limbd process`` of the bundled ``.mtb`` fixture, which imports numpy and runs the
estimator) and then counts its own threads in ``/proc/self/task``: OpenBLAS's workers are
threads of the process, so a pool of N shows as N - 1 threads more than one that has none. The
counts are compared with a run given ``OPENBLAS_NUM_THREADS=1`` by hand, so a thread of limbd's
own (now or later) is in both.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from limbd.host.blas_threads import BLAS_THREAD_VARIABLES

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "rectangle.mtb"

PROBE = r"""
import os, sys
from limbd.cli import main
code = main(["process", sys.argv[1], "--summary", sys.argv[2]])
print(code, len(os.listdir("/proc/self/task")), os.environ.get("OPENBLAS_NUM_THREADS"))
"""


def _threads_after_process(tmp_path: Path, **env: str) -> tuple[int, int, str]:
    clean = {k: v for k, v in os.environ.items() if k not in BLAS_THREAD_VARIABLES}
    out = subprocess.run([sys.executable, "-c", PROBE, str(FIXTURE), str(tmp_path / "s.json")],
                         capture_output=True, text=True, timeout=120, env={**clean, **env})
    assert out.returncode == 0, out.stderr
    code, threads, value = out.stdout.split()
    return int(code), int(threads), value


def test_cli_runs_numpy_with_one_blas_thread(tmp_path: Path) -> None:
    code, threads, value = _threads_after_process(tmp_path)
    _, one_thread, _ = _threads_after_process(tmp_path, OPENBLAS_NUM_THREADS="1")
    assert code == 0
    assert value == "1"
    assert threads == one_thread, f"{threads - one_thread} thread(s) more than with one BLAS thread: a pool was started"


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="a one-core machine has no BLAS worker to see")
def test_a_users_own_setting_is_kept(tmp_path: Path) -> None:
    code, threads, value = _threads_after_process(tmp_path, OPENBLAS_NUM_THREADS="2")
    _, one_thread, _ = _threads_after_process(tmp_path, OPENBLAS_NUM_THREADS="1")
    assert code == 0
    assert value == "2"
    assert threads == one_thread + 1, "OPENBLAS_NUM_THREADS=2 asked for one worker beside the main thread"


SPY = r"""
import sys
import limbd.host.blas_threads as blas
numpy_already = []
real = blas.use_one_blas_thread
def spy():
    numpy_already.append("numpy" in sys.modules)
    real()
blas.use_one_blas_thread = spy  # before limbd.cli binds the name
from limbd.cli import main
code = main(["process", sys.argv[1], "--summary", sys.argv[2]])
print(code, numpy_already, "numpy" in sys.modules)
"""


def test_the_cli_asks_for_one_thread_before_anything_imports_numpy(tmp_path: Path) -> None:
    """The variables are read once, at numpy's import: ``limbd``, ``limbd.cli`` and what they
    import (``limbd.config`` is not among them) must not import numpy before the CLI sets them."""
    out = subprocess.run([sys.executable, "-c", SPY, str(FIXTURE), str(tmp_path / "s.json")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split(maxsplit=1)[1].strip() == "[False] True"  # called once, numpy not yet; then imported
