"""The verbs that loop over a recording freeze what start-up made (``limbd/host/gc_tuning.py``),
so that the cyclic collector stops walking it at every pass: checked in a real subprocess by the
interpreter's own count of frozen objects after ``process`` and after ``Pipeline.feed_recording``
(what ``report`` and ``export`` run)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FIXTURE = REPO / "fixtures" / "stops.mtb"

_PROCESS = """
import gc, sys
from pathlib import Path
from limbd.commands.process import process_file
from limbd.config import Config
assert gc.get_freeze_count() == 0
process_file(Path(sys.argv[1]), Config())
print(gc.get_freeze_count())
"""
_FEED_RECORDING = """
import gc, sys
from pathlib import Path
from limbd.config import Config
from limbd.pipeline import Pipeline
assert gc.get_freeze_count() == 0
Pipeline(Config()).feed_recording(Path(sys.argv[1]), False)
print(gc.get_freeze_count())
"""


@pytest.mark.parametrize("code", [_PROCESS, _FEED_RECORDING], ids=["process", "feed_recording"])
def test_the_start_up_objects_are_frozen_before_the_loop(code: str) -> None:
    r = subprocess.run([sys.executable, "-c", code, str(FIXTURE)], capture_output=True, text=True, timeout=300,
                       cwd=str(REPO))
    assert r.returncode == 0, r.stderr[-2000:]
    # numpy, the config and the estimator alone leave tens of thousands of objects alive
    assert int(r.stdout.split()[-1]) > 10_000
