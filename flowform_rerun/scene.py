"""The static scene of a run: obstacles (outline, fit, panels, vortices, collocation points),
the flow field, the plan, flow elements, goal, start, the series' styles and the ``info``
document.  :class:`~flowform_rerun.ticks.RerunLogger` adds the per-tick logging on top."""

from __future__ import annotations

from collections import defaultdict
from typing import TYPE_CHECKING, Any

import numpy as np

from flowform.navigation import build_field
from flowform.scenario import Scenario, scenario_from_dict
from flowform_protocol.scene import PALETTE, field_samples, robot_color
from flowform_rerun import import_rerun
from flowform_rerun.layout import (
    COLLOCATION,
    DECORATE_EVERY,
    FIT,
    GOAL,
    LABEL,
    NAME,
    OUTLINE,
    PANEL_A,
    PANEL_B,
    PLAN_COLOR,
    TRAIL_POINTS,
    VORTEX,
)

if TYPE_CHECKING:
    import rerun as rr

FIELD_GRID = 40       # flow arrows along the longer side of the map
CIRCLE_SEGMENTS = 96


def _faded(color: tuple[int, int, int], alpha: int) -> tuple[int, int, int, int]:
    return (*color, alpha)


def _circle(center: np.ndarray, radius: float, start: float = 0.0, end: float = 2 * np.pi,
            segments: int = CIRCLE_SEGMENTS) -> np.ndarray:
    angles = np.linspace(start, end, segments + 1)
    return np.column_stack([center[0] + radius * np.cos(angles), center[1] + radius * np.sin(angles)])


def time_columns(rr: Any, ticks: np.ndarray, tick_ns: int) -> list[Any]:
    """The two timelines (tick, sim_time) of rows at ``ticks``, for ``send_columns``."""
    ticks = np.asarray(ticks, dtype=np.int64)
    return [rr.TimeColumn("tick", sequence=ticks),
            rr.TimeColumn("sim_time", duration=(ticks * tick_ns).astype("timedelta64[ns]"))]


class SceneLogger:
    """Logs the static part of a run into a :class:`rerun.RecordingStream`, and counts what
    it logs: ``entities`` (every path) and ``rows`` (temporal rows per path)."""

    def __init__(self, rec: rr.RecordingStream, *, decorate_every: int = DECORATE_EVERY) -> None:
        self.rr = import_rerun()
        self.rec = rec
        self.decorate_every = max(1, int(decorate_every))
        self.scenario: Scenario | None = None
        self.entities: set[str] = set()
        self.rows: dict[str, int] = defaultdict(int)   # temporal rows logged through this object
        self._plan_key: Any = None

    # -- helpers ---------------------------------------------------------------------------
    def _log(self, path: str, *archetypes: Any, static: bool = False) -> None:
        self.rec.log(path, *archetypes, static=static)
        self.entities.add(path)
        if not static:
            self.rows[path] += 1

    def _send(self, path: str, ticks: np.ndarray, columns: Any) -> None:
        """Rows at ``ticks`` as columns (counted as :meth:`_log` counts rows)."""
        if len(ticks) == 0:
            return
        self.rec.send_columns(path, indexes=time_columns(self.rr, ticks, self.tick_ns), columns=columns)
        self.entities.add(path)
        self.rows[path] += len(ticks)

    # -- static ----------------------------------------------------------------------------
    def log_static(self, scenario_dict: dict[str, Any], plan_payload: dict[str, Any] | None = None,
                   report: str | None = None) -> None:
        """The scene: obstacles, fits, panels, field, flow elements, goal, styles, and the
        ``info`` document (run parameters, and ``report`` if given)."""
        rr = self.rr
        scenario = scenario_from_dict(scenario_dict, "<recording>")
        self.scenario = scenario
        self.n = scenario.n_robots
        self.tc = scenario.tc
        self.tick_ns = round(scenario.tc * 1e9)
        self.specs = {spec.index: spec for spec in scenario.followers}
        self.radius = scenario.robot_radius
        obstacles = scenario.obstacles()
        field = build_field(scenario, obstacles)
        plan = np.array(plan_payload["streamline"], dtype=float).reshape(-1, 2) if plan_payload else np.zeros((0, 2))

        self._log("map", rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
        strengths = field.strengths
        # a moving obstacle (always a body of its own) has its whole subtree follow one
        # translation per tick (ticks.py, bulk.py)
        self.obstacle_references = {k: m.origin for k, m in scenario.motions().items()}
        self.obstacle_paths = {k: f"map/obstacles/{rr.escape_entity_path_part(ob.name)}"
                               for ob in obstacles for k in ob.members}
        for k, ob in enumerate(obstacles):
            # one entity per body; a merged one is named after its members ("rock + ridge") and
            # draws every member's true outline, each labelled with its own name
            base = f"map/obstacles/{rr.escape_entity_path_part(ob.name)}"
            outlines = [np.vstack([p.points, p.points[:1]]) if p.closed else p.points for p in ob.parts]
            self._log(f"{base}/outline", rr.LineStrips2D(outlines, colors=[OUTLINE], radii=[-2.0],
                                                         labels=list(ob.names), show_labels=False), static=True)
            # the names, just above each member's outline: the only labels the map shows
            # (fits, panels, vortices and the rest show theirs on hover)
            tops = np.array([[0.5 * (p.points[:, 0].min() + p.points[:, 0].max()), p.points[:, 1].max()]
                             for p in ob.parts])
            self._log(f"{base}/name", rr.Points2D(tops, colors=[NAME], radii=[-0.5], labels=list(ob.names),
                                                  show_labels=True), static=True)
            self._log(f"{base}/fit", rr.LineStrips2D([ob.fit_polyline(CIRCLE_SEGMENTS)], colors=[FIT], radii=[-1.0],
                                                     labels=[f"fit: {ob.label}"], show_labels=False), static=True)
            nodes = ob.boundary
            panels = [nodes[j:j + 2] for j in range(len(nodes) - 1)]
            self._log(f"{base}/panels", rr.LineStrips2D(
                panels, colors=[PANEL_A if j % 2 == 0 else PANEL_B for j in range(len(panels))], radii=[-1.5],
                labels=[f"panel {j}" for j in range(len(panels))], show_labels=False), static=True)
            s = field.panel_slices[k]
            self._log(f"{base}/vortices", rr.Points2D(
                field.vortex_points[s], colors=[VORTEX], radii=[-3.0],
                labels=[f"Γ{j} = {g:+.4f}" for j, g in enumerate(strengths[s])], show_labels=False), static=True)
            self._log(f"{base}/collocation", rr.Points2D(
                field.collocation_points[s], colors=[COLLOCATION], radii=[-2.0],
                labels=[f"collocation {j}" for j in range(s.stop - s.start)], show_labels=False), static=True)

        self._log_field(field, obstacles, plan)
        self._log_plan(plan)
        lead = scenario.leader
        goal = np.array(lead["goal"], dtype=float)
        self._log("map/goal", rr.Points2D([goal], colors=[GOAL], radii=[-7.0], labels=["goal"],
                                          show_labels=False), static=True)
        self._log("map/goal/name", rr.Points2D([goal + [0.0, lead["capture_radius"]]], colors=[NAME], radii=[-0.5],
                                               labels=["goal"], show_labels=True), static=True)
        self._log("map/goal/capture", rr.LineStrips2D([_circle(goal, lead["capture_radius"])], colors=[FIT],
                                                      radii=[-1.0],
                                                      labels=[f"capture radius {lead['capture_radius']:g} m"],
                                                      show_labels=False),
                  static=True)
        self._log("map/start", rr.Points2D([lead["start"][:2]], colors=[PALETTE[1]], radii=[-5.0],
                                           labels=["leader start"], show_labels=False), static=True)
        src, snk = scenario.flow["source"], scenario.flow["sink"]
        self._log("map/source", rr.Points2D([src["position"]], colors=[(39, 174, 96)], radii=[-7.0],
                                            labels=[f"source σ={src['strength']:g}"], show_labels=False), static=True)
        self._log("map/sink", rr.Points2D([snk["position"]], colors=[(142, 68, 173)], radii=[-9.0],
                                          labels=[f"sink μ={snk['strength']:g}"], show_labels=False), static=True)

        self._log("formation", rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
        for i in range(1, self.n + 1):
            color = robot_color(i, self.n)
            # on the map a robot is a marker of fixed screen size (at its true 0.2 m it would be
            # a speck); its true disc, heading and slot are in the formation view
            self._log(f"map/robots/{i}/pose", rr.Points2D.from_fields(
                colors=[color], radii=[-4.0], labels=[f"R{i}"], show_labels=[False]), static=True)
            self._log(f"map/robots/{i}/body", rr.LineStrips2D.from_fields(colors=[color], radii=[-1.0]),
                      static=True)
            self._log(f"map/robots/{i}/trail", rr.LineStrips2D.from_fields(colors=[color], radii=[-1.5]),
                      static=True)
            self._log(f"formation/robots/{i}/disc", rr.Points2D.from_fields(
                colors=[_faded(color, 170)], radii=[self.radius], labels=[f"R{i}"], show_labels=[False]),
                static=True)
            self._log(f"formation/robots/{i}/label", rr.Points2D.from_fields(
                colors=[LABEL], radii=[-0.5], labels=[f"R{i}"], show_labels=[True]), static=True)
            self._log(f"formation/robots/{i}/heading", rr.Arrows2D.from_fields(colors=[color], radii=[-1.5]),
                      static=True)
            self._series(f"series/{i}/cmd/v", [color], [f"R{i}"])
            self._series(f"series/{i}/cmd/omega", [color], [f"R{i}"])
        self._series("series/1/flow_speed", [robot_color(1, self.n)], ["|V| at R1"])
        for i, spec in self.specs.items():
            color = robot_color(i, self.n)
            self._log(f"formation/bearing/{i}", rr.LineStrips2D.from_fields(
                colors=[_faded(color, 150)], radii=[-1.0], labels=[f"bearing ray R{i} → R{i - 1}"],
                show_labels=[False]), static=True)
            self._log(f"formation/slot/{i}", rr.LineStrips2D.from_fields(
                colors=[color], radii=[-1.0], labels=[f"slot of R{i} (ρ_d = {spec.distance:g} m, "
                                                      f"φ_d = {spec.bearing:.3f} rad)"], show_labels=[False]),
                static=True)
            self._log(f"formation/estimate/{i}", rr.Points2D.from_fields(
                colors=[color], radii=[-3.0], labels=[f"R{i - 1} as R{i} estimates it"], show_labels=[False]),
                static=True)
            self._log(f"formation/estimate/{i}/ellipse", rr.LineStrips2D.from_fields(
                colors=[_faded(color, 200)], radii=[-1.0], labels=[f"2σ ellipse of R{i}'s estimate"],
                show_labels=[False]), static=True)
            band = _faded(color, 90)
            for leaf, name in (("bearing_error", f"R{i}"), ("distance_error", f"R{i}"),
                               ("formation/rho", f"R{i} (ρ_d = {spec.distance:g} m)"),
                               ("formation/phi", f"R{i} (φ_d = {spec.bearing:.4f} rad)"),
                               ("observability", f"R{i}"), ("excitation", f"R{i}")):
                self._series(f"series/{i}/{leaf}", [color], [name], [1.2])
            for leaf in ("bearing_2sigma", "distance_2sigma"):
                self._series(f"series/{i}/{leaf}", [band, band], [f"R{i}", f"R{i}"], [0.8, 0.8])
        self.log_info(report)

    def _series(self, path: str, colors: list, names: list[str], widths: list[float] | None = None) -> None:
        """A series' style; every sample is drawn (no aggregation: a burst of chattering
        commands must not average to a flat line when the whole run is in view)."""
        self._log(path, self.rr.SeriesLines(colors=colors, names=names, widths=widths or [1.0] * len(names),
                                            aggregation_policy="Off"), static=True)

    def _log_field(self, field: Any, obstacles: list, plan: np.ndarray) -> None:
        grid, vel, step = field_samples(self.scenario, field, obstacles, plan, FIELD_GRID)
        speed = np.hypot(vel[:, 0], vel[:, 1])
        unit = vel / np.maximum(speed, 1e-12)[:, None]
        vectors = 0.7 * step * unit
        ref = 2.0 * float(self.scenario.leader["max_speed"])
        t = np.clip(speed / ref, 0.0, 1.0)[:, None]
        light, dark = np.array([190.0, 210.0, 230.0]), np.array([30.0, 70.0, 140.0])
        colors = np.round(light + t * (dark - light)).astype(np.uint8)
        self._log("map/field", self.rr.Arrows2D(origins=grid - 0.5 * vectors, vectors=vectors, colors=colors,
                                                radii=[-0.8], labels=[f"|V| = {v:.3f} m/s" for v in speed],
                                                show_labels=False), static=True)

    def log_plan(self, plan_payload: dict[str, Any]) -> None:
        """The leader's plan (a /leader/plan message), when it comes after the scene."""
        self._log_plan(np.array(plan_payload["streamline"], dtype=float).reshape(-1, 2))

    def _log_plan(self, plan: np.ndarray) -> None:
        if len(plan) == 0:
            return
        key = plan.tobytes()
        if key == self._plan_key:
            return
        self._plan_key = key
        self._log("map/plan", self.rr.LineStrips2D([plan], colors=[PLAN_COLOR], radii=[-1.5],
                                                   labels=["planned streamline (/leader/plan)"], show_labels=False),
                  static=True)

    def log_info(self, report: str | None = None) -> None:
        """The ``info`` document: run parameters, and the report if given."""
        s = self.scenario
        lines = [f"# {s.name} (seed {s.seed})", "",
                 f"{self.n} robots, tc = {s.tc:g} s; panels per obstacle {s.data['panels_per_obstacle']}; "
                 f"robot radius {s.robot_radius:g} m, clearance {s.clearance:g} m.", "",
                 "| follower | follows | ρ_d [m] | φ_d [rad] |", "| --- | --- | --- | --- |"]
        lines += [f"| R{i} | R{i - 1} | {sp.distance:g} | {sp.bearing:.4f} |" for i, sp in self.specs.items()]
        lines += ["", f"Trails and the formation view every {self.decorate_every} ticks; trails of the last "
                  f"{TRAIL_POINTS} such positions. The map is flipped to y up. The formation view is in R1's "
                  "frame, heading up: each robot's disc (true size) and heading, its slot (ring), the leader "
                  "as its filter estimates it (dot) with the 2σ ellipse of that estimate, the bearing rays. "
                  "Hover for the labels of panels, fits, vortices and flow elements."]
        if report:
            lines += ["", "## Report", "", "```", report, "```"]
        self._log("info", self.rr.TextDocument("\n".join(lines), media_type="text/markdown"), static=True)

    def log_path(self, i: int, xy: np.ndarray) -> None:
        """Robot i's whole path as one faint static strip (when the whole run is known)."""
        if len(xy):
            self._log(f"map/robots/{i}/path", self.rr.LineStrips2D(
                [xy], colors=[_faded(robot_color(i, self.n), 70)], radii=[-1.0], labels=[f"R{i} path"],
                show_labels=False), static=True)
