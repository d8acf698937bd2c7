"""A minimal loader for one real foot-IMU trial of ``shared/datasets/real_foot_walks/vicon``.

Why here and not the bench's converter: the report's browser test needs one real session, and
``bench/realdata.py`` (the full converter, another branch) was not merged when it was written.
One ``.mat`` trial (``imu`` N×6: specific force m/s², rate rad/s, 200 Hz) is encoded through
limbd's own XBus encoder as a one-MTx Xbus Master log (calibrated float acc/gyr/mag; the
dataset has no magnetometer, so mag is a constant the foot-only config never uses), exactly the
bytes an Xbus Master would send: one Configuration, then one MTData per sample.
"""

from __future__ import annotations

import os
from pathlib import Path

from limbd.sim.mtb import configuration_for, output_setup
from limbd.xbus.frame import encode_frame
from limbd.xbus.messages import configuration_payload
from limbd.xbus.mid import MID
from limbd.xbus.mtdata import SensorData, codec_for

RATE_HZ = 200.0
FOOT_ONLY_TOML = """\
[device]
sample_rate_hz = 200.0
[segments]
thigh = 0
shank = 0
foot = 1
[body]
side = "right"
[estimator]
use_magnetometer = false
"""


def shared_dir() -> Path:
    env = os.environ.get("LIMBD_SHARED")
    return Path(env) if env else Path(__file__).resolve().parents[1].parent / "shared"


def vicon_trial(n: int) -> Path:
    """The n-th (1-based, by file name) Vicon trial."""
    files = sorted((shared_dir() / "datasets" / "real_foot_walks" / "vicon").glob("*.mat"))
    return files[n - 1]


def write_mtb(mat: Path, out: Path) -> int:
    """Encode the trial as an ``.mtb``; returns the number of samples."""
    from scipy.io import loadmat

    imu = loadmat(str(mat))["imu"]
    mode, settings = output_setup("calibrated", "float")
    cfg = configuration_for(RATE_HZ, mode, settings, 1)
    codec = codec_for(cfg.devices, xbus=True)
    frames = [encode_frame(0xFF, MID.Configuration, configuration_payload(cfg))]
    mag = (1.0, 0.0, 0.0)
    for i, row in enumerate(imu.tolist()):
        data = SensorData(acc=tuple(row[0:3]), gyr=tuple(row[3:6]), mag=mag)
        frames.append(encode_frame(0xFF, MID.MTData, codec.encode(i & 0xFFFF, [data])))
    out.write_bytes(b"".join(frames))
    return len(imu)
