"""``flowform panels``: fitted circles and the panel strengths (the paper's Tables 1-2)."""

from __future__ import annotations

import json

import numpy as np

from flowform.geometry import distance_to_edges, outline_edges
from flowform.navigation import build_field
from flowform.scenario import Scenario


def print_panels(scenario: Scenario, as_json: bool = False) -> int:
    obstacles = scenario.obstacles()
    field = build_field(scenario, obstacles)
    result = {"scenario": scenario.name, "condition_number": field.condition_number, "obstacles": []}
    for spec, ob, sl in zip(scenario.data["obstacles"], obstacles, field.panel_slices, strict=True):
        result["obstacles"].append({
            "name": spec["name"], "kind": ob.kind,
            "center": [float(c) for c in ob.center], "fitted_radius": float(ob.radius),
            "start_angle": float(ob.start_angle), "end_angle": float(ob.end_angle),
            "boundary_perimeter": float(np.sum(np.linalg.norm(np.diff(ob.boundary, axis=0), axis=1))),
            "outline_depth": float(np.min(distance_to_edges(ob.outline, *outline_edges(ob.boundary[:-1], True)))),
            "panels": [{"vortex": [float(v) for v in field.vortex_points[j]],
                        "collocation": [float(c) for c in field.collocation_points[j]],
                        "strength": float(field.strengths[j])} for j in range(sl.start, sl.stop)],
            "circulation": float(field.strengths[sl].sum()),
        })
    if as_json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"scenario {scenario.name}: {field.n_panels} panels, "
          f"condition number of the panel system {field.condition_number:.4g}")
    print(f"clearance added to each boundary: robot radius + safety margin = {scenario.clearance:g} m")
    for ob in result["obstacles"]:
        cx, cy = ob["center"]
        if ob["kind"] == "circle":
            fit = f"least-squares circle: centre ({cx:.3f}, {cy:.3f}), radius {ob['fitted_radius']:.3f} m"
        elif ob["kind"] == "arc":
            fit = (f"least-squares arc: centre ({cx:.3f}, {cy:.3f}), radius {ob['fitted_radius']:.3f} m, "
                   f"from {np.degrees(ob['start_angle']):.1f} to {np.degrees(ob['end_angle']):.1f} deg")
        else:
            fit = f"straight wall (collinear points): midpoint ({cx:.3f}, {cy:.3f})"
        print(f"\n{ob['name']}: {fit}")
        print(f"  panel boundary: {len(ob['panels'])} panels, perimeter {ob['boundary_perimeter']:.2f} m; "
              f"every outline point is >= {ob['outline_depth']:.3f} m inside it")
        print("  panel   vortex (x, y)          collocation (x, y)     strength gamma (m^2/s, clockwise +)")
        for j, p in enumerate(ob["panels"], start=1):
            print(f"  {j:>5}   ({p['vortex'][0]:8.3f}, {p['vortex'][1]:8.3f})   "
                  f"({p['collocation'][0]:8.3f}, {p['collocation'][1]:8.3f})   {p['strength']:10.4f}")
        print(f"  total circulation {ob['circulation']:.4g}")
    return 0
