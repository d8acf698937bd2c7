"""The fast encoders print exactly the bytes of the generic one.

Why this file exists: ``limbd.sinks.messages.encode`` dispatches LimbPose / ImuSample dicts to
hand-written formatters and ``foxglove.frame_transforms_json`` writes ``/tf`` without dicts. Any
byte they print differently from ``encode_generic`` (the ``_clean`` + ``json`` reference) would
change what is published and recorded, so hypothesis throws the real shapes at both — None
fields, missing and extra segments and keys, negative zero, tiny / huge / non-finite floats, ints
and bools where floats are usual — and the real pipeline output over ``fixtures/straight.mtb``
is compared message by message.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from limbd.sinks import foxglove as fx
from limbd.sinks import messages as m

FIXTURE = Path(__file__).resolve().parent.parent / "fixtures" / "straight.mtb"

# Floats of every kind the formatter must get right: the generic path's rounding boundaries
# (x.5e-6 ties, 1e-4 where repr switches to an exponent, 5e-7 where it rounds to 0), -0.0,
# integral values, the |x| < 1e9 fast-path limit, and non-finite ones (-> null).
EDGES = [
    0.0,
    -0.0,
    1.0,
    -2.0,
    0.5e-6,
    -0.5e-6,
    4.9999999e-7,
    5.0000001e-7,
    1e-6,
    -1e-6,
    9.9995e-5,
    9.99949e-5,
    9.9996e-5,
    1e-4,
    -1e-4,
    1.05e-5,
    1.5e-6,
    0.1234565,
    0.0000125,
    2.5e-6,
    123.4564995,
    999_999_999.9999994,
    1e9,
    -1e9,
    4294967296.5,
    1e15,
    1e16,
    1e300,
    5e-324,
    math.pi,
    -math.e,
    math.nan,
    math.inf,
    -math.inf,
]

finite = st.one_of(
    st.floats(min_value=-10.0, max_value=10.0),
    st.floats(min_value=-2e-4, max_value=2e-4),
    st.floats(min_value=-1.5e9, max_value=1.5e9),
    st.sampled_from(EDGES),
    # exact 6-decimal values and their half-way points: where rounding decides
    st.integers(-(10**10), 10**10).map(lambda k: k / 1e6),
    st.integers(-(10**8), 10**8).map(lambda k: (k + 0.5) / 1e6),
)
#: what the fast path formats itself (its limit is |x| < 1e9)
in_range = finite.filter(lambda x: abs(x) < 1e9)
floats = st.one_of(finite, finite, finite, st.floats(allow_nan=True, allow_infinity=True))
# where a float is usual, now and then something else: an int, a bool, None
odd_numbers = st.one_of(*[floats] * 12, st.integers(-(10**6), 10**6), st.booleans(), st.none())
names = st.one_of(
    st.sampled_from(["thigh", "shank", "foot"]),
    st.text(min_size=0, max_size=8),  # quotes, backslashes, control characters, %, non-ASCII
)


def vec(n: int, clean: bool, num: st.SearchStrategy[float] = floats, nullable: bool = True) -> st.SearchStrategy[Any]:
    """A plain n-vector (list or tuple); unless ``clean`` now and then the wrong length or type."""
    exact = st.lists(num if clean else odd_numbers, min_size=n, max_size=n)
    options = [exact, exact, exact, exact.map(tuple)] + ([st.none()] if nullable else [])
    if not clean:
        options += [st.lists(floats, min_size=0, max_size=n + 2), st.sampled_from(["x", 1.0, {"x": 1.0}])]
    return st.one_of(*options)


@st.composite
def poses(draw: st.DrawFn) -> dict[str, Any]:
    """A dict shaped like ``LimbPose.to_message()`` + ``stamp_ns``; "clean" ones (the shape the
    estimator makes, any floats) take the fast path, the others are bent on purpose."""
    mode = draw(st.sampled_from(["fast"] * 5 + ["floats"] * 2 + ["bent"] * 3))
    clean = mode != "bent"
    num = in_range if mode == "fast" else floats if clean else odd_numbers
    seg_names = draw(st.lists(names, max_size=4, unique=True))
    segments: dict[str, Any] = {s: {"q": draw(vec(4, clean, num, nullable=False))} for s in seg_names}
    if not clean and segments and draw(st.booleans()):
        segments[seg_names[0]]["x"] = 1.0  # an extra key inside a segment
    foot_options = [st.none(), st.fixed_dictionaries({"position": vec(3, clean, num), "velocity": vec(3, clean, num)})]
    if not clean:
        foot_options.append(st.fixed_dictionaries({"velocity": vec(3, clean, num), "position": vec(3, clean, num)}))
    msg: dict[str, Any] = {
        "t": draw(num),
        "seq": draw(st.integers(0, 2**40) if clean else st.one_of(st.integers(), st.booleans(), floats)),
        "stamp_ns": draw(st.integers(0, 2**63) if clean else st.one_of(st.integers(-(2**70), 2**70), floats)),
        "segments": segments,
        "foot": draw(st.one_of(*foot_options)),
        "joints": {
            "ankle": draw(vec(3, clean, num)),
            "knee": draw(vec(3, clean, num)),
            "hip": draw(vec(3, clean, num)),
        },
        "angles_deg": {
            "hip_flexion": draw(st.one_of(num, st.none())),
            "knee_flexion": draw(st.one_of(num, st.none())),
            "ankle_dorsiflexion": draw(st.one_of(num, st.none())),
        },
        "phase": draw(st.one_of(st.none(), st.sampled_from(["heel_strike", "foot_flat", "heel_off", "swing"]), names)),
        "stance": draw(st.booleans() if clean else st.one_of(st.booleans(), st.integers(0, 1))),
        "stride": draw(st.integers(0, 10**6) if clean else st.one_of(st.integers(0, 10**6), st.booleans())),
        "missing": draw(st.integers(0, 1000)),
        "mag_used": {
            s: draw(st.booleans() if clean else st.one_of(st.booleans(), st.integers(0, 1))) for s in seg_names
        },
        "frame_provisional": draw(st.booleans()),
    }
    if draw(st.booleans()):
        msg["replay"] = draw(st.booleans() if clean else st.one_of(st.booleans(), st.integers(0, 1), st.none()))
    return msg if clean else _drop_or_extra(draw, msg)


@st.composite
def imu_samples(draw: st.DrawFn) -> dict[str, Any]:
    """A dict shaped like the pipeline's ``limbd.ImuSample``; clean or bent, as for poses."""
    mode = draw(st.sampled_from(["fast"] * 5 + ["floats"] * 2 + ["bent"] * 3))
    clean = mode != "bent"
    num = in_range if mode == "fast" else floats if clean else odd_numbers
    msg: dict[str, Any] = {
        "segment": draw(names),
        "bid": draw(st.integers(0, 255) if clean else st.one_of(st.integers(0, 255), st.booleans())),
        "t": draw(num),
        "seq": draw(st.integers(0, 2**40)),
        "stamp_ns": draw(st.integers(0, 2**63) if clean else st.one_of(st.integers(0, 2**63), floats)),
        "acc": draw(vec(3, clean, num, nullable=not clean)),
        "gyr": draw(vec(3, clean, num, nullable=not clean)),
        "mag": draw(vec(3, clean, num)),
    }
    if draw(st.booleans()):
        msg["replay"] = draw(st.booleans() if clean else st.one_of(st.booleans(), st.none()))
    return msg if clean else _drop_or_extra(draw, msg)


def _drop_or_extra(draw: st.DrawFn, msg: dict[str, Any]) -> dict[str, Any]:
    """Now and then a key missing, an extra key, or the keys in another order."""
    what = draw(st.sampled_from(["as is"] * 3 + ["drop", "extra", "reorder"]))
    keys = list(msg)
    if what == "drop":
        del msg[draw(st.sampled_from(keys))]
    elif what == "extra":
        msg[draw(st.sampled_from(["x", "segment", "extra"]))] = draw(odd_numbers)
    elif what == "reorder":
        msg = dict(reversed(list(msg.items())))
    return msg


def _same(fast: Any, msg: Any) -> None:
    """``fast(msg)`` and ``encode_generic(msg)`` give the same bytes, or both raise the same."""
    try:
        want = m.encode_generic(msg)
    except Exception as exc:
        with pytest.raises(type(exc)):
            fast(msg)
        return
    assert fast(msg) == want


SETTINGS = settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(poses())
def test_pose_fast_equals_generic(msg: dict[str, Any]) -> None:
    _same(m.encode, msg)
    _same(m.encode_pose, msg)


@SETTINGS
@given(imu_samples())
def test_imu_fast_equals_generic(msg: dict[str, Any]) -> None:
    _same(m.encode, msg)
    _same(m.encode_imu, msg)


@SETTINGS
@given(poses(), st.one_of(st.integers(-(10**10), 2**63), st.sampled_from([0, 5, 1_765_000_000_123_456_789])))
def test_tf_fast_equals_generic(pose: dict[str, Any], stamp_ns: int) -> None:
    try:
        tf = fx.frame_transforms(pose, stamp_ns)
    except Exception as exc:  # a pose chain() cannot take: the fast path fails the same way
        with pytest.raises(type(exc)):
            fx.frame_transforms_json(pose, stamp_ns)
        return
    want = None if tf is None else m.encode_generic(tf)
    assert fx.frame_transforms_json(pose, stamp_ns) == want


@settings(max_examples=3000, deadline=None)
@given(st.lists(floats, min_size=1, max_size=40))
def test_float_texts_are_repr_of_round6(values: list[float]) -> None:
    texts = m.float_texts(values)
    if texts is not None:
        assert texts == [repr(round(x, 6)) for x in values]
    else:  # declined only for what the fast path leaves to the generic one
        assert any(not math.isfinite(x) or abs(x) >= 1e9 for x in values)


def test_float_texts_on_a_grid_around_every_boundary() -> None:
    """Deterministic sweep: every 6-decimal step and half-step near 0, 1e-4, 1, 1e3 and 1e9."""
    values: list[float] = []
    for centre in (0.0, 1e-4, -1e-4, 1.0, -1.0, 1234.5, 999_999_999.0):
        k0 = round(centre * 1e6)
        for k in range(k0 - 300, k0 + 300):
            values += [k / 1e6, (k + 0.5) / 1e6, math.nextafter(k / 1e6, math.inf), math.nextafter(k / 1e6, -math.inf)]
    values = [v for v in values if abs(v) < 1e9]
    for i in range(0, len(values), 40):
        chunk = values[i : i + 40]
        assert m.float_texts(chunk) == [repr(round(x, 6)) for x in chunk]


def test_fast_paths_decline_what_they_were_not_written_for() -> None:
    """The generic path is taken (and so the bytes are right) for ints, numpy, NaN, huge."""
    assert m.float_texts([1.0, 2]) is None
    assert m.float_texts([1.0, True]) is None
    assert m.float_texts([1.0, math.nan]) is None
    assert m.float_texts([1e9]) is None
    np = pytest.importorskip("numpy")
    assert m.float_texts([np.float64(0.5)]) is None
    pose = _real_messages()[0][-1]
    assert m._pose_fast(pose) is not None  # the real shape does take the fast path
    assert m._pose_fast({**pose, "foot": {"position": np.array([1.0, 2.0, 3.0]), "velocity": None}}) is None


_CACHE: dict[str, Any] = {}


def _real_messages() -> tuple[list[dict[str, Any]], list[dict[str, Any]], list[bytes], list[bytes]]:
    """Every pose and ImuSample (and the payloads the pipeline encoded) of fixtures/straight.mtb."""
    if "real" not in _CACHE:
        from limbd.config import Config
        from limbd.pipeline import Pipeline, Sink

        class Collect(Sink):
            def __init__(self) -> None:
                self.poses: list[dict[str, Any]] = []
                self.imus: list[dict[str, Any]] = []
                self.pose_payloads: list[bytes] = []
                self.imu_payloads: list[bytes] = []

            def pose(self, msg: dict[str, Any], payload: bytes) -> None:
                self.poses.append(msg)
                self.pose_payloads.append(payload)

            def imu(self, segment: str, msg: dict[str, Any], payload: bytes) -> None:
                self.imus.append(msg)
                self.imu_payloads.append(payload)

        sink = Collect()
        p = Pipeline(Config(), sink)
        p.feed(FIXTURE.read_bytes())
        p.finish()
        _CACHE["real"] = (sink.poses, sink.imus, sink.pose_payloads, sink.imu_payloads)
    return _CACHE["real"]


def test_real_pipeline_messages_are_byte_identical() -> None:
    poses_, imus, pose_payloads, imu_payloads = _real_messages()
    assert len(poses_) > 1000 and len(imus) > 3000
    fast_taken = 0
    for msg, payload in zip(poses_, pose_payloads, strict=True):
        want = m.encode_generic(msg)
        assert payload == want  # what the pipeline handed to the sinks
        assert m.encode_pose(msg) == want
        assert m.encode({**msg, "replay": True}) == m.encode_generic({**msg, "replay": True})
        tf = fx.frame_transforms(msg, msg["stamp_ns"])
        assert fx.frame_transforms_json(msg, msg["stamp_ns"]) == (None if tf is None else m.encode_generic(tf))
        fast_taken += m._pose_fast(msg) is not None
    for msg, payload in zip(imus, imu_payloads, strict=True):
        assert payload == m.encode_generic(msg) == m.encode_imu(msg)
    assert fast_taken == len(poses_)  # the fixture's poses all take the fast path


def test_real_worn_subsets_and_replayed_json() -> None:
    """Foot-only / shank+foot poses, and a pose read back from JSON (what ``replay`` encodes)."""
    import json

    poses_, imus, _pp, _ip = _real_messages()
    for msg in poses_[::50]:
        for keep in (("foot",), ("shank", "foot"), ("thigh",)):
            sub = {
                **msg,
                "segments": {s: v for s, v in msg["segments"].items() if s in keep},
                "mag_used": {s: v for s, v in msg["mag_used"].items() if s in keep},
                "foot": msg["foot"] if "foot" in keep else None,
                "phase": msg["phase"] if "foot" in keep else None,
            }
            assert m.encode(sub) == m.encode_generic(sub)
            tf = fx.frame_transforms(sub, sub["stamp_ns"])
            assert fx.frame_transforms_json(sub, sub["stamp_ns"]) == (None if tf is None else m.encode_generic(tf))
        replayed = json.loads(m.encode(msg))
        replayed["replay"] = True
        assert m.encode(replayed) == m.encode_generic(replayed)
    for msg in imus[::50]:
        replayed = json.loads(m.encode(msg))
        replayed["replay"] = True
        assert m.encode(replayed) == m.encode_generic(replayed)


def _recorded(out: Path) -> dict[str, list[bytes]]:
    from limbd.commands.process import process_file
    from limbd.config import Config
    from limbd.sinks.mcap_reader import iter_messages

    process_file(FIXTURE, Config(), out=str(out))
    topics: dict[str, list[bytes]] = {}
    for rec in iter_messages(out):
        topics.setdefault(rec.topic, []).append(bytes(rec.data))
    return topics


def test_process_out_mcap_is_byte_identical_to_the_generic_encoders(tmp_path: Path, monkeypatch: Any) -> None:
    """``limbd process --out`` with the fast encoders vs with every encoder forced generic:
    each channel's messages (pose, imu, /tf, stride, scene, raw) are the same bytes."""
    import limbd.pipeline

    fast = _recorded(tmp_path / "fast.mcap")

    def tf_generic(pose: dict[str, Any], stamp_ns: int) -> bytes | None:
        tf = fx.frame_transforms(pose, stamp_ns)
        return None if tf is None else m.encode_generic(tf)

    monkeypatch.setattr(m, "encode", m.encode_generic)
    monkeypatch.setattr(limbd.pipeline, "encode", m.encode_generic)
    monkeypatch.setattr(fx, "frame_transforms_json", tf_generic)
    generic = _recorded(tmp_path / "generic.mcap")
    assert {k: len(v) for k, v in fast.items()} == {k: len(v) for k, v in generic.items()}
    assert {"/limb/pose", "/limb/imu", "/tf"} <= set(fast)
    for topic in generic:
        assert fast[topic] == generic[topic], topic


def test_import_self_check_passed_and_disabling_falls_back(monkeypatch: Any) -> None:
    """On CPython the import-time check enables the fast paths; disabled, the bytes are the same."""
    assert m._ENABLED and m._self_check()
    pose = _real_messages()[0][100]
    want = m.encode_generic(pose)
    monkeypatch.setattr(m, "_ENABLED", False)
    assert m.float_texts([1.0]) is None
    assert m._pose_fast(pose) is None
    assert m.encode(pose) == want
    assert fx.frame_transforms_json(pose, pose["stamp_ns"]) == m.encode_generic(
        fx.frame_transforms(pose, pose["stamp_ns"])
    )
