"""A recording's report: its metrics, computed from the recording alone, as text or JSON."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from flowform_protocol.recording import Recording, read_recording
from flowform_protocol.tables import recording_metrics


def report_metrics(rec: Recording) -> dict[str, Any]:
    """The metrics of ``flowform report``; ``complete`` (and ``incomplete_reason``) say whether
    they cover the whole run (Recording.complete, the rule ``flowform info`` uses too),
    ``truncated`` whether the file itself was cut."""
    metrics = recording_metrics(rec.scenario, rec.messages)
    metrics["truncated"] = rec.truncated
    metrics["complete"] = rec.complete
    metrics["incomplete_reason"] = rec.incomplete_reason
    return metrics


def report_text(rec: Recording) -> str:
    """The report as ``flowform report`` prints it (also the viewer's ``info`` document)."""
    return format_report(report_metrics(rec))


def print_report(path: Path, as_json: bool) -> bool:
    """Print the report of the recording at ``path``; whether the leader reached the goal."""
    metrics = report_metrics(read_recording(path))
    if as_json:
        print(json.dumps(metrics, indent=2))
    else:
        print(format_report(metrics))
    return bool(metrics["goal_reached"])


def format_report(m: dict) -> str:
    """The metrics of :func:`report_metrics` as the lines ``flowform report`` prints."""
    def f(value: float | None, unit: str = "", digits: int = 3) -> str:
        return "n/a" if value is None else f"{value:.{digits}f}{unit}"

    lines = [
        f"run {m['run_id']} ({m['scenario']}, {m['n_robots']} robots): {m['outcome']} - {m['outcome_message']}",
        f"  ticks {m['ticks']}, sim time {m['sim_time']:.2f} s, time to goal {f(m['time_to_goal'], ' s', 2)}",
        f"  min clearance {f(m['min_clearance'], ' m')}, robots that collided: {m['collisions']}",
    ]
    if m.get("incomplete_reason"):
        lines.append(f"  recording is INCOMPLETE ({m['incomplete_reason']}): metrics cover the ticks it holds")
    if m["followers"]:
        lines.append("  follower  max|e_phi| rad  max|e_rho| m  rms(rho-rho_d) m  rms(phi-phi_d) rad  unobservable")
        for i, fm in m["followers"].items():
            unobservable = fm["unobservable_fraction"]
            lines.append(f"  R{i:<8} {f(fm['max_bearing_estimation_error']):>13}"
                         f" {f(fm['max_distance_estimation_error']):>13}"
                         f" {f(fm['rms_distance_error']):>16} {f(fm['rms_bearing_error']):>18}"
                         f" {f(None if unobservable is None else unobservable * 100, '%', 1):>12}")
        lines.append("  (estimation errors after 10 s, formation errors after 20 s; a late joiner's after its join)")
        lines.append("  follower  v sign changes  TV(omega) rad/s  longest at a bound after 5 s")
        for i, fm in m["followers"].items():
            changes = fm.get("v_sign_changes")
            lines.append(f"  R{i:<8} {'n/a' if changes is None else changes:>14}"
                         f" {f(fm.get('omega_total_variation'), '', 1):>16}"
                         f" {f(fm.get('longest_at_bound'), ' s', 2):>29}")
    if m.get("min_robot_separation") is not None:
        lines.append(f"  min distance between two robots' discs {f(m['min_robot_separation'], ' m')}")
    for i, fm in m["followers"].items():
        if fm.get("join"):
            join = fm["join"]
            lines.append(f"  R{i} joined late at t = {join['t']:.2f} s behind R{join['leader']}: within 0.1 m of "
                         f"rho_d after {f(join['recovery_time'], ' s', 2)}")
        for relink in fm.get("relinks", []):
            lines.append(f"  R{i} re-linked at t = {relink['t']:.2f} s: back within 0.1 m of rho_d after "
                         f"{f(relink['recovery_time'], ' s', 2)}")
    for change in m.get("formation_changes", []):
        robots = ", ".join(f"R{r}" for r in change["robots"])
        lines.append(f"  formation change at t = {change['t']:.2f} s: {robots}")
    if m.get("last_override_time") is not None:
        lines.append(f"  safety layer: last acted at t = {m['last_override_time']:.2f} s; per robot min clearance, "
                     "share of ticks overridden" + (", rms(rho-rho_d) from 10 s later" if m["followers"] else ""))
        for i, rm in m["robots"].items():
            after = m["followers"].get(i, {}).get("rms_distance_error_after_override")
            share = None if rm["override_fraction"] is None else rm["override_fraction"] * 100
            lines.append(f"  R{i:<8} {f(rm['min_clearance'], ' m'):>10} {f(share, '%', 1):>8}"
                         + (f" {f(after, ' m'):>10}" if after is not None else ""))
    return "\n".join(lines)
