"""``flowform panels``: fitted shapes and the panel strengths (the paper's Tables 1-2).

Per body (one obstacle, or several whose safety boundaries overlapped, merged) the report holds
its name (merged: the members' names joined, "rock + ridge"), its ``members`` (scenario indices)
and their ``names``, the obstacle model's ``summary()`` of the fit
(``model``, ``kind`` and the shape's numbers), the boundary's perimeter, how deep the outline
lies inside it, and every panel's vortex and collocation points and strength.  After them
comes the pre-flight diagnosis of the leader's streamline (flowform.preflight; ``preflight``
in the JSON).  The JSON is strict (no NaN or Infinity).
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from flowform.geometry import distance_to_edges, outline_edges
from flowform.navigation import build_field
from flowform.obstacles import Obstacle
from flowform.panel import PanelField
from flowform.preflight import preflight
from flowform.scenario import Scenario


def print_panels(scenario: Scenario, as_json: bool = False) -> int:
    obstacles = scenario.obstacles()
    field = build_field(scenario, obstacles)
    records = [_record(ob, field, sl) for ob, sl in zip(obstacles, field.panel_slices, strict=True)]
    check = preflight(scenario, field)
    if as_json:
        result = {"scenario": scenario.name, "condition_number": field.condition_number, "obstacles": records,
                  "preflight": check.to_dict()}
        print(json.dumps(result, indent=2, allow_nan=False))
        return 0
    print(f"scenario {scenario.name}: {field.n_panels} panels, "
          f"condition number of the panel system {field.condition_number:.4g}")
    print(f"clearance added to each boundary: robot radius + safety margin = {scenario.clearance:g} m")
    print(f"pre-flight: {check.cause}: {check.message}")
    for ob, rec in zip(obstacles, records, strict=True):
        print(f"\n{rec['name']}: {ob.describe()}")
        if ob.merged:
            print("  merged body of " + ", ".join(f"obstacles[{k}] {name}" for k, name in zip(
                ob.members, ob.names, strict=True)) + " (their safety boundaries overlap)")
        print(f"  panel boundary: {len(rec['panels'])} panels, perimeter {rec['boundary_perimeter']:.2f} m; "
              f"every outline point is >= {rec['outline_depth']:.3f} m inside it")
        print("  panel   vortex (x, y)          collocation (x, y)     strength gamma (m^2/s, clockwise +)")
        for j, p in enumerate(rec["panels"], start=1):
            print(f"  {j:>5}   ({p['vortex'][0]:8.3f}, {p['vortex'][1]:8.3f})   "
                  f"({p['collocation'][0]:8.3f}, {p['collocation'][1]:8.3f})   {p['strength']:10.4f}")
        print(f"  total circulation {rec['circulation']:.4g}")
    return 0


def _record(ob: Obstacle, field: PanelField, sl: slice) -> dict[str, Any]:
    """One body's entry of the JSON report."""
    edges = outline_edges(ob.boundary[:-1], True)
    return {
        "name": ob.name, "members": list(ob.members), "names": list(ob.names), **ob.summary(),
        "boundary_perimeter": float(np.sum(np.linalg.norm(np.diff(ob.boundary, axis=0), axis=1))),
        "outline_depth": float(np.min(distance_to_edges(ob.outline, *edges))),
        "panels": [{"vortex": [float(v) for v in field.vortex_points[j]],
                    "collocation": [float(c) for c in field.collocation_points[j]],
                    "strength": float(field.strengths[j])} for j in range(sl.start, sl.stop)],
        "circulation": float(field.strengths[sl].sum()),
    }
