"""The only code that touches a port: open, read in a thread, request/ack, device bring-up.

Typical use (the daemon)::

    session, info = connect(cfg.device, stop=stop_event)   # retries what heals, with back-off;
                                                          # LinkBudgetError etc. raised at once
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
from limbd.link.reconnect import Backoff, connect, retryable
from limbd.link.session import DeviceSession

__all__ = [
    "DEVICE_TX_STOP_BITS",
    "XM_PAYLOAD_CAP",
    "Backoff",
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
    "connect",
    "line_stop_bits",
    "link_budget",
    "open_port",
    "retryable",
]
