"""TOML config -> frozen tables (``msgspec.Struct``), with errors that name the file, the table and the key.

Every key is optional; the defaults live here (and are repeated, commented, in
``systemd/limbd.toml``). A wrong key or type is a ``ConfigError`` (exit 2, one line), never a
silent fallback: a typo in ``shank_lenght_m`` must not quietly give a 0.43 m shank. Every key's
type is its annotation (``Literal`` for a choice) and its range is declared beside it
(``Annotated[float, Range(lo, hi)]``); both are checked by the table itself
(``limbd.typed_fields.check`` in ``__post_init__``), however it is built.
"""

from __future__ import annotations

import os
import sys
import types
import typing
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import msgspec

from limbd.errors import ConfigError
from limbd.estimator.config import EstimatorConfig
from limbd.frozen import Frozen
from limbd.typed_fields import Range, check, hints, matches, type_name

SEGMENTS = ("thigh", "shank", "foot")
Output = Literal["calibrated", "raw"]
DataFormat = Literal["float", "fixed12.20", "fixed16.32"]
Side = Literal["left", "right"]


class DeviceConfig(Frozen):
    """How to reach and configure the Xbus Master."""

    port: str = "/dev/rfcomm0"
    baudrate: Annotated[int, Range(1, 4_000_000)] = 115200
    sample_rate_hz: Annotated[float, Range(10, 512)] = 100.0
    # "calibrated" (acc, gyr, mag from the firmware) or "raw" (16-bit ADC)
    output: Output = "calibrated"
    data_format: DataFormat = "float"  # for calibrated output
    orientation: bool = False  # also ask each MTx for its own quaternion (costs 16 B per sensor)
    temperature: bool = False
    timeout_s: Annotated[float, Range(0.01, 60.0, " s")] = 0.5  # ack timeout per request
    stale_after_s: Annotated[float, Range(0.02, 600.0, " s")] = 0.5  # no complete frame for this long: link lost

    def __post_init__(self) -> None:
        check(self)
        if self.output == "raw" and (self.orientation or self.temperature):
            raise ValueError("output = 'raw' cannot be combined with orientation or temperature (device rule)")


OUTPUTS: tuple[str, ...] = typing.get_args(Output)
FORMATS: tuple[str, ...] = typing.get_args(DataFormat)


class SegmentsConfig(Frozen):
    """Which bus device is worn on which segment: a bus id (1..N) or a device id like "0x00321F07".

    A segment set to 0 or "" is not worn. Any subset works: foot alone gives the trajectory.
    """

    thigh: int | str = 1
    shank: int | str = 2
    foot: int | str = 3

    def __post_init__(self) -> None:
        check(self)
        seen: dict[object, str] = {}
        for name in SEGMENTS:
            value = getattr(self, name)
            if isinstance(value, str) and value:
                try:
                    int(value, 16)
                except ValueError:
                    raise ValueError(f"{name} must be a bus id or a hex device id, not {value!r}") from None
            elif isinstance(value, int) and value < 0:
                raise ValueError(f"{name} must be a bus id >= 1 (or 0 for not worn), not {value}")
            if value in (0, ""):
                continue
            if value in seen:
                raise ValueError(f"{name} and {seen[value]} are both mapped to {value!r}")
            seen[value] = name
        if "foot" not in seen.values() and not seen:
            raise ValueError("no segment is worn")

    def worn(self) -> dict[str, int | str]:
        return {n: getattr(self, n) for n in SEGMENTS if getattr(self, n) not in (0, "")}


class BodyConfig(Frozen):
    side: Side = "right"
    shank_length_m: Annotated[float, Range(0.1, 1.5, " m")] = 0.43  # L1: ankle -> knee
    thigh_length_m: Annotated[float, Range(0.1, 1.5, " m")] = 0.52  # L2: knee -> hip

    def __post_init__(self) -> None:
        check(self)


SIDES: tuple[str, ...] = typing.get_args(Side)


class ZenohConfig(Frozen):
    """Zenoh in peer mode, loopback only and no multicast unless the config says otherwise."""

    key_prefix: str = "limbd/{hostname}/{side}_leg"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    config_file: str = ""  # a zenoh JSON5 config (TLS, access control); listen/connect still apply
    enabled: bool = True
    accept_commands: bool = False  # allow the documented commands over Zenoh (see protocol/README.md)

    def __post_init__(self) -> None:
        check(self)
        if not self.key_prefix or self.key_prefix.startswith("/") or self.key_prefix.endswith("/"):
            raise ValueError(f"key_prefix must be a relative key like 'limbd/x', not {self.key_prefix!r}")
        if any(c in self.key_prefix for c in "*$?#"):
            raise ValueError(f"key_prefix must not contain wildcards: {self.key_prefix!r}")

    def prefix(self, side: str) -> str:
        import socket  # here: only the daemon's verbs name a host (3 ms of every verb's start-up)

        return self.key_prefix.format(hostname=socket.gethostname().split(".")[0] or "host", side=side)


LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")


def parse_loopback_listen(listen: str) -> tuple[str, int]:
    """``"127.0.0.1:8765"`` (or ``localhost:PORT``, ``[::1]:PORT``; port 0: any free one) ->
    ``(host, port)``; ``ValueError`` for anything else, e.g. a non-loopback address."""
    host, sep, port_text = listen.rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not sep or not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise ValueError(f"must be HOST:PORT, e.g. '127.0.0.1:8765', not {listen!r}")
    if host not in LOOPBACK_HOSTS:
        raise ValueError(f"must be a loopback address ({', '.join(LOOPBACK_HOSTS)}): the live view has no "
                         f"access control; not {host!r}")
    return host, int(port_text)


class FoxgloveConfig(Frozen):
    """The live Foxglove WebSocket view (``limbd.sinks.foxglove_live``): off unless ``listen`` is set."""

    listen: str = ""  # e.g. "127.0.0.1:8765"; loopback only; "" = off

    def __post_init__(self) -> None:
        if self.listen:
            try:
                parse_loopback_listen(self.listen)
            except ValueError as exc:
                raise ValueError(f"listen {exc}") from None


def _default_recording_dir() -> str:
    state = os.environ.get("STATE_DIRECTORY")
    return str(Path(state.split(":")[0]) / "sessions") if state else "/var/lib/limbd/sessions"


class RecordingConfig(Frozen):
    dir: str = msgspec.field(default_factory=_default_recording_dir)
    enabled: bool = True
    rotate_mb: Annotated[float, Range(0.01, 1e6)] = 64.0
    rotate_minutes: Annotated[float, Range(0.01, 1e5)] = 10.0
    flush_s: Annotated[float, Range(0.01, 3600.0, " s")] = 1.0
    fsync_s: Annotated[float, Range(0.01, 3600.0, " s")] = 5.0
    # The channel layout (docs/recording-layout.md): what `limbd process` rebuilds from /xbus/raw
    # is stored at a viewing rate only. /limb/imu: off (rebuilt exactly from the raw frames);
    # /limb/pose and /tf: pose_hz (0 = every sample); /leg/scene (the frame-locked leg geometry):
    # every scene_s seconds.
    imu: bool = False
    pose_hz: Annotated[float, Range(0.0, 1000.0, " Hz")] = 25.0
    scene_s: Annotated[float, Range(0.1, 3600.0, " s")] = 10.0

    def __post_init__(self) -> None:
        check(self)
        if not self.flush_s <= self.fsync_s:
            raise ValueError("need 0 < flush_s <= fsync_s")


class CalibrationConfig(Frozen):
    """Host-side raw -> SI calibration (paper eqs. 12-13) for one sensor; see limbd.xbus.calibration.

    Empty tuples mean "use the documented defaults" of ``limbd.xbus.calibration``.
    """

    acc_gain: tuple[float, ...] = ()
    acc_bias: tuple[float, ...] = ()
    acc_misalignment: tuple[float, ...] = ()  # 9 numbers, row-major
    gyr_gain: tuple[float, ...] = ()
    gyr_bias: tuple[float, ...] = ()
    gyr_misalignment: tuple[float, ...] = ()
    mag_gain: tuple[float, ...] = ()
    mag_bias: tuple[float, ...] = ()
    mag_misalignment: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        check(self)
        for name in self.__struct_fields__:
            v = getattr(self, name)
            want = 9 if name.endswith("misalignment") else 3
            if v and len(v) != want:
                raise ValueError(f"{name} needs {want} numbers, got {len(v)}")


class Config(Frozen):
    device: DeviceConfig = msgspec.field(default_factory=DeviceConfig)
    segments: SegmentsConfig = msgspec.field(default_factory=SegmentsConfig)
    body: BodyConfig = msgspec.field(default_factory=BodyConfig)
    estimator: EstimatorConfig = msgspec.field(default_factory=EstimatorConfig)
    zenoh: ZenohConfig = msgspec.field(default_factory=ZenohConfig)
    recording: RecordingConfig = msgspec.field(default_factory=RecordingConfig)
    foxglove: FoxgloveConfig = msgspec.field(default_factory=FoxgloveConfig)
    # [calibration.thigh], [calibration.foot], ... (raw output mode only)
    calibration: dict[str, CalibrationConfig] = msgspec.field(default_factory=dict)
    source: str = "<defaults>"

    def to_dict(self) -> dict[str, Any]:
        """Plain data, for the recording's metadata and the ``info`` queryable."""
        return msgspec.to_builtins(self)


_TABLES = {
    "device": DeviceConfig,
    "segments": SegmentsConfig,
    "body": BodyConfig,
    "estimator": EstimatorConfig,
    "zenoh": ZenohConfig,
    "recording": RecordingConfig,
    "foxglove": FoxgloveConfig,
}


def load_config(
    path: str | os.PathLike[str] | None = None, overrides: dict[str, dict[str, Any]] | None = None
) -> Config:
    """Read a TOML file (or nothing: defaults) and apply ``overrides`` ({table: {key: value}})."""
    where = str(path) if path is not None else "<defaults>"
    data: dict[str, Any] = {}
    if path is not None:
        # here: a verb without a config file (`limbd process x.mtb`) parses no TOML (4 ms of imports)
        if sys.version_info >= (3, 11):
            import tomllib
        else:  # pragma: no cover - exercised on 3.10 only
            import tomli as tomllib

        try:
            with open(path, "rb") as f:
                data = tomllib.load(f)
        except FileNotFoundError:
            raise ConfigError(f"config {where}: no such file") from None
        except OSError as exc:
            raise ConfigError(f"config {where}: cannot read: {exc.strerror}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"config {where}: not valid TOML: {exc}") from None
        except UnicodeDecodeError as exc:  # TOML is UTF-8 text; a binary file fails before parsing
            raise ConfigError(f"config {where}: not valid TOML: not UTF-8 text (byte {exc.start})") from None
    for table, values in (overrides or {}).items():
        data.setdefault(table, {}).update(values)
    return config_from_dict(data, where)


def config_from_dict(data: dict[str, Any], where: str = "<dict>") -> Config:
    unknown = sorted(set(data) - set(_TABLES) - {"calibration"})
    if unknown:
        known = ", ".join([*_TABLES, "calibration"])
        raise ConfigError(f"config {where}: unknown table [{unknown[0]}] (known: {known})")
    kwargs: dict[str, Any] = {"source": where}
    for name, cls in _TABLES.items():
        table = data.get(name, {})
        if not isinstance(table, dict):
            raise ConfigError(f"config {where}: [{name}] must be a table")
        kwargs[name] = _build(cls, table, f"config {where}: [{name}]")
    calib = data.get("calibration", {})
    if not isinstance(calib, dict):
        raise ConfigError(f"config {where}: [calibration] must be a table of [calibration.<segment>] tables")
    kwargs["calibration"] = {}
    for seg, table in calib.items():
        if seg not in SEGMENTS or not isinstance(table, dict):
            raise ConfigError(f"config {where}: [calibration.{seg}] must be one of {', '.join(SEGMENTS)} and a table")
        kwargs["calibration"][seg] = _build(CalibrationConfig, table, f"config {where}: [calibration.{seg}]")
    cfg = Config(**kwargs)
    _check_consistency(cfg, where)
    return cfg


def _check_consistency(cfg: Config, where: str) -> None:
    """Rules that span tables."""
    if not cfg.segments.worn():
        raise ConfigError(f"config {where}: [segments] no segment is worn")
    if cfg.calibration and cfg.device.output != "raw":
        raise ConfigError(f"config {where}: [calibration] is only used with [device] output = 'raw'")
    worn = cfg.segments.worn()
    for seg in cfg.calibration:
        if seg not in worn:
            raise ConfigError(f"config {where}: [calibration.{seg}] is given, but [segments] {seg} is not worn")


def _build(cls: type, table: dict[str, Any], where: str) -> Any:
    types_of = hints(cls)
    names = set(types_of)
    kwargs: dict[str, Any] = {}
    for key, value in table.items():
        if key not in names:
            raise ConfigError(f"{where} unknown key {key!r} (known: {', '.join(sorted(names))})")
        kwargs[key] = _coerce(value, types_of[key], f"{where} {key}")
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{where} {exc}") from None


def _coerce(value: Any, hint: Any, where: str) -> Any:
    """A TOML value as the field's value, or the one-line error that says what it must be.

    What TOML cannot say is converted (a list to a tuple, an integer to a float where a number
    is declared); whether the result has the field's type is :func:`typed_fields.matches`'
    judgement, the one type check, which the table's ``__post_init__`` runs again."""
    out = _from_toml(value, hint)
    if matches(out, hint):
        return out
    if typing.get_origin(hint) is tuple and isinstance(value, list):  # name the item that is wrong
        item = typing.get_args(hint)[0]
        i = next(i for i, v in enumerate(out) if not matches(v, item))
        raise ConfigError(f"{where}[{i}] must be {type_name(item)}, not {value[i]!r}")
    raise ConfigError(f"{where} must be {type_name(hint)}, not {value!r}")


def _from_toml(value: Any, hint: Any) -> Any:
    """``value`` converted to ``hint`` where TOML has no such type; anything else as it is."""
    origin = typing.get_origin(hint)
    if origin in (Union, types.UnionType):
        for option in typing.get_args(hint):
            out = _from_toml(value, option)
            if matches(out, option):
                return out
        return value
    if origin is tuple and isinstance(value, list):
        item = typing.get_args(hint)[0]
        return tuple(_from_toml(v, item) for v in value)
    if hint is float and type(value) is int:
        return float(value)
    return value
