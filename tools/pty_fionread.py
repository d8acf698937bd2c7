"""How often a pty's FIONREAD misses a write it has just accepted, with and without a poll first.

Why it exists: the emulator counts what a client has not read at a hang-up from the slave's
FIONREAD (``limbd.sim.emulator.XbusMasterEmulator._unread``). A write reaches the line
discipline, which FIONREAD sees, through the kernel's flip buffers a moment later; polling the
slave first makes the kernel finish that move (n_tty_poll's tty_buffer_flush_work). This prints
both counts on the running kernel, so the claim can be checked where the emulator runs.

    python tools/pty_fionread.py [--writes N] [--size BYTES]
"""

from __future__ import annotations

import argparse
import fcntl
import os
import select
import struct
import termios
import tty


def _inq(fd: int) -> int:
    return struct.unpack("i", fcntl.ioctl(fd, termios.FIONREAD, b"\0\0\0\0"))[0]


def _empty(slave: int) -> None:
    """Read the slave until nothing is left, the flip buffers included."""
    while True:
        select.select([slave], [], [], 0)
        if not _inq(slave):
            return
        os.read(slave, 65536)


def count_short(writes: int, size: int, poll_first: bool) -> int:
    """Writes of ``size`` bytes after which FIONREAD showed fewer than ``size`` bytes."""
    master, slave = os.openpty()
    try:
        tty.setraw(slave)
        short = 0
        for _ in range(writes):
            os.write(master, b"x" * size)
            if poll_first:
                select.select([slave], [], [], 0)
            short += _inq(slave) < size
            _empty(slave)
        return short
    finally:
        os.close(master)
        os.close(slave)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--writes", type=int, default=20000)
    parser.add_argument("--size", type=int, default=115, help="bytes a write (115: one 3-MTx MTData frame)")
    args = parser.parse_args()
    for poll_first in (False, True):
        short = count_short(args.writes, args.size, poll_first)
        label = "poll, then FIONREAD" if poll_first else "FIONREAD at once  "
        print(f"{label}: short after {short} of {args.writes} writes")


if __name__ == "__main__":
    main()
