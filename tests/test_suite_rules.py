"""The suite's own rules (tests/conftest.py), checked by running pytest on real test files.

- A test whose shared data is missing says so loudly: one ``MISSING DATA`` summary line naming
  the files; under CI (``$CI`` set) it fails instead, since CI must have the data.
- Shared data is found one way: ``$LIMBD_SHARED``, else ``<checkout>/../shared``.
- No test file imports another test file (shared fixtures live in conftest.py, shared helpers
  in the ``tests/_*.py`` modules).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

from conftest import REPO, shared_dir

CAPTURE_TESTS = "tests/test_xbus_capture.py"


def _pytest(env_extra: dict[str, str], *args: str) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("CI", "LIMBD_SHARED")}
    env.update(env_extra)
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *args],
                          capture_output=True, text=True, timeout=300, cwd=REPO, env=env)


def test_missing_data_is_one_loud_summary_line(tmp_path: Path) -> None:
    r = _pytest({"LIMBD_SHARED": str(tmp_path / "nowhere")}, CAPTURE_TESTS)
    assert r.returncode == 0, r.stdout[-2000:]
    lines = [line for line in r.stdout.splitlines() if line.startswith("MISSING DATA:")]
    assert len(lines) == 1, r.stdout[-2000:]
    assert re.match(r"MISSING DATA: \d+ tests skipped", lines[0])
    assert str(tmp_path / "nowhere" / "captures" / "MT_01200627-000_mtw_awinda.mtb") in lines[0]


def test_missing_data_fails_under_ci(tmp_path: Path) -> None:
    r = _pytest({"LIMBD_SHARED": str(tmp_path / "nowhere"), "CI": "true"}, CAPTURE_TESTS)
    assert r.returncode == 1 and "missing data:" in r.stdout, r.stdout[-2000:]


def test_shared_dir_is_the_env_var_or_beside_the_checkout(monkeypatch) -> None:
    monkeypatch.setenv("LIMBD_SHARED", "/some/where")
    assert shared_dir() == Path("/some/where")
    monkeypatch.delenv("LIMBD_SHARED")
    assert shared_dir() == REPO.parent / "shared"


def test_no_test_file_imports_another() -> None:
    offenders = []
    for path in sorted((REPO / "tests").glob("test_*.py")):
        for n, line in enumerate(path.read_text().splitlines(), 1):
            if re.match(r"\s*(from|import) test_\w+", line) and "sys.path" not in line:
                if path.name == "test_sinks_mcap.py" and "from test_sinks_mcap import frame" in line:
                    continue  # inside the source of a child process it starts, not an import here
                offenders.append(f"{path.name}:{n}: {line.strip()}")
    assert offenders == []
