"""One-line failures for every entry point, services and the ``flowform`` command alike: an
argument parser whose errors are one line (the usage block stays in --help), and
:func:`fail` for a service's last word."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from typing import NoReturn

from flowform import limits


class OneLineParser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        message = " ".join(message.split())  # one line, whatever the offending value holds
        print(f"{self.prog}: error: {message[:500]} (see --help)", file=sys.stderr)
        sys.exit(2)


def seconds(text: str) -> float:
    """An argparse type: a time in (0, limits.MAX_TICK_TIMEOUT] s (no NaN, no infinity)."""
    value = float(text)  # ValueError: argparse says "invalid seconds value"
    if not 0.0 < value <= limits.MAX_TICK_TIMEOUT:
        raise argparse.ArgumentTypeError(f"must be > 0 and <= {limits.MAX_TICK_TIMEOUT:g} s, got '{text}'")
    return value


def positive(text: str) -> float:
    """An argparse type: a finite number > 0."""
    value = float(text)
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got '{text}'")
    return value


def count(low: int, high: int) -> Callable[[str], int]:
    """An argparse type: an integer in [low, high] (the bounds of flowform/limits.py)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got '{text[:40]}'") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"must be in {low}..{high}, got {text[:40]}")
        return value

    parse.__name__ = "count"
    return parse


def fail(message: str, code: int = 1) -> int:
    """Print a service's one-line error; return ``code``, its exit code (1 failed, 2 bad input)."""
    print(" ".join(str(message).split()), file=sys.stderr, flush=True)
    return code
