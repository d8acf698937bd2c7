"""Foxglove itself opens limbd's recordings: the open-source Studio bundle in headless Chromium.

Runs ``tools/foxglove_check/check.mjs`` (``@foxglove/studio-base`` 1.48.0, Debian's Chromium via
puppeteer-core; ``.ci/run`` installs both npm folders) on a ``limbd process --out`` file and on a
live ``limbd run`` recording, and asserts what a person would check: the Problems panel is empty
and the 3-D panel draws the three segments (pixels of their colours). The 0.1 recording in
``fixtures/recordings`` must fail the same check (its 8 Problems), so the check can fail.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from _e2e import Daemon, wait_until
from conftest import require_browser

from limbd.sinks.mcap_reader import iter_messages

REPO = Path(__file__).resolve().parents[1]
CHECK = REPO / "tools" / "foxglove_check"
LEGACY = REPO / "fixtures" / "recordings" / "limbd-0.1.0-process.mcap"


def _check(recordings: list[Path], out_dir: Path, time_s: float) -> list[dict[str, Any]]:
    """One browser, one tab per recording (the bundle's 56 MB load is what takes the time)."""
    require_browser("tools/browser", "tools/foxglove_check")
    node = shutil.which("node")
    r = subprocess.run([node, str(CHECK / "check.mjs"), *map(str, recordings), "--json", "--time", str(time_s),
                        "--out-dir", str(out_dir)], capture_output=True, text=True, timeout=1200)
    assert r.returncode in (0, 1), r.stderr  # 2: usage (e.g. npm ci not run)
    return [json.loads(line) for line in r.stdout.splitlines()]


def _live_recording(tmp: Path) -> Path:
    """A real `limbd run --port sim:straight` session, stopped once it has a stride and a status."""
    rec = tmp / "rec"
    d = Daemon(tmp, "sim:straight", record_dir=rec)
    try:
        def walked() -> bool:
            parts = list(rec.glob("*.mcap.part"))
            if not parts:
                return False
            topics = {m.topic for m in iter_messages(parts[0], ["/limb/stride", "/limb/status"])}
            return topics == {"/limb/stride", "/limb/status"}

        assert wait_until(walked, 120, 0.5), d.log()
    finally:
        code, _ = d.stop()
    assert code == 0, d.log()
    [mcap] = sorted(rec.glob("*.mcap"))
    return mcap


@pytest.fixture(scope="module")
def processed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``limbd process --out`` of the 31 s straight walk (the walker ends ~25 m from the start)."""
    tmp = tmp_path_factory.mktemp("processed")
    out = tmp / "straight.mcap"
    p = subprocess.run([sys.executable, "-m", "limbd", "process", str(REPO / "fixtures" / "straight.mtb"),
                        "--out", str(out), "--summary", str(tmp / "s.json")], capture_output=True, text=True,
                       timeout=180)
    assert p.returncode == 0, p.stderr
    return out


@pytest.fixture(scope="module")
def checked(processed: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, Any]]:
    tmp = tmp_path_factory.mktemp("foxglove")
    out = processed
    live = _live_recording(tmp)
    results = _check([out, live, LEGACY], tmp / "shots", 7.0)  # 7 s: mid first stride
    assert len(results) == 3, results
    return dict(zip(("process", "live", "legacy"), results, strict=True))


def test_foxglove_schemas_match_the_npm_package() -> None:
    require_browser("tools/foxglove_check")
    r = subprocess.run(["node", str(CHECK / "export_schemas.mjs"), "--check"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr + r.stdout


def test_process_out_opens_with_no_problems_and_draws_the_leg(checked: dict[str, dict[str, Any]]) -> None:
    res = checked["process"]
    assert "error" not in res, res
    assert res["problems"] == [], res
    assert res["leg_drawn"], res
    assert Path(res["screenshot"]).stat().st_size > 10_000


def test_live_run_recording_opens_with_no_problems_and_draws_the_leg(checked: dict[str, dict[str, Any]]) -> None:
    res = checked["live"]
    assert "error" not in res, res
    assert res["problems"] == [], res
    assert res["leg_drawn"], res


def test_a_0_1_recording_fails_the_same_check(checked: dict[str, dict[str, Any]]) -> None:
    res = checked["legacy"]
    assert "error" not in res, res
    assert any("Unsupported encoding xbus" in p for p in res["problems"]), res
    assert any("/tf" in p and "transforms.timestamp" in p for p in res["problems"]), res
    assert not res["leg_drawn"], res


def test_the_default_layout_keeps_the_leg_in_view_once_the_walker_has_left_the_start(
        processed: Path, tmp_path: Path) -> None:
    """At 25 s the walker is ~15 m from the world origin: a world-fixed camera shows only grid
    (the layout did until this test), the default one follows the ``walker`` frame."""
    [res] = _check([processed], tmp_path / "shots", 25.0)
    assert "error" not in res, res
    assert res["problems"] == [], res
    assert res["leg_drawn"], res
