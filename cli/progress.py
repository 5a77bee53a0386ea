"""A one-line progress display on stderr, drawn only on a terminal."""
from __future__ import annotations

import sys
import time


class Progress:
    """Callable ``(stage, done, total)`` that redraws one status line.

    Quiet when stderr is not a terminal or ``quiet`` is set; shows nothing for work
    that finishes within ``delay`` seconds of starting.
    """

    def __init__(self, quiet: bool = False, delay: float = 1.0, stream=None):
        self.stream = stream or sys.stderr
        self.enabled = not quiet and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.delay = delay
        self.start = time.perf_counter()
        self.drawn = False
        self._last = 0.0

    def __call__(self, stage: str, done: int, total: int) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self.start < self.delay or (now - self._last < 0.1 and done < total):
            return
        self._last = now
        frac = done / total if total else 1.0
        bar = "#" * int(24 * frac)
        self.stream.write(f"\r{stage:>8} [{bar:<24}] {100 * frac:5.1f}%")
        self.stream.flush()
        self.drawn = True

    def close(self) -> None:
        if self.drawn:
            self.stream.write("\r" + " " * 48 + "\r")
            self.stream.flush()
            self.drawn = False
