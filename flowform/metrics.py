"""Run metrics of a recorded run (``flowform report``), from its messages as arrays.

Definitions (robots i = 1..n, followers i >= 2, truth from the recorded true poses):

* ``goal_reached`` / ``time_to_goal``: the run ended with an ``arrived`` event, at its t.
* ``min_clearance``: smallest distance from any robot's disc (radius r) to any true obstacle
  outline over the run, m (negative = overlap).  ``collisions``: number of robots whose disc
  overlapped an outline at some tick.
* per follower, estimation errors |estimate - truth| after ``ESTIMATION_WARMUP`` s:
  ``max_bearing_estimation_error`` (rad, wrapped), ``max_distance_estimation_error`` (m);
  formation errors of the true state after ``FORMATION_WARMUP`` s:
  ``rms_distance_error`` = rms(rho - rho_d), ``rms_bearing_error`` = rms(wrap(phi - phi_d));
  ``unobservable_fraction``: share of ticks whose observability indicator (the line-of-sight
  rate on the estimate, kinematics.py) is below ``estimator.observability_threshold``;
  ``rms_distance_error_after_override``: rms(rho - rho_d) from ``REFORM_TIME`` s after the
  safety layer last acted on any robot (``last_override_time``) to the end.
* per robot (``robots["i"]``): ``min_clearance`` of its disc, and ``override_fraction``, the
  share of ticks its safety layer overrode its command.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from flowform.conventions import wrap
from flowform.geometry import signed_distance
from flowform.kinematics import relative_state
from flowform.scenario import Scenario

ESTIMATION_WARMUP = 10.0  # s
FORMATION_WARMUP = 20.0  # s
REFORM_TIME = 10.0  # s after the safety layer last acted, when the formation should have re-formed


@dataclass(frozen=True)
class RunRecord:
    """What a run's messages say, as arrays (built from a recording by the protocol layer).

    Attributes:
        run_id: the run's id (None when nothing was recorded).
        ticks: ticks recorded.
        poses: per robot 1..n, the (T, 3) true poses tick by tick.
        estimates: per follower i, the (K, 3) estimates (rho, phi, alpha) tick by tick.
        observability: per follower i, the (K,) observability indicator.
        end: (kind, message, t) of the event that ended the run, None if none did.
        obstacle_offsets: per moving obstacle k, its (T, 2) displacement d(t) tick by tick.
        overrides: per robot, (T,) whether its safety layer overrode its command, tick by tick.
    """

    run_id: str | None
    ticks: int
    poses: list[np.ndarray]
    estimates: dict[int, np.ndarray]
    observability: dict[int, np.ndarray]
    end: tuple[str, str, float] | None
    obstacle_offsets: dict[int, np.ndarray] = field(default_factory=dict)
    overrides: list[np.ndarray] = field(default_factory=list)


def relative_states(leader_poses: np.ndarray, follower_poses: np.ndarray) -> np.ndarray:
    """(T, 3) true (rho, phi, alpha) of a follower to its leader, over the ticks both have."""
    count = min(len(leader_poses), len(follower_poses))
    return np.column_stack(relative_state(leader_poses[:count], follower_poses[:count])).reshape(-1, 3)


def compute_metrics(scenario: Scenario, run: RunRecord) -> dict[str, Any]:
    """The metrics above as a JSON-ready dict."""
    tc = scenario.tc
    clearance = np.inf
    collided = 0
    robots: dict[str, dict[str, Any]] = {}
    overridden = [run.overrides[i] if i < len(run.overrides) else np.zeros(0, bool) for i in range(len(run.poses))]
    for i, poses in enumerate(run.poses):
        xy = poses[:, :2]
        robots[str(i + 1)] = {"min_clearance": None,
                              "override_fraction": float(np.mean(overridden[i])) if len(overridden[i]) else None}
        if len(xy) == 0:
            continue
        distances = []
        for k, o in enumerate(scenario.data["obstacles"]):
            at = xy
            if k in run.obstacle_offsets:  # a moving outline: compare where both were at each tick
                count = min(len(xy), len(run.obstacle_offsets[k]))
                at = xy[:count] - run.obstacle_offsets[k][:count]
            distances.append(np.min(signed_distance(at, np.array(o["points"]), o["closed"])) if len(at) else np.inf)
        robot_clear = np.min(distances or [np.inf]) - scenario.robot_radius
        clearance = min(clearance, float(robot_clear))
        collided += int(robot_clear < 0.0)
        robots[str(i + 1)]["min_clearance"] = float(robot_clear) if np.isfinite(robot_clear) else None
    # the formation after the safety layer last acted on any robot
    acted = [np.flatnonzero(o) for o in overridden]
    last_override = max((int(a[-1]) for a in acted if len(a)), default=None)

    followers: dict[str, dict[str, Any]] = {}
    threshold = scenario.estimator["observability_threshold"]
    for spec in scenario.followers:
        i = spec.index
        truth = relative_states(run.poses[i - 2], run.poses[i - 1])
        est, obs = run.estimates.get(i, np.zeros((0, 3))), run.observability.get(i, np.zeros(0))
        count = min(len(truth), len(est))
        truth, est, obs = truth[:count], est[:count], obs[:count]
        t = np.arange(count) * tc
        warm = t >= ESTIMATION_WARMUP
        settled = t >= FORMATION_WARMUP
        followers[str(i)] = {
            "max_bearing_estimation_error": _max(np.abs(wrap(est[warm, 1] - truth[warm, 1]))),
            "max_distance_estimation_error": _max(np.abs(est[warm, 0] - truth[warm, 0])),
            "rms_distance_error": _rms(truth[settled, 0] - spec.distance),
            "rms_bearing_error": _rms(wrap(truth[settled, 1] - spec.bearing)),
            "final_distance_error": float(truth[-1, 0] - spec.distance) if count else None,
            "final_bearing_error": float(wrap(truth[-1, 1] - spec.bearing)) if count else None,
            "unobservable_fraction": float(np.mean(obs < threshold)) if count else None,
            "rms_distance_error_after_override": None if last_override is None else
            _rms(truth[t >= (last_override * tc + REFORM_TIME), 0] - spec.distance),
        }
    end = run.end
    return {
        "scenario": scenario.name,
        "run_id": run.run_id,
        "n_robots": scenario.n_robots,
        "ticks": run.ticks,
        "sim_time": run.ticks * tc,
        "outcome": end[0] if end else "incomplete",
        "outcome_message": end[1] if end else "recording ends before the run did",
        "goal_reached": bool(end and end[0] == "arrived"),
        "time_to_goal": float(end[2]) if end and end[0] == "arrived" else None,
        "min_clearance": float(clearance) if np.isfinite(clearance) else None,
        "collisions": collided,
        "followers": followers,
        "robots": robots,
        "last_override_time": None if last_override is None else last_override * tc,
    }


def _max(values: np.ndarray) -> float | None:
    return float(np.max(values)) if len(values) else None


def _rms(values: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(np.square(values)))) if len(values) else None
