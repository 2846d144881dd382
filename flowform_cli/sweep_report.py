"""``flowform sweep report DIR``: a sweep's summary table and figures.

Per planner, and per value of every other axis of the campaign: runs, success rate (reached
the goal with no collision) with its 95 % Wilson score interval, how the others ended, time to
goal, path length over the straight start-goal line (runs that arrived), min clearance (any
robot's disc to any true outline) and the worst follower's estimation errors (after the
report's warm-up), as medians.  Where the planners ran the same fields with the same noise,
the paired outcomes too (both reach, only one, neither).

Writes ``DIR/report/summary.md``, ``summary.json`` and the PNGs ``success_rate.png``,
``clearance.png``, ``path_length.png`` and ``failures.png`` (a thumbnail per failed run: true
outlines, inflated bodies, start, goal, the leader's path and where it ended).

Wilson interval for k successes in n runs, z = 1.96:
(p + z^2/2n -+ z sqrt(p (1 - p)/n + z^2/4n^2)) / (1 + z^2/n), p = k/n; unlike p -+ z sqrt(p(1-p)/n)
it stays inside [0, 1] and is not empty at k = 0 or k = n.
"""

from __future__ import annotations

import json
import math
import statistics
from collections import defaultdict
from pathlib import Path
from typing import Any

from flowform.scenario import ScenarioError, scenario_from_dict
from flowform_cli.campaign import show
from flowform_cli.errors import EXIT_OK, UsageError
from flowform_cli.sweep_rows import read_rows

Z95 = 1.959963984540054
#: at most this many thumbnails in the failure gallery (the first failures in campaign order)
GALLERY_MAX = 60
OUTCOMES = ("local_minimum", "stagnation", "collision", "timeout", "crashed")


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The 95 % Wilson score interval of a binomial proportion (module docstring)."""
    if n == 0:
        return (math.nan, math.nan)
    p = successes / n
    denom = 1.0 + z * z / n
    center = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, center - half), min(1.0, center + half))


def load_sweep(out: Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The sweep's campaign.json and its row records, in campaign order."""
    meta_file = out / "campaign.json"
    if not meta_file.exists():
        raise UsageError(f"{out}: not a sweep directory (no campaign.json)")
    meta = json.loads(meta_file.read_text())
    records = read_rows(out, meta["runs"])
    if not records:
        raise UsageError(f"{out}: no finished runs yet")
    return meta, records


def summarise(meta: dict[str, Any], rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Groups (per planner, per planner and axis value) and the paired comparison."""
    other_axes = [a for a in meta["axes"] if a != "leader.planner"]
    groups: list[dict[str, Any]] = []
    planners = sorted({r["planner"] for r in rows}, key=lambda p: (p != "panel", p))
    for planner in planners:
        groups.append(_group({"planner": planner}, [r for r in rows if r["planner"] == planner]))
    for axis in other_axes:
        values = []
        for r in rows:
            if r.get(axis) not in values:
                values.append(r.get(axis))
        for value in values:
            for planner in planners:
                chosen = [r for r in rows if r["planner"] == planner and r.get(axis) == value]
                if chosen:
                    groups.append(_group({"planner": planner, axis: value}, chosen))
    return {"name": meta["name"], "runs": len(rows), "groups": groups, "paired": _paired(rows, planners, other_axes)}


def _group(key: dict[str, Any], rows: list[dict[str, Any]]) -> dict[str, Any]:
    n = len(rows)
    ok = sum(r["status"] == "ok" for r in rows)
    low, high = wilson_interval(ok, n)
    arrived = [r for r in rows if r.get("goal_reached")]
    return {
        "key": key, "runs": n, "ok": ok, "success_rate": ok / n if n else math.nan, "ci95": [low, high],
        "outcomes": {o: sum(r.get("outcome") == o for r in rows) for o in OUTCOMES},
        "time_to_goal": _median([r.get("time_to_goal") for r in arrived]),
        "path_ratio": _median([r.get("path_ratio") for r in arrived]),
        "min_clearance": _median([r.get("min_clearance") for r in rows]),
        "min_clearance_min": min((r["min_clearance"] for r in rows if r.get("min_clearance") is not None),
                                 default=None),
        "bearing_error": _median([r.get("worst.max_bearing_estimation_error") for r in rows]),
        "distance_error": _median([r.get("worst.max_distance_estimation_error") for r in rows]),
    }


def _paired(rows: list[dict[str, Any]], planners: list[str], axes: list[str]) -> dict[str, Any] | None:
    """Outcome pairs of the first two planners on runs that differ only in the planner."""
    if len(planners) < 2:
        return None
    a, b = planners[:2]
    by: dict[tuple, dict[str, bool]] = defaultdict(dict)
    for r in rows:
        key = (r.get("field"), r.get("field_seed"), r.get("seed"), r.get("repeat"),
               *(json.dumps(r.get(axis)) for axis in axes))
        by[key][r["planner"]] = r["status"] == "ok"
    pairs = [v for v in by.values() if a in v and b in v]
    return {"planners": [a, b], "pairs": len(pairs),
            "both": sum(v[a] and v[b] for v in pairs), f"only_{a}": sum(v[a] and not v[b] for v in pairs),
            f"only_{b}": sum(v[b] and not v[a] for v in pairs), "neither": sum(not v[a] and not v[b] for v in pairs)}


def _median(values: list[Any]) -> float | None:
    clean = [v for v in values if v is not None]
    return statistics.median(clean) if clean else None


def markdown(summary: dict[str, Any]) -> str:
    def f(v: float | None, digits: int = 2) -> str:
        return "-" if v is None else f"{v:.{digits}f}"

    lines = ["| group | runs | success (95 % CI) | local min. / stagn. / collision / time-out / crash "
             "| time to goal, s | path / straight | min clearance, m (median; min) | max bearing est. err., rad "
             "| max distance est. err., m |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for g in summary["groups"]:
        name = ", ".join(f"{k}={show(v)}" if k != "planner" else str(v) for k, v in g["key"].items())
        o = g["outcomes"]
        lines.append(
            f"| {name} | {g['runs']} | {100 * g['success_rate']:.1f} % ({100 * g['ci95'][0]:.1f}-"
            f"{100 * g['ci95'][1]:.1f}) | {' / '.join(str(o[k]) for k in OUTCOMES)} | {f(g['time_to_goal'], 1)} "
            f"| {f(g['path_ratio'], 3)} | {f(g['min_clearance'])}; {f(g['min_clearance_min'])} "
            f"| {f(g['bearing_error'], 3)} | {f(g['distance_error'], 3)} |")
    p = summary["paired"]
    if p:
        a, b = p["planners"]
        lines.append("")
        lines.append(f"Paired ({p['pairs']} runs that differ only in the planner): both reach {p['both']}, "
                     f"only {a} {p[f'only_{a}']}, only {b} {p[f'only_{b}']}, neither {p['neither']}.")
    return "\n".join(lines)


def write_report(out: Path) -> int:
    """``flowform sweep report DIR``: print the table, write it and the figures."""
    meta, records = load_sweep(out)
    rows = [rec["row"] for rec in records]
    summary = summarise(meta, rows)
    report = out / "report"
    report.mkdir(exist_ok=True)
    text = markdown(summary)
    (report / "summary.md").write_text(f"# {meta['name']}: {len(rows)} of {len(meta['runs'])} runs\n\n{text}\n")
    (report / "summary.json").write_text(json.dumps(summary, indent=1, default=str) + "\n")
    print(f"{meta['name']}: {len(rows)} of {len(meta['runs'])} runs")
    print(text)
    for path in write_figures(report, summary, records):
        print(path)
    return EXIT_OK


def write_figures(report: Path, summary: dict[str, Any], records: list[dict[str, Any]]) -> list[Path]:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise UsageError("the figures need matplotlib (pip install 'flowform[plot]')") from None
    rows = [rec["row"] for rec in records]
    planners = [g["key"]["planner"] for g in summary["groups"] if len(g["key"]) == 1]
    colours = {p: c for p, c in zip(planners, ["tab:blue", "tab:orange", "tab:green", "tab:red"], strict=False)}
    paths = []

    # success rate per planner (and per axis value), with the Wilson interval
    groups = summary["groups"]
    fig, ax = plt.subplots(figsize=(max(4.0, 0.9 * len(groups) + 1.5), 3.6))
    labels = ["\n".join(show(v) for v in g["key"].values()) for g in groups]
    rates = [100 * g["success_rate"] for g in groups]
    err = [[100 * (g["success_rate"] - g["ci95"][0]) for g in groups],
           [100 * (g["ci95"][1] - g["success_rate"]) for g in groups]]
    ax.bar(range(len(groups)), rates, yerr=err, capsize=4,
           color=[colours.get(g["key"]["planner"], "grey") for g in groups])
    for k, g in enumerate(groups):
        ax.text(k, 2, f"{g['ok']}/{g['runs']}", ha="center", va="bottom", fontsize=8, color="white")
    ax.set_xticks(range(len(groups)), labels, fontsize=8)
    ax.set_ylim(0, 105)
    ax.set_ylabel("reached the goal, % (95 % CI)")
    ax.set_title(f"{summary['name']}: success rate")
    fig.tight_layout()
    paths.append(_save(fig, report / "success_rate.png"))

    for column, name, xlabel, only_arrived in (
            ("min_clearance", "clearance.png", "min clearance of any robot's disc to any true outline, m", False),
            ("path_ratio", "path_length.png", "leader path length / straight start-goal line (runs that arrived)",
             True)):
        fig, ax = plt.subplots(figsize=(6.0, 3.4))
        for planner in planners:
            values = [r[column] for r in rows if r["planner"] == planner and r.get(column) is not None
                      and (r.get("goal_reached") or not only_arrived)]
            if values:
                ax.hist(values, bins=30, histtype="step", linewidth=1.5, color=colours[planner],
                        label=f"{planner} (n = {len(values)}, median {statistics.median(values):.2f})")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("runs")
        ax.legend(fontsize=8)
        fig.tight_layout()
        paths.append(_save(fig, report / name))
    paths.append(_gallery(plt, report / "failures.png", [rec for rec in records if rec["row"]["status"] != "ok"],
                          colours))
    return paths


def _gallery(plt: Any, path: Path, failed: list[dict[str, Any]], colours: dict[str, str]) -> Path:
    """A thumbnail per failed run (the first GALLERY_MAX)."""
    import numpy as np

    shown = failed[:GALLERY_MAX]
    cols = min(6, max(1, len(shown)))
    lines = max(1, math.ceil(len(shown) / cols))
    fig, axes = plt.subplots(lines, cols, figsize=(2.2 * cols, 2.3 * lines), squeeze=False)
    for ax in axes.flat:
        ax.set_axis_off()
    if not shown:
        axes[0, 0].text(0.5, 0.5, "no failed runs", ha="center", va="center", transform=axes[0, 0].transAxes)
    for ax, rec in zip(axes.flat, shown, strict=False):
        row, extra = rec["row"], rec.get("extra", {})
        raw = extra.get("scenario")
        if raw is not None:
            for ob in raw["obstacles"]:
                pts = np.array(ob["points"] + ob["points"][:1])
                ax.fill(pts[:, 0], pts[:, 1], color="0.35", linewidth=0)
            try:
                for body in scenario_from_dict(raw).obstacles():
                    ax.plot(*body.boundary.T, color="0.6", linewidth=0.6, linestyle="--")
            except ScenarioError:
                pass
            lead = raw["leader"]
            ax.plot(*lead["start"][:2], "o", color="green", markersize=3)
            ax.plot(*lead["goal"], "*", color="gold", markersize=7, markeredgecolor="k", markeredgewidth=0.3)
        trail = np.array(extra.get("leader_path") or np.zeros((0, 2)))
        if len(trail):
            ax.plot(trail[:, 0], trail[:, 1], color=colours.get(row["planner"], "tab:red"), linewidth=0.9)
            ax.plot(*trail[-1], "x", color="red", markersize=5)
        ax.set_aspect("equal")
        ax.set_axis_on()
        ax.set_xticks([])
        ax.set_yticks([])
        field = row.get("field")
        ax.set_title(f"{row['planner']}: {row.get('outcome')}\nfield {field} ({row['run_id'][:8]})", fontsize=6.5)
    fig.suptitle(f"failed runs ({len(shown)} of {len(failed)} shown)", fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path
