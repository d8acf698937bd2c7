"""Re-run the estimator over a recording's raw frames, as fast as possible.

FILE is a limbd ``.mcap`` recording (its ``/xbus/raw`` channel; its embedded config is used
unless --config is given) or a raw XBus byte stream / ``.mtb`` log (Configuration first). The
poses, strides and IMU samples go to --out (MCAP, the same channel layout as a live recording:
[recording] imu, pose_hz, scene_s; --full for every pose, its /tf and the IMU samples), and a
JSON summary (n_strides, distance_m, distance_3d_m, strides, final_position, ...) to --summary
or, without it, to stdout.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any

from limbd.config import Config
from limbd.errors import UsageError
from limbd.host.gc_tuning import freeze_startup_objects
from limbd.pipeline import Fanout, Pipeline, Sink, not_aligned_hint
from limbd.sinks.recording_input import (
    MCAP_MAGIC,
    iter_raw_input,
    processing_config,
    read_head,
    recorded_product_codes,
    session_start_ns,
)
from limbd.sinks.recording_input import is_mcap as _is_mcap


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE", help=".mcap recording, .mtb log or raw XBus stream")
    p.add_argument("--config", metavar="CFG", help="limbd.toml ([segments], [body], [estimator] are used)")
    p.add_argument("--out", metavar="OUT.mcap", help="write poses, strides and IMU samples to this MCAP file")
    p.add_argument("--summary", metavar="SUMMARY.json", help="write the summary here instead of stdout")
    imu = p.add_mutually_exclusive_group()
    imu.add_argument("--imu", dest="imu", action="store_const", const=True, default=None,
                     help="also write /limb/imu to --out (default: [recording] imu, off)")
    imu.add_argument("--no-imu", dest="imu", action="store_const", const=False, help="leave /limb/imu out of --out")
    p.add_argument("--full", action="store_true",
                   help="--out gets every pose with its /tf and the IMU samples (default: [recording] pose_hz)")


def run(args: argparse.Namespace) -> int:
    src = Path(args.file)
    head, size = read_head(src)
    if size == 0:
        raise UsageError(f"{src}: empty file, nothing to process")
    mcap = head == MCAP_MAGIC
    if args.out:
        check_out(Path(args.out), src, "--out")
    if args.summary:
        check_out(Path(args.summary), src, "--summary")
    config = processing_config(args.config, src if mcap else None)
    result = process_file(src, config, out=args.out, imu=args.imu, full=args.full, is_mcap=mcap, size=size)
    if result["samples"] == 0:
        # Nothing in the file was an MTData sample: text, random bytes, a recording with no
        # /xbus/raw. A summary of zeros would look like a successful empty session.
        what = "no /xbus/raw frames" if mcap else "no XBus data"
        raise UsageError(f"{src}: {what} found ({result['frames']} frames, 0 samples in {size} bytes), "
                         f"not a recording or an Xsens log")
    if result["truncated"]:
        print(f"limbd process: warning: {src}: {result['truncated']}", file=sys.stderr)
    if not result["aligned"]:
        # never a silent success with 0 strides: the summary says it too ("aligned": false)
        print(f"limbd process: {src}: never aligned: {not_aligned_hint(config)}", file=sys.stderr)
    text = json.dumps(result, indent=2)
    if args.summary:
        _write_atomically(Path(args.summary), text + "\n")
    else:
        print(text)
    return 0


def check_out(out: Path, src: Path, flag: str) -> None:
    """Refuse an output path that cannot be written, or that is the input itself (one line, exit 2).

    Why before processing: a 10-minute session takes seconds to process, and an answer "cannot
    write" after that, or a traceback, or a source overwritten by its own re-processing (which is
    what ``process X.mcap --out X.mcap`` did), is worse than a refusal at once.
    """
    if out.is_dir():
        raise UsageError(f"{flag} {out}: is a directory (give a file name)")
    parent = out.parent
    if not parent.is_dir():
        raise UsageError(f"{flag} {out}: no such directory {parent}")
    same = False
    with contextlib.suppress(OSError):
        same = out.exists() and os.path.samefile(out, src)
    if same or os.path.realpath(out) == os.path.realpath(src):
        raise UsageError(f"{flag} {out}: is the input file itself (it would be overwritten); choose another name")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{flag} {out}: cannot write in {parent}")


def process_file(
    src: Path,
    config: Config,
    *,
    out: str | None = None,
    imu: bool | None = None,
    full: bool = False,
    is_mcap: bool | None = None,
    size: int = 0,
    writer: str | None = None,
) -> dict[str, Any]:
    """Run the pipeline over ``src`` and return the summary (also used by tests and benchmarks).

    ``out`` is written in the recording layout of ``config.recording`` (``imu``: its ``imu`` key
    unless given); ``full``: every pose, its /tf and the IMU samples (the limbd 0.1 layout);
    ``writer``: the MCAP writer (``"foxglove"`` or ``"mcap"``; default: the compiled one if installed)."""
    if imu is None:
        imu = full or config.recording.imu
    from limbd.progress import Progress

    if is_mcap is None:
        is_mcap = _is_mcap(src)
    sinks: list[Sink] = []
    recorder = None
    # A recording's own clock: the output's times continue the source's, so that `limbd info`
    # of the output shows when the session happened (an .mtb log carries no clock: times from 0).
    start_ns = session_start_ns(src) if is_mcap else 0
    if out:
        from limbd.outputs import RecorderSink

        out_path = Path(out)
        recorder = _OneFileRecorder(out_path, config, src, full=full, writer=writer)
        sinks.append(RecorderSink(recorder.recorder, live=False, imu=imu, start_ns=start_ns))
    pipeline = Pipeline(config, Fanout(sinks) if sinks else None, publish_imu=imu and out is not None,
                        session_start_ns=start_ns)
    if is_mcap:  # the sensors' ranges, where their product codes say them
        pipeline.set_product_codes(recorded_product_codes(src))
    progress = Progress(size or src.stat().st_size, f"processing {src.name}")
    freeze_startup_objects()  # the collector off the start-up's objects (limbd.host.gc_tuning)
    t0 = time.perf_counter()
    ok = False
    try:
        truncated = _feed(pipeline, src, is_mcap, size, progress)
        pipeline.finish()
        ok = pipeline.stats.samples > 0
    finally:
        progress.close()
        if recorder is not None:
            if ok:
                recorder.close()
            else:  # nothing worth writing (or a failure): leave no output and no temp folder
                recorder.discard()
    elapsed = time.perf_counter() - t0
    st = pipeline.stats
    last = pipeline.last_pose
    duration = (last["t"] if last else 0.0)
    return {
        "file": str(src),
        "n_strides": st.strides,  # valid strides only; distance_m sums their lengths
        "n_strides_invalid": st.strides_invalid,
        "aligned": st.aligned,
        "aligned_by": st.aligned_by,  # "standstill" (or "walk"); None if never aligned
        "t_aligned_s": st.t_aligned_s,
        "distance_m": round(st.distance_m, 4),
        "distance_3d_m": round(st.distance_3d_m, 4),
        "final_position": (last.get("foot") or {}).get("position") if last else None,
        "duration_s": round(duration, 3),
        "frames": st.frames,
        "samples": st.samples,
        "poses": st.poses,
        "lost_samples": st.lost_samples,
        "anomalies": dict(st.anomalies),
        "processing_s": round(elapsed, 3),
        "realtime_factor": round(duration / elapsed, 1) if elapsed > 0 and duration else None,
        "strides": pipeline.strides,
        **({"out": str(out)} if out else {}),
        "truncated": truncated,  # None, or what was cut and where (also said on stderr)
    }


def _feed(pipeline: Pipeline, src: Path, mcap: bool, size: int, progress: Any) -> str | None:
    """Every raw frame (or log chunk) of ``src`` into ``pipeline``; returns what a truncated
    recording lost, in words (``None`` for a whole file)."""
    state = None
    if mcap:
        from limbd.sinks.mcap_reader import ScanState

        state = ScanState()
    scale = 3 if mcap else 1  # a recording's raw frames are about a third of its bytes
    done = 0
    for i, (data, log_ns) in enumerate(iter_raw_input(src, mcap, state)):
        pipeline.feed(data, log_ns)
        done += len(data)
        if not mcap or i % 1024 == 0:
            progress.update(done * scale)
    if state is None or not state.truncated or state.complete:
        return None
    where = f"at byte {state.offset}" if state.offset is not None else "before its end"
    why = state.error or "no footer (a recording still being written, or its writer was killed)"
    return (f"truncated {where} of {size or src.stat().st_size} ({why}); "
            f"processed the {pipeline.stats.frames} frames before it")


class _OneFileRecorder:
    """An McapRecorder that writes exactly one file at ``path`` (no rotation, no .part left)."""

    def __init__(self, path: Path, config: Config, src: Path, *, full: bool = False, writer: str | None = None) -> None:
        from limbd.sinks.mcap_recorder import McapRecorder, layout_kwargs
        from limbd.sinks.mcap_writer import foxglove_available

        self.path = path
        tmpdir = path.parent / f".{path.name}.tmp"
        try:
            tmpdir.mkdir(exist_ok=True)
        except OSError as exc:
            raise UsageError(f"--out {path}: cannot write: {exc.strerror}") from None
        self._tmpdir = tmpdir
        self.recorder = McapRecorder(
            tmpdir,
            {"config": {"json": json.dumps(config.to_dict())}, "source": {"file": str(src), "tool": "limbd process"}},
            rotate_bytes=1 << 62,
            rotate_s=1e12,
            flush_s=3600.0,
            fsync_s=3600.0,
            **{**layout_kwargs(config.recording), **({"pose_period_s": 0.0, "scene_period_s": 1.0} if full else {})},
            # the compiled writer when foxglove-sdk is there (4x cheaper a message; mcap_writer.py)
            writer=writer or ("foxglove" if foxglove_available() else "mcap"),
            log_failure=False,  # close() says it, in the command's one line
        )
        if not self.recorder.ok:
            error = self.recorder.error
            self.discard()
            raise UsageError(f"--out {path}: cannot write: {error}")

    def close(self) -> None:
        self.recorder.close()
        files = list(self.recorder.files)
        try:
            if not files:
                from limbd.sinks.mcap_recorder import DISK_FULL

                what = "disk full" if self.recorder.state == DISK_FULL else "recording failed"
                raise UsageError(f"--out {self.path}: {what}: {self.recorder.error}")
            try:
                os.replace(files[-1], self.path)
            except OSError as exc:
                raise UsageError(f"--out {self.path}: cannot write: {exc.strerror}") from None
        finally:
            shutil.rmtree(self._tmpdir, ignore_errors=True)

    def discard(self) -> None:
        """Stop and remove everything written so far (the output is not made)."""
        self.recorder.close()
        shutil.rmtree(self._tmpdir, ignore_errors=True)


def _write_atomically(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise UsageError(f"{path}: cannot write summary: {exc.strerror}") from None
