"""Bring an Xbus Master and its MTx up: the Xsens sequence, checked at every step, budget first.

Sequence (xbus-protocol.md §6.1, §10; CMT3 ``openPort``/``initBus``/``setDeviceMode2``):
GoToConfig (x3, flushed) -> ReqDID -> InitBus -> ReqConfiguration -> [optional ReqFWRev /
ReqProductCode / ReqBatLevel] -> *link budget of the plan* -> SetPeriod on the XM (ticks of 115200
Hz) -> per bus id SetOutputMode + SetOutputSettings (sensor sample counters cleared) ->
ReqConfiguration again, checked (period, modes, settings, data lengths) -> *link budget of the
device-reported lengths* -> GoToMeasurement.

Why check so much: a Set that the device acked but did not apply (or applied differently, e.g. a
sensor that still adds its own counter) shows up only as MTData whose length does not match,
minutes later, as a stream of decode errors. The re-read Configuration catches it at start-up
with a message that names the bus id. The optional queries tolerate Error 0x04 ("not
implemented") and silence: firmware and battery are nice to show, not worth failing a start for.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from limbd.link.budget import DEVICE_TX_STOP_BITS, Budget, link_budget
from limbd.link.errors import BringUpError, DeviceErrorReply, DeviceTimeout, LinkLost
from limbd.link.plan import SETTINGS_TIMESTAMP_MASK, OutputPlan, describe_output
from limbd.xbus import messages as msg
from limbd.xbus.config import Configuration, DeviceSetup, UnsupportedLayout, period_for_rate, rate_for_period
from limbd.xbus.frame import Frame

if TYPE_CHECKING:
    from limbd.link.session import DeviceSession

log = logging.getLogger(__name__)

BID_MASTER = 0xFF
ERR_NOT_IMPLEMENTED = 0x04
XM_TYPE_MASK = 0x00F00000
XM_TYPE = 0x00100000
# Bits of the output settings we set and therefore compare after the re-read: timestamp,
# orientation mode, acc/gyr/mag disables, format, AIN disables. Higher bits are MTi-G only.
SETTINGS_CHECK_MASK = 0x00000FFF
INIT_BUS_TIMEOUT = 3.0  # the XM scans the bus up to four times before answering


@dataclass(frozen=True)
class BusDevice:
    """One Motion Tracker on the bus, as the re-read Configuration reports it.

    ``data_length`` is the block length computed from mode and settings (a device may report 0).
    """

    bid: int
    device_id: int
    output_mode: int
    output_settings: int
    data_length: int
    firmware: tuple[int, int, int] | None = None
    product_code: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "bid": self.bid, "device_id": f"0x{self.device_id:08X}",
            "output_mode": f"0x{self.output_mode:04X}", "output_settings": f"0x{self.output_settings:08X}",
            "output": describe_output(self.output_mode, self.output_settings),
            "data_length": self.data_length,
            "firmware": ".".join(map(str, self.firmware)) if self.firmware else None,
            "product_code": self.product_code,
        }


@dataclass(frozen=True)
class BusInfo:
    """What is on the bus after bring-up; the daemon publishes it as ``limbd.DeviceInfo``."""

    port: str
    baudrate: int
    stop_bits: float  # what the host's line uses (the budget assumes DEVICE_TX_STOP_BITS)
    master_id: int
    devices: tuple[BusDevice, ...]
    firmware: tuple[int, int, int] | None
    product_code: str | None
    battery: int | None
    period: int  # ticks of 115200 Hz
    rate_hz: float
    configuration: Configuration
    configuration_frame: Frame  # the raw Configuration reply, for recordings (.mtb / /xbus/raw)
    budget: Budget
    measuring: bool
    was_measuring: bool  # MTData arrived before GoToConfig took effect

    @property
    def is_xbus_master(self) -> bool:
        return (self.master_id & XM_TYPE_MASK) == XM_TYPE

    def to_dict(self) -> dict[str, Any]:
        return {
            "port": self.port, "baudrate": self.baudrate, "stop_bits": self.stop_bits,
            "master_id": f"0x{self.master_id:08X}", "xbus_master": self.is_xbus_master,
            "firmware": ".".join(map(str, self.firmware)) if self.firmware else None,
            "product_code": self.product_code, "battery": self.battery,
            "period": self.period, "rate_hz": self.rate_hz,
            "devices": [d.to_dict() for d in self.devices],
            "budget": self.budget.to_dict(), "measuring": self.measuring, "was_measuring": self.was_measuring,
        }


def bring_up(session: DeviceSession, rate_hz: float | None, plan: OutputPlan | None = None, *,
             configure: bool = True, measure: bool = True, info: bool = True,
             baudrate: int | None = None, budget_stop_bits: float = DEVICE_TX_STOP_BITS,
             init_bus_timeout: float = INIT_BUS_TIMEOUT, listen: float = 0.0) -> BusInfo:
    """Run the sequence above and return a ``BusInfo``.

    ``configure=False`` only reads (``limbd probe``): no SetPeriod/SetOutput*, the budget is
    that of the device's current configuration and is not enforced unless ``measure``.
    ``measure=False`` leaves the device in Config state. ``baudrate`` is the rate the device
    talks at (default: the port's; give it for ``socket://`` links). ``listen`` s are spent
    waiting for MTData before GoToConfig, to learn whether the device was measuring. Raises
    ``LinkBudgetError`` before anything is changed on the device when the plan cannot fit,
    ``BringUpError`` when the device's answers do not add up, and the session's
    ``DeviceTimeout``/``DeviceErrorReply``/``LinkLost``.
    """
    where = f"port {session.name}"
    baud = int(baudrate or getattr(session.port, "baudrate", 0) or 115200)
    if configure:
        plan = plan or OutputPlan()
        if rate_hz is None:
            raise ValueError("bring_up(configure=True) needs rate_hz")

    session.go_to_config(listen=listen)
    was_measuring = session.saw_measurement
    master_id = int(msg.parse_device_id(session.request(msg.req_device_id()).data))
    try:
        dids = tuple(int(d) for d in msg.parse_init_bus(
            session.request(msg.init_bus(), timeout=max(init_bus_timeout, session.timeout), retries=1).data))
    except DeviceErrorReply as exc:
        if exc.code == ERR_NOT_IMPLEMENTED:
            raise BringUpError(f"{where}: device 0x{master_id:08X} does not know InitBus: not an Xbus Master "
                               "(a single MT on its own cable is not supported)") from None
        raise
    if not dids:
        raise BringUpError(f"{where}: the Xbus Master found no Motion Trackers (InitBus returned none): "
                           "check the sensor chain and its connectors")
    cfg, cfg_frame = _read_configuration(session, where)
    _check_bus(cfg, dids, master_id, where)
    n = len(cfg.devices)

    fw = product = battery = None
    dev_fw: list[tuple[int, int, int] | None] = [None] * n
    dev_pc: list[str | None] = [None] * n
    if info:
        fw = _optional(session, msg.req_fw_rev(BID_MASTER), msg.parse_fw_rev, "firmware of the master")
        product = _optional(session, msg.req_product_code(BID_MASTER), msg.parse_product_code, "product code")
        battery = _optional(session, msg.req_bat_level(), msg.parse_bat_level, "battery level")
        for i in range(n):
            dev_fw[i] = _optional(session, msg.req_fw_rev(i + 1), msg.parse_fw_rev,
                                  f"firmware of bus id {i + 1}")
            dev_pc[i] = _optional(session, msg.req_product_code(i + 1), msg.parse_product_code,
                                  f"product code of bus id {i + 1}")

    if configure:
        assert plan is not None and rate_hz is not None
        ticks = int(period_for_rate(rate_hz))
        # Refuse before touching the device: the plan's own lengths, N from the bus.
        link_budget(plan, rate_for_period(ticks), baud, budget_stop_bits, n_devices=n).raise_if_unfit(plan)
        session.request(msg.set_period(ticks, bid=BID_MASTER))
        for bid in range(1, n + 1):
            session.request(msg.set_output_mode(plan.mode, bid))
            session.request(msg.set_output_settings(plan.settings, bid))
        cfg, cfg_frame = _read_configuration(session, where)
        _check_applied(cfg, plan, ticks, n, where)

    rate = float(rate_for_period(cfg.period)) if cfg.period else 0.0
    budget = link_budget(cfg, rate or 1.0, baud, budget_stop_bits)
    if measure:
        budget.raise_if_unfit(plan)
        if budget.tight:
            log.warning("%s: link budget is tight: %s", where, budget.summary())
        # Old samples (another configuration) must not reach the decoder; the Configuration
        # goes first so a stream decoder fed from session.read() knows the layout.
        session.discard_inbox()
        session.push_front(cfg_frame)
        session.go_to_measurement()

    devices = tuple(
        BusDevice(bid=i + 1, device_id=int(d.device_id), output_mode=int(d.output_mode),
                  output_settings=int(d.output_settings), data_length=_block_length(d),
                  firmware=dev_fw[i], product_code=dev_pc[i])
        for i, d in enumerate(cfg.devices)
    )
    from limbd.link.port import line_stop_bits

    return BusInfo(
        port=session.name, baudrate=baud, stop_bits=float(line_stop_bits(session.port)), master_id=master_id,
        devices=devices, firmware=fw, product_code=product, battery=battery, period=int(cfg.period),
        rate_hz=rate, configuration=cfg, configuration_frame=cfg_frame, budget=budget,
        measuring=measure, was_measuring=was_measuring,
    )


def _read_configuration(session: DeviceSession, where: str) -> tuple[Configuration, Frame]:
    frame = session.request(msg.req_configuration())
    try:
        return msg.parse_configuration(frame.data), frame
    except Exception as exc:
        raise BringUpError(f"{where}: unreadable Configuration ({len(frame.data)} bytes): {exc}") from None


def _check_bus(cfg: Configuration, dids: tuple[int, ...], master_id: int, where: str) -> None:
    if not cfg.devices:
        raise BringUpError(f"{where}: the Configuration lists no Motion Trackers (InitBus found {len(dids)})")
    listed = tuple(int(d.device_id) for d in cfg.devices)
    if listed != dids:
        # Trust the Configuration (the data layout follows it) but say so: a sensor may have
        # been re-plugged between the two answers.
        log.warning("%s: InitBus found %s but the Configuration lists %s; using the Configuration",
                    where, _ids(dids), _ids(listed))
    if int(cfg.master_id) != master_id:
        log.warning("%s: ReqDID says 0x%08X, the Configuration 0x%08X", where, master_id, int(cfg.master_id))
    if (master_id & XM_TYPE_MASK) != XM_TYPE:
        log.warning("%s: device 0x%08X is not of the Xbus Master type", where, master_id)


def _check_applied(cfg: Configuration, plan: OutputPlan, ticks: int, n: int, where: str) -> None:
    if len(cfg.devices) != n:
        raise BringUpError(f"{where}: the bus changed during bring-up ({n} -> {len(cfg.devices)} sensors)")
    if int(cfg.period) != ticks:
        raise BringUpError(f"{where}: the Xbus Master kept period {int(cfg.period)} instead of {ticks} ticks")
    want_len = plan.block_length
    for i, d in enumerate(cfg.devices):
        bid = i + 1
        if int(d.output_mode) != plan.mode:
            raise BringUpError(f"{where}: bus id {bid} (0x{int(d.device_id):08X}) kept output mode "
                               f"0x{int(d.output_mode):04X} instead of 0x{plan.mode:04X}")
        if int(d.output_settings) & SETTINGS_TIMESTAMP_MASK:
            raise BringUpError(f"{where}: bus id {bid} still adds its own sample counter "
                               f"(output settings 0x{int(d.output_settings):08X})")
        if (int(d.output_settings) ^ plan.settings) & SETTINGS_CHECK_MASK:
            raise BringUpError(f"{where}: bus id {bid} kept output settings 0x{int(d.output_settings):08X} "
                               f"instead of 0x{plan.settings:08X}")
        # The block length follows from mode and settings (checked above); real legacy-mode
        # devices report 0 here, so a reported length only cross-checks when it is non-zero.
        if int(d.data_length) and int(d.data_length) != want_len:
            raise BringUpError(f"{where}: bus id {bid} reports a {int(d.data_length)}-byte data block, "
                               f"expected {want_len} for {plan.describe()}")


def _block_length(d: DeviceSetup) -> int:
    """The device's MTData block length: computed from mode and settings; the reported one only
    for a layout limbd cannot decode (``limbd probe`` of an MTi-G, say), where it is all we have."""
    try:
        return int(d.block_length)
    except UnsupportedLayout:
        return int(d.data_length)


def _optional(session: DeviceSession, message: bytes, parse: Any, what: str) -> Any:
    """A query whose absence is fine: Error 0x04 / silence give ``None``."""
    try:
        return parse(session.request(message, retries=0).data)
    except LinkLost:
        raise
    except DeviceErrorReply as exc:
        level = logging.DEBUG if exc.code == ERR_NOT_IMPLEMENTED else logging.WARNING
        log.log(level, "port %s: no %s: %s", session.name, what, exc)
    except DeviceTimeout:
        log.info("port %s: no %s (no answer)", session.name, what)
    except Exception as exc:  # an unparsable optional answer must not fail the bring-up
        log.warning("port %s: unreadable %s: %s", session.name, what, exc)
    return None


def _ids(ids: tuple[int, ...]) -> str:
    return "[" + ", ".join(f"0x{x:08X}" for x in ids) + "]"
