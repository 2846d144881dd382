"""Run metrics of a recorded run (``flowform report``), from its messages as arrays.

Definitions (robots i = 1..n, followers i >= 2, truth from the recorded true poses):

* ``goal_reached`` / ``time_to_goal``: the run ended with an ``arrived`` event, at its t.
* ``min_clearance``: smallest distance from any robot's disc (radius r) to any true obstacle
  outline over the run, m (negative = overlap).  ``collisions``: number of robots whose disc
  overlapped an outline at some tick.
* per follower, estimation errors |estimate - truth| after ``ESTIMATION_WARMUP`` s:
  ``max_bearing_estimation_error`` (rad, wrapped), ``max_distance_estimation_error`` (m);
  formation errors of the true state after ``FORMATION_WARMUP`` s:
  ``rms_distance_error`` = rms(rho - rho_d), ``rms_bearing_error`` = rms(wrap(phi - phi_d)),
  against the reference the follower tracks at each tick (constant unless the formation is
  transformed: reference.py rebuilt from the /formation messages; without the excitation's
  offset, which is part of its cost);
  ``unobservable_fraction``: share of ticks whose observability indicator (the line-of-sight
  rate on the estimate, kinematics.py) is below ``estimator.observability_threshold``;
  ``rms_distance_error_after_override``: rms(rho - rho_d) from ``REFORM_TIME`` s after the
  safety layer last acted on any robot (``last_override_time``) to the end.
* per follower, the smoothness of its commands (v, omega):  ``v_sign_changes``, how often v
  changes sign (a tick with |v| < ``STANDSTILL`` m/s belongs to neither sign, so a stop in
  between is one change, not two); ``omega_total_variation`` = sum |omega(k+1) - omega(k)|,
  rad/s; ``longest_at_bound``, the longest run of consecutive ticks after ``BOUND_WARMUP`` s
  with |v| or |omega| within ``AT_BOUND`` of its bound, s.
* per follower, ``relinks``: each re-link it made (formation.on_loss: relink), with its t and
  ``recovery_time``, s until |rho - rho_d| < ``RELINKED`` m to the robot it follows now
  (formation errors are against that robot from then on).
* per follower, ``join``: for a late joiner (formation.late_join) that entered after tick 0,
  its ``t``, the ``leader`` it followed and ``recovery_time``, s from its join until
  |rho - rho_d| < ``RELINKED`` m (else None).  A joiner's estimation and formation errors
  count from its join (the warm-ups above are after its join), its re-links likewise.
* ``min_robot_separation``: the smallest distance between any two robots' discs over the run,
  m (negative = they overlapped); ``formation_changes``: the (t, robots) of every change.
* per robot (``robots["i"]``): ``min_clearance`` of its disc, and ``override_fraction``, the
  share of ticks its safety layer overrode its command.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from flowform.conventions import wrap
from flowform.geometry import signed_distance
from flowform.kinematics import relative_state
from flowform.reference import SetpointReference
from flowform.scenario import Scenario

ESTIMATION_WARMUP = 10.0  # s
FORMATION_WARMUP = 20.0  # s
REFORM_TIME = 10.0  # s after the safety layer last acted, when the formation should have re-formed
BOUND_WARMUP = 5.0  # s
AT_BOUND = 0.98  # a command at >= 98 % of its bound counts as at the bound (the saturation is smooth)
STANDSTILL = 1e-3  # m/s: |v| below this has no sign
RELINKED = 0.1  # m: a re-linked follower has recovered once |rho - rho_d| is below this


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
        commands: per follower i, its (K, 2) commands (v, omega) tick by tick.
        formation_changes: (tick, [{robot, distance, bearing}, ...]) of every /formation message.
        leaders: per follower i, the (K,) robot it followed tick by tick (i-1 until a re-link).
        relinks: (tick, message) of every re-link event.
        joins: per late joiner, (join tick, the robot it followed): its bearings, estimates and
            commands start at that tick.
    """

    run_id: str | None
    ticks: int
    poses: list[np.ndarray]
    estimates: dict[int, np.ndarray]
    observability: dict[int, np.ndarray]
    end: tuple[str, str, float] | None
    obstacle_offsets: dict[int, np.ndarray] = field(default_factory=dict)
    overrides: list[np.ndarray] = field(default_factory=list)
    commands: dict[int, np.ndarray] = field(default_factory=dict)
    formation_changes: list[tuple[int, list[dict[str, Any]]]] = field(default_factory=list)
    leaders: dict[int, np.ndarray] = field(default_factory=dict)
    relinks: list[tuple[int, str]] = field(default_factory=list)
    joins: dict[int, tuple[int, int]] = field(default_factory=dict)

    def first_tick(self, follower: int) -> int:
        """The tick follower ``follower``'s own series (bearings, estimates, commands, its truth)
        begin at: its join for a late joiner, else 0."""
        return self.joins.get(follower, (0, 0))[0]


def relative_states(leader_poses: np.ndarray, follower_poses: np.ndarray) -> np.ndarray:
    """(T, 3) true (rho, phi, alpha) of a follower to its leader, over the ticks both have."""
    count = min(len(leader_poses), len(follower_poses))
    return np.column_stack(relative_state(leader_poses[:count], follower_poses[:count])).reshape(-1, 3)


def relative_states_to(leaders: np.ndarray, poses: list[np.ndarray], i: int, start: int = 0) -> np.ndarray:
    """(K, 3) true (rho, phi, alpha) of follower i to ``leaders[k]`` at each tick start + k."""
    count = max(0, min(len(leaders), *(len(poses[j - 1]) - start for j in {i, *leaders.tolist()})))
    lead = np.array([poses[j - 1][start + k] for k, j in enumerate(leaders[:count])]).reshape(-1, 3)
    return np.column_stack(relative_state(lead, poses[i - 1][start:start + count])).reshape(-1, 3)


def recovery_times(run: RunRecord, truth: dict[int, np.ndarray], desired: dict[int, np.ndarray], tc: float
                   ) -> dict[int, list[dict[str, Any]]]:
    """Per re-linked follower, each re-link's t and recovery time: until |rho - rho_d| < RELINKED
    m (None if never)."""
    out: dict[int, list[dict[str, Any]]] = {}
    for tick, message in run.relinks:
        for j in (int(x) for x in re.findall(r"robot (\d+) now follows", message)):
            start = run.first_tick(j)  # truth[j] begins at its join
            # it measures its new leader from the next tick on (in tick k it still saw the lost one)
            err = np.abs(truth[j][tick + 1 - start:, 0] - desired[j][tick + 1:start + len(truth[j]), 0])
            hit = np.flatnonzero(err < RELINKED)
            out.setdefault(j, []).append({"t": tick * tc,
                                          "recovery_time": float((hit[0] + 1) * tc) if len(hit) else None})
    return out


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
    references = desired_references(scenario, run)
    threshold = scenario.estimator["observability_threshold"]
    truths = {}
    for spec in scenario.followers:
        i = spec.index
        leaders = run.leaders.get(i)
        if i in run.joins:
            truths[i] = relative_states_to(leaders, run.poses, i, run.first_tick(i))
        elif leaders is not None and len(leaders) and np.any(leaders != i - 1):
            truths[i] = relative_states_to(leaders, run.poses, i)
        else:
            truths[i] = relative_states(run.poses[i - 2], run.poses[i - 1])
    recovered = recovery_times(run, truths, references, tc)
    for spec in scenario.followers:
        i = spec.index
        truth = truths[i]
        est, obs = run.estimates.get(i, np.zeros((0, 3))), run.observability.get(i, np.zeros(0))
        count = min(len(truth), len(est))
        truth, est, obs = truth[:count], est[:count], obs[:count]
        start, lead = run.first_tick(i), run.joins.get(i, (0, i - 1))[1]
        t = np.arange(count) * tc  # since it started
        warm = t >= ESTIMATION_WARMUP
        settled = t >= FORMATION_WARMUP
        desired = references[i][start:start + count]
        rho_near = np.flatnonzero(np.abs(truth[:, 0] - desired[:, 0]) < RELINKED)
        joined = None if i not in run.joins else {"t": start * tc, "leader": lead,
                                                  "recovery_time": float(rho_near[0] * tc) if len(rho_near) else None}
        rho_error, phi_error = truth[:, 0] - desired[:, 0], wrap(truth[:, 1] - desired[:, 1])
        followers[str(i)] = {
            "max_bearing_estimation_error": _max(np.abs(wrap(est[warm, 1] - truth[warm, 1]))),
            "max_distance_estimation_error": _max(np.abs(est[warm, 0] - truth[warm, 0])),
            "rms_distance_error": _rms(rho_error[settled]),
            "rms_bearing_error": _rms(phi_error[settled]),
            "final_distance_error": float(rho_error[-1]) if count else None,
            "final_bearing_error": float(phi_error[-1]) if count else None,
            "unobservable_fraction": float(np.mean(obs < threshold)) if count else None,
            "rms_distance_error_after_override": None if last_override is None else
            _rms(rho_error[t + start * tc >= (last_override * tc + REFORM_TIME)]),
            **command_smoothness(run.commands.get(i, np.zeros((0, 2))), scenario.formation, tc),
            "relinks": recovered.get(i, []),
            "join": joined,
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
        "min_robot_separation": min_separation(run.poses, scenario.robot_radius),
        "formation_changes": [{"t": k * tc, "robots": [c["robot"] for c in changes]}
                              for k, changes in run.formation_changes],
        "followers": followers,
        "robots": robots,
        "last_override_time": None if last_override is None else last_override * tc,
    }


def desired_references(scenario: Scenario, run: RunRecord) -> dict[int, np.ndarray]:
    """Per follower, the (T, 2) (rho_d, phi_d) it tracked tick by tick (reference.py, fed the
    recorded /formation changes as the follower was)."""
    tc, ticks = scenario.tc, max([run.ticks] + [len(p) for p in run.poses])
    out = {}
    for spec in scenario.followers:
        ref = SetpointReference(spec.distance, spec.bearing, scenario.formation["transition_time"])
        changes = [(k, c) for k, cs in run.formation_changes for c in cs if c["robot"] == spec.index]
        values = np.empty((ticks, 2))
        if not changes:
            values[:] = (spec.distance, spec.bearing)
        else:
            pending = iter(changes + [(None, None)])
            nxt = next(pending)
            for k in range(ticks):
                while nxt[0] is not None and nxt[0] == k:
                    ref.change(k * tc, nxt[1]["distance"], nxt[1]["bearing"])
                    nxt = next(pending)
                values[k] = ref.at(k * tc)[:2]
        out[spec.index] = values
    return out


def min_separation(poses: list[np.ndarray], radius: float) -> float | None:
    """Smallest distance between two robots' discs over the ticks they share, m."""
    count = min((len(p) for p in poses), default=0)
    if len(poses) < 2 or count == 0:
        return None
    xy = np.stack([p[:count, :2] for p in poses], axis=1)  # (T, n, 2)
    best = np.inf
    for i in range(len(poses) - 1):
        gaps = np.linalg.norm(xy[:, i + 1:] - xy[:, i:i + 1], axis=2)
        best = min(best, float(gaps.min()))
    return best - 2.0 * radius


def v_sign_changes(v: np.ndarray) -> int:
    """How often the speed changes sign; ticks at a standstill (|v| < STANDSTILL) are skipped."""
    signs = np.sign(v[np.abs(v) >= STANDSTILL])
    return int(np.count_nonzero(signs[1:] != signs[:-1]))


def longest_run(flags: np.ndarray) -> int:
    """Length of the longest run of consecutive True in ``flags``."""
    best = run = 0
    for f in flags:
        run = run + 1 if f else 0
        best = max(best, run)
    return best


def command_smoothness(commands: np.ndarray, formation: dict[str, Any], tc: float) -> dict[str, Any]:
    """``v_sign_changes``, ``omega_total_variation`` and ``longest_at_bound`` of (K, 2) commands."""
    if len(commands) == 0:
        return {"v_sign_changes": None, "omega_total_variation": None, "longest_at_bound": None}
    v, omega = commands[:, 0], commands[:, 1]
    late = np.arange(len(commands)) * tc >= BOUND_WARMUP
    at_bound = ((np.abs(v) >= AT_BOUND * formation["max_speed"])
                | (np.abs(omega) >= AT_BOUND * formation["max_turn_rate"]))[late]
    return {"v_sign_changes": v_sign_changes(v),
            "omega_total_variation": float(np.sum(np.abs(np.diff(omega)))),
            "longest_at_bound": longest_run(at_bound) * tc}


def _max(values: np.ndarray) -> float | None:
    return float(np.max(values)) if len(values) else None


def _rms(values: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(np.square(values)))) if len(values) else None
