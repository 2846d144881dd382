"""Random obstacle fields, measured: how often the cascade reaches the goal, per obstacle model.

``python -m flowform_cli.fields [--seeds N] [--first K] [--models circle,outline] [--jobs J]
[--obstacles LO,HI] [--spread M]``
runs :func:`flowform.random_fields.random_field` for seeds K..K+N-1 with every model, each
in process with the paper's 3-robot cascade, plus the paper scenario with each model, and
prints one line per failure (its seed, model and cause) and a table: share reaching the goal,
robots that collided, leader path length and min clearance (any robot's disc to any true
outline), and the same of ``outline`` against ``circle`` on the seeds both reach.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flowform.random_fields import random_field
from flowform.scenario import load_scenario, scenario_from_dict
from flowform_cli.report import report_metrics
from flowform_cli.runner import run_in_process
from flowform_protocol.recording import read_recording
from flowform_protocol.tables import pose_array

PAPER = Path(__file__).resolve().parent.parent / "scenarios" / "paper.yaml"


@dataclass(frozen=True)
class FieldRun:
    """One run's outcome: ``case`` is ``"seed 12"`` or ``"paper"``."""

    case: str
    model: str
    bodies: int
    merged: int
    reached: bool
    collisions: int
    path_length: float
    min_clearance: float
    cause: str


def run_case(case: str, model: str, n_obstacles: tuple[int, int] = (1, 4), spread: float = 6.0) -> FieldRun:
    """Run one case (``"paper"`` or a seed number as text) with every obstacle of ``model``."""
    if case == "paper":
        raw = load_scenario(PAPER).to_dict()
        raw["obstacle_model"] = model
    else:
        raw = random_field(int(case), n_obstacles, model=model, spread=spread)
    scenario = scenario_from_dict(raw, f"{case}/{model}")
    bodies = scenario.obstacles()
    with tempfile.TemporaryDirectory() as tmp:
        result = run_in_process(scenario, Path(tmp) / "run.mcap")
        rec = read_recording(result.path)
    metrics = report_metrics(rec)
    xy = pose_array(rec.messages, 1)[:, :2]
    return FieldRun(case if case == "paper" else f"seed {case}", model, len(bodies),
                    sum(ob.merged for ob in bodies), metrics["goal_reached"], metrics["collisions"],
                    float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1))),
                    float(metrics["min_clearance"]), metrics["outcome_message"])


def _table(runs: list[FieldRun], models: list[str]) -> list[str]:
    lines = ["| model | runs | reach the goal | collisions | merged bodies | path length (median) "
             "| min clearance (min / median) |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for model in models:
        mine = [r for r in runs if r.model == model and r.case != "paper"]
        reached = [r for r in mine if r.reached]
        lines.append(f"| {model} | {len(mine)} | {len(reached)} ({100.0 * len(reached) / max(len(mine), 1):.1f} %) "
                     f"| {sum(r.collisions for r in mine)} | {sum(r.merged for r in mine)} "
                     f"| {_median([r.path_length for r in reached]):.1f} m "
                     f"| {min([r.min_clearance for r in mine], default=float('nan')):.2f} / "
                     f"{_median([r.min_clearance for r in mine]):.2f} m |")
    return lines


def _paired(runs: list[FieldRun], base: str, other: str) -> list[str]:
    """outline vs circle on the cases both reach: path length and clearance ratios."""
    by = {(r.case, r.model): r for r in runs}
    both = [(by[c, base], by[c, other]) for c, m in by if m == base and (c, other) in by
            and by[c, base].reached and by[c, other].reached and c != "paper"]
    if not both:
        return []
    length = [o.path_length / b.path_length for b, o in both]
    clear = [o.min_clearance - b.min_clearance for b, o in both]
    return [f"{other} vs {base} on the {len(both)} seeds both reach: path length x{_median(length):.3f} "
            f"(median; {min(length):.3f} to {max(length):.3f}), min clearance {_median(clear):+.2f} m "
            f"(median; {min(clear):+.2f} to {max(clear):+.2f} m)"]


def _median(values: list[float]) -> float:
    return statistics.median(values) if values else float("nan")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m flowform_cli.fields", description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=40, help="how many seeds (default 40)")
    parser.add_argument("--first", type=int, default=0, help="first seed (default 0)")
    parser.add_argument("--models", default="circle,outline", help="comma-separated models")
    parser.add_argument("--jobs", type=int, default=2, help="processes (default 2)")
    parser.add_argument("--obstacles", default="1,4", help="least and most obstacles per field (default 1,4)")
    parser.add_argument("--spread", type=float, default=6.0, help="obstacle centres within this of the cluster's (m)")
    args = parser.parse_args(argv)
    models = args.models.split(",")
    low, high = (int(v) for v in args.obstacles.split(","))
    cases = ["paper"] + [str(k) for k in range(args.first, args.first + args.seeds)]
    jobs: list[tuple[str, str]] = [(c, m) for c in cases for m in models]
    with ProcessPoolExecutor(args.jobs) as pool:
        runs = list(pool.map(run_case, *zip(*jobs, strict=True), [(low, high)] * len(jobs), [args.spread] * len(jobs)))
    for r in runs:
        if not r.reached or r.collisions:
            print(f"FAIL {r.case} {r.model}: {r.cause}")
    for r in runs:
        if r.case == "paper":
            print(f"paper, {r.model}: {'reached' if r.reached else 'FAILED'}, {r.collisions} collisions, "
                  f"path {r.path_length:.1f} m, min clearance {r.min_clearance:.2f} m, {r.bodies} bodies")
    print("\n".join(_table(runs, models)))
    if len(models) > 1:
        print("\n".join(_paired(runs, models[0], models[1])))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
