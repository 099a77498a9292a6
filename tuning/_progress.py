"""A tiny progress bar on stderr (no dependency): ``label [#####-----] 12/60  text``."""

from __future__ import annotations

import sys
import time


class Progress:
    """Redraws one stderr line per :meth:`update`; :meth:`close` ends it with the wall time."""

    def __init__(self, total: int, label: str, enabled: bool = True, stream=None, width: int = 24):
        self.total, self.label, self.enabled, self.width = max(int(total), 1), label, enabled, width
        self.stream = sys.stderr if stream is None else stream
        self.start = time.perf_counter()

    def update(self, done: int, text: str = "") -> None:
        if not self.enabled:
            return
        filled = int(self.width * min(done, self.total) / self.total)
        bar = "#" * filled + "-" * (self.width - filled)
        elapsed = time.perf_counter() - self.start
        self.stream.write(f"\r{self.label} [{bar}] {done}/{self.total} {elapsed:6.1f} s  {text}\x1b[K")
        self.stream.flush()

    def close(self, text: str = "") -> float:
        """End the line; returns the elapsed wall time (s)."""
        elapsed = time.perf_counter() - self.start
        if self.enabled:
            self.stream.write(f"\r{self.label} done in {elapsed:.1f} s  {text}\x1b[K\n")
            self.stream.flush()
        return elapsed
