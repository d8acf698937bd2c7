"""The shipped unit passes ``systemd-analyze verify`` with warnings treated as errors.

PID 1 is not systemd here, so only the offline checks run (ecosystem.md §4.4): ExecStart is
pointed at this interpreter's ``limbd`` so that "not executable" cannot hide other warnings.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
UNIT = REPO / "systemd" / "limbd.service"


def _analyze() -> str:
    exe = shutil.which("systemd-analyze")
    if exe is None:
        if os.environ.get("CI"):
            pytest.fail("systemd-analyze is missing: .ci/run must install the systemd package")
        pytest.skip("systemd-analyze not installed on this developer machine")
    return exe


def _unit_for_here(tmp_path: Path) -> Path:
    limbd = Path(sys.executable).with_name("limbd")
    exec_start = f"{limbd} run --config /etc/limbd/limbd.toml"
    if not limbd.exists():
        exec_start = f"{sys.executable} -m limbd run"
    text = UNIT.read_text()
    assert "ExecStart=/opt/limbd/venv/bin/limbd run --config /etc/limbd/limbd.toml" in text
    out = tmp_path / "limbd.service"
    shipped = "ExecStart=/opt/limbd/venv/bin/limbd run --config /etc/limbd/limbd.toml"
    out.write_text(text.replace(shipped, f"ExecStart={exec_start}"))
    return out


def test_unit_verifies_without_warnings(tmp_path):
    unit = _unit_for_here(tmp_path)
    r = subprocess.run([_analyze(), "verify", "--recursive-errors=no", str(unit)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr + r.stdout
    assert "limbd.service" not in r.stderr, r.stderr  # any line about our unit is a warning


def test_a_typo_in_the_unit_fails_the_same_check(tmp_path):
    """The gate itself must bite: the check above is only worth something if this fails."""
    unit = _unit_for_here(tmp_path)
    unit.write_text(unit.read_text().replace("ProtectSystem=strict", "ProtectSytem=strict"))
    r = subprocess.run([_analyze(), "verify", "--recursive-errors=no", str(unit)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode != 0 and "ProtectSytem" in r.stderr


def test_unit_has_the_promised_hardening():
    text = UNIT.read_text()
    for line in ("Type=notify", "WatchdogSec=", "DynamicUser=yes", "SupplementaryGroups=dialout",
                 "StateDirectory=limbd", "ProtectSystem=strict", "Restart=on-failure"):
        assert line in text, line


def test_unit_pins_the_same_mmap_threshold_as_limbd_run():
    """Set from the start by systemd, and by ``limbd run`` itself otherwise: the same value."""
    from limbd.malloc_tuning import MMAP_THRESHOLD

    assert f"Environment=MALLOC_MMAP_THRESHOLD_={MMAP_THRESHOLD}\n" in UNIT.read_text()


def test_security_exposure_stays_low(tmp_path):
    unit = _unit_for_here(tmp_path)
    r = subprocess.run([_analyze(), "security", "--offline=true", "--threshold=30", str(unit)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr
