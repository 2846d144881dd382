"""One-line failures for every entry point, services and the ``flowform`` command alike: an
argument parser whose errors are one line (the usage block stays in --help), and
:func:`fail` for a service's last word."""

from __future__ import annotations

import argparse
import sys
from typing import NoReturn


class OneLineParser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        print(f"{self.prog}: error: {message} (see --help)", file=sys.stderr)
        sys.exit(2)


def fail(message: str, code: int = 1) -> int:
    """Print a service's one-line error; return ``code``, its exit code (1 failed, 2 bad input)."""
    print(message, file=sys.stderr, flush=True)
    return code
