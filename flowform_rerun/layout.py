"""The look of a run in Rerun: the default blueprint, robot colours, scene colours, and how
often the map is decorated (entity tree: flowform_rerun/__init__.py)."""

from __future__ import annotations

from typing import Any

from flowform_rerun import import_rerun

DECORATE_EVERY = 10   # ticks between map decorations
TRAIL_POINTS = 150    # decorated positions in a trail (15 s at 0.1 s)

# tab10, as the matplotlib figures
PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
           (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]
OUTLINE = (90, 90, 90)
FIT = (20, 20, 20)
PANEL_A, PANEL_B = (192, 57, 43), (241, 148, 138)
VORTEX = (192, 57, 43)
COLLOCATION = (44, 62, 80)
PLAN_COLOR = (0, 0, 0)
LEVELS = {"info": "INFO", "warning": "WARN", "error": "ERROR"}


def robot_color(i: int, n: int) -> tuple[int, int, int]:
    """Colour of robot i (1-based) of n: tab10 for up to 10 robots, else a hue ramp."""
    if n <= len(PALETTE):
        return PALETTE[(i - 1) % len(PALETTE)]
    import colorsys

    r, g, b = colorsys.hsv_to_rgb(0.75 * (i - 1) / max(n - 1, 1), 0.75, 0.85)
    return round(255 * r), round(255 * g), round(255 * b)


def default_blueprint(scenario_dict: dict[str, Any]) -> Any:
    """The layout: the map on the left; estimation errors (Figs. 5-6), formation errors,
    commands/observability and events/run info stacked on the right; sim time selected."""
    import_rerun()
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
