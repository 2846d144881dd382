"""A recording's messages, by topic, as the arrays the metrics, figures and views use.

``messages`` is what :func:`flowform_protocol.recording.read_recording` gives: every
decoded message, by topic, in tick order.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from flowform.metrics import RunRecord, compute_metrics, relative_states, relative_states_to
from flowform.motion import reference_point
from flowform.scenario import scenario_from_dict
from flowform_protocol import topics
from flowform_protocol.recording import end_event

Messages = dict[str, list[dict[str, Any]]]


def pose_table(messages: Messages, i: int) -> tuple[np.ndarray, np.ndarray]:
    """(ticks, (T, 3) true poses) of robot i, as recorded."""
    msgs = messages.get(topics.pose(i), [])
    ticks = np.array([m["tick"] for m in msgs], dtype=np.int64)
    return ticks, np.array([[m["x"], m["y"], m["theta"]] for m in msgs], dtype=float).reshape(-1, 3)


def pose_array(messages: Messages, i: int) -> np.ndarray:
    """(T, 3) true poses of robot i, tick by tick."""
    return pose_table(messages, i)[1]


def true_relative_states(messages: Messages, i: int) -> np.ndarray:
    """(T, 3) true (rho, phi, alpha) of follower i to the robot it follows (i-1, or after a
    re-link the robot its bearing names), over the ticks it has bearings of."""
    leaders = np.array([m.get("leader", i - 1) for m in messages.get(topics.bearing(i), [])], dtype=np.int64)
    if not len(leaders) or np.all(leaders == i - 1):
        return relative_states(pose_array(messages, i - 1), pose_array(messages, i))
    n = max(int(leaders.max()), i)
    return relative_states_to(leaders, [pose_array(messages, j) for j in range(1, n + 1)], i)


def run_record(messages: Messages, scenario_dict: dict[str, Any]) -> RunRecord:
    """The arrays of :class:`flowform.metrics.RunRecord` from a recording's messages."""
    n_robots = 1 + len(scenario_dict["formation"]["followers"])
    estimates, observability = {}, {}
    for i in range(2, n_robots + 1):
        est = messages.get(topics.estimate(i), [])
        estimates[i] = np.array([[m["rho"], m["phi"], m["alpha"]] for m in est]).reshape(-1, 3)
        observability[i] = np.array([m["observability"] for m in est])
    clock = messages.get(topics.CLOCK, [])
    end = end_event(messages)
    return RunRecord(run_id=clock[0]["run_id"] if clock else None, ticks=len(clock),
                     poses=[pose_array(messages, i) for i in range(1, n_robots + 1)],
                     estimates=estimates, observability=observability,
                     end=(end["kind"], end["message"], end["t"]) if end else None,
                     obstacle_offsets=obstacle_offsets(messages, scenario_dict),
                     overrides=[np.array([bool(m.get("safety")) for m in messages.get(topics.cmd(i), [])], dtype=bool)
                                for i in range(1, n_robots + 1)],
                     commands={i: _commands(messages, i) for i in range(2, n_robots + 1)},
                     formation_changes=[(m["tick"], m["followers"]) for m in messages.get(topics.FORMATION, [])],
                     leaders={i: np.array([m.get("leader", i - 1) for m in messages.get(topics.bearing(i), [])],
                                          dtype=np.int64) for i in range(2, n_robots + 1)},
                     relinks=[(e["tick"], e["message"]) for e in messages.get(topics.EVENTS, [])
                              if e["kind"] == "relink"],
                     joins={e["follower"]: (e["tick"], e["leader"]) for e in messages.get(topics.EVENTS, [])
                            if e["kind"] == "join" and e["tick"] > 0 and "follower" in e})


def _commands(messages: Messages, i: int) -> np.ndarray:
    """(K, 2) commands (v, omega) of robot i."""
    return np.array([[m["v"], m["omega"]] for m in messages.get(topics.cmd(i), [])]).reshape(-1, 2)


def obstacle_offsets(messages: Messages, scenario_dict: dict[str, Any]) -> dict[int, np.ndarray]:
    """Per moving obstacle k, its recorded (T, 2) displacement d(t): the reported pose minus
    its reference point (flowform.motion.reference_point)."""
    out = {}
    for k in topics.moving_obstacles(scenario_dict):
        ref = reference_point(np.array(scenario_dict["obstacles"][k]["points"]))
        xy = np.array([[m["x"], m["y"]] for m in messages.get(topics.topic("obstacle_pose", k), [])]).reshape(-1, 2)
        out[k] = xy - ref
    return out


def recording_metrics(scenario_dict: dict[str, Any], messages: Messages) -> dict[str, Any]:
    """:func:`flowform.metrics.compute_metrics` of a recording's embedded scenario and messages."""
    scenario = scenario_from_dict(scenario_dict, "<recording>")
    return compute_metrics(scenario, run_record(messages, scenario.data))
