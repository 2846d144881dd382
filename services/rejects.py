"""Frames a service refuses: foreign or malformed samples that must not end or alter a run.

Every frame a service receives is decoded defensively and checked (schema, finite numbers,
run id, sender, tick) before it is used.  Whatever the protocol can tell is not a real
participant's frame (garbage, a schema violation, NaN, a foreign topic or key, a stale or
early tick, an exact copy of a frame already taken) is dropped: the first one on each key is
logged with the key and the reason, every one is counted, and the run goes on as if it had
never been sent.  What the protocol cannot tell without authentication (two different
well-formed frames for one sender and tick: one of them is forged) is a fault, named by
:func:`conflict`.
"""

from __future__ import annotations

import sys
from collections import Counter


class Rejects:
    """The frames one service refused, by key; logs the first on each key (one line)."""

    def __init__(self, service: str) -> None:
        self.service = service
        self.counts: Counter[str] = Counter()

    def add(self, key: str, reason: str, tick: int) -> None:
        self.counts[key] += 1
        if self.counts[key] == 1:
            text = " ".join(f"{self.service}: rejected a frame on {key} at tick {tick}: {reason}".split())
            print(text[:300] + " (further ones on this key are counted, not shown)", file=sys.stderr, flush=True)

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def summary(self) -> str | None:
        """One line of what was refused, or None if nothing was."""
        if not self.counts:
            return None
        keys = ", ".join(f"{key}: {n}" for key, n in sorted(self.counts.items()))
        return f"{self.service}: rejected {self.total} foreign or malformed frame(s) ({keys})"[:300]

    def report(self) -> None:
        line = self.summary()
        if line is not None:
            print(line, file=sys.stderr, flush=True)


def conflict(service: str, key: str, tick: int) -> str:
    """The fault of two different well-formed frames from one sender for one tick."""
    return (f"{service}: two different frames on {key} for tick {tick}: one of them is forged (the bus is not "
            "authenticated, so which cannot be told)")
