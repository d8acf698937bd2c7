"""The compiled hot path (``setup.py``, ``limbd/hot_path.py``) gives the pure-Python source's bits.

``pip install .`` compiles the per-sample modules with mypyc; the checkout (an editable install,
what the rest of the suite runs) stays pure Python. Here the wheel is built as ``pip install .``
builds it, from a copy of the checkout (``pip wheel --no-build-isolation``: mypy and setuptools
come from the ``[test]`` extra instead of a download), unpacked, and the CLI run from it and from
the checkout in real subprocesses on the same inputs: synthetic 3-sensor walks (the whole chain,
every pose), real foot walks and a real run (clipping, the walk alignment), and a stream with a
4 s hole (the gap path). The outputs must be equal byte for byte: every MCAP message's topic,
times and data, the file's metadata but its wall-clock start, and the summary but its timings and output path.
The live daemon runs compiled through ``limbd demo``; and a host with no C compiler, or with
``LIMBD_PURE_PYTHON=1``, gets a pure-Python wheel that works.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from conftest import require_data, shared_path
from mcap.reader import make_reader

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "bench"))

from _common import copy_build_sources  # noqa: E402  (what a wheel is built from, as the benches copy it)

from limbd.hot_path import HOT_PATH_MODULES  # noqa: E402
from limbd.xbus.frame import Frame, FrameReader  # noqa: E402
from limbd.xbus.mid import MID  # noqa: E402

FIXTURES = REPO / "fixtures"
WALKS = shared_path("datasets", "real_foot_walks")
#: the summary's fields that are of the run, not results: its timings and where it wrote
OF_THE_RUN = {"processing_s", "realtime_factor", "out"}
FOOT_ONLY_TOML = '[device]\nsample_rate_hz = 200.0\n[segments]\nthigh = 0\nshank = 0\nfoot = 1\n'
BUILD_TIMEOUT_S = 1800  # a hang guard: mypyc and gcc over ~20 modules, on a loaded 2-core machine


def _build_wheel(src: Path, out: Path, **env: str) -> tuple[Path, str]:
    """``pip wheel`` of ``src`` into ``out``: the wheel and pip's output (setup.py says its choice)."""
    r = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "--no-build-isolation", "-v", "-w", str(out)],
        capture_output=True, text=True, timeout=BUILD_TIMEOUT_S, env={**os.environ, **env},
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    (wheel,) = out.glob("limbd-*.whl")
    return wheel, r.stdout + r.stderr


def _unpack(wheel: Path, dst: Path) -> Path:
    with zipfile.ZipFile(wheel) as z:
        z.extractall(dst)
    return dst


@pytest.fixture(scope="module")
def compiled_tree(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The installed form of ``pip install .``: the wheel built from the checkout, unpacked."""
    base = tmp_path_factory.mktemp("compiled")
    wheel, log = _build_wheel(copy_build_sources(base / "src"), base / "dist")
    assert not wheel.name.endswith("-none-any.whl"), f"a pure wheel was built: {log[-3000:]}"
    return _unpack(wheel, base / "site")


def _limbd(tree: Path, *args: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    """``python -m limbd ARGS`` with ``tree`` first on the path (the checkout, or an unpacked wheel)."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    return subprocess.run([sys.executable, "-m", "limbd", *args], capture_output=True, text=True,
                          timeout=timeout, env=env, cwd=str(tree))


def _compiled_in(tree: Path) -> list[str]:
    code = "import json; from limbd.hot_path import compiled_modules; print(json.dumps(compiled_modules()))"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "PYTHONPATH": str(tree)}, cwd=str(tree))
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def _recording(path: Path) -> tuple[list[tuple[str, int, int, bytes]], dict[str, dict[str, str]]]:
    """Every message (topic, log and publish time, data) in file order, and the metadata records."""
    with path.open("rb") as f:
        reader = make_reader(f)
        messages = [(ch.topic, m.log_time, m.publish_time, m.data)
                    for _s, ch, m in reader.iter_messages(log_time_order=False)]
        metadata = {md.name: dict(md.metadata) for md in reader.iter_metadata()}
    for wall_clock in ("started_ns", "session"):  # when the run started
        metadata.get("limbd", {}).pop(wall_clock, None)
    return messages, metadata


def _process(tree: Path, src: Path, work: Path, *args: str) -> tuple[dict, list, dict]:
    work.mkdir()
    out, summary = work / "out.mcap", work / "summary.json"
    r = _limbd(tree, "process", str(src), "--out", str(out), "--summary", str(summary), *args)
    assert r.returncode == 0, r.stderr[-2000:]
    s = json.loads(summary.read_text())
    messages, metadata = _recording(out)
    return {k: v for k, v in s.items() if k not in OF_THE_RUN}, messages, metadata


def _with_hole(src: Path, dst: Path, start_s: float, seconds: float, rate_hz: float = 100.0) -> Path:
    """``src`` with ``seconds`` of MTData left out from ``start_s`` on (a Bluetooth drop)."""
    frames = [f for f in FrameReader(patient=True).feed(src.read_bytes()) if isinstance(f, Frame)]
    kept, n = [], 0
    for f in frames:
        if f.mid == MID.MTData:
            n += 1
            if start_s * rate_hz <= n < (start_s + seconds) * rate_hz:
                continue
        kept.append(f.to_bytes())
    dst.write_bytes(b"".join(kept))
    return dst


def _real_walk(trial: str, dst: Path) -> Path:
    require_data(WALKS / "vicon", "the Vicon trials")
    r = subprocess.run([sys.executable, str(REPO / "bench" / "realdata.py"), "convert", str(WALKS), trial, str(dst)],
                       capture_output=True, text=True, timeout=300, cwd=str(REPO))
    assert r.returncode == 0, r.stderr[-2000:]
    return dst


def test_the_wheel_compiles_every_hot_path_module(compiled_tree: Path) -> None:
    assert _compiled_in(compiled_tree) == list(HOT_PATH_MODULES)
    assert _compiled_in(REPO) == [], "the checkout runs its source (an editable install compiles nothing)"
    n = len(HOT_PATH_MODULES)
    assert f"hot path compiled ({n} of {n} modules)" in _limbd(compiled_tree, "--version").stdout
    assert "pure Python" in _limbd(REPO, "--version").stdout


@pytest.mark.parametrize("case", ["straight_every_pose", "stops", "hole", "real_walk", "real_fidget", "real_run"])
def test_compiled_and_pure_python_give_the_same_bits(case: str, compiled_tree: Path, tmp_path: Path) -> None:
    args: tuple[str, ...] = ()
    if case == "straight_every_pose":
        src, args = FIXTURES / "straight.mtb", ("--full",)
    elif case == "stops":
        src = FIXTURES / "stops.mtb"
    elif case == "hole":
        src = _with_hole(FIXTURES / "straight.mtb", tmp_path / "hole.mtb", start_s=12.0, seconds=4.0)
    else:
        trial = {"real_walk": "v01", "real_fidget": "v14", "real_run": "v27"}[case]
        src = _real_walk(trial, tmp_path / f"{trial}.mtb")
        cfg = tmp_path / "foot.toml"
        cfg.write_text(FOOT_ONLY_TOML)
        args = ("--config", str(cfg))
    pure = _process(REPO, src, tmp_path / "pure", *args)
    compiled = _process(compiled_tree, src, tmp_path / "compiled", *args)
    assert pure[0]["n_strides"] > 0, "a walk with strides, so that the comparison covers them"
    assert compiled[0] == pure[0]
    assert len(compiled[1]) == len(pure[1])
    differing = [i for i, (a, b) in enumerate(zip(compiled[1], pure[1], strict=True)) if a != b]
    assert not differing, f"{len(differing)} messages differ, the first: {compiled[1][differing[0]][:2]}"
    assert compiled[2] == pure[2]
    if case == "hole":
        assert pure[0]["lost_samples"] >= 390, "the hole is in the stream"


def _corrupted(src: Path, dst: Path) -> Path:
    """``src`` with one byte in 500 flipped and a cut-off last frame (a flaky link, a killed log)."""
    data = bytearray(src.read_bytes())
    for i in range(1000, len(data), 500):
        data[i] ^= 0x5A
    dst.write_bytes(bytes(data[:-7]))
    return dst


@pytest.mark.parametrize("case", ["corrupt_bytes", "garbage_file", "missing_file", "bad_config", "out_nowhere"])
def test_the_compiled_build_answers_bad_input_as_pure_python_does(case: str, compiled_tree: Path,
                                                                   tmp_path: Path) -> None:
    """Bad input gets the same exit code, the same one line and the same summary from both builds:
    the compiled modules check their annotated types at run time, so a value that pure Python
    would carry on with must not reach them as a crash."""
    src, args = FIXTURES / "stops.mtb", []
    if case == "corrupt_bytes":
        src = _corrupted(FIXTURES / "stops.mtb", tmp_path / "corrupt.mtb")
    elif case == "garbage_file":
        src = tmp_path / "garbage.mtb"
        src.write_bytes(bytes((i * 7919 + 13) & 0xFF for i in range(50_000)))
    elif case == "missing_file":
        src = tmp_path / "nowhere.mtb"
    elif case == "bad_config":
        cfg = tmp_path / "bad.toml"
        cfg.write_text('[estimator]\nsigma_acc = "fast"\n')
        args = ["--config", str(cfg)]
    else:
        args = ["--out", str(tmp_path / "no_such_dir" / "out.mcap")]
    answers = []
    for name, tree in (("pure", REPO), ("compiled", compiled_tree)):
        summary = tmp_path / f"{name}.json"
        r = _limbd(tree, "process", str(src), "--summary", str(summary), *args)
        assert "Traceback" not in r.stderr, r.stderr[-2000:]
        got = json.loads(summary.read_text()) if summary.exists() else None
        answers.append((r.returncode, r.stderr.strip(), got and {k: v for k, v in got.items() if k not in OF_THE_RUN}))
    assert answers[0] == answers[1]
    code, stderr, summary = answers[0]
    if case in ("missing_file", "bad_config", "out_nowhere"):
        assert code == 2 and len(stderr.splitlines()) == 1, stderr
    if case == "corrupt_bytes":
        # a flipped byte in every ~4th frame: the strides are found, and marked invalid for the gaps
        assert code == 0 and summary["n_strides"] + summary["n_strides_invalid"] > 10 and summary["anomalies"], summary


def test_the_compiled_daemon_walks_and_records(compiled_tree: Path, tmp_path: Path) -> None:
    r = _limbd(compiled_tree, "demo", "--duration", "12", "--speed", "3", "--record-dir", str(tmp_path),
               "--listen", "tcp/127.0.0.1:0", timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    last = [line for line in r.stdout.splitlines() if line.startswith("t ")][-1]
    assert int(re.search(r"strides\s+(\d+)", last).group(1)) >= 5, last


@pytest.mark.parametrize("why", ["asked", "no_compiler"])
def test_a_host_without_a_compiler_gets_pure_python(why: str, tmp_path: Path) -> None:
    env = {"LIMBD_PURE_PYTHON": "1"} if why == "asked" else {"CC": "/bin/false", "LDSHARED": "/bin/false"}
    wheel, log = _build_wheel(copy_build_sources(tmp_path / "src"), tmp_path / "dist", **env)
    if why == "asked":  # (a failed C build keeps the platform tag the wheel was named with)
        assert wheel.name.endswith("-py3-none-any.whl")
    said = "LIMBD_PURE_PYTHON is set: pure Python" if why == "asked" else "the C build of the hot path failed"
    assert said in log
    tree = _unpack(wheel, tmp_path / "site")
    assert not list(tree.rglob("*.so")), "no compiled module left behind"
    assert _compiled_in(tree) == []
    r = _limbd(tree, "process", str(FIXTURES / "stops.mtb"), "--summary", str(tmp_path / "s.json"))
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads((tmp_path / "s.json").read_text())["n_strides"] > 0
