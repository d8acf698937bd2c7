"""The verbs that loop over a recording freeze what start-up made (``limbd/host/gc_tuning.py``),
so that the cyclic collector stops walking it at every pass: checked in a real subprocess by the
interpreter's own count of frozen objects after ``process`` and after ``Pipeline.feed_recording``
(what ``report`` and ``export`` run); and the CLI imports its verb with the collector off, on
again after."""

from __future__ import annotations

import gc
import json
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


def test_the_collector_is_off_only_inside_the_block_and_on_again_after_an_error() -> None:
    from limbd.host.gc_tuning import imports_without_collector

    assert gc.isenabled()
    before = gc.get_freeze_count()
    try:
        with pytest.raises(RuntimeError), imports_without_collector():
            assert not gc.isenabled()
            raise RuntimeError("an import failed")
        assert gc.isenabled()
        assert gc.get_freeze_count() > before  # what the block made is frozen
    finally:
        gc.unfreeze()  # this test process's own objects back to the collector


_CLI_IMPORTS = """
import gc, json, sys
import limbd.cli as cli
seen = []
load = cli._load
def timed_load(verb):
    seen.append(gc.isenabled())
    return load(verb)
cli._load = timed_load
code = cli.main(["decode", sys.argv[1], "--summary"])
print(json.dumps({"code": code, "on_while_importing": seen, "on_after": gc.isenabled(),
                  "frozen": gc.get_freeze_count()}))
"""


def test_the_cli_imports_its_verb_with_the_collector_off() -> None:
    r = subprocess.run([sys.executable, "-c", _CLI_IMPORTS, str(FIXTURE)], capture_output=True, text=True,
                       timeout=300, cwd=str(REPO))
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["code"] == 0 and out["on_while_importing"] == [False] and out["on_after"] is True
    assert out["frozen"] > 1_000  # the interpreter's and the verb's modules
