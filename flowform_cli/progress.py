"""Progress line for long runs: on a terminal only, quiet in pipes and CI."""

from __future__ import annotations

import os
import sys
import time


class Progress:
    """Rewrites one stderr line with tick, sim time and real-time factor, at most 4 times a second."""

    def __init__(self, tc: float, max_ticks: int, enabled: bool = True) -> None:
        self.tc = tc
        self.max_ticks = max_ticks
        self.enabled = enabled and sys.stderr.isatty() and not os.environ.get("CI")
        self._last = 0.0
        self._shown = False

    def update(self, tick: int, elapsed: float) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._last < 0.25:
            return
        self._last = now
        sim = tick * self.tc
        rtf = sim / elapsed if elapsed > 0 else 0.0
        sys.stderr.write(f"\rtick {tick}/{self.max_ticks}  t={sim:7.2f} s  {rtf:6.1f}x real time ")
        sys.stderr.flush()
        self._shown = True

    def close(self) -> None:
        if self._shown:
            sys.stderr.write("\n")
            sys.stderr.flush()
