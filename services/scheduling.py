"""Real-time scheduling for the processes on a tick's path (``--realtime``).

Paced by the wall clock, a tick waits for the world, then for the leader and every follower
process, then for the world again.  On a loaded host a process that the kernel deschedules for
a few milliseconds at that moment makes the tick late, although the tick's work takes about
half of it.  So under ``flowform run --realtime`` the launcher starts the world, the leader
and the followers with ``--rt-priority`` (default 10), and each asks for SCHED_FIFO at that
priority before it opens its Zenoh session (whose threads inherit it).  The logger and the
viewer stay at the normal priority: they are buffered, off the tick's path, and do the heavy
work (compression, files) that should yield to it.  Linux keeps 5 % of every second for
normal processes (``kernel.sched_rt_runtime_us``), and every service blocks between ticks.

Linux grants it to root, or to a user whose ``ulimit -r`` (RLIMIT_RTPRIO) allows the
priority, or with CAP_SYS_NICE (a container: ``cap_add: [SYS_NICE]``).  Where it does not,
the process runs at the normal priority, and the world's summary says so (``scheduling``).
"""

from __future__ import annotations

import argparse
import os

from flowform_services.args import count

#: The SCHED_FIFO priority the launcher asks for under --realtime (1..99; kernel threads that
#: serve interrupts run at 50).
REALTIME_PRIORITY = 10


def add_priority_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rt-priority", type=count(0, 99), default=os.environ.get("FLOWFORM_RT_PRIORITY", "0"),
                        metavar="P", help="run under SCHED_FIFO at priority P (1..99; 0: normal scheduling; "
                        "env FLOWFORM_RT_PRIORITY), where the system permits it")


def apply_priority(priority: int) -> str:
    """Ask for SCHED_FIFO at ``priority`` for this process (0: leave it as it is); what it runs
    under now, as text: "SCHED_FIFO 10", "normal", or "normal (SCHED_FIFO 10 not permitted)"."""
    if priority <= 0:
        return "normal"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError, AttributeError) as exc:  # (AttributeError: not on Linux)
        why = "not permitted" if isinstance(exc, PermissionError) else type(exc).__name__
        return f"normal (SCHED_FIFO {priority} {why})"
    return f"SCHED_FIFO {priority}"
