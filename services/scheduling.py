"""Real-time scheduling for the processes on a tick's path (``--realtime``).

Paced by the wall clock, a tick waits for the world, then for the leader and every follower
process, then for the world again.  On a loaded host a process that the kernel deschedules for
a few milliseconds at that moment makes the tick late, although the tick's work takes about
half of it.  So under ``flowform run --realtime`` the launcher starts the world, the leader
and the followers with ``--rt-priority 10`` (REALTIME_PRIORITY), and each puts all its
threads under SCHED_FIFO at that priority before it opens its Zenoh session (whose threads
inherit it).  All of them: a thread left at the normal policy (numpy's BLAS workers, made at
import) would wait behind its own process's real-time threads when both cores hold one.  The logger and the
viewer stay at the normal priority: they are buffered, off the tick's path, and do the heavy
work (compression, files) that should yield to it.  Linux keeps 5 % of every second for
normal processes (``kernel.sched_rt_runtime_us``), and every service blocks between ticks.

Linux grants it to root, or to a user whose ``ulimit -r`` (RLIMIT_RTPRIO) allows the
priority, or with CAP_SYS_NICE (a container: ``cap_add: [SYS_NICE]``).  Where it does not,
the process runs at the normal priority; the world's summary says what the world got
(``scheduling``), and the other processes of a run, under the same user, get the same.
"""

from __future__ import annotations

import argparse
import contextlib
import os

from flowform_services.args import count

#: The SCHED_FIFO priority the launcher asks for under --realtime (1..99; kernel threads that
#: serve interrupts run at 50).
REALTIME_PRIORITY = 10


def add_priority_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rt-priority", type=count(0, 99), default=0, metavar="P",
                        help="run under SCHED_FIFO at priority P (1..99; 0, the default: normal scheduling), "
                        "where the system permits it (flowform run --realtime passes 10)")


def apply_priority(priority: int) -> str:
    """Put every thread of this process under SCHED_FIFO at ``priority`` (0: leave them as
    they are; threads made later inherit it); what the process runs under now, as text:
    "SCHED_FIFO 10", "normal", or "normal (SCHED_FIFO 10 not permitted)" (then none moved)."""
    if priority <= 0:
        return "normal"
    try:
        main = os.getpid()  # first: where it is refused, it is refused there, before any other
        os.sched_setscheduler(main, os.SCHED_FIFO, os.sched_param(priority))
        for tid in (int(t) for t in os.listdir("/proc/self/task") if int(t) != main):
            with contextlib.suppress(ProcessLookupError):  # a thread that has ended since
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        return f"normal (SCHED_FIFO {priority} not permitted)"
    except (OSError, AttributeError) as exc:  # (AttributeError: not on Linux)
        return f"normal (SCHED_FIFO {priority}: {type(exc).__name__})"
    return f"SCHED_FIFO {priority}"
