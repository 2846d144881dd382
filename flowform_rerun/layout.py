"""The look of a run in Rerun: the default blueprint, robot colours, scene colours, and how
often the map is decorated (entity tree: flowform_rerun/__init__.py)."""

from __future__ import annotations

from typing import Any

from flowform_protocol.scene import map_extent
from flowform_rerun import import_rerun

DECORATE_EVERY = 10   # ticks between map decorations
TRAIL_POINTS = 150    # decorated positions in a trail (15 s at 0.1 s)

OUTLINE = (90, 90, 90)
FIT = (20, 20, 20)
GOAL = (190, 140, 0)
LABEL = (255, 255, 255)  # robot names in the formation view, beside each disc
NAME = (25, 25, 25)   # obstacle names: dark text on the viewer's light label box
PANEL_A, PANEL_B = (192, 57, 43), (241, 148, 138)
VORTEX = (192, 57, 43)
COLLOCATION = (44, 62, 80)
PLAN_COLOR = (0, 0, 0)
LEVELS = {"info": "INFO", "warning": "WARN", "error": "ERROR"}


FORMATION_TITLE = "Formation in R1's frame (heading up): ring = slot, dot + ellipse = leader as estimated (2σ)"


def default_blueprint(scenario_dict: dict[str, Any]) -> Any:
    """The layout: the map and the formation view (leader frame) side by side on top; below
    them the estimation errors (Figs. 5-6: bearing, distance), the formation errors, and
    commands, observability, events and the run's info as tabs.  Time series show the whole
    run, every sample; the views open at the map's extent and on the formation's slots."""
    import_rerun()
    import rerun.blueprint as rrb

    from flowform.scenario import scenario_from_dict
    from flowform_rerun.formation import nominal_bounds

    scenario = scenario_from_dict(scenario_dict, "<recording>")
    n = scenario.n_robots
    followers = list(range(2, n + 1))
    robots = list(range(1, n + 1))
    whole_run = [rrb.VisibleTimeRange(timeline, start=rrb.TimeRangeBoundary.infinite(),
                                      end=rrb.TimeRangeBoundary.infinite()) for timeline in ("sim_time", "tick")]
    # the x axis spans all the data (the viewer's default is a window around the cursor)
    whole_axis = rrb.archetypes.TimeAxis(view_range=rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(),
                                                                  end=rrb.TimeRangeBoundary.infinite()),
                                         link="Independent")

    def series(name: str, leaves: list[str], who: list[int]) -> Any:
        contents = [f"+ /series/{i}/{leaf}" for i in who for leaf in leaves] or ["- /**"]
        return rrb.TimeSeriesView(origin="/series", contents=contents, name=name, time_ranges=whole_run,
                                  axis_x=whole_axis, plot_legend=rrb.PlotLegend(corner="RightTop", visible=True))

    lo, hi = map_extent(scenario)
    map_view = rrb.Spatial2DView(origin="/", contents=["+ /map/**"], name="Map", background=[250, 250, 250],
                                 visual_bounds=rrb.VisualBounds2D(x_range=[lo[0], hi[0]], y_range=[-hi[1], -lo[1]]))
    (x0, x1), (y0, y1) = nominal_bounds(scenario)
    formation_view = rrb.Spatial2DView(
        origin="/", contents=["+ /formation/**"], name=FORMATION_TITLE,
        background=[250, 250, 250], visual_bounds=rrb.VisualBounds2D(x_range=[x0, x1], y_range=[-y1, -y0]))
    plots = rrb.Horizontal(
        series("Fig. 5: φ̂ - φ [rad] (faint: ±2σ)", ["bearing_error", "bearing_2sigma"],
               followers),
        series("Fig. 6: ρ̂ - ρ [m] (faint: ±2σ)", ["distance_error", "distance_2sigma"],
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
            series("Bearing excitation offset [rad]", ["excitation"], followers),
            series("Leader flow speed |V| [m/s]", ["flow_speed"], [1]),
            rrb.TextLogView(origin="/events", name="Events"),
            rrb.TextDocumentView(origin="/info", name="Run"),
            name="Commands, events, run",
        ),
    )
    return rrb.Blueprint(
        rrb.Vertical(rrb.Horizontal(map_view, formation_view, column_shares=[3.0, 2.0]), plots,
                     row_shares=[1.25, 1.0]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline="sim_time"),
    )
