"""The config loader: defaults, the shipped example, and one clear error per kind of mistake."""

from __future__ import annotations

from pathlib import Path

import msgspec
import pytest

from limbd.config import (
    BodyConfig,
    CalibrationConfig,
    Config,
    DeviceConfig,
    RecordingConfig,
    ZenohConfig,
    load_config,
)
from limbd.errors import ConfigError
from limbd.estimator.config import EstimatorConfig
from limbd.typed_fields import field_range

REPO = Path(__file__).resolve().parents[1]


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "limbd.toml"
    p.write_text(text)
    return p


def test_defaults_without_a_file():
    cfg = load_config()
    assert cfg.device.baudrate == 115200 and cfg.device.sample_rate_hz == 100.0
    assert cfg.segments.worn() == {"thigh": 1, "shank": 2, "foot": 3}
    assert cfg.zenoh.listen == ("tcp/127.0.0.1:7447",) and cfg.zenoh.multicast_scouting is False


def test_shipped_example_states_the_defaults():
    """systemd/limbd.toml documents the defaults: it must not drift from the code."""
    example = load_config(REPO / "systemd" / "limbd.toml")
    defaults = Config()
    for table in ("device", "segments", "body", "estimator", "zenoh", "recording"):
        got, want = msgspec.structs.asdict(getattr(example, table)), msgspec.structs.asdict(getattr(defaults, table))
        if table == "device":
            assert got.pop("port") == "/dev/xsens-bt"  # the udev rule's name, not the bare default
            want.pop("port")
        if table == "recording":
            got.pop("dir"), want.pop("dir")  # depends on $STATE_DIRECTORY
        assert got == want, table


def test_overrides_apply_on_top(tmp_path):
    p = _write(tmp_path, "[device]\nbaudrate = 460800\n")
    cfg = load_config(p, {"device": {"port": "/dev/ttyUSB3"}})
    assert (cfg.device.port, cfg.device.baudrate) == ("/dev/ttyUSB3", 460800)


def test_device_id_mapping_and_unworn_segments(tmp_path):
    p = _write(tmp_path, '[segments]\nthigh = 0\nshank = "0x00321F07"\nfoot = 1\n')
    assert load_config(p).segments.worn() == {"shank": "0x00321F07", "foot": 1}


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("[device\nport = 1", "not valid TOML"),
        ("[devices]\nport = 'x'", "unknown table [devices]"),
        ("[body]\nshank_lenght_m = 0.4", "unknown key 'shank_lenght_m'"),
        ("[body]\nshank_length_m = 'long'", "shank_length_m must be a number"),
        ("[body]\nshank_length_m = -0.4", "shank_length_m must be within"),
        ("[device]\nsample_rate_hz = 1000", "sample_rate_hz must be within 10..512"),
        ("[device]\noutput = 'fancy'", "output must be one of"),
        ("[device]\noutput = 'raw'\norientation = true", "cannot be combined"),
        ("[segments]\nthigh = 1\nshank = 1", "both mapped to 1"),
        ("[segments]\nthigh = 0\nshank = 0\nfoot = 0", "no segment is worn"),
        ("[segments]\nfoot = 'left'", "bus id or a hex device id"),
        ("[zenoh]\nlisten = 'tcp/127.0.0.1:7447'", "listen must be a list"),
        ("[zenoh]\nkey_prefix = 'limbd/**'", "must not contain wildcards"),
        ("[zenoh]\nmulticast_scouting = 'no'", "must be true or false"),
        ("[calibration.foot]\nacc_gain = [1, 2, 3]", "only used with [device] output = 'raw'"),
        ("[device]\noutput = 'raw'\n[calibration.foot]\nacc_gain = [1, 2]", "acc_gain needs 3 numbers"),
        ("[calibration.arm]\nacc_gain = [1, 2, 3]", "[calibration.arm]"),
        ("[recording]\nflush_s = 10\nfsync_s = 1", "flush_s <= fsync_s"),
        ("[estimator]\nswing_tilt_correction = 'no'", "[estimator] swing_tilt_correction must be true or false"),
        ("[body]\nside = 'up'", "[body] side must be one of left, right, not 'up'"),
        ("[recording]\npose_hz = 5000", "[recording] pose_hz must be within 0..1000 Hz"),
        ("[recording]\nimu = 1", "[recording] imu must be true or false"),
        ("[device]\ntimeout_s = 0", "[device] timeout_s must be within"),
    ],
)
def test_each_mistake_gets_one_line_naming_file_and_key(tmp_path, text, needle):
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    msg = str(exc.value)
    assert needle in msg and str(p) in msg and "\n" not in msg


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_config(tmp_path / "nope.toml")


# every key typed, every number ranged: checked by the table itself, however it is built

TABLES = [DeviceConfig, BodyConfig, EstimatorConfig, ZenohConfig, RecordingConfig, CalibrationConfig]


@pytest.mark.parametrize("cls", TABLES, ids=lambda c: c.__name__)
def test_every_key_rejects_a_wrong_type_when_built_directly(cls):
    """``EstimatorConfig(swing_tilt_correction="no")`` used to be accepted (only the TOML loader
    checked types); now the table checks every key itself."""
    for f in msgspec.structs.fields(cls):
        default = getattr(cls(), f.name)
        wrong = 1.5 if isinstance(default, (str, bool, tuple)) else "no"
        with pytest.raises(ValueError, match=f.name):
            cls(**{f.name: wrong})


@pytest.mark.parametrize("cls", TABLES, ids=lambda c: c.__name__)
def test_every_number_has_a_range(cls):
    for f in msgspec.structs.fields(cls):
        default = getattr(cls(), f.name)
        if isinstance(default, bool) or not isinstance(default, (int, float)):
            continue
        for bad in (-1e30, 1e30):
            with pytest.raises(ValueError, match=f.name):
                cls(**{f.name: type(default)(bad)})


@pytest.mark.parametrize("cls", [DeviceConfig, BodyConfig, RecordingConfig], ids=lambda c: c.__name__)
def test_ranges_are_declared_beside_the_key(cls):
    numeric = [f for f in msgspec.structs.fields(cls)
               if isinstance(f.default, (int, float)) and not isinstance(f.default, bool)]
    assert numeric and all(field_range(cls, f.name) is not None for f in numeric), [f.name for f in numeric]
