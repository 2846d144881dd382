"""Bounds on everything that input sets: scenario files, recordings, flags, compose files.

One place for every limit, so that validation (flowform/scenario.py, the recording reader,
the command line) and the README agree.  The bounds are far above any scenario the project
runs (the paper's has 3 robots, 4 obstacles of 10 panels, 30 000 ticks) and low enough that
no input can make a command run for minutes, exhaust memory or overflow a float.
"""

from __future__ import annotations

#: Bytes read from a scenario or compose file at most (a larger one is refused unread).
MAX_FILE_BYTES = 4 * 1024 * 1024
#: Nesting depth of YAML or JSON collections (the project's files nest 5 deep).
MAX_NESTING = 32
#: Collection items of one parsed file, counting every use of a YAML alias anew (bounds
#: alias bombs and self-referential aliases).
MAX_NODES = 200_000
#: Characters of any text value (names, run ids).
MAX_TEXT = 200

#: |x| of any scenario number (m, m/s, m^2/s, gains, variances): 1e6 leaves squares and
#: products of several far from overflow.
MAX_MAGNITUDE = 1.0e6
#: The largest magnitude of any number in a bus message or recording (a covariance, a
#: condition number <= MAX_CONDITION...): larger, or not finite, the message is refused.
MAX_WIRE_NUMBER = 1.0e15
#: Seeds are unsigned 63-bit integers (numpy's generators take any non-negative integer).
MAX_SEED = 2**63 - 1
#: The clock tick tc, s.
MIN_TC, MAX_TC = 1.0e-4, 10.0
#: duration / tc: ticks of one run.
MAX_TICKS = 10_000_000

#: Obstacles of one scenario, points of one outline, waypoints of one motion.
MAX_OBSTACLES = 200
MAX_OUTLINE_POINTS = 5_000
MAX_WAYPOINTS = 1_000
#: Panels of one boundary, and of the whole system (its N x N LU solve, flowform.linalg, takes about 0.4 s at
#: 2 000; the condition number is estimated from that LU, see flowform/panel.py).
MAX_PANELS_PER_BODY = 1_000
MAX_PANELS = 2_000
#: A panel system whose (estimated) condition number exceeds this is degenerate: two
#: boundaries on top of each other, or panels too small for double precision.
MAX_CONDITION = 1.0e12

#: Followers of one formation (scenario or --followers).
MAX_FOLLOWERS = 999  # a formation of 1000 robots in process (the recording is sized for it)
#: Follower processes of one run over the bus (each is a Python process of ~100 MB).
MAX_FOLLOWER_PROCESSES = 64
#: --tick-timeout, s.
MAX_TICK_TIMEOUT = 3600.0
#: bench --repeats.
MAX_REPEATS = 100
#: Replicas of one compose service (flowform up --scale).
MAX_SCALE = MAX_FOLLOWER_PROCESSES

#: Bytes of one MCAP record of a recording (a run's chunks are 4 MiB).
MAX_RECORD_BYTES = 64 * 1024 * 1024

