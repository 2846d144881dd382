"""``flowform view``: a recording in the Rerun viewer, with a designed default layout.

rerun-sdk is optional (``pip install 'flowform[viewer]'``, rerun-sdk 0.41); it is imported
inside the functions, so ``flowform`` works without it.

* :func:`save_rrd`    recording -> ``.rrd`` (data + default blueprint), no viewer needed;
* :func:`open_viewer` spawns a local viewer, or serves over gRPC for a remote one;
* :func:`convert`     logs one recording into any :class:`rerun.RecordingStream`;
* :class:`RerunLogger` the per-message logging (static scene, per-tick decorations, and in
  live mode poses, series and events too), reusable by a live bridge on the bus.

Timelines
    ``tick`` (sequence, the recording's tick k) and ``sim_time`` (duration, t = k * tc, in
    the recording's integer nanoseconds).  Static data has no time.

Entity tree (``<i>`` robot index 1..n, followers 2..n; ``<name>`` obstacle name, escaped)
    map                               static Transform3D scale (1, -1, 1): the viewer's 2D
                                      views draw +y downwards, this flips the map to y up
    map/obstacles/<name>/outline      true outline (closed polygon or open polyline)
    map/obstacles/<name>/fit          least-squares circle, arc or segment
    map/obstacles/<name>/panels       inflated panel boundary, one strip per panel
    map/obstacles/<name>/vortices     lumped vortex points (1/4 panel), label = strength
    map/obstacles/<name>/collocation  collocation points (3/4 panel)
    map/field                         flow direction on a coarse grid (arrows, colour =
                                      speed), masked inside panel boundaries
    map/plan                          the leader's planned streamline (/leader/plan)
    map/start, map/goal, map/goal/capture, map/source, map/sink
    map/robots/<i>/pose               Points2D per recorded pose (one sample per message;
                                      disc of the robot's radius, label R<i>)
    map/robots/<i>/body               oriented triangle per recorded pose
    map/robots/<i>/trail              the last TRAIL_POINTS decorated positions
    map/robots/<i>/path               whole recorded path (static, faint; convert only)
    map/bearing/<i>                   line follower i -> its leader i-1 (true positions)
    map/slot/<i>                      desired slot of follower i: p_{i-1} - rho_d (cos l, sin l),
                                      l = theta_i + pi/2 + phi_d
    map/estimate/<i>                  where follower i's UKF puts its leader:
                                      p_i + rho_hat (cos(theta_i + pi/2 + phi_hat), sin(...))
    series/<i>/bearing_error          wrap(phi_hat - phi), rad      (paper Fig. 5)
    series/<i>/bearing_2sigma         +-2 sigma of phi_hat (filter covariance), rad
    series/<i>/distance_error         rho_hat - rho, m              (paper Fig. 6)
    series/<i>/distance_2sigma        +-2 sigma of rho_hat, m
    series/<i>/formation/rho          rho - rho_d (true state), m
    series/<i>/formation/phi          wrap(phi - phi_d) (true state), rad
    series/<i>/observability          line-of-sight rate on the estimate, rad/s
    series/<i>/cmd/v, series/<i>/cmd/omega   commands of every robot (m/s, rad/s)
    series/1/flow_speed               |V| of the field at the leader, m/s
    events                            TextLog of /events (level, "kind (source): message")
    info                              TextDocument: run, scenario, formation, report

The map's decorations (trail, bearing, slot, estimate) are logged every ``decorate_every``
ticks (default 10 = 0.1 s of sim time at tc = 0.01 s); poses, bodies, series and events are
logged for every message, in bulk with ``send_columns``.
"""

from __future__ import annotations

import hashlib
import math
import sys
import time
import uuid
from collections import defaultdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from flowform.conventions import BEARING_REFERENCE, wrap
from flowform.geometry import inside_polygon
from flowform.navigation import build_field
from flowform.scenario import Scenario, scenario_from_dict
from flowform_protocol import topics
from flowform_protocol.recording import Recording, read_recording

if TYPE_CHECKING:
    import rerun as rr

APP_ID = "flowform"
NOT_INSTALLED = "rerun-sdk is not installed: pip install 'flowform[viewer]'"
DECORATE_EVERY = 10   # ticks between map decorations
TRAIL_POINTS = 150    # decorated positions in a trail (15 s at 0.1 s)
FIELD_GRID = 40       # flow arrows along the longer side of the map
CIRCLE_SEGMENTS = 96
SPAWN_FLUSH_TIMEOUT = 60.0  # s for a spawned viewer to take the data
DEFAULT_PORT = 9876         # the SDK's default viewer / gRPC port

# tab10, as the matplotlib figures
PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
           (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]
OUTLINE = (90, 90, 90)
FIT = (20, 20, 20)
PANEL_A, PANEL_B = (192, 57, 43), (241, 148, 138)
VORTEX = (192, 57, 43)
COLLOCATION = (44, 62, 80)
PLAN = (0, 0, 0)
LEVELS = {"info": "INFO", "warning": "WARN", "error": "ERROR"}


def _import_rerun() -> Any:
    """``rerun``, or :class:`~flowform_cli.main.UsageError` with the install hint."""
    try:
        import rerun
        import rerun.blueprint
    except ImportError:
        from flowform_cli.errors import UsageError

        raise UsageError(NOT_INSTALLED) from None
    return rerun


def robot_color(i: int, n: int) -> tuple[int, int, int]:
    """Colour of robot i (1-based) of n: tab10 for up to 10 robots, else a hue ramp."""
    if n <= len(PALETTE):
        return PALETTE[(i - 1) % len(PALETTE)]
    import colorsys

    r, g, b = colorsys.hsv_to_rgb(0.75 * (i - 1) / max(n - 1, 1), 0.75, 0.85)
    return round(255 * r), round(255 * g), round(255 * b)


def _faded(color: tuple[int, int, int], alpha: int) -> tuple[int, int, int, int]:
    return (*color, alpha)


def _circle(center: np.ndarray, radius: float, start: float = 0.0, end: float = 2 * np.pi,
            segments: int = CIRCLE_SEGMENTS) -> np.ndarray:
    angles = np.linspace(start, end, segments + 1)
    return np.column_stack([center[0] + radius * np.cos(angles), center[1] + radius * np.sin(angles)])


def _body(x: np.ndarray, y: np.ndarray, theta: np.ndarray, radius: float) -> np.ndarray:
    """(K, 4, 2) closed triangles pointing along theta, sized by the robot radius."""
    local = radius * np.array([[1.8, 0.0], [-1.0, 0.9], [-1.0, -0.9], [1.8, 0.0]])
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    px = x[:, None] + c * local[:, 0] - s * local[:, 1]
    py = y[:, None] + s * local[:, 0] + c * local[:, 1]
    return np.stack([px, py], axis=-1)


def _line_of_sight(theta: np.ndarray | float, phi: np.ndarray | float) -> np.ndarray | float:
    """World angle of a bearing phi seen from heading theta (conventions.py)."""
    return theta + BEARING_REFERENCE + phi


def _slot(leader_xy: np.ndarray, follower_theta: np.ndarray | float, rho_d: float,
          phi_d: float) -> np.ndarray:
    lam = _line_of_sight(follower_theta, phi_d)
    return np.column_stack([leader_xy[..., 0] - rho_d * np.cos(lam), leader_xy[..., 1] - rho_d * np.sin(lam)])


def _relative(lead: np.ndarray, foll: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """True (rho, phi) of (K, 3) leader poses seen from (K, 3) follower poses."""
    dx, dy = lead[:, 0] - foll[:, 0], lead[:, 1] - foll[:, 1]
    return np.hypot(dx, dy), np.asarray(wrap(np.arctan2(dy, dx) - foll[:, 2] - BEARING_REFERENCE), dtype=float)


def _map_extent(scenario: Scenario, obstacles: list, plan: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) corners of the map: start, goal, flow elements, boundaries, plan, padded."""
    pts = [scenario.start_poses()[:, :2], np.array([scenario.leader["goal"]]),
           np.array([scenario.flow["source"]["position"], scenario.flow["sink"]["position"]]), plan]
    pts += [ob.boundary for ob in obstacles]
    allp = np.vstack([p for p in pts if len(p)])
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    pad = 0.08 * np.maximum(hi - lo, 1.0)
    return lo - pad, hi + pad


def default_blueprint(scenario_dict: dict[str, Any]) -> Any:
    """The layout: the map on the left; estimation errors (Figs. 5-6), formation errors,
    commands/observability and events/run info stacked on the right; sim time selected."""
    _import_rerun()
    import rerun.blueprint as rrb

    n = 1 + len(scenario_dict["formation"]["followers"])
    followers = list(range(2, n + 1))
    robots = list(range(1, n + 1))

    def series(name: str, leaves: list[str], who: list[int]) -> Any:
        contents = [f"+ /series/{i}/{leaf}" for i in who for leaf in leaves] or ["- /**"]
        return rrb.TimeSeriesView(origin="/series", contents=contents, name=name,
                                  plot_legend=rrb.PlotLegend(visible=True))

    map_view = rrb.Spatial2DView(origin="/", contents=["+ /map/**"], name="Map",
                                 background=[250, 250, 250])
    right = rrb.Vertical(
        series("Bearing estimation error wrap(φ̂ - φ) [rad] (Fig. 5)", ["bearing_error", "bearing_2sigma"],
               followers),
        series("Distance estimation error ρ̂ - ρ [m] (Fig. 6)", ["distance_error", "distance_2sigma"],
               followers),
        rrb.Tabs(
            series("Formation ρ - ρ_d [m]", ["formation/rho"], followers),
            series("Formation wrap(φ - φ_d) [rad]", ["formation/phi"], followers),
            name="Formation errors",
        ),
        rrb.Tabs(
            series("Speed v [m/s]", ["cmd/v"], robots),
            series("Turn rate ω [rad/s]", ["cmd/omega"], robots),
            series("Observability (LOS rate) [rad/s]", ["observability"], followers),
            series("Leader flow speed |V| [m/s]", ["flow_speed"], [1]),
            name="Commands",
        ),
        rrb.Tabs(
            rrb.TextLogView(origin="/events", name="Events"),
            rrb.TextDocumentView(origin="/info", name="Run"),
            name="Events",
        ),
        row_shares=[1.0, 1.0, 0.9, 0.9, 0.7],
    )
    return rrb.Blueprint(
        rrb.Horizontal(map_view, right, column_shares=[3.0, 2.0]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="expanded", timeline="sim_time"),
    )


class RerunLogger:
    """Logs a run into a :class:`rerun.RecordingStream`, message by message.

    Call :meth:`log_static` once (scenario, and the plan if known), then :meth:`log_tick`
    for every tick with that tick's ``(topic, payload)`` messages in any order.

    ``bulk=False`` (live mode): :meth:`log_tick` logs everything: poses, bodies, series,
    events and the decorations.  ``bulk=True``: it logs the decorations only, and the caller
    sends poses, series and events as columns (:func:`convert`); both give the same data.
    Decorations are logged on ticks that are multiples of ``decorate_every``.
    """

    def __init__(self, rec: rr.RecordingStream, *, decorate_every: int = DECORATE_EVERY,
                 bulk: bool = False) -> None:
        self.rr = _import_rerun()
        self.rec = rec
        self.decorate_every = max(1, int(decorate_every))
        self.bulk = bulk
        self.scenario: Scenario | None = None
        self.entities: set[str] = set()
        self.rows: dict[str, int] = defaultdict(int)   # temporal rows logged through this object
        self._trail: dict[int, list[tuple[float, float]]] = defaultdict(list)
        self._plan_key: Any = None

    # -- helpers ---------------------------------------------------------------------------
    def _log(self, path: str, *archetypes: Any, static: bool = False) -> None:
        self.rec.log(path, *archetypes, static=static)
        self.entities.add(path)
        if not static:
            self.rows[path] += 1

    def _set_time(self, tick: int) -> None:
        self.rec.set_time("tick", sequence=tick)
        self.rec.set_time("sim_time", duration=np.timedelta64(tick * self.tick_ns, "ns"))

    def decorates(self, tick: int) -> bool:
        """Whether :meth:`log_tick` draws the map decorations at this tick."""
        return tick % self.decorate_every == 0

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
        for k, (ob, raw) in enumerate(zip(obstacles, scenario.data["obstacles"], strict=True)):
            base = f"map/obstacles/{rr.escape_entity_path_part(raw['name'])}"
            outline = np.vstack([ob.outline, ob.outline[:1]]) if ob.closed else ob.outline
            self._log(f"{base}/outline", rr.LineStrips2D([outline], colors=[OUTLINE], radii=[-2.0],
                                                         labels=[raw["name"]], show_labels=True), static=True)
            if ob.kind == "circle":
                fit = _circle(ob.center, ob.radius)
            elif ob.kind == "arc":
                fit = _circle(ob.center, ob.radius, ob.start_angle, ob.end_angle)
            else:
                axis = np.array([np.cos(ob.start_angle), np.sin(ob.start_angle)])
                t = (ob.outline - ob.center) @ axis
                fit = ob.center + np.outer([t.min(), t.max()], axis)
            label = f"fit: {ob.kind}" + (f" r={ob.radius:.2f} m" if np.isfinite(ob.radius) else "")
            self._log(f"{base}/fit", rr.LineStrips2D([fit], colors=[FIT], radii=[-1.0], labels=[label]),
                      static=True)
            nodes = ob.boundary
            panels = [nodes[j:j + 2] for j in range(len(nodes) - 1)]
            self._log(f"{base}/panels", rr.LineStrips2D(
                panels, colors=[PANEL_A if j % 2 == 0 else PANEL_B for j in range(len(panels))], radii=[-1.5],
                labels=[f"panel {j}" for j in range(len(panels))]), static=True)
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
        self._log("map/goal", rr.Points2D([goal], colors=[(241, 196, 15)], radii=[-7.0], labels=["goal"],
                                          show_labels=True), static=True)
        self._log("map/goal/capture", rr.LineStrips2D([_circle(goal, lead["capture_radius"])], colors=[FIT],
                                                      radii=[-1.0],
                                                      labels=[f"capture radius {lead['capture_radius']:g} m"]),
                  static=True)
        self._log("map/start", rr.Points2D([lead["start"][:2]], colors=[PALETTE[1]], radii=[-5.0],
                                           labels=["leader start"], show_labels=False), static=True)
        src, snk = scenario.flow["source"], scenario.flow["sink"]
        self._log("map/source", rr.Points2D([src["position"]], colors=[(39, 174, 96)], radii=[-7.0],
                                            labels=[f"source σ={src['strength']:g}"], show_labels=True), static=True)
        self._log("map/sink", rr.Points2D([snk["position"]], colors=[(142, 68, 173)], radii=[-9.0],
                                          labels=[f"sink μ={snk['strength']:g}"], show_labels=True), static=True)

        for i in range(1, self.n + 1):
            color = robot_color(i, self.n)
            self._log(f"map/robots/{i}/pose", rr.Points2D.from_fields(
                colors=[_faded(color, 110)], radii=[self.radius], labels=[f"R{i}"], show_labels=[True]), static=True)
            self._log(f"map/robots/{i}/body", rr.LineStrips2D.from_fields(colors=[color], radii=[-1.5]),
                      static=True)
            self._log(f"map/robots/{i}/trail", rr.LineStrips2D.from_fields(colors=[color], radii=[-1.5]),
                      static=True)
            self._log(f"series/{i}/cmd/v", rr.SeriesLines(colors=[color], names=[f"R{i}"]), static=True)
            self._log(f"series/{i}/cmd/omega", rr.SeriesLines(colors=[color], names=[f"R{i}"]), static=True)
        self._log("series/1/flow_speed", rr.SeriesLines(colors=[robot_color(1, self.n)], names=["|V| at R1"]),
                  static=True)
        for i, spec in self.specs.items():
            color = robot_color(i, self.n)
            self._log(f"map/bearing/{i}", rr.LineStrips2D.from_fields(colors=[_faded(color, 160)], radii=[-1.0]),
                      static=True)
            self._log(f"map/slot/{i}", rr.Points2D.from_fields(
                colors=[_faded(color, 200)], radii=[-4.0], labels=[f"slot of R{i}"], show_labels=[False]),
                static=True)
            self._log(f"map/estimate/{i}", rr.Points2D.from_fields(
                colors=[_faded(color, 200)], radii=[-3.0], labels=[f"R{i - 1} as estimated by R{i}"],
                show_labels=[False]), static=True)
            band = _faded(color, 90)
            for leaf, name in (("bearing_error", f"R{i}"), ("distance_error", f"R{i}"),
                               ("formation/rho", f"R{i} (ρ_d = {spec.distance:g} m)"),
                               ("formation/phi", f"R{i} (φ_d = {spec.bearing:.4f} rad)"),
                               ("observability", f"R{i}")):
                self._log(f"series/{i}/{leaf}", rr.SeriesLines(colors=[color], names=[name], widths=[1.2]),
                          static=True)
            for leaf in ("bearing_2sigma", "distance_2sigma"):
                self._log(f"series/{i}/{leaf}", rr.SeriesLines(colors=[band, band], names=[f"R{i} +2σ", f"R{i} -2σ"],
                                                               widths=[0.8, 0.8]), static=True)
        self.log_info(report)

    def _log_field(self, field: Any, obstacles: list, plan: np.ndarray) -> None:
        lo, hi = _map_extent(self.scenario, obstacles, plan)
        span = hi - lo
        step = float(max(span)) / FIELD_GRID
        xs = np.arange(lo[0] + 0.5 * step, hi[0], step)
        ys = np.arange(lo[1] + 0.5 * step, hi[1], step)
        gx, gy = np.meshgrid(xs, ys)
        grid = np.column_stack([gx.ravel(), gy.ravel()])
        keep = np.ones(len(grid), dtype=bool)
        for ob in obstacles:
            keep &= ~inside_polygon(grid, ob.boundary[:-1])
        grid = grid[keep]
        vel = field.velocity(grid)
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

    def _log_plan(self, plan: np.ndarray) -> None:
        if len(plan) == 0:
            return
        key = plan.tobytes()
        if key == self._plan_key:
            return
        self._plan_key = key
        self._log("map/plan", self.rr.LineStrips2D([plan], colors=[PLAN], radii=[-1.5],
                                                   labels=["planned streamline (/leader/plan)"]), static=True)

    def log_info(self, report: str | None = None) -> None:
        """The ``info`` document: run parameters, and the report if given."""
        s = self.scenario
        lines = [f"# {s.name} (seed {s.seed})", "",
                 f"{self.n} robots, tc = {s.tc:g} s; panels per obstacle {s.data['panels_per_obstacle']}; "
                 f"robot radius {s.robot_radius:g} m, clearance {s.clearance:g} m.", "",
                 "| follower | follows | ρ_d [m] | φ_d [rad] |", "| --- | --- | --- | --- |"]
        lines += [f"| R{i} | R{i - 1} | {sp.distance:g} | {sp.bearing:.4f} |" for i, sp in self.specs.items()]
        lines += ["", f"Map decorations every {self.decorate_every} ticks; trails of the last "
                  f"{TRAIL_POINTS} decorated positions. The map is flipped to y up."]
        if report:
            lines += ["", "## Report", "", "```", report, "```"]
        self._log("info", self.rr.TextDocument("\n".join(lines), media_type="text/markdown"), static=True)

    def log_path(self, i: int, xy: np.ndarray) -> None:
        """Robot i's whole path as one faint static strip (when the whole run is known)."""
        if len(xy):
            self._log(f"map/robots/{i}/path", self.rr.LineStrips2D(
                [xy], colors=[_faded(robot_color(i, self.n), 70)], radii=[-1.0], labels=[f"R{i} path"]),
                static=True)

    # -- per tick --------------------------------------------------------------------------
    def log_tick(self, tick: int, messages: list[tuple[str, dict[str, Any]]]) -> None:
        """One tick's messages: decorations (every ``decorate_every`` ticks) and, in live
        mode, poses, bodies, series and events."""
        if self.scenario is None:
            raise RuntimeError("RerunLogger.log_static must be called before log_tick")
        rr = self.rr
        poses: dict[int, np.ndarray] = {}
        estimates: dict[int, dict[str, Any]] = {}
        cmds: dict[int, dict[str, Any]] = {}
        events: list[dict[str, Any]] = []
        for topic, payload in messages:
            kind = topics.kind_of(topic)
            if kind == "pose":
                poses[topics.robot_of(topic)] = np.array([payload["x"], payload["y"], payload["theta"]])
            elif kind == "estimate":
                estimates[topics.robot_of(topic)] = payload
            elif kind == "cmd":
                cmds[topics.robot_of(topic)] = payload
            elif kind == "event":
                events.append(payload)
            elif kind == "plan":
                self._log_plan(np.array(payload["streamline"], dtype=float).reshape(-1, 2))
        decorate = self.decorates(tick)
        if not (decorate or not self.bulk):
            return
        self._set_time(tick)
        if not self.bulk:
            self._log_series_tick(poses, estimates, cmds, events)
        if not decorate:
            return
        for i in sorted(poses):
            trail = self._trail[i]
            trail.append((float(poses[i][0]), float(poses[i][1])))
            del trail[:-TRAIL_POINTS]
            self._log(f"map/robots/{i}/trail", rr.LineStrips2D.from_fields(strips=[np.array(trail)]))
        for i, spec in self.specs.items():
            if i in poses and i - 1 in poses:
                foll, lead = poses[i], poses[i - 1]
                self._log(f"map/bearing/{i}", rr.LineStrips2D.from_fields(strips=[np.array([foll[:2], lead[:2]])]))
                slot = _slot(lead[None, :2], foll[2], spec.distance, spec.bearing)
                self._log(f"map/slot/{i}", rr.Points2D.from_fields(positions=slot))
            if i in poses and i in estimates:
                est, foll = estimates[i], poses[i]
                lam = _line_of_sight(foll[2], est["phi"])
                seen = [[foll[0] + est["rho"] * math.cos(lam), foll[1] + est["rho"] * math.sin(lam)]]
                self._log(f"map/estimate/{i}", rr.Points2D.from_fields(positions=seen))

    def _log_series_tick(self, poses: dict[int, np.ndarray], estimates: dict[int, dict[str, Any]],
                         cmds: dict[int, dict[str, Any]], events: list[dict[str, Any]]) -> None:
        """Live mode: the rows :func:`send_bulk` sends as columns, for one tick."""
        rr = self.rr
        for i in sorted(poses):
            p = poses[i]
            self._log(f"map/robots/{i}/pose", rr.Points2D.from_fields(positions=[p[:2]]))
            body = _body(p[0:1], p[1:2], p[2:3], self.radius)[0]
            self._log(f"map/robots/{i}/body", rr.LineStrips2D.from_fields(strips=[body]))
        for i in sorted(cmds):
            self._log(f"series/{i}/cmd/v", rr.Scalars(cmds[i]["v"]))
            self._log(f"series/{i}/cmd/omega", rr.Scalars(cmds[i]["omega"]))
            if "flow_speed" in cmds[i]:
                self._log(f"series/{i}/flow_speed", rr.Scalars(cmds[i]["flow_speed"]))
        for i, spec in self.specs.items():
            if i in poses and i - 1 in poses:
                rho, phi = _relative(poses[i - 1][None, :], poses[i][None, :])
                self._log(f"series/{i}/formation/rho", rr.Scalars(float(rho[0] - spec.distance)))
                self._log(f"series/{i}/formation/phi", rr.Scalars(float(wrap(phi[0] - spec.bearing))))
                if i in estimates:
                    est = estimates[i]
                    self._log(f"series/{i}/bearing_error", rr.Scalars(float(wrap(est["phi"] - phi[0]))))
                    self._log(f"series/{i}/distance_error", rr.Scalars(float(est["rho"] - rho[0])))
            if i in estimates:
                est = estimates[i]
                sp, sr = 2.0 * math.sqrt(est["covariance"][4]), 2.0 * math.sqrt(est["covariance"][0])
                self._log(f"series/{i}/bearing_2sigma", rr.Scalars([sp, -sp]))
                self._log(f"series/{i}/distance_2sigma", rr.Scalars([sr, -sr]))
                self._log(f"series/{i}/observability", rr.Scalars(est["observability"]))
        for ev in events:
            self._log("events", rr.TextLog(_event_text(ev), level=LEVELS.get(ev["level"], "INFO")))


def _event_text(ev: dict[str, Any]) -> str:
    return f"{ev['kind']} ({ev.get('source', '?')}): {ev['message']}"


# -- bulk conversion ---------------------------------------------------------------------------

class _Columns:
    """send_columns with the two timelines, counting rows per entity."""

    def __init__(self, rr: Any, rec: rr.RecordingStream, tick_ns: int) -> None:
        self.rr, self.rec, self.tick_ns = rr, rec, tick_ns
        self.rows: dict[str, int] = {}

    def send(self, path: str, ticks: np.ndarray, columns: Any) -> None:
        if len(ticks) == 0:
            return
        ticks = np.asarray(ticks, dtype=np.int64)
        indexes = [self.rr.TimeColumn("tick", sequence=ticks),
                   self.rr.TimeColumn("sim_time", duration=(ticks * self.tick_ns).astype("timedelta64[ns]"))]
        self.rec.send_columns(path, indexes=indexes, columns=columns)
        self.rows[path] = self.rows.get(path, 0) + len(ticks)


def _pose_table(recording: Recording, i: int) -> tuple[np.ndarray, np.ndarray]:
    """(ticks, (K, 3) poses) of robot i as recorded."""
    msgs = recording.messages.get(topics.pose(i), [])
    ticks = np.array([m["tick"] for m in msgs], dtype=np.int64)
    poses = np.array([[m["x"], m["y"], m["theta"]] for m in msgs], dtype=float).reshape(-1, 3)
    return ticks, poses


def send_bulk(logger: RerunLogger, recording: Recording, rec: rr.RecordingStream) -> dict[str, int]:
    """Poses, bodies, series and events of a recording (or of a window of a live run: any
    object with ``messages``) as columns."""
    rr = logger.rr
    cols = _Columns(rr, rec, logger.tick_ns)
    n = logger.n
    horizon = 1 + max((m["tick"] for msgs in recording.messages.values() for m in msgs), default=-1)
    by_tick = np.full((n + 1, max(horizon, 0), 3), np.nan)
    for i in range(1, n + 1):
        ticks, poses = _pose_table(recording, i)
        by_tick[i, ticks] = poses
        cols.send(f"map/robots/{i}/pose", ticks, rr.Points2D.columns(positions=poses[:, :2]))
        bodies = _body(poses[:, 0], poses[:, 1], poses[:, 2], logger.radius)
        cols.send(f"map/robots/{i}/body", ticks, rr.LineStrips2D.columns(strips=bodies))
        logger.log_path(i, poses[:, :2])

        cmd = recording.messages.get(topics.cmd(i), [])
        ticks = np.array([m["tick"] for m in cmd], dtype=np.int64)
        cols.send(f"series/{i}/cmd/v", ticks, rr.Scalars.columns(scalars=[m["v"] for m in cmd]))
        cols.send(f"series/{i}/cmd/omega", ticks, rr.Scalars.columns(scalars=[m["omega"] for m in cmd]))
        flow = [(m["tick"], m["flow_speed"]) for m in cmd if "flow_speed" in m]
        if flow:
            ft, fv = zip(*flow, strict=True)
            cols.send(f"series/{i}/flow_speed", np.array(ft), rr.Scalars.columns(scalars=list(fv)))

    for i, spec in logger.specs.items():
        lead, foll = by_tick[i - 1], by_tick[i]
        valid = np.flatnonzero(~np.isnan(lead[:, 0]) & ~np.isnan(foll[:, 0]))
        rho = np.full(len(lead), np.nan)
        phi = np.full(len(lead), np.nan)
        rho[valid], phi[valid] = _relative(lead[valid], foll[valid])
        cols.send(f"series/{i}/formation/rho", valid, rr.Scalars.columns(scalars=rho[valid] - spec.distance))
        cols.send(f"series/{i}/formation/phi", valid,
                  rr.Scalars.columns(scalars=np.asarray(wrap(phi[valid] - spec.bearing), dtype=float)))

        est = recording.messages.get(topics.estimate(i), [])
        et = np.array([m["tick"] for m in est], dtype=np.int64)
        e_rho = np.array([m["rho"] for m in est], dtype=float)
        e_phi = np.array([m["phi"] for m in est], dtype=float)
        cov = np.array([m["covariance"] for m in est], dtype=float).reshape(-1, 9)
        known = (et < len(rho))
        known[known] = ~np.isnan(rho[et[known]])
        cols.send(f"series/{i}/bearing_error", et[known],
                  rr.Scalars.columns(scalars=np.asarray(wrap(e_phi[known] - phi[et[known]]), dtype=float)))
        cols.send(f"series/{i}/distance_error", et[known], rr.Scalars.columns(scalars=e_rho[known] - rho[et[known]]))
        sp, sr = 2.0 * np.sqrt(cov[:, 4]), 2.0 * np.sqrt(cov[:, 0])
        cols.send(f"series/{i}/bearing_2sigma", et,
                  rr.Scalars.columns(scalars=np.column_stack([sp, -sp]).ravel()).partition([2] * len(et)))
        cols.send(f"series/{i}/distance_2sigma", et,
                  rr.Scalars.columns(scalars=np.column_stack([sr, -sr]).ravel()).partition([2] * len(et)))
        cols.send(f"series/{i}/observability", et,
                  rr.Scalars.columns(scalars=[m["observability"] for m in est]))

    events = recording.messages.get(topics.EVENTS, [])
    cols.send("events", np.array([e["tick"] for e in events], dtype=np.int64),
              rr.TextLog.columns(text=[_event_text(e) for e in events],
                                 level=[LEVELS.get(e["level"], "INFO") for e in events]))
    logger.entities.update(cols.rows)
    return cols.rows


def _messages_by_tick(recording: Recording, wanted: set[str] | None = None) -> dict[int, list[tuple[str, dict]]]:
    out: dict[int, list[tuple[str, dict]]] = defaultdict(list)
    for topic, msgs in recording.messages.items():
        if wanted is not None and topics.kind_of(topic) not in wanted:
            continue
        for m in msgs:
            out[m["tick"]].append((topic, m))
    return out


def _convert(recording: Recording, rec: rr.RecordingStream, *, bulk: bool = True,
             decorate_every: int = DECORATE_EVERY) -> dict[str, Any]:
    from flowform.metrics import compute_metrics
    from flowform_cli.report import format_report

    logger = RerunLogger(rec, decorate_every=decorate_every, bulk=bulk)
    plans = recording.messages.get(topics.PLAN, [])
    metrics = compute_metrics(recording.scenario, recording.messages)
    metrics["truncated"] = recording.truncated
    logger.log_static(recording.scenario, plans[0] if plans else None, report=format_report(metrics))
    rows: dict[str, int] = {}
    if bulk:
        rows.update(send_bulk(logger, recording, rec))
        ticks = _messages_by_tick(recording, {"pose", "estimate"})
        for tick in sorted(t for t in ticks if logger.decorates(t)):
            logger.log_tick(tick, ticks[tick])
    else:
        ticks = _messages_by_tick(recording)
        for tick in sorted(ticks):
            logger.log_tick(tick, ticks[tick])
        for i in range(1, logger.n + 1):
            logger.log_path(i, _pose_table(recording, i)[1][:, :2])
    for path, count in logger.rows.items():
        rows[path] = rows.get(path, 0) + count
    return {
        "recording": str(recording.path),
        "run_id": recording.run_id,
        "ticks": recording.ticks,
        "truncated": recording.truncated,
        "pose_samples": {i: rows.get(f"map/robots/{i}/pose", 0) for i in range(1, logger.n + 1)},
        "decorated_ticks": len({t for t in range(recording.ticks) if logger.decorates(t)}),
        "rows": dict(sorted(rows.items())),
        "entities": sorted(logger.entities),
    }


def convert(recording_path: Path, rec: rr.RecordingStream, *, bulk: bool = True,
            decorate_every: int = DECORATE_EVERY) -> dict[str, Any]:
    """Log a recording into ``rec``; return counts: ``pose_samples`` per robot (one per
    recorded pose message), ``rows`` per temporal entity, ``entities`` (every path logged),
    ``ticks``, ``decorated_ticks``.  ``bulk=False`` logs row by row as a live bridge would."""
    return _convert(read_recording(recording_path), rec, bulk=bulk, decorate_every=decorate_every)


def _recording_id(recording: Recording) -> str:
    """Deterministic per file content: the same recording converts to the same id, two
    different recordings of one run id (e.g. a 5 s and a full run) do not collide."""
    digest = hashlib.sha256(Path(recording.path).read_bytes()).hexdigest()
    return str(uuid.uuid5(uuid.NAMESPACE_URL, f"flowform:{recording.run_id}:{digest}"))


def _stream(rr: Any, recording: Recording) -> rr.RecordingStream:
    rec = rr.RecordingStream(APP_ID, recording_id=_recording_id(recording), send_properties=False)
    rec.set_log_time_enabled(False)
    return rec


def _name_recording(rec: rr.RecordingStream, recording: Recording) -> None:
    rec.send_recording_name(f"{recording.run_id} ({Path(recording.path).name})")


def save_rrd(recording_path: Path, rrd_path: Path) -> dict[str, Any]:
    """Convert a recording into an .rrd file (data + default blueprint); return the counts
    of :func:`convert` plus ``rrd`` and ``bytes``."""
    rr = _import_rerun()
    recording = read_recording(recording_path)
    rrd_path = Path(rrd_path)
    rrd_path.parent.mkdir(parents=True, exist_ok=True)
    rrd_path.open("wb").close()   # an unwritable path fails here, before the SDK has data
    rec = _stream(rr, recording)
    try:
        try:
            rec.save(rrd_path, default_blueprint=default_blueprint(recording.scenario))
        except RuntimeError as exc:   # the SDK's error for a file it cannot create
            from flowform_cli.errors import UsageError

            raise UsageError(f"{rrd_path}: cannot write: {exc}") from None
        _name_recording(rec, recording)
        counts = _convert(recording, rec)
        rec.flush()
    finally:
        rec.disconnect()   # closes the file sink: the footer is written
    counts.update(rrd=str(rrd_path), bytes=rrd_path.stat().st_size)
    return counts


def _rerun_executable() -> str | None:
    candidate = Path(sys.executable).parent / "rerun"
    return str(candidate) if candidate.exists() else None


def _check_display() -> None:
    """A spawned viewer without a display dies and the SDK waits for it: refuse up front."""
    import os

    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        from flowform_cli.errors import UsageError

        raise UsageError("no display to open a viewer on (DISPLAY and WAYLAND_DISPLAY are unset): "
                         "use --save FILE.rrd, or --serve and a viewer elsewhere")


def _check_port_free(port: int) -> None:
    """The SDK only logs a failed listen and then fails the flush: check the port first."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        try:
            sock.bind(("0.0.0.0", port))
        except OSError as exc:
            from flowform_cli.errors import UsageError

            raise UsageError(f"port {port} is not free ({exc.strerror or exc}): choose another with --port") from None


def open_viewer(recording_path: Path, serve: bool = False, port: int | None = None) -> None:
    """Show a recording: spawn a local viewer (returns once the viewer has the data), or,
    with ``serve``, host a gRPC server for a viewer elsewhere and stay until Ctrl-C."""
    rr = _import_rerun()
    recording = read_recording(recording_path)
    if serve:
        _check_port_free(port or DEFAULT_PORT)
    else:
        _check_display()
    rec = _stream(rr, recording)
    blueprint = default_blueprint(recording.scenario)
    try:
        if serve:
            url = rec.serve_grpc(grpc_port=port or DEFAULT_PORT, default_blueprint=blueprint)
        else:
            rr.spawn(port=port or DEFAULT_PORT, default_blueprint=blueprint, recording=rec,
                     executable_path=_rerun_executable())
        _name_recording(rec, recording)
        counts = _convert(recording, rec)
        try:
            rec.flush(timeout_sec=math.inf if serve else SPAWN_FLUSH_TIMEOUT)
        except Exception:  # the SDK raises a plain error when the data could not be sent
            from flowform_cli.errors import UsageError

            if serve:
                raise UsageError("the gRPC server failed (see its messages above)") from None
            raise UsageError(f"the Rerun viewer did not take the data within {SPAWN_FLUSH_TIMEOUT:g} s "
                             "(did it start? see its messages above): use --save FILE.rrd or --serve") from None
        samples = sum(counts["pose_samples"].values())
        if not serve:
            print(f"{recording_path}: sent to the Rerun viewer ({counts['ticks']} ticks, {samples} pose samples)")
            return
        print(f"{recording_path}: serving {counts['ticks']} ticks at {url}", flush=True)
        print(f"  connect a viewer:  rerun --connect {url}", flush=True)
        print("  from another machine: replace 127.0.0.1 by this machine's address (the server listens "
              "on every interface); Ctrl-C to stop", flush=True)
        try:
            while True:
                time.sleep(3600)
        except KeyboardInterrupt:
            print("stopped", file=sys.stderr)
    finally:
        rec.disconnect()
