"""How the ``flowform`` command ends: its exit codes and the error for bad input.

Exit codes: 0 ok, 1 the run failed (collision, stagnation, time-out, a service fault) or a
check found a difference, 2 bad input (scenario, flag, recording).  Errors are one line on
stderr (flowform_cli/main.py prints them).
"""

from __future__ import annotations

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


class UsageError(Exception):
    """Bad command-line input (exit 2)."""


def one_line(message: object, most: int = 500) -> str:
    """An error message as one line of at most ``most`` characters (values quoted in it may
    hold newlines or be huge)."""
    text = " ".join(str(message).split())
    return text if len(text) <= most else text[:most - 3] + "..."
