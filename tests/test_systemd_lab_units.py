"""The lab units (issue 14): ``limbd@.service`` (one instance per leg) and ``limbd-record.service``
pass ``systemd-analyze verify`` with warnings treated as errors, like ``limbd.service``
(``tests/test_systemd_unit.py``, whose checks these mirror). The template is verified as the
instances the docs enable, ``limbd@left_leg`` and ``limbd@right_leg``.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from conftest import systemd_analyze

REPO = Path(__file__).resolve().parents[1]
TEMPLATE = REPO / "systemd" / "limbd@.service"
RECORD = REPO / "systemd" / "limbd-record.service"
SHIPPED_LIMBD = "/opt/limbd/venv/bin/limbd"




def _here(text: str) -> str:
    """ExecStart pointed at this interpreter's limbd, so "not executable" cannot hide other warnings."""
    limbd = Path(sys.executable).with_name("limbd")
    assert f"ExecStart={SHIPPED_LIMBD} " in text
    return text.replace(f"ExecStart={SHIPPED_LIMBD} ", f"ExecStart={limbd} " if limbd.exists()
                        else f"ExecStart={sys.executable} -m limbd ")


def _verify(unit: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([systemd_analyze(), "verify", "--recursive-errors=no", str(unit)],
                          capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("instance", ["left_leg", "right_leg"])
def test_template_instances_verify_without_warnings(tmp_path, instance):
    unit = tmp_path / f"limbd@{instance}.service"
    unit.write_text(_here(TEMPLATE.read_text()))
    r = _verify(unit)
    assert r.returncode == 0, r.stderr + r.stdout
    assert "limbd@" not in r.stderr, r.stderr  # any line about our unit is a warning


def test_each_instance_has_its_own_config_and_state():
    text = TEMPLATE.read_text()
    assert "--config /etc/limbd/%i.toml" in text
    assert "StateDirectory=limbd/%i\n" in text and "RuntimeDirectory=limbd/%i\n" in text
    for line in ("Type=notify", "WatchdogSec=", "DynamicUser=yes", "SupplementaryGroups=dialout",
                 "ProtectSystem=strict", "Restart=on-failure"):
        assert line in text, line
    for side in ("left_leg", "right_leg"):
        assert (REPO / "systemd" / f"{side}.toml").exists()


def test_record_unit_verifies_without_warnings(tmp_path):
    unit = tmp_path / "limbd-record.service"
    unit.write_text(_here(RECORD.read_text()))
    r = _verify(unit)
    assert r.returncode == 0, r.stderr + r.stdout
    assert "limbd-record.service" not in r.stderr, r.stderr


def test_a_typo_in_a_lab_unit_fails_the_same_check(tmp_path):
    unit = tmp_path / "limbd-record.service"
    unit.write_text(_here(RECORD.read_text()).replace("ProtectSystem=strict", "ProtectSytem=strict"))
    r = _verify(unit)
    assert r.returncode != 0 and "ProtectSytem" in r.stderr


def test_record_unit_security_exposure_stays_low(tmp_path):
    unit = tmp_path / "limbd-record.service"
    unit.write_text(_here(RECORD.read_text()))
    r = subprocess.run([systemd_analyze(), "security", "--offline=true", "--threshold=30", str(unit)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr
