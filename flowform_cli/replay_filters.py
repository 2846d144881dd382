"""``flowform replay``'s check of the batched filters: every tick at once, from the recorded states.

A follower's UKF state after tick k is all in its recorded estimate of tick k: (rho, phi,
alpha) and the covariance, as JSON floats that round-trip exactly.  Its step at tick k is a
function of that state after tick k-1 and of inputs the recording also holds (its leader's and
its own command of tick k-1, its bearing of tick k).  So instead of re-running the filters one
tick after the other, the replay

1. steps the followers as before, tick by tick (relinks, joins, formation changes, the command
   half: everything else a follower does), but each filter step *takes* the state the
   recording holds for that tick and keeps what it stepped from (prior and inputs);
2. then re-computes all those steps at once (BatchedEstimator.advance over every kept step,
   in chunks) and compares each result with the state it took.

By induction this is the sequential replay: the first tick whose step differs is the first
tick at which a sequential replay's filter would leave the recorded states, and the states it
took up to there are the ones a sequential replay would have had.  It relies on the batched
filter's results not depending on the batch (module docstring of batched_estimator.py, tested).
A filter whose step differs is reported at that tick, on its estimate or, where the command
half made from the recorded state differs first, on its command.  A step whose tick has no
recorded estimate (a truncated recording, a tampered one) is computed there and then, as the
sequential replay does.  Only for ``estimator.implementation: batched``; filterpy's filters
are replayed tick by tick.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from flowform.batched_estimator import BatchedEstimator
from flowform_protocol import topics

#: Kept steps checked together (bounds the replay's memory on long, large runs).
CHUNK = 1 << 16

#: A difference found: (tick, robot, recorded estimate, the replayed one).
Found = Callable[[int, int, dict, dict], None]


class RecordedFilters(BatchedEstimator):
    """A group's batched filters in replay: :meth:`step` takes the recorded states.

    Args:
        filters: the group's filters (FollowerBatch.filters); their state and slots are taken over.
        robots: the robot of each slot.
        recorded: (topic, tick) -> the recorded message or None.
        found: called for each step that differs from the recording (see Found).
    """

    def __init__(self, filters: BatchedEstimator, robots: list[int],
                 recorded: Callable[[str, int], dict | None], found: Found) -> None:
        self.__dict__.update(vars(filters))
        self.topics = [topics.estimate(robot) for robot in robots]
        self.robots = list(robots)
        self.recorded, self.found = recorded, found
        self.tick = 0  # the tick being stepped (set by the replay before each)
        self.kept: list[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                              list[dict]]] = []
        self.pending = 0
        self.checked = 0

    def step(self, rows: np.ndarray, leader_inputs: np.ndarray, follower_inputs: np.ndarray,
             measurements: np.ndarray) -> None:
        rows = np.asarray(rows, dtype=np.intp)
        messages = [self.recorded(self.topics[j], self.tick) for j in rows.tolist()]
        have = np.array([m is not None for m in messages], dtype=bool)
        inputs = [np.asarray(a, dtype=float).reshape(-1, 2) for a in (leader_inputs, follower_inputs, measurements)]
        if not have.all():  # nothing to take: stepped here, compared as output like any other
            BatchedEstimator.step(self, rows[~have], *(a[~have] for a in inputs))
        if not have.any():
            return
        rows = rows[have]
        messages = [m for m in messages if m is not None]
        self.kept.append((self.tick, rows, self.x[rows].copy(), self.P[rows].copy(), *(a[have] for a in inputs),
                          messages))
        self.x[rows] = [(m["rho"], m["phi"], m["alpha"]) for m in messages]
        self.P[rows] = np.array([m["covariance"] for m in messages], dtype=float).reshape(-1, 3, 3)
        self.pending += len(rows)
        if self.pending >= CHUNK:
            self.check()

    def check(self) -> None:
        """Re-compute the kept steps at once and report those that differ from what was taken."""
        if not self.kept:
            return
        ticks = np.concatenate([np.full(len(item[1]), item[0]) for item in self.kept])
        slots = np.concatenate([item[1] for item in self.kept])
        x0, P0, lead, own, measured = (np.concatenate([item[i] for item in self.kept]) for i in range(2, 7))
        messages = [m for item in self.kept for m in item[7]]
        self.kept, self.pending = [], 0
        x, P = self.advance(x0, P0, lead, own, measured)
        taken_x = np.array([(m["rho"], m["phi"], m["alpha"]) for m in messages], dtype=float)
        taken_P = np.array([m["covariance"] for m in messages], dtype=float).reshape(-1, 3, 3)
        self.checked += len(messages)
        differ = np.flatnonzero(~((x == taken_x).all(axis=1) & (taken_P == P).all(axis=(1, 2))))
        if len(differ):  # the chunk's first, by tick and then robot (the replay keeps the earliest)
            robots = np.asarray(self.robots)[slots[differ]]
            r = int(differ[np.lexsort((robots, ticks[differ]))[0]])
            replayed = {**messages[r], "rho": float(x[r, 0]), "phi": float(x[r, 1]), "alpha": float(x[r, 2]),
                        "covariance": P[r].reshape(9).tolist()}
            self.found(int(ticks[r]), self.robots[slots[r]], messages[r], replayed)
