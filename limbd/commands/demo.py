"""The emulated Xbus Master and the daemon together, with a live one-line summary.

A newcomer's first run, no hardware needed: a synthetic walker (thigh, shank, foot) streams
through a real pty into the very code that ``limbd run`` uses; poses are published on Zenoh
(try ``limbd echo`` in another terminal) and the session is recorded to MCAP. Runs until
Ctrl-C or --duration, then prints where the recording is.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tempfile
import threading
from typing import Any, TextIO

from msgspec.structs import replace

from limbd.commands.run import add_foxglove_argument, build_config, exit_now
from limbd.daemon import Daemon
from limbd.errors import UsageError
from limbd.pipeline import Sink

DEMO_BAUDRATE = 460800


def add_arguments(p: argparse.ArgumentParser) -> None:
    from limbd.sim.scenarios import SCENARIOS

    p.add_argument("--scenario", default="mixed", metavar="NAME",
                   help=f"synthetic walk (default mixed): {', '.join(SCENARIOS)}")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds (default: Ctrl-C)")
    p.add_argument("--speed", type=float, default=1.0, metavar="X", help="real-time factor of the emulator")
    p.add_argument("--faults", default="", metavar="SPEC", help="fault injection, e.g. drop_after=10,drop_for=1")
    p.add_argument("--config", metavar="FILE", help="limbd.toml ([device] port is ignored)")
    p.add_argument("--record-dir", metavar="DIR", help="where to record (default: a new temporary folder)")
    p.add_argument("--no-record", action="store_true", help="do not record")
    p.add_argument("--listen", metavar="ENDPOINT", action="append",
                   help="Zenoh listen endpoint (repeatable; default tcp/127.0.0.1:7447, or a free port if it is taken)")
    add_foxglove_argument(p)


class SummaryLine(Sink):
    """Keeps the latest pose/stride; ``render()`` makes the one-line summary."""

    def __init__(self) -> None:
        self.latest: dict[str, Any] | None = None
        self.strides = 0
        self.distance_m = 0.0
        self.last_stride: dict[str, Any] | None = None

    def pose(self, msg: dict[str, Any], payload: bytes) -> None:
        self.latest = msg

    def stride(self, msg: dict[str, Any], payload: bytes) -> None:
        if msg.get("valid") is False:
            return  # an invalid stride is never counted
        self.strides += 1
        self.distance_m += float(msg.get("length_m") or 0.0)
        self.last_stride = msg

    def render(self, status: dict[str, Any] | None) -> str:
        p = self.latest
        link = (status or {}).get("link", {}).get("state", "connecting")
        rate = (status or {}).get("measured_rate_hz", 0.0)
        rec = (status or {}).get("recording", {}).get("state", "-")
        if p is None:
            return f"aligning: stand still...   link {link}  {rate:5.1f} Hz"
        knee = (p.get("angles_deg") or {}).get("knee_flexion")
        knee_s = f"{knee:5.1f}°" if isinstance(knee, (int, float)) else "  -  "
        last = self.last_stride
        last_s = f"{last['length_m']:.2f} m" if last and isinstance(last.get("length_m"), (int, float)) else "-"
        return (
            f"t {p['t']:7.1f} s  {p.get('phase') or '-':<11}  strides {self.strides:3d}  "
            f"distance {self.distance_m:7.2f} m  last {last_s:>7}  knee {knee_s}  "
            f"link {link} {rate:5.1f} Hz  rec {rec}"
        )


def run(args: argparse.Namespace) -> int:
    from limbd.sim.faults import FaultSpec, FaultSpecError

    if args.speed <= 0:
        raise UsageError("--speed must be > 0")
    if args.duration is not None and args.duration < 0:
        raise UsageError("--duration must be >= 0")
    try:
        faults = FaultSpec.parse(args.faults)
    except FaultSpecError as exc:
        raise UsageError(f"--faults: {exc}") from None
    args.port = None
    listen_given = bool(args.listen)
    made_dir = None if (args.record_dir or args.no_record) else tempfile.mkdtemp(prefix="limbd-demo-")
    try:
        rc = _run(args, made_dir or args.record_dir, listen_given, faults)
    finally:
        if made_dir is not None:  # a demo that recorded nothing leaves no empty folder behind
            with contextlib.suppress(OSError):
                os.rmdir(made_dir)
    exit_now(rc)  # as `limbd run` does, and for the same reason (see there)
    return rc  # not reached


def _run(args: argparse.Namespace, record_dir: str | None, listen_given: bool, faults: Any) -> int:
    from limbd.sim.emulator import XbusMasterEmulator
    from limbd.sim.sources import scenario_source

    args.record_dir = record_dir
    config = build_config(args)
    if args.config is None:
        # The emulated Xbus Master plays a Bluetooth one (CMT scans BT ports at 460800 first):
        # 3 MTx calibrated at 100 Hz fill 99.8 % of a 115200 link, which limbd would warn about.
        config = replace(config, device=replace(config.device, baudrate=DEMO_BAUDRATE))
    source = scenario_source(args.scenario, rate_hz=config.device.sample_rate_hz)
    link = tempfile.mktemp(prefix="limbd-demo-xbus-")  # a symlink name; the emulator creates it
    summary = SummaryLine()
    out: TextIO = sys.stdout
    tty = out.isatty()
    status_box: dict[str, Any] = {}

    with XbusMasterEmulator(source, 3, link=link, realtime=True, faults=faults, speed=args.speed,
                            baudrate=config.device.baudrate) as emulator:
        daemon = Daemon(config, port=link, extra_sinks=[summary], on_status=status_box.update)
        # Self-contained: on a shared machine where 7447 is taken the demo takes a free port
        # (an explicit --listen is honoured as given, and a taken one is an error as for `run`).
        daemon.listen_fallback = not listen_given
        daemon.install_signal_handlers()

        def announce() -> None:
            print(f"emulated Xbus Master on {emulator.path} (scenario {args.scenario}); "
                  f"poses on Zenoh under {config.zenoh.prefix(config.body.side)}/pose", file=out, flush=True)
            if config.zenoh.enabled and daemon.listen:
                watch = "limbd echo" if daemon.listen == ["tcp/127.0.0.1:7447"] else \
                    f"limbd echo --connect {daemon.listen[0]}"
                print(f"listening on {', '.join(daemon.listen)}; watch it live from another terminal: {watch}",
                      file=out, flush=True)
            if record_dir:
                print(f"recording to {record_dir}", file=out, flush=True)
            if config.foxglove.listen:
                print(f"live Foxglove view on ws://{config.foxglove.listen} (Foxglove: Open connection -> "
                      "Foxglove WebSocket; layout foxglove/limbd-layout.json)", file=out, flush=True)

        daemon.on_sinks_open = announce
        printer = threading.Thread(target=_print_loop, args=(daemon, summary, status_box, out, tty), daemon=True)
        timer = None
        if args.duration is not None:
            timer = threading.Timer(args.duration, daemon.stop)
            timer.daemon = True
            timer.start()
        printer.start()
        try:
            rc = daemon.run()
        finally:
            if timer is not None:
                timer.cancel()
            daemon.stop()
            printer.join(timeout=1.0)
            emulator.stop(drain_s=0)  # the daemon has closed the port: nobody reads what is left
    if tty:
        out.write("\n")
    print(summary.render(status_box), file=out)
    st = daemon.pipeline.stats if daemon.pipeline else None
    if st is not None:
        print(f"done: {st.samples} samples, {st.strides} strides, {st.distance_m:.2f} m, "
              f"lost samples {st.lost_samples}, reconnects {daemon.reconnects}", file=out)
    if daemon.recorder is not None:
        for f in daemon.recorder.files:
            print(f"recorded {f}  (try: limbd info {f})", file=out)
    return rc


def _print_loop(daemon: Daemon, summary: SummaryLine, status: dict[str, Any], out: TextIO, tty: bool) -> None:
    period = 0.2 if tty else 1.0
    while not daemon.wait_stopped(period):
        line = summary.render(status)
        if tty:
            out.write("\r" + line[:200] + "\033[K")
            out.flush()
        else:
            print(line, file=out, flush=True)
