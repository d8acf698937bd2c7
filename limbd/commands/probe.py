"""Bring a device up in Config state and print what is on the bus.

Reads, does not reconfigure: device IDs, bus ids, firmware, product codes, output modes and
settings, period and rate, data lengths, battery, and the link budget of the current
configuration at the given baud rate (with 1 and with 2 stop bits). With --config, also whether
that config's [device] output plan would fit this bus. A device that was measuring
is put back into Measurement afterwards unless --stay-in-config. Exit 2 for a missing or unusable
port, 1 if the device never answers.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from limbd.link.budget import DEVICE_TX_STOP_BITS, link_budget


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("port", metavar="PORT",
                        help="device path (/dev/rfcomm0, /dev/ttyUSB0) or socket://host:port")
    parser.add_argument("--baudrate", type=int, default=None,
                        help="the device's baud rate (default: [device] baudrate of --config, else 115200)")
    parser.add_argument("--config", metavar="FILE",
                        help="also check the output plan of this config's [device] table against the bus")
    parser.add_argument("--timeout", type=float, default=0.5, help="ack timeout per request, s (default 0.5)")
    parser.add_argument("--json", action="store_true", help="one JSON object instead of text")
    parser.add_argument("--stay-in-config", action="store_true",
                        help="leave the device in Config state even if it was measuring")


def run(args: argparse.Namespace) -> int:
    from limbd.link.errors import DeviceErrorReply, DeviceTimeout
    from limbd.link.port import open_port
    from limbd.link.session import DeviceSession

    cfg = None
    if args.config:
        from limbd.config import load_config

        cfg = load_config(args.config).device  # ConfigError (exit 2) before touching the port
    if args.baudrate is None:
        args.baudrate = cfg.baudrate if cfg is not None else 115200
    if args.baudrate <= 0:
        from limbd.errors import UsageError

        raise UsageError(f"--baudrate must be > 0, not {args.baudrate}")
    port = open_port(args.port, args.baudrate)
    with DeviceSession(port, timeout=args.timeout) as session:
        # 150 ms of listening first: a device measuring at >= 10 Hz shows itself, so that its
        # state can be restored afterwards.
        info = session.bring_up(None, configure=False, measure=False, info=True, baudrate=args.baudrate,
                                listen=0.15)
        restored = False
        restore_error = None
        if info.was_measuring and not args.stay_in_config:
            # What we came for is read; a device that refuses to measure again (e.g. Error 0x29:
            # its stored outputs do not fit this baud rate) is reported, not a failed probe.
            try:
                session.go_to_measurement()
                restored = True
            except (DeviceErrorReply, DeviceTimeout) as exc:
                restore_error = str(exc)
                print(f"limbd probe: warning: could not put the device back into Measurement: {exc}",
                      file=sys.stderr)
    data = info.to_dict()
    data["state_after"] = "measurement" if restored else "config"
    data["restore_error"] = restore_error
    other = link_budget(info.configuration, info.rate_hz or 1.0, args.baudrate,
                        2 if DEVICE_TX_STOP_BITS == 1 else 1)
    data["budget_alt_stop_bits"] = other.to_dict()
    planned = None
    if cfg is not None:
        planned = _planned(cfg, len(info.devices), args.baudrate)
        data["planned"] = planned
    if args.json:
        print(json.dumps(data))
    else:
        sys.stdout.write(_text(data, info.budget.summary(), other.summary()))
        if planned is not None:
            sys.stdout.write(f"planned     {planned['plan']} at {planned['rate_hz']:g} Hz: {planned['summary']}\n")
            if planned["refusal"]:
                sys.stdout.write(f"  refused   {planned['refusal']}\n")
    return 0


def _planned(device: Any, n_devices: int, baudrate: int) -> dict[str, Any]:
    """What `limbd run` with this [device] table would ask of this bus, and whether it fits."""
    from limbd.link.errors import LinkBudgetError
    from limbd.link.plan import OutputPlan
    from limbd.xbus.config import period_for_rate, rate_for_period

    plan = OutputPlan.from_device_config(device)
    rate = rate_for_period(period_for_rate(device.sample_rate_hz))
    budget = link_budget(plan, rate, baudrate, DEVICE_TX_STOP_BITS, n_devices=max(1, n_devices))
    refusal = None
    try:
        budget.raise_if_unfit(plan)
    except LinkBudgetError as exc:
        refusal = str(exc)
    return {"plan": plan.describe(), "rate_hz": rate, "summary": budget.summary(), "fits": budget.fits,
            "refusal": refusal, "budget": budget.to_dict()}


def _text(d: dict[str, Any], budget: str, alt: str) -> str:
    lines = [
        f"port        {d['port']} at {d['baudrate']} baud, {d['stop_bits']:g} stop bit(s) on the host side",
        f"master      {d['master_id']}{'' if d['xbus_master'] else ' (not an Xbus Master type id)'}"
        f"  firmware {d['firmware'] or '-'}  product {d['product_code'] or '-'}"
        f"  battery {d['battery'] if d['battery'] is not None else '-'}",
        f"period      {d['period']} ticks = {d['rate_hz']:.2f} Hz",
        f"devices     {len(d['devices'])}",
    ]
    for dev in d["devices"]:
        lines.append(
            f"  bus id {dev['bid']}  {dev['device_id']}  {dev['output']}"
            f"  (mode {dev['output_mode']}, settings {dev['output_settings']})  data {dev['data_length']} B"
            f"  firmware {dev['firmware'] or '-'}  product {dev['product_code'] or '-'}"
        )
    lines.append(f"link budget {budget}  [assumes the device sends {DEVICE_TX_STOP_BITS} stop bit]")
    lines.append(f"  if 8N2     {alt}")
    was = " (was measuring)" if d["was_measuring"] else ""
    why = " (it refused to measure again, see the warning)" if d.get("restore_error") else ""
    lines.append(f"state       left in {d['state_after']}{was}{why}")
    return "\n".join(lines) + "\n"
