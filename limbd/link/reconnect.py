"""Open + bring up, again and again with back-off, until it works or the config is at fault.

Why here and not in the daemon: which failures are worth waiting out is link knowledge. An rfcomm
node that is missing (``rfcomm connect`` removes it on hang-up; udev brings it back), a port held
by another process, a link that drops during bring-up, a device that does not answer yet (powered
off, out of range) or an Xbus Master whose bus scan fails (a sensor being re-plugged) all get
better by themselves. A permission problem, a path that is not a tty or an output plan that
cannot fit the link never do: those are raised at once, so systemd shows the one-line reason
instead of a daemon that retries forever. Back-off 0.5 s doubling to 5 s (ecosystem.md §5.4);
never a busy loop.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

from limbd.link.bringup import BusInfo
from limbd.link.errors import (
    BringUpError,
    DeviceErrorReply,
    DeviceTimeout,
    LinkLost,
    PortBusyError,
    PortOpenError,
)
from limbd.link.session import DeviceSession

log = logging.getLogger(__name__)


class Backoff:
    """Delays ``first``, ``first·factor``, ... capped at ``cap``; ``reset()`` after a success."""

    def __init__(self, first: float = 0.5, cap: float = 5.0, factor: float = 2.0) -> None:
        if not 0 < first <= cap or factor < 1:
            raise ValueError("need 0 < first <= cap and factor >= 1")
        self.first, self.cap, self.factor = first, cap, factor
        self._next = first

    def next(self) -> float:
        delay = self._next
        self._next = min(self.cap, self._next * self.factor)
        return delay

    def reset(self) -> None:
        self._next = self.first


def retryable(exc: BaseException) -> bool:
    """True for failures that can go away by themselves (see the module docstring)."""
    if isinstance(exc, PortOpenError):
        return exc.reason.startswith("no such device")
    return isinstance(exc, (PortBusyError, LinkLost, DeviceTimeout, DeviceErrorReply, BringUpError))


def connect(device: Any, *, stop: threading.Event | None = None, backoff: Backoff | None = None,
            on_retry: Callable[[BaseException, float], None] | None = None, max_attempts: int | None = None,
            **bring_up_kwargs: Any) -> tuple[DeviceSession, BusInfo] | None:
    """Open ``device.port`` and bring it up per the ``DeviceConfig``; retry what can heal.

    Returns ``(session, info)`` (measuring, unless ``measure=False`` is passed through), or
    ``None`` when ``stop`` is set while waiting. ``on_retry(exc, delay)`` is called before each
    wait (for the status message and the log). Non-retryable errors, and the last error after
    ``max_attempts``, are raised.
    """
    stop = stop or threading.Event()
    backoff = backoff or Backoff()
    attempt = 0
    while not stop.is_set():
        attempt += 1
        session: DeviceSession | None = None
        try:
            session = DeviceSession.open(device.port, device.baudrate, device.timeout_s)
            info = session.bring_up_config(device, **bring_up_kwargs)
            backoff.reset()
            return session, info
        except Exception as exc:
            if session is not None:
                session.close()
            if not retryable(exc) or (max_attempts is not None and attempt >= max_attempts):
                raise
            delay = backoff.next()
            log.warning("port %s: %s; retrying in %.1f s", device.port, exc, delay)
            if on_retry is not None:
                on_retry(exc, delay)
            stop.wait(delay)
    return None
