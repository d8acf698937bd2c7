"""A one-line progress bar on stderr for long offline runs, only when stderr is a terminal.

No dependency (tqdm) for thirty lines: ``process`` knows its total bytes, nothing else is needed.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    def __init__(self, total: int, label: str, stream: TextIO | None = None, min_interval_s: float = 0.2) -> None:
        self.total = max(int(total), 1)
        self.label = label
        self.stream = stream or sys.stderr
        self.enabled = bool(getattr(self.stream, "isatty", lambda: False)())
        self._min = min_interval_s
        self._next = 0.0
        self._t0 = time.monotonic()

    def update(self, done: int) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now < self._next:
            return
        self._next = now + self._min
        frac = min(done / self.total, 1.0)
        bar = "#" * int(frac * 30)
        self.stream.write(f"\r{self.label} [{bar:<30}] {frac * 100:5.1f}% {now - self._t0:6.1f}s")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.update(self.total)
            self._next = 0.0
            self.stream.write("\n")
            self.stream.flush()
