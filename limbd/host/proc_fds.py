"""What a process holds open, read from ``/proc/<pid>/fd`` (Linux; nothing elsewhere).

Why one place: the Zenoh session finds the ports it listens on through its socket fds, and the
emulated Xbus Master asks whether a client still holds its pty open; both walk the same links.
"""

from __future__ import annotations

import os
from collections.abc import Iterator

__all__ = ["open_files", "pids"]


def open_files(pid: int | str = "self") -> Iterator[tuple[int, str]]:
    """``(fd, target)`` for each fd of process ``pid``: a path, or ``socket:[INODE]``, ``pipe:[…]``.
    Nothing for a process whose fds may not be read (another user's, or gone); an fd closed
    while being read is skipped."""
    try:
        fds = os.listdir(f"/proc/{pid}/fd")
    except OSError:
        return
    for fd in fds:
        try:
            yield int(fd), os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue


def pids() -> list[int]:
    """The ids of the processes running now (empty where ``/proc`` cannot be read)."""
    try:
        return [int(p) for p in os.listdir("/proc") if p.isdigit()]
    except OSError:
        return []
