"""The pipeline on synthetic logs in every output mode the daemon can configure.

Same walk, same seed: raw (host calibration) and fixed-point outputs must give the same strides
as calibrated float, within what their quantisation allows. Real files, real decoder, no mocks.
"""

from __future__ import annotations

import pytest

from limbd.config import Config, config_from_dict
from limbd.errors import ConfigError
from limbd.pipeline import Fanout, Pipeline, Sink
from limbd.sim.gait import generate
from limbd.sim.mtb import mtb_frames


class Collect(Sink):
    def __init__(self) -> None:
        self.poses: list[dict] = []
        self.strides: list[dict] = []
        self.events: list[tuple[str, dict]] = []
        self.raw_frames = 0

    def raw(self, frame: bytes, recv_ns: int, seq: int) -> None:
        self.raw_frames += 1

    def pose(self, msg, payload):
        self.poses.append(msg)

    def stride(self, msg, payload):
        self.strides.append(msg)

    def event(self, kind, detail):
        self.events.append((kind, detail))


@pytest.fixture(scope="module")
def walk():
    return generate("straight", rate_hz=100.0, seed=3)


def _run(frames: list[bytes], config: Config) -> tuple[Pipeline, Collect]:
    sink = Collect()
    p = Pipeline(config, sink)
    for f in frames:
        p.feed(f)
    p.finish()
    return p, sink


@pytest.fixture(scope="module")
def reference(walk):
    return _run(mtb_frames(walk), Config())


@pytest.mark.parametrize(
    ("kwargs", "config"),
    [
        ({"output": "raw"}, {"device": {"output": "raw"}}),
        ({"output": "raw"}, {}),  # raw is recognised from the Configuration, whatever our config says
        ({"data_format": "fp1220"}, {}),
        ({"data_format": "fp1632"}, {}),
        ({"orientation": "quat", "temperature": True}, {}),
    ],
)
def test_every_output_mode_gives_the_same_walk(walk, reference, kwargs, config):
    ref_pipe, ref = reference
    pipe, got = _run(mtb_frames(walk, **kwargs), config_from_dict(config))
    assert pipe.stats.samples == ref_pipe.stats.samples == walk.n
    assert len(got.strides) == len(ref.strides) == len(walk.truth.strides)
    for a, b in zip(got.strides, ref.strides, strict=True):
        assert a["length_m"] == pytest.approx(b["length_m"], abs=0.01)  # 16-bit raw ADC vs float
    assert got.events[0][0] == "configuration"
    assert got.raw_frames == walk.n + 1


def test_segment_mapping_by_device_id(walk):
    frames = mtb_frames(walk)
    from limbd.sim.mtb import DEVICE_IDS

    foot_did = DEVICE_IDS[2]
    cfg = config_from_dict({"segments": {"thigh": 0, "shank": 0, "foot": f"0x{foot_did:08X}"}})
    _, got = _run(frames, cfg)
    assert set(got.poses[0]["segments"]) == {"foot"}
    assert len(got.strides) == len(walk.truth.strides)


def test_a_segment_the_bus_does_not_have_is_a_config_error(walk):
    cfg = config_from_dict({"segments": {"thigh": 0, "shank": 0, "foot": "0x00ABCDEF"}})
    with pytest.raises(ConfigError, match="not on the bus"):
        _run(mtb_frames(walk)[:5], cfg)


def test_lost_samples_are_counted_and_bridged(walk):
    frames = mtb_frames(walk)
    holes = set(range(1500, 1510)) | {2000}
    pipe, got = _run([f for i, f in enumerate(frames) if i - 1 not in holes], Config())
    assert pipe.stats.lost_samples == len(holes) and pipe.stats.gaps == 2
    flagged = [p for p in got.poses if p["missing"]]
    assert sorted(p["missing"] for p in flagged) == [1, 10]
    assert len(got.strides) == len(walk.truth.strides)


def test_offline_summary_without_per_sample_poses_is_identical(walk):
    """``process`` without --out skips building poses; its last pose and strides must not change."""
    frames = mtb_frames(walk)
    full, got = _run(frames, Config())
    lazy = Pipeline(Config())  # no sink: nothing wants poses -> the estimator builds none
    for f in frames:
        lazy.feed(f)
    assert lazy._last_pose_est is not None, "the lazy path was not taken"
    assert lazy.stats.poses == full.stats.poses == len(got.poses)
    assert lazy.last_pose == got.poses[-1] == full.last_pose
    assert lazy.strides == full.strides and lazy.strides


class CountImu(Sink):
    def __init__(self, want: bool) -> None:
        self.want, self.imus, self.poses = want, 0, 0

    def imu(self, segment: str, msg: dict, payload: bytes) -> None:
        self.imus += 1

    def pose(self, msg: dict, payload: bytes) -> None:
        self.poses += 1

    def imu_wanted(self, segment: str) -> bool:
        return self.want


def test_no_imu_sample_is_built_when_no_sink_wants_it(walk, reference) -> None:
    """``imu_wanted`` False on every sink: the same poses, and not one ImuSample built or encoded;
    one sink that wants them is enough for every sample of every segment."""
    frames = mtb_frames(walk)
    alone = CountImu(False)
    p = Pipeline(Config(), Fanout([alone]))
    for f in frames:
        p.feed(f)
    off, on = CountImu(False), CountImu(True)
    p2 = Pipeline(Config(), Fanout([off, on]))
    for f in frames:
        p2.feed(f)
    assert alone.poses == len(reference[1].poses) and alone.imus == 0
    assert on.imus == 3 * p2.stats.samples and off.imus == on.imus  # Fanout hands a built sample to all


def test_the_recorder_sink_writes_the_recorders_own_topics() -> None:
    """``limbd.outputs`` names the raw and IMU topics itself (importing the recorder would pull
    ``mcap`` into every verb); they must stay the recorder's."""
    from limbd import outputs
    from limbd.sinks import mcap_recorder

    assert outputs.RAW_TOPIC == mcap_recorder.RAW_TOPIC
    assert outputs.IMU_TOPIC in mcap_recorder.JSON_TOPICS


class NoImu(CountImu):
    """A sink that says it never takes IMU samples: it must be neither asked nor handed one."""

    wants_imu = False

    def imu_wanted(self, segment: str) -> bool:
        raise AssertionError("a sink with wants_imu = False was asked imu_wanted")

    def imu(self, segment, msg, payload) -> None:
        raise AssertionError("a sink with wants_imu = False was handed an ImuSample")


def test_a_sink_that_wants_no_imu_is_left_out_of_the_imu_path(walk) -> None:
    """The daemon's set (publisher, recorder with ``imu = false``, log sink): the Fanout's ``imu``
    and ``imu_wanted`` are the one IMU sink's own bound methods, no loop over the others."""
    from limbd.outputs import EstimatorLogSink, RecorderSink
    from limbd.sinks.mcap_recorder import DisabledRecorder

    frames = mtb_frames(walk)
    on, off = CountImu(True), NoImu(True)
    rec = RecorderSink(DisabledRecorder(), imu=False)
    fan = Fanout([on, off, rec, EstimatorLogSink()])
    assert fan.imu == on.imu and fan.imu_wanted == on.imu_wanted
    p = Pipeline(Config(), fan)
    for f in frames:
        p.feed(f)
    assert on.imus == 3 * p.stats.samples and off.imus == 0 and off.poses == on.poses > 0
    nobody = Fanout([off, EstimatorLogSink()])
    assert not nobody.wants_imu and nobody.imu_wanted("foot") is False
