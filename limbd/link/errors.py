"""The errors of the link layer, typed so that the daemon can tell "retry later" from "give up".

Every message is one line that names the port (and the message or bus id where one is involved),
because it ends up verbatim on stderr (``limbd probe``) or in the journal (``limbd run``).
User-fixable problems (a missing port, a plan that cannot fit the link) are ``UsageError`` (exit
2); a device that does not answer or a link that drops are ``RuntimeFailure`` (exit 1), which the
daemon catches to reconnect with back-off.
"""

from __future__ import annotations

from limbd.errors import RuntimeFailure, UsageError


class PortOpenError(UsageError):
    """The port path does not exist, is not a serial device, or may not be opened by this user."""

    def __init__(self, url: str, reason: str) -> None:
        super().__init__(f"port {url}: {reason}")
        self.url = url
        self.reason = reason


class PortBusyError(RuntimeFailure):
    """Another process holds the port (exclusive lock): may go away, so the daemon can retry."""

    def __init__(self, url: str, reason: str) -> None:
        super().__init__(f"port {url}: {reason}")
        self.url = url
        self.reason = reason


class LinkLost(RuntimeFailure):
    """The port went away under us (rfcomm hang-up, USB unplug, pty closed): close and reopen."""


class DeviceTimeout(RuntimeFailure):
    """A request got neither its acknowledgement nor an Error within the timeout, after retries."""

    def __init__(self, message: str, mid: int | None = None, bid: int | None = None) -> None:
        super().__init__(message)
        self.mid = mid
        self.bid = bid


class DeviceErrorReply(RuntimeFailure):
    """The device answered a request with Error (0x42): carries the code, its text and the bus id.

    ``bid`` is the failing device's bus id when the device said so (2-byte Error), else the BID
    of the frame. ``request_mid`` / ``request_bid`` say which request it answered.
    """

    def __init__(self, code: int, text: str, bid: int | None, request_mid: int, request_bid: int,
                 where: str = "", *, was_set: bool = False) -> None:
        name = mid_name(request_mid, prefer_set=was_set)
        who = "the Xbus Master" if request_bid == 0xFF else f"bus id {request_bid}"
        failing = f" (failing device: bus id {bid})" if bid is not None and bid not in (0xFF, request_bid) else ""
        prefix = f"port {where}: " if where else ""
        super().__init__(f"{prefix}{who} answered {name} with Error 0x{code:02X}: {text}{failing}")
        self.code = code
        self.text = text
        self.bid = bid
        self.request_mid = request_mid
        self.request_bid = request_bid


class BringUpError(RuntimeFailure):
    """The device answered, but not with what a working Xbus Master with MTx would say."""


class LinkBudgetError(UsageError):
    """The output plan cannot fit the serial link (or the XM's payload cap): fix the config.

    Raised before GoToMeasurement so the user reads what to change instead of the device's
    Error 0x18 ("period too short to collect all data"; 0x29 on XDA-era firmware) or 0x1A
    (payload over 255 bytes).
    """

    def __init__(self, message: str, budget: object | None = None) -> None:
        super().__init__(message)
        self.budget = budget


def mid_name(mid: int, prefer_set: bool = False) -> str:
    """'GoToConfig (0x30)' when the catalogue knows the id, else 'MID 0x30'.

    Req and Set share a MID; ``prefer_set`` picks the Set name for a request that carried data.
    """
    try:
        from limbd.xbus.mid import MID

        names = [n for n, m in MID.__members__.items() if m == mid]
        if not names:
            raise ValueError(mid)
        name = names[0]
        if prefer_set:
            name = next((n for n in names if n.startswith("Set")), name)
        return f"{name} (0x{mid:02X})"
    except Exception:  # the catalogue may not know every id; a name is only a nicety here
        return f"MID 0x{mid:02X}"
