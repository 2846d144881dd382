"""Several followers stepped together: their filters at once, then their commands at once.

Within a tick the followers are independent (each uses its leader's command of the previous
tick), so the estimation halves of their steps (FollowerAgent.estimate) run as one vectorised
step (batched_estimator.py; with ``estimator.implementation: filterpy`` each agent's own
filterpy UKF instead), and the command halves (FollowerAgent.command, the reference) as
another (batched_control.py).  Every mode (in process, one follower per process, grouped)
steps its followers through a FollowerBatch, so the recordings are the same bytes.

A follower (re)starts from the tick's measurement whenever its agent has no filter: at tick 0,
and after FollowerAgent.relink (a change of leader) sets ``agent.filter = None``: its filter
starts from the measurement and the distance guess, its transient picks its mode again and
its excitation window empties.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from flowform import fpmath
from flowform.agents import FollowerAgent, FollowerOutput, Proximity
from flowform.batched_control import BatchedFormationControl
from flowform.batched_estimator import BatchedEstimator
from flowform.estimator import RelativeStateEstimator
from flowform.scenario import Scenario

#: One follower's inputs of a tick: measured (phi, alpha), its leader's (v, omega) of the last
#: tick, and what its range sensor sees (or None).
FollowerInputs = tuple[tuple[float, float], tuple[float, float], Proximity | None]


class _Slot:
    """A follower's filter as seen from its agent when the batch runs it (x, P of its slot)."""

    def __init__(self, batch: BatchedEstimator, slot: int) -> None:
        self.batch, self.slot = batch, slot

    @property
    def x(self) -> np.ndarray:
        return self.batch.x[self.slot]

    @property
    def P(self) -> np.ndarray:  # noqa: N802 - the UKF's name for the covariance
        return self.batch.P[self.slot]


@dataclass(frozen=True)
class BatchOutput:
    """The outputs of one tick of the followers ``rows`` (indices into the batch's agents) as
    arrays, row by row: what FollowerOutput holds for one follower."""

    rows: list[int]
    v: np.ndarray              # (M,)
    omega: np.ndarray          # (M,)
    estimate: np.ndarray       # (M, 3) (rho, phi, alpha) after the update
    covariance: np.ndarray     # (M, 3, 3)
    observability: np.ndarray  # (M,)
    safety: np.ndarray         # (M,) bool
    excitation: np.ndarray     # (M,) rad, NaN while it does not run
    desired: np.ndarray        # (M, 2)

    @classmethod
    def empty(cls) -> BatchOutput:
        """The outputs of a tick that stepped no follower."""
        none = np.zeros(0)
        return cls([], none, none, np.zeros((0, 3)), np.zeros((0, 3, 3)), none, np.zeros(0, bool), none,
                   np.zeros((0, 2)))


class FollowerBatch:
    """The followers ``agents`` (any subset, any order) of one scenario stepped together.

    Args:
        agents: the followers hosted together; the batch takes their command state over
            (BatchedFormationControl): step them through this batch only from now on.
        implementation: "batched" or "filterpy" (the scenario's estimator.implementation).
    """

    def __init__(self, agents: Sequence[FollowerAgent], implementation: str) -> None:
        if implementation not in ("batched", "filterpy"):
            raise ValueError(f"unknown estimator implementation '{implementation}'")
        self.agents = list(agents)
        self.implementation = implementation
        self.filters = None
        self.control = BatchedFormationControl(self.agents) if self.agents else None
        if implementation == "batched" and self.agents:
            first = self.agents[0]
            self.filters = BatchedEstimator(first.tc, first.params, len(self.agents))

    def warm(self) -> None:
        """Load the batch's compiled kernels now (control_kernel, ukf_kernel; on a machine's
        first run with this core, compile them: seconds), by stepping a copy of the batch
        twice (a start, then a filter step): the batch itself is untouched.  A process that
        hosts followers does this before it says it is alive, so that its first ticks do not
        pay for it."""
        if self.agents:
            twin = copy.deepcopy(self)
            for k in (0, 1):
                twin.step_rows([0], np.full((1, 2), 0.5), np.zeros((1, 2)), [None], k)

    def step(self, inputs: Sequence[FollowerInputs | None], tick: int | None = None) -> list[FollowerOutput | None]:
        """Every agent's output of tick ``tick`` (None: each agent's next), in the agents' order.
        An agent whose inputs are None (a lost robot, in replay) is left as it is, output None."""
        out = self.step_arrays(inputs, tick)
        outputs: list[FollowerOutput | None] = [None] * len(self.agents)
        excitation = out.excitation.tolist()
        for r, j in enumerate(out.rows):
            outputs[j] = FollowerOutput(float(out.v[r]), float(out.omega[r]), out.estimate[r].copy(),
                                        out.covariance[r].copy(), float(out.observability[r]), bool(out.safety[r]),
                                        None if math.isnan(excitation[r]) else excitation[r],
                                        tuple(out.desired[r].tolist()))
        return outputs

    def step_arrays(self, inputs: Sequence[FollowerInputs | None], tick: int | None = None) -> BatchOutput:
        """:meth:`step` with the outputs as arrays (for the agents whose inputs are not None)."""
        present = [j for j, item in enumerate(inputs) if item is not None]
        measurements = np.array([inputs[j][0] for j in present], dtype=float).reshape(-1, 2)
        leaders = np.array([inputs[j][1] for j in present], dtype=float).reshape(-1, 2)
        return self.step_rows(present, measurements, leaders, [inputs[j][2] for j in present], tick)

    def step_rows(self, present: list[int], measurements: np.ndarray, leaders: np.ndarray,
                  proximity: Sequence[Proximity | None], tick: int | None = None) -> BatchOutput:
        """:meth:`step_arrays` of the agents ``present`` (indices, increasing) given their
        inputs as arrays, row by row: measured (phi, alpha) (M, 2), their leaders' (v, omega)
        of the last tick (M, 2), their range sensors' readings (M)."""
        if not present:
            return BatchOutput.empty()
        control, filters = self.control, self.filters
        running = []  # positions in present
        for r, j in enumerate(present):
            agent = self.agents[j]
            if agent.filter is None:  # tick 0 or a re-link: the follower starts anew
                measurement = tuple(measurements[r].tolist())
                control.restart(j, agent.tick)
                if filters is None:
                    agent.filter = RelativeStateEstimator(agent.tc, measurement, agent.initial_distance, agent.params)
                else:
                    filters.start(j, measurement, agent.initial_distance)
                    agent.filter = _Slot(filters, j)
            else:
                running.append(r)
        slots = np.array(present, dtype=np.intp)
        if filters is not None:
            if running:
                stepped = slots if len(running) == len(present) else slots[running]
                filters.step(stepped, leaders[running], control.last[stepped], measurements[running])
            x, P = filters.x[slots], filters.P[slots]
        else:
            for r in running:
                agent = self.agents[present[r]]
                agent.filter.predict(tuple(leaders[r].tolist()), tuple(control.last[present[r]].tolist()))
                agent.filter.update(tuple(measurements[r].tolist()))
            x = np.array([self.agents[j].filter.x for j in present], dtype=float)
            P = np.array([self.agents[j].filter.P for j in present], dtype=float)
        cmd = control.command(present, x, leaders, proximity, tick)
        return BatchOutput(present, cmd.v, cmd.omega, x, P, cmd.observability, cmd.safety, cmd.excitation,
                           cmd.desired)


def warm_kernels(scenario: Scenario) -> None:
    """fpmath.warm, and FollowerBatch.warm for the followers of ``scenario`` (one of them
    stands for all: the kernels' types do not depend on which): a launcher calls it before it
    starts the services, so that on a cold cache the kernels are compiled once, not once per
    process at the same time."""
    fpmath.warm()
    if scenario.n_robots > 1:
        FollowerBatch([FollowerAgent(scenario, 2)], scenario.estimator["implementation"]).warm()
