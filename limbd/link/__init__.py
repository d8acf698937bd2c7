"""The only code that touches a port: open, read in a thread, request/ack, device bring-up.

Typical use (the daemon)::

    session = DeviceSession.open(cfg.device.port, cfg.device.baudrate, cfg.device.timeout_s)
    info = session.bring_up_config(cfg.device)       # BusInfo; LinkBudgetError if it cannot fit
    stream = XbusStream()
    for item in session.frames(timeout=cfg.device.stale_after_s):   # Configuration first, then MTData
        ...                                           # LinkLost when the port goes away: reopen

See ``docs/architecture.md`` (``limbd.link``) for the full interface.
"""

from limbd.link.bringup import BusDevice, BusInfo, bring_up
from limbd.link.budget import DEVICE_TX_STOP_BITS, XM_PAYLOAD_CAP, Budget, link_budget
from limbd.link.errors import (
    BringUpError,
    DeviceErrorReply,
    DeviceTimeout,
    LinkBudgetError,
    LinkLost,
    PortBusyError,
    PortOpenError,
)
from limbd.link.plan import OutputPlan
from limbd.link.port import PortReader, PortWriter, line_stop_bits, open_port
from limbd.link.session import DeviceSession

__all__ = [
    "DEVICE_TX_STOP_BITS",
    "XM_PAYLOAD_CAP",
    "BringUpError",
    "Budget",
    "BusDevice",
    "BusInfo",
    "DeviceErrorReply",
    "DeviceSession",
    "DeviceTimeout",
    "LinkBudgetError",
    "LinkLost",
    "OutputPlan",
    "PortBusyError",
    "PortOpenError",
    "PortReader",
    "PortWriter",
    "bring_up",
    "line_stop_bits",
    "link_budget",
    "open_port",
]
