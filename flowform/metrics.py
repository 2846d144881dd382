"""Run metrics computed from a recording's messages alone (``flowform report``).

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
  rate on the estimate, kinematics.py) is below ``estimator.observability_threshold``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from flowform.conventions import wrap
from flowform.geometry import signed_distance
from flowform.kinematics import relative_state
from flowform.scenario import scenario_from_dict
from flowform_protocol import topics

ESTIMATION_WARMUP = 10.0  # s
FORMATION_WARMUP = 20.0  # s


def pose_array(messages: dict[str, list[dict[str, Any]]], i: int) -> np.ndarray:
    """(T, 3) true poses of robot i, tick by tick."""
    return np.array([[m["x"], m["y"], m["theta"]] for m in messages.get(topics.pose(i), [])]).reshape(-1, 3)


def true_relative_states(messages: dict[str, list[dict[str, Any]]], i: int) -> np.ndarray:
    """(T, 3) true (rho, phi, alpha) of follower i to robot i-1."""
    lead, foll = pose_array(messages, i - 1), pose_array(messages, i)
    count = min(len(lead), len(foll))
    return np.array([relative_state(lead[k], foll[k]) for k in range(count)]).reshape(-1, 3)


def compute_metrics(scenario_dict: dict[str, Any], messages: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """The metrics above as a JSON-ready dict."""
    scenario = scenario_from_dict(scenario_dict, "<recording>")
    tc = scenario.tc
    n = scenario.n_robots
    events = messages.get(topics.EVENTS, [])
    end = next((e for e in reversed(events) if e["kind"] in ("arrived", "collision", "timeout", "stagnation",
                                                             "fault")), None)
    clearance = np.inf
    collided = 0
    for i in range(1, n + 1):
        xy = pose_array(messages, i)[:, :2]
        if len(xy) == 0:
            continue
        robot_clear = np.min([np.min(signed_distance(xy, np.array(o["points"]), o["closed"]))
                              for o in scenario.data["obstacles"]] or [np.inf]) - scenario.robot_radius
        clearance = min(clearance, float(robot_clear))
        collided += int(robot_clear < 0.0)

    followers: dict[str, dict[str, Any]] = {}
    threshold = scenario.estimator["observability_threshold"]
    for spec in scenario.followers:
        i = spec.index
        truth = true_relative_states(messages, i)
        est_msgs = messages.get(topics.estimate(i), [])
        est = np.array([[m["rho"], m["phi"], m["alpha"]] for m in est_msgs]).reshape(-1, 3)
        obs = np.array([m["observability"] for m in est_msgs])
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
        }
    return {
        "scenario": scenario.name,
        "run_id": (messages.get(topics.CLOCK) or [{"run_id": None}])[0]["run_id"],
        "n_robots": n,
        "ticks": len(messages.get(topics.CLOCK, [])),
        "sim_time": len(messages.get(topics.CLOCK, [])) * tc,
        "outcome": end["kind"] if end else "incomplete",
        "outcome_message": end["message"] if end else "recording ends before the run did",
        "goal_reached": bool(end and end["kind"] == "arrived"),
        "time_to_goal": float(end["t"]) if end and end["kind"] == "arrived" else None,
        "min_clearance": float(clearance) if np.isfinite(clearance) else None,
        "collisions": collided,
        "followers": followers,
    }


def _max(values: np.ndarray) -> float | None:
    return float(np.max(values)) if len(values) else None


def _rms(values: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(np.square(values)))) if len(values) else None
