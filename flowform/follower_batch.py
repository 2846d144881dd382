"""Several followers stepped together: their filters at once, then each one's command.

Within a tick the followers are independent (each uses its leader's command of the previous
tick), so the estimation halves of their steps (FollowerAgent.estimate) can run as one
vectorised step (batched_estimator.py) before the command halves (FollowerAgent.command), which
stay the agents' own.  With ``estimator.implementation: filterpy`` each agent runs its own
filterpy UKF, exactly as FollowerAgent.step does.

A filter (re)starts from the tick's measurement whenever its agent has none: at tick 0, and
after anything sets ``agent.filter = None`` (e.g. a change of leader), the same rule as
FollowerAgent.estimate; :meth:`FollowerBatch.restart` does it by slot.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from flowform.agents import FollowerAgent, FollowerOutput, Proximity
from flowform.batched_estimator import BatchedEstimator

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


class FollowerBatch:
    """The followers ``agents`` (any subset, any order) of one scenario stepped together.

    Args:
        agents: the followers hosted together.
        implementation: "batched" or "filterpy" (the scenario's estimator.implementation).
    """

    def __init__(self, agents: Sequence[FollowerAgent], implementation: str) -> None:
        if implementation not in ("batched", "filterpy"):
            raise ValueError(f"unknown estimator implementation '{implementation}'")
        self.agents = list(agents)
        self.implementation = implementation
        self.filters = None
        if implementation == "batched" and self.agents:
            first = self.agents[0]
            self.filters = BatchedEstimator(first.tc, first.params, len(self.agents))

    def restart(self, slot: int) -> None:
        """Restart the filter of ``agents[slot]`` from its next measurement."""
        self.agents[slot].filter = None

    def step(self, inputs: Sequence[FollowerInputs | None], tick: int | None = None) -> list[FollowerOutput | None]:
        """Every agent's output of tick ``tick`` (None: each agent's next), in the agents' order.
        An agent whose inputs are None (a lost robot, in replay) is left as it is, output None."""
        present = [j for j, item in enumerate(inputs) if item is not None]
        outputs: list[FollowerOutput | None] = [None] * len(self.agents)
        if self.filters is None:
            for j in present:
                outputs[j] = self.agents[j].step(*inputs[j], tick=tick)
            return outputs
        filters, running = self.filters, []
        for j in present:
            agent, measurement = self.agents[j], inputs[j][0]
            if agent.filter is None:
                filters.start(j, measurement, agent.initial_distance)
                agent.filter = _Slot(filters, j)
            else:
                running.append(j)
        if running:
            filters.step(np.array(running), [inputs[j][1] for j in running],
                         [self.agents[j].last_command for j in running], [inputs[j][0] for j in running])
        x, P = filters.x, filters.P
        for j in present:
            _, leader, proximity = inputs[j]
            outputs[j] = self.agents[j].command(x[j], P[j], leader, proximity, tick)
        return outputs
