"""The committed fixtures are exactly what ``python -m limbd.sim.fixtures`` produces."""

from __future__ import annotations

import json

import numpy as np

from limbd.sim import fixtures as fx
from limbd.sim.gait import generate
from limbd.sim.recording import load_truth
from limbd.xbus.frame import Frame, FrameReader
from limbd.xbus.messages import parse_configuration
from limbd.xbus.mtdata import decode_mtdata


def test_committed_fixtures_are_bit_identical_to_a_fresh_run() -> None:
    assert fx.check() == []


def test_check_cli_reports_differences(tmp_path, capsys) -> None:
    assert fx.main(["--out", str(tmp_path)]) == 0
    assert fx.main(["--check", "--out", str(tmp_path)]) == 0
    (tmp_path / "stops.mtb").write_bytes(b"\xfa")
    assert fx.main(["--check", "--out", str(tmp_path)]) == 1
    assert "stops.mtb" in capsys.readouterr().err


def test_sizes_and_contents() -> None:
    for name in fx.SESSIONS:
        for suffix in (".mtb", ".truth.npz"):
            assert (fx.ROOT / f"{name}{suffix}").stat().st_size < 1_000_000
        truth = load_truth(fx.ROOT / f"{name}.truth.npz")
        rec = generate(name, fx.RATE_HZ, seed=fx.SEED)
        assert truth.strides == json.loads(json.dumps(rec.truth.strides))
        assert np.abs(truth.knee - rec.truth.knee).max() < 1e-5
        assert np.array_equal(truth.stance, rec.truth.stance)
        assert np.array_equal(np.load(fx.ROOT / f"{name}.truth.npz")["phase"], rec.truth.phase)
    assert (fx.ROOT / "README.md").read_text(encoding="utf-8").startswith("# limbd test fixtures")


def test_golden_vectors_decode() -> None:
    g = json.loads((fx.ROOT / "golden" / "xbus.json").read_text(encoding="utf-8"))
    for name, (expected, _build) in fx.WORKED.items():
        assert g["worked_frames"][name] == expected
    for name, mode in g["mtdata"].items():
        frames = FrameReader().feed(bytes.fromhex(mode["configuration"]) + bytes.fromhex(mode["mtdata"]))
        assert all(isinstance(f, Frame) for f in frames) and len(frames) == 2, name
        cfg = parse_configuration(frames[0])
        out = decode_mtdata(frames[1].data, cfg.devices, xbus=True)
        assert out.counter == mode["counter"]
        for bid, want in enumerate(mode["sensors"], start=1):
            got = out.sensors[bid]._asdict()
            for field, value in want.items():
                assert np.allclose(got[field], value, atol=1e-6), (name, field)
