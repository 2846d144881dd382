"""The robots' per-tick algorithms, shared by the in-process runner and the services.

Each agent is a plain object with a ``step`` that takes what the robot receives in one tick
and returns what it sends (the time model is in world.py).  No I/O, no clocks: the same
inputs give the same outputs bit for bit, which is what replay checks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flowform.apf import ApfController, PotentialField, plan_path, potential_field
from flowform.control import SmoothFormationControl, formation_command
from flowform.conventions import wrap
from flowform.estimator import RelativeStateEstimator
from flowform.excitation import BearingExcitation
from flowform.kinematics import line_of_sight_rate
from flowform.navigation import LeaderCommand, LeaderController, build_field, trace_streamline
from flowform.panel import PanelField
from flowform.reference import SetpointReference
from flowform.safety import SafetyParams, safe_command
from flowform.scenario import Scenario


@dataclass(frozen=True)
class NavigationPlan:
    """What the leader plans at start-up: the field and the streamline through its start (for
    APF, the potential's field and the point-mass descent from the start)."""

    field: PanelField | PotentialField
    streamline: np.ndarray


class LeaderAgent:
    """Robot 1: panel-method field + streamline tracking (navigation.py), or with
    ``leader.planner: apf`` the potential field baseline with the same tracking law (apf.py)."""

    def __init__(self, scenario: Scenario, plan: NavigationPlan | None = None) -> None:
        """``plan``: the plan already made for this scenario (flowform.preflight makes the same
        one), so that a run traces the streamline once."""
        lead = scenario.leader
        apf = lead.get("planner", "panel") == "apf"
        bodies = scenario.obstacles()  # fitting, offsets and merging: built once
        if plan is None and apf:
            potential = potential_field(scenario, bodies)
            plan = NavigationPlan(potential, plan_path(potential, np.array(lead["start"][:2]), lead["capture_radius"],
                                                       lead["max_speed"]))
        elif plan is None:
            field = build_field(scenario, bodies)
            streamline = trace_streamline(field, np.array(lead["start"][:2]), np.array(lead["goal"]),
                                          lead["capture_radius"])
            plan = NavigationPlan(field, streamline.points)
        self.plan = plan
        self.controller = (ApfController(lead, scenario.tc, plan.field) if apf
                           else LeaderController(scenario, plan.field))
        # moving obstacle k -> the point whose pose the world reports (motion.reference_point)
        self.references = {k: m.origin for k, m in scenario.motions().items()}
        self.body_of = {k: b for b, body in enumerate(bodies) for k in body.members}  # a moving one is alone
        self.n_bodies = len(bodies)
        self.safety = scenario.safety("leader")

    def step(self, pose: np.ndarray, obstacles: dict[int, tuple[float, float, float, float]] | None = None,
             proximity: Proximity | None = None) -> LeaderCommand:
        """Command for the true pose of this tick; ``obstacles`` gives each moving obstacle's
        reported (x, y, u, v) of this tick, and the field is re-solved around them
        (PanelField.moved: the moving-body boundary condition); ``proximity`` is what the range
        sensor sees, for the safety layer."""
        if not obstacles:
            cmd = self.controller.command(pose)
        else:
            offsets, velocities = [(0.0, 0.0)] * self.n_bodies, [(0.0, 0.0)] * self.n_bodies
            for k, (x, y, u, v) in obstacles.items():
                ref = self.references[k]
                offsets[self.body_of[k]], velocities[self.body_of[k]] = (x - ref[0], y - ref[1]), (u, v)
            cmd = self.controller.command(pose, self.plan.field.moved(offsets, velocities))
        v, omega, overridden = _filtered(self.safety, cmd.v, cmd.omega, proximity)
        return LeaderCommand(v, omega, cmd.status, cmd.flow_speed, overridden) if overridden else cmd


#: A range-sensor reading: (K, 2) body-frame points and their (K, 2) body-frame velocities.
Proximity = tuple[np.ndarray, np.ndarray]


def _filtered(params: SafetyParams | None, v: float, omega: float, proximity: Proximity | None
              ) -> tuple[float, float, bool]:
    """(v, omega, overridden) after the safety layer; untouched when nothing is in range."""
    if params is None or proximity is None or len(proximity[0]) == 0:
        return v, omega, False
    result = safe_command(v, omega, proximity[0], proximity[1], params)
    return (result.v, result.omega, True) if result.active else (v, omega, False)


@dataclass(frozen=True)
class FollowerOutput:
    v: float
    omega: float
    estimate: np.ndarray     # (rho, phi, alpha) after the update
    covariance: np.ndarray   # 3x3
    observability: float     # line-of-sight rate on the estimate, rad/s
    safety: bool = False     # the safety layer overrode the formation command
    excitation: float | None = None  # the bearing excitation's offset, rad, while it runs
    desired: tuple[float, float] | None = None  # the (rho_d, phi_d) tracked this tick


class FollowerAgent:
    """Robot i >= 2: UKF on the relative state to robot i-1, then feedback-linearising control.

    ``step(y_k, U_{i-1}(k-1))``: predict over the last tick with U_{i-1}(k-1) and its own
    U_i(k-1), update with y_k, command U_i(k) from the estimate.  At tick 0 the filter starts
    from y_0 and the guessed distance; the robots were at rest before it (U(-1) = 0).
    """

    def __init__(self, scenario: Scenario, index: int) -> None:
        spec = scenario.followers[index - 2]
        form = scenario.formation
        self.index = index
        self.tc = scenario.tc
        self.reference = SetpointReference(spec.distance, spec.bearing, form["transition_time"])
        self.gains = tuple(form["gains"])
        self.limits = (form["max_speed"], form["max_turn_rate"], form["min_bearing_sine"])
        transient = scenario.transient()
        self.smooth = None if transient is None else SmoothFormationControl(self.gains, *self.limits, transient,
                                                                             self.tc)
        self.excitation = BearingExcitation(scenario.excitation(), self.tc, scenario.estimator["bearing_noise_var"])
        self.initial_distance = spec.initial_distance
        self.params = scenario.estimator
        self.filter: RelativeStateEstimator | None = None
        self.last_command = (0.0, 0.0)
        self.observability = 0.0  # the line-of-sight rate of the last tick
        self.tick = 0
        self.safety = scenario.safety("follower")

    @property
    def desired(self) -> tuple[float, float]:
        """The (rho_d, phi_d) the follower tracks now."""
        return self.reference.at(self.tick * self.tc)[:2]

    def relink(self, tick: int) -> None:
        """Follow another robot from tick ``tick`` on (the one before a lost robot): the filter
        starts anew from that tick's measurement and the distance guess, as at tick 0 (the old
        estimate is of another robot); the transient picks its mode again and the excitation's
        window empties."""
        self.filter = None
        if self.smooth is not None:
            self.smooth.mode = None
        self.excitation = BearingExcitation(self.excitation.params, self.tc, self.params["bearing_noise_var"])
        self.tick = tick

    def set_setpoint(self, tick: int, distance: float, bearing: float) -> None:
        """A formation transformation: from tick ``tick`` on, move to (distance, bearing)."""
        self.reference.change(tick * self.tc, distance, bearing)

    def step(self, measurement: tuple[float, float], leader_previous: tuple[float, float],
             proximity: Proximity | None = None, tick: int | None = None) -> FollowerOutput:
        """One tick: the filter (:meth:`estimate`), then the command (:meth:`command`)."""
        x, covariance = self.estimate(measurement, leader_previous)
        return self.command(x, covariance, leader_previous, proximity, tick)

    def estimate(self, measurement: tuple[float, float], leader_previous: tuple[float, float]
                 ) -> tuple[np.ndarray, np.ndarray]:
        """The estimation half: predict over the last tick and update with y_k; (x, P) of this
        tick from its own filter (filterpy).  A FollowerBatch does this half for many followers
        at once instead."""
        if self.filter is None:
            self.filter = RelativeStateEstimator(self.tc, measurement, self.initial_distance, self.params)
        else:
            self.filter.predict(leader_previous, self.last_command)
            self.filter.update(measurement)
        return self.filter.x, self.filter.P

    def command(self, x: np.ndarray, covariance: np.ndarray, leader_previous: tuple[float, float],
                proximity: Proximity | None = None, tick: int | None = None) -> FollowerOutput:
        """The command half, from this tick's estimate (x, P): setpoint reference (+ excitation),
        the formation law, the safety layer."""
        if tick is not None:
            self.tick = tick
        t = self.tick * self.tc
        state = (float(x[0]), float(x[1]), float(x[2]))
        rho_d, phi_d, rho_rate, phi_rate = self.reference.at(t)
        offset, offset_rate = self.excitation.offset(t, state[0], state[1], self.last_command[1])
        if self.smooth is None:
            v, omega = formation_command(state, leader_previous, (rho_d, phi_d + offset), self.gains, *self.limits)
        else:
            v, omega = self.smooth.command(state, leader_previous, (rho_d, wrap(phi_d + offset)),
                                           (rho_rate, phi_rate + offset_rate), self.last_command)
        v, omega, overridden = _filtered(self.safety, v, omega, proximity)
        self.observability = line_of_sight_rate(x, leader_previous, self.last_command)
        self.last_command = (v, omega)  # what was applied: the filter predicts with it
        self.tick += 1
        return FollowerOutput(v, omega, x.copy(), covariance.copy(), self.observability, overridden,
                              offset if self.excitation.active else None, (rho_d, phi_d))
