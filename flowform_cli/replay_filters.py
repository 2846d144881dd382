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

#: Kept steps (filters, and ticks) checked together: bounds the replay's memory on long runs.
CHUNK, CHUNK_TICKS = 1 << 16, 1 << 12

#: A step that differs from the recording: (tick, robot, its replayed x (3,) and P (3, 3)).
Found = Callable[[int, int, np.ndarray, np.ndarray], None]


class RecordedFilters(BatchedEstimator):
    """A group's batched filters in replay: :meth:`step` takes the recorded states.

    Args:
        filters: the group's filters (FollowerBatch.filters); their state and slots are taken over.
        robots: the robot of each slot.
        estimates: each slot's recorded estimates (messages, any ticks, in tick order).
        ticks: the recording's number of ticks.
        found: called for each step that differs from the recording (see Found).
    """

    def __init__(self, filters: BatchedEstimator, robots: list[int], estimates: list[list[dict]], ticks: int,
                 found: Found) -> None:
        self.__dict__.update(vars(filters))
        self.robots = list(robots)
        self.found = found
        self.tick = 0  # the tick being stepped (set by the replay before each)
        # the recorded states by (slot, tick), read once: (F, T, 3), (F, T, 3, 3), and where there is one
        f = len(robots)
        self.recorded_x, self.recorded_P = np.zeros((f, ticks, 3)), np.zeros((f, ticks, 3, 3))
        self.have = np.zeros((f, ticks), dtype=bool)
        for j, items in enumerate(estimates):
            items = [m for m in items if 0 <= m["tick"] < ticks]
            at = np.array([m["tick"] for m in items], dtype=np.intp)
            self.recorded_x[j, at] = np.array([(m["rho"], m["phi"], m["alpha"]) for m in items]).reshape(-1, 3)
            self.recorded_P[j, at] = np.array([m["covariance"] for m in items]).reshape(-1, 3, 3)
            self.have[j, at] = True
        self.kept: list[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self.pending = 0

    def step(self, rows: np.ndarray, leader_inputs: np.ndarray, follower_inputs: np.ndarray,
             measurements: np.ndarray) -> None:
        rows = np.asarray(rows, dtype=np.intp)
        k = self.tick
        have = self.have[rows, k]
        inputs = [np.asarray(a, dtype=float).reshape(-1, 2) for a in (leader_inputs, follower_inputs, measurements)]
        if not have.all():  # nothing to take: stepped here, compared as output like any other
            BatchedEstimator.step(self, rows[~have], *(a[~have] for a in inputs))
            if not have.any():
                return
            rows, inputs = rows[have], [a[have] for a in inputs]
        self.kept.append((k, rows, self.x[rows], self.P[rows], *inputs))  # fancy indexing copies
        self.x[rows], self.P[rows] = self.recorded_x[rows, k], self.recorded_P[rows, k]
        self.pending += len(rows)

    def tick_done(self) -> None:
        """The replay compared the tick's outputs: check the kept steps if there are enough.
        (After the comparisons, so that a state's difference is found after what the command
        half made from it, whatever the chunks: see Checker.state_differs.)"""
        if self.pending >= CHUNK or len(self.kept) >= CHUNK_TICKS:
            self.check()

    def _advance_valid(self, *arrays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """advance() of the kept steps; a step whose filter fails from the state it was given
        (a covariance no longer positive definite: only a tampered recording has one) comes out
        NaN, so it differs from what it took.  The tick that recorded that state already
        differs (its own step, or its start, computed something else), and is earlier."""
        x, cov, _ = self.advance_rows(*arrays)
        return x, cov

    def check(self) -> None:
        """Re-compute the kept steps at once and report the first that differs from what it took."""
        if not self.kept:
            return
        ticks = np.concatenate([np.full(len(item[1]), item[0]) for item in self.kept])
        slots = np.concatenate([item[1] for item in self.kept])
        x0, P0, lead, own, measured = (np.concatenate([item[i] for item in self.kept]) for i in range(2, 7))
        self.kept, self.pending = [], 0
        x, cov = self._advance_valid(x0, P0, lead, own, measured)
        differ = np.flatnonzero(~((x == self.recorded_x[slots, ticks]).all(axis=1)
                                  & (cov == self.recorded_P[slots, ticks]).all(axis=(1, 2))))
        if len(differ):  # the chunk's first, by tick and then robot (the replay keeps the earliest)
            robots = np.asarray(self.robots)[slots[differ]]
            r = int(differ[np.lexsort((robots, ticks[differ]))[0]])
            self.found(int(ticks[r]), self.robots[slots[r]], x[r], cov[r])
