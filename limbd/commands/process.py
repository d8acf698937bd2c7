"""Re-run the estimator over a recording's raw frames, as fast as possible.

FILE is a limbd ``.mcap`` recording (its ``/xbus/raw`` channel; its embedded config is used
unless --config is given) or a raw XBus byte stream / ``.mtb`` log (Configuration first). The
poses, strides and IMU samples go to --out (MCAP, the same channels as a live recording), and a
JSON summary (n_strides, distance_m, distance_3d_m, strides, final_position, ...) to --summary
or, without it, to stdout.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from limbd.config import Config, config_from_dict, load_config
from limbd.errors import ConfigError, UsageError
from limbd.pipeline import Fanout, Pipeline, Sink, not_aligned_hint

MCAP_MAGIC = b"\x89MCAP0\r\n"
CHUNK = 1 << 16


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE", help=".mcap recording, .mtb log or raw XBus stream")
    p.add_argument("--config", metavar="CFG", help="limbd.toml ([segments], [body], [estimator] are used)")
    p.add_argument("--out", metavar="OUT.mcap", help="write poses, strides and IMU samples to this MCAP file")
    p.add_argument("--summary", metavar="SUMMARY.json", help="write the summary here instead of stdout")
    p.add_argument("--no-imu", action="store_true", help="leave /limb/imu out of --out")


def run(args: argparse.Namespace) -> int:
    src = Path(args.file)
    try:
        with open(src, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
        size = src.stat().st_size
    except FileNotFoundError:
        raise UsageError(f"{src}: no such file") from None
    except IsADirectoryError:
        raise UsageError(f"{src}: is a directory") from None
    except OSError as exc:
        raise UsageError(f"{src}: cannot read: {exc.strerror}") from None
    is_mcap = head == MCAP_MAGIC
    config = _config(args.config, src if is_mcap else None)
    result = process_file(src, config, out=args.out, imu=not args.no_imu, is_mcap=is_mcap, size=size)
    if not result["aligned"] and result["samples"]:
        # never a silent success with 0 strides: the summary says it too ("aligned": false)
        print(f"limbd process: {src}: never aligned: {not_aligned_hint(config)}", file=sys.stderr)
    text = json.dumps(result, indent=2)
    if args.summary:
        _write_atomically(Path(args.summary), text + "\n")
    else:
        print(text)
    return 0


def _config(path: str | None, mcap: Path | None) -> Config:
    if path:
        return load_config(path)
    if mcap is not None:
        from limbd.sinks.mcap_reader import read_metadata

        embedded = read_metadata(mcap).get("config")
        if embedded and "json" in embedded:
            data = json.loads(embedded["json"])
            data = {k: v for k, v in data.items() if k in ("device", "segments", "body", "estimator", "calibration")}
            try:
                return config_from_dict(_lists(data), f"{mcap} (embedded config)")
            except ConfigError:
                pass  # an older limbd's config: fall back to the defaults, as for a .mtb
    return Config()


def _lists(data: Any) -> Any:
    """Drop the ``None`` values ``asdict()`` leaves: TOML (and so ``config_from_dict``) has no null."""
    if isinstance(data, dict):
        return {k: _lists(v) for k, v in data.items() if v is not None}
    return data


def process_file(
    src: Path, config: Config, *, out: str | None = None, imu: bool = True, is_mcap: bool | None = None, size: int = 0
) -> dict[str, Any]:
    """Run the pipeline over ``src`` and return the summary (also used by tests and benchmarks)."""
    from limbd.progress import Progress

    if is_mcap is None:
        with open(src, "rb") as f:
            is_mcap = f.read(len(MCAP_MAGIC)) == MCAP_MAGIC
    sinks: list[Sink] = []
    recorder = None
    if out:
        from limbd.outputs import RecorderSink

        out_path = Path(out)
        recorder = _OneFileRecorder(out_path, config, src)
        sinks.append(RecorderSink(recorder.recorder, live=False, imu=imu))
    pipeline = Pipeline(config, Fanout(sinks) if sinks else None, publish_imu=imu and out is not None)
    progress = Progress(size or src.stat().st_size, f"processing {src.name}")
    t0 = time.perf_counter()
    try:
        if is_mcap:
            from limbd.sinks.mcap_reader import iter_raw_frames

            done = 0
            for i, frame in enumerate(iter_raw_frames(src)):
                pipeline.feed(frame)
                done += len(frame)
                if i % 1024 == 0:
                    progress.update(done * 3)  # raw frames are about a third of a recording
        else:
            with open(src, "rb") as f:
                done = 0
                while chunk := f.read(CHUNK):
                    pipeline.feed(chunk)
                    done += len(chunk)
                    progress.update(done)
        pipeline.finish()
    finally:
        progress.close()
        if recorder is not None:
            recorder.close()
    elapsed = time.perf_counter() - t0
    st = pipeline.stats
    last = pipeline.last_pose
    duration = (last["t"] if last else 0.0)
    return {
        "file": str(src),
        "n_strides": st.strides,  # valid strides only; distance_m sums their lengths
        "n_strides_invalid": st.strides_invalid,
        "aligned": st.aligned,
        "t_aligned_s": st.t_aligned_s,
        "distance_m": round(st.distance_m, 4),
        "distance_3d_m": round(st.distance_3d_m, 4),
        "final_position": (last.get("foot") or {}).get("position") if last else None,
        "duration_s": round(duration, 3),
        "samples": st.samples,
        "poses": st.poses,
        "lost_samples": st.lost_samples,
        "anomalies": dict(st.anomalies),
        "processing_s": round(elapsed, 3),
        "realtime_factor": round(duration / elapsed, 1) if elapsed > 0 and duration else None,
        "strides": pipeline.strides,
        **({"out": str(out)} if out else {}),
    }


class _OneFileRecorder:
    """An McapRecorder that writes exactly one file at ``path`` (no rotation, no .part left)."""

    def __init__(self, path: Path, config: Config, src: Path) -> None:
        from limbd.sinks.mcap_recorder import McapRecorder

        self.path = path
        tmpdir = path.parent / f".{path.name}.tmp"
        tmpdir.mkdir(parents=True, exist_ok=True)
        self._tmpdir = tmpdir
        self.recorder = McapRecorder(
            tmpdir,
            {"config": {"json": json.dumps(config.to_dict())}, "source": {"file": str(src), "tool": "limbd process"}},
            rotate_bytes=1 << 62,
            rotate_s=1e12,
            flush_s=3600.0,
            fsync_s=3600.0,
        )
        if not self.recorder.ok:
            raise UsageError(f"{path}: cannot write: {self.recorder.error}")

    def close(self) -> None:
        self.recorder.close()
        files = list(self.recorder.files)
        if not files:
            raise UsageError(f"{self.path}: recording failed: {self.recorder.error}")
        os.replace(files[-1], self.path)
        for leftover in self._tmpdir.iterdir():
            leftover.unlink()
        self._tmpdir.rmdir()


def _write_atomically(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as exc:
        raise UsageError(f"{path}: cannot write summary: {exc.strerror}") from None
