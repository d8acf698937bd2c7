"""A session file as input to re-processing: what kind it is, its embedded config, its raw bytes.

Why a module of its own, in ``limbd.sinks``: ``limbd process`` and ``limbd report`` both read a
limbd ``.mcap`` recording or an ``.mtb`` / raw XBus log and feed its frames to the pipeline; what
they share belongs below both of them (the report must not import a command module). It imports
neither the mcap library, the pipeline nor ``limbd.config`` at import time, so a verb that only
needs :func:`read_head` (``limbd info``, through ``mcap_reader``) starts fast.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from limbd.errors import ConfigError, UsageError
from limbd.sinks.recording_names import MCAP_MAGIC, RAW_TOPIC

if TYPE_CHECKING:
    from limbd.config import Config

#: bytes read at a time from an ``.mtb`` / raw XBus log
CHUNK = 1 << 16
#: the ``[tables]`` of an embedded config that re-processing uses (the rest is the live daemon's)
PROCESSING_TABLES = ("device", "segments", "body", "estimator", "calibration")


def read_head(src: Path, error: type[UsageError] = UsageError) -> tuple[bytes, int]:
    """The first bytes of an input (enough to tell an MCAP file) and its size, or the one-line
    ``error`` (a :class:`UsageError`) that says why it cannot be read."""
    try:
        with open(src, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
        return head, src.stat().st_size
    except FileNotFoundError:
        raise error(f"{src}: no such file") from None
    except IsADirectoryError:
        raise error(f"{src}: is a directory") from None
    except OSError as exc:
        raise error(f"{src}: cannot read: {exc.strerror}") from None


def is_mcap(src: Path) -> bool:
    """Whether ``src`` is an MCAP file (by its magic; :class:`UsageError` if it cannot be read)."""
    return read_head(src)[0] == MCAP_MAGIC


def processing_config(path: str | None, mcap: Path | None) -> Config:
    """The config to re-process with: ``path`` if given, else the one a recording embeds (its
    processing tables), else the defaults (an ``.mtb`` carries none; an older limbd's config that
    no longer validates falls back to the defaults too)."""
    from limbd.config import Config, config_from_dict, load_config  # here: `limbd info` reads no config

    if path:
        return load_config(path)
    if mcap is not None:
        from limbd.sinks.mcap_reader import read_metadata

        embedded = read_metadata(mcap).get("config")
        if embedded and "json" in embedded:
            data = json.loads(embedded["json"])
            data = {k: v for k, v in data.items() if k in PROCESSING_TABLES}
            try:
                return config_from_dict(_without_nulls(data), f"{mcap} (embedded config)")
            except ConfigError:
                pass
    return Config()


def recorded_product_codes(mcap: Path) -> dict[int, str | None]:
    """Device id → product code, from the ``bus`` metadata the daemon records at bring-up (empty
    for a recording without one, e.g. one re-processed from an ``.mtb``)."""
    from limbd.sinks.mcap_reader import read_metadata

    devices = read_metadata(mcap).get("bus", {}).get("devices")
    out: dict[int, str | None] = {}
    try:
        for d in json.loads(devices) if devices else ():
            out[int(str(d["device_id"]), 0)] = d.get("product_code")
    except (ValueError, TypeError, KeyError):
        return {}  # an older or foreign layout: the config's ranges apply
    return out


def session_start_ns(src: Path) -> int:
    """The source session's time base: its first pose's ``stamp_ns`` minus its ``t`` (what the
    daemon used), else the log time of its first raw frame; 0 if it has neither."""
    from limbd.sinks.mcap_reader import iter_messages

    for msg in iter_messages(src, ("/limb/pose", RAW_TOPIC)):
        if msg.topic == RAW_TOPIC:
            return msg.log_time_ns
        try:
            pose = msg.json()
            return int(pose["stamp_ns"]) - round(float(pose["t"]) * 1e9)
        except (ValueError, KeyError, TypeError):
            return msg.log_time_ns
    return 0


def _without_nulls(data: Any) -> Any:
    """Drop the ``None`` values ``asdict()`` leaves: TOML (and so ``config_from_dict``) has no null."""
    if isinstance(data, dict):
        return {k: _without_nulls(v) for k, v in data.items() if v is not None}
    return data


def iter_raw_input(src: Path, mcap: bool, state: Any = None) -> Iterator[tuple[bytes, int]]:
    """``(bytes, log_time_ns)`` to feed a pipeline: a recording's ``/xbus/raw`` frames with their
    log times (up to a truncation, which ``state``, a ``ScanState``, then tells), or an ``.mtb``
    log's bytes in :data:`CHUNK` pieces (log time 0: a log has no clock)."""
    if mcap:
        from limbd.sinks.mcap_reader import iter_messages

        for msg in iter_messages(src, (RAW_TOPIC,), state):
            yield msg.data, msg.log_time_ns
        return
    with open(src, "rb") as f:
        while chunk := f.read(CHUNK):
            yield chunk, 0
