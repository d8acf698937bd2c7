"""Sample limbd messages shaped like what the daemon publishes (shared by the schema, client,
recorder and CLI tests; the schema tests check these validate, so the others can trust them)."""

from __future__ import annotations

import math
import time


def sample_pose(i: int = 0, *, worn: tuple[str, ...] = ("thigh", "shank", "foot")) -> dict:
    """A pose shaped like ``limbd.estimator.types.LimbPose.to_message()``."""
    a = 0.4 * math.sin(i / 15.0)
    q = [math.cos(a / 2), 0.0, math.sin(a / 2), 0.0]
    x = 0.01 * i
    return {
        "t": i / 100.0,
        "seq": i,
        "stamp_ns": 1_765_000_000_000_000_000 + i * 10_000_000,
        "segments": {s: {"q": list(q)} for s in worn},
        "foot": {"position": [x + 0.12, 0.0, 0.06], "velocity": [1.0, 0.0, 0.0]} if "foot" in worn else None,
        "joints": {
            "ankle": [x, 0.0, 0.09] if "shank" in worn or "foot" in worn else None,
            "knee": [x + 0.43 * math.sin(a), 0.0, 0.09 + 0.43 * math.cos(a)] if "shank" in worn else None,
            "hip": [x, 0.0, 1.04] if "thigh" in worn else None,
        },
        "angles_deg": {
            "hip_flexion": 12.5,
            "knee_flexion": 30.0 if "thigh" in worn else None,
            "ankle_dorsiflexion": 2.0,
        },
        "phase": ("heel_strike", "foot_flat", "heel_off", "swing")[i % 4] if "foot" in worn else None,
        "stance": i % 4 == 1,
        "stride": i // 100,
        "missing": 0,
        "mag_used": {s: False for s in worn},
        "frame_provisional": False,
    }


def sample_stride(k: int = 0) -> dict:
    return {
        "index": k,
        "t_start": k * 1.1,
        "t_end": k * 1.1 + 1.1,
        "length_m": 1.3,
        "length_3d_m": 1.31,
        "height_change_m": 0.0,
        "duration_s": 1.1,
        "speed_mps": 1.3 / 1.1,
        "phases_s": {"heel_strike": 0.1, "foot_flat": 0.3, "heel_off": 0.2, "swing": 0.5},
        "start": [1.3 * k, 0.0, 0.0],
        "end": [1.3 * (k + 1), 0.0, 0.0],
        "clearance_m": 0.12,
    }


def sample_imu(segment: str = "foot", i: int = 0) -> dict:
    return {
        "segment": segment,
        "t": i / 100,
        "seq": i,
        "stamp_ns": time.time_ns(),
        "bid": 3,
        "acc": [0.1, 0.2, 9.81],
        "gyr": [0.01, -0.02, 0.0],
        "mag": [0.3, 0.0, -0.9],
    }


def sample_status(recording: dict | None = None) -> dict:
    return {
        "stamp_ns": time.time_ns(),
        "t": 12.0,
        "uptime_s": 13.2,
        "version": "0.1.0",
        "link": {"state": "connected", "port": "/dev/rfcomm0", "since_s": 12.0, "reconnects": 0},
        "device": {"master_id": "0x00030001", "sensors": 3, "battery_pct": None},
        "rate_hz": 100.0,
        "measured_rate_hz": 99.8,
        "frames": 1200,
        "samples": 1200,
        "lost_samples": 2,
        "checksum_errors": 0,
        "garbage_bytes": 0,
        "reconnects": 0,
        "recording": recording
        or {
            "state": "ok",
            "file": "/x/limbd.mcap.part",
            "bytes": 1,
            "messages": 3,
            "files": 0,
            "gaps": 0,
            "error": None,
        },
        "replay": False,
    }


def sample_info() -> dict:
    return {
        "version": "0.1.0",
        "prefix": "limbd/host/right_leg",
        "started_ns": time.time_ns(),
        "port": "/dev/rfcomm0",
        "bus": {
            "master_id": "0x00030001",
            "firmware": "2.5.1",
            "product_code": "XM-B-XB3",
            "rate_hz": 100.0,
            "devices": [{"bid": 1, "device_id": "0x00321F07", "output": "calibrated float", "data_length": 36}],
        },
        "devices": [
            {"bid": 1, "device_id": "0x00321F07", "segment": "thigh"},
            {"bid": 2, "device_id": "0x00321F08", "segment": "shank"},
            {"bid": 3, "device_id": "0x00321F09", "segment": "foot"},
        ],
        "segments": {"thigh": 1, "shank": 2, "foot": 3},
        "rate_hz": 100.0,
        "config": {"body": {"side": "right"}},
        "keys": {"pose": "limbd/host/right_leg/pose"},
        "commands": [],
    }
