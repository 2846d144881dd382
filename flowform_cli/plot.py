"""``flowform plot``: the paper's figures (PNG) from a recording alone.

* ``fig3_navigation.png``     panel-method field: streamlines, obstacles, fitted circles, panel
  boundaries, source/sink, goal, the leader's planned streamline and its actual path;
* ``fig4_formation.png``      every robot's x-y trajectory with oriented markers at a few times,
  a zoom on the last 10 s and close-ups of the formation at those times;
* ``fig5_bearing_error.png``  per follower, wrap(phi_hat - phi) vs time;
* ``fig6_distance_error.png`` per follower, rho_hat - rho vs time.

matplotlib is optional (``pip install 'flowform[plot]'``); the Agg backend needs no display.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from flowform.apf import potential_field
from flowform.conventions import wrap
from flowform.geometry import inside_polygon
from flowform.metrics import desired_references, min_separation
from flowform.navigation import build_field
from flowform.obstacles import Obstacle
from flowform.scenario import Scenario, scenario_from_dict
from flowform_protocol import topics
from flowform_protocol.recording import Recording, read_recording
from flowform_protocol.tables import obstacle_offsets, pose_array, run_record, true_relative_states

GRID = 150            # streamplot grid points per axis
SNAPSHOTS = 5         # formation snapshots in fig. 4
ZOOM_SECONDS = 10.0   # fig. 4 zoom: the last seconds of the run
SUBPLOT_LIMIT = 4     # figs. 5-6: one subplot per follower up to this many, else one axes
DPI = 150


def write_figures(recording_path: Path, out_dir: Path) -> list[Path]:
    """Write the four figures of ``recording_path`` into ``out_dir`` (and a fifth, the
    transformation, when the formation changed during the run); return their paths."""
    try:
        import matplotlib
    except ImportError:
        from flowform_cli.errors import UsageError

        raise UsageError("matplotlib is not installed: pip install 'flowform[plot]'") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rec = read_recording(recording_path)
    scenario = scenario_from_dict(rec.scenario, str(recording_path))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    figures = {
        "fig3_navigation.png": _navigation_figure(rec, scenario),
        "fig4_formation.png": _formation_figure(rec, scenario),
        "fig5_bearing_error.png": _estimation_error_figure(rec, scenario, "phi"),
        "fig6_distance_error.png": _estimation_error_figure(rec, scenario, "rho"),
    }
    if rec.messages.get(topics.FORMATION):
        figures["fig7_transformation.png"] = _transformation_figure(rec, scenario)
    written = []
    for name, fig in figures.items():
        path = out_dir / name
        fig.savefig(path, dpi=DPI, bbox_inches="tight")
        plt.close(fig)
        written.append(path)
    return written


# -- helpers ---------------------------------------------------------------------------------

def _robot_colors(n: int) -> list[Any]:
    import matplotlib.pyplot as plt

    cmap = plt.get_cmap("tab10" if n <= 10 else "viridis")
    return [cmap(k if n <= 10 else k / max(n - 1, 1)) for k in range(n)]


def _heading_marker(theta: float) -> Any:
    """An isosceles triangle pointing along ``theta`` (screen-sized marker)."""
    from matplotlib.markers import MarkerStyle
    from matplotlib.path import Path as MplPath
    from matplotlib.transforms import Affine2D

    triangle = MplPath([(1.0, 0.0), (-0.8, 0.5), (-0.8, -0.5), (1.0, 0.0)], closed=True)
    return MarkerStyle(triangle, transform=Affine2D().rotate(theta))


def _poses(rec: Recording, n: int) -> list[np.ndarray]:
    """(T, 3) poses of robots 1..n, cut to the shortest (a truncated file may end mid-tick)."""
    poses = [pose_array(rec.messages, i) for i in range(1, n + 1)]
    count = min(len(p) for p in poses)
    return [p[:count] for p in poses]


def _padded_limits(points: np.ndarray, margin: float, min_span: float = 0.0,
                   square: bool = False) -> tuple[tuple, tuple]:
    """(x limits, y limits) around the points, grown by ``margin`` (a fraction of the span);
    ``square`` gives both axes the same span (for equal-aspect close-ups)."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    half = np.maximum(0.5 * (hi - lo), 0.5 * min_span)
    if square:
        half = np.full(2, half.max())
    mid, half = 0.5 * (lo + hi), half * (1.0 + margin)
    return (mid[0] - half[0], mid[0] + half[0]), (mid[1] - half[1], mid[1] + half[1])


def _draw_moving(ax: Any, rec: Recording, scenario: Scenario, ticks: np.ndarray, label: bool = False) -> None:
    """Each moving obstacle's outline at ``ticks`` (fading with time) and its reference track."""
    for k, offsets in obstacle_offsets(rec.messages, rec.scenario).items():
        o = scenario.data["obstacles"][k]
        outline = np.array(o["points"])
        ref = outline.mean(axis=0)
        ax.plot(*(ref + offsets).T, ":", color="#7f3c8d", lw=1.2, zorder=3,
                label="moving obstacle: track, and where it was" if label else None)
        shown = [j for j in ticks if j < len(offsets)]
        for n, j in enumerate(shown):
            alpha = 0.25 + 0.6 * n / max(len(shown) - 1, 1)
            _draw_part(ax, outline + offsets[j], o["closed"], fc="#b996c9", ec="#7f3c8d", open_color="#7f3c8d",
                       zorder=3, alpha=alpha)


def _draw_outlines(ax: Any, ob: Obstacle, fc: str, ec: str, open_color: str, zorder: int,
                   label: Callable[[str], str | None] = lambda _: None) -> None:
    """The true outlines of a body (several when obstacles merged): filled polygons, thick
    lines for open walls; ``label`` gives each kind's legend entry (or None)."""
    for part in ob.parts:
        _draw_part(ax, part.points, part.closed, fc, ec, open_color, zorder,
                   label=label("obstacle outline" if part.closed else "obstacle outline (open)"))


def _draw_part(ax: Any, points: np.ndarray, closed: bool, fc: str, ec: str, open_color: str, zorder: int,
               label: str | None = None, alpha: float = 1.0) -> None:
    """One true outline: a filled polygon, or a thick line for an open wall."""
    from matplotlib.patches import Polygon

    if closed:
        ax.add_patch(Polygon(points, closed=True, fc=fc, ec=ec, lw=1.0, zorder=zorder, label=label, alpha=alpha))
    else:
        ax.plot(*points.T, color=open_color, lw=4, solid_capstyle="round", zorder=zorder, label=label, alpha=alpha)


# -- figure 3 --------------------------------------------------------------------------------

def _navigation_figure(rec: Recording, scenario: Scenario) -> Any:
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    obstacles = scenario.obstacles()
    field = build_field(scenario, obstacles)
    lead = scenario.leader
    start, goal = np.array(lead["start"][:2]), np.array(lead["goal"])
    source = np.array(scenario.flow["source"]["position"])
    sink = np.array(scenario.flow["sink"]["position"])
    plan = rec.messages.get(topics.PLAN, [])
    planned = np.array(plan[0]["streamline"]).reshape(-1, 2) if plan else np.zeros((0, 2))
    path = pose_array(rec.messages, 1)[:, :2]

    extent = np.vstack([start, goal, source, sink, path, planned] + [ob.boundary for ob in obstacles])
    (x0, x1), (y0, y1) = _padded_limits(extent, 0.08)
    xs, ys = np.linspace(x0, x1, GRID), np.linspace(y0, y1, GRID)
    gx, gy = np.meshgrid(xs, ys)
    grid = np.column_stack([gx.ravel(), gy.ravel()])
    apf = lead.get("planner", "panel") == "apf"  # the APF leader follows -grad U (flowform/apf.py)
    vel = (potential_field(scenario) if apf else field).velocity(grid)
    blocked = np.zeros(len(grid), dtype=bool)
    for ob in obstacles:
        blocked |= inside_polygon(grid, ob.boundary[:-1])
    u = np.ma.array(vel[:, 0].reshape(gx.shape), mask=blocked.reshape(gx.shape))
    v = np.ma.array(vel[:, 1].reshape(gx.shape), mask=blocked.reshape(gx.shape))

    fig, ax = plt.subplots(figsize=(10, 7.5))
    ax.streamplot(xs, ys, u, v, density=1.6, color="#9db4cc", linewidth=0.7, arrowsize=0.8, zorder=1)
    ax.plot([], [], color="#9db4cc", lw=0.7, label="-grad U (APF)" if apf else "field streamlines")

    legend: set[str] = set()

    def once(label: str) -> str | None:
        """The legend entry the first time it is drawn, none after."""
        if label in legend:
            return None
        legend.add(label)
        return label

    for k, ob in enumerate(obstacles):
        first = k == 0
        _draw_outlines(ax, ob, fc="#8c8c8c", ec="black", open_color="#555555", zorder=3, label=once)
        ax.plot(*ob.fit_polyline().T, "k--", lw=1.0, zorder=4, label=once(f"fit ({ob.model} model)"))
        if ob.merged:  # name the merged body at its top, outside the boundary
            top = ob.boundary[np.argmax(ob.boundary[:, 1])]
            ax.annotate(ob.name, top, textcoords="offset points", xytext=(0, 6), ha="center", fontsize=9,
                        color="#c0392b", zorder=9, bbox={"fc": "white", "ec": "#c0392b", "alpha": 0.85, "pad": 2})
        ax.plot(*ob.boundary.T, color="#c0392b", lw=1.0, zorder=4,
                label="panel boundary (inflated)" if first else None)
        s = field.panel_slices[k]
        ax.plot(*field.vortex_points[s].T, "x", color="#c0392b", ms=5, mew=1.2, zorder=5,
                label="vortex points" if first else None)
        ax.plot(*field.collocation_points[s].T, ".", color="#2c3e50", ms=5, zorder=5,
                label="collocation points" if first else None)

    if len(planned):
        ax.plot(*planned.T, "k--", lw=1.4, zorder=6,
                label="planned descent of U (/leader/plan)" if apf else "planned streamline (/leader/plan)")
    if len(path):
        ax.plot(*path.T, color="#e67e22", lw=2.0, alpha=0.9, zorder=6, label="leader path (/robot/1/pose)")
    ax.plot(*source, "o", ms=10, mfc="#27ae60", mec="black", zorder=7, label="source")
    ax.plot(*sink, "o", ms=14, mfc="none", mec="#8e44ad", mew=2.0, zorder=7, label="sink")
    ax.plot(*start, "s", ms=8, mfc="#e67e22", mec="black", zorder=7, label="leader start")
    ax.plot(*goal, "*", ms=14, mfc="gold", mec="black", zorder=8, label="goal")
    ticks = len(rec.messages.get(topics.CLOCK, []))
    if ticks:
        _draw_moving(ax, rec, scenario, np.unique(np.linspace(0, ticks - 1, 6).round().astype(int)), label=True)
    ax.add_patch(Circle(goal, lead["capture_radius"], fill=False, ec="black", lw=1.0, ls=":", zorder=8,
                        label=f"capture radius ({lead['capture_radius']:g} m)"))

    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if apf:
        prm = lead["apf"]
        ax.set_title(f"Potential field ({scenario.name}, APF): k_att = {prm['attractive_gain']:g} 1/s, "
                     f"eta = {prm['repulsive_gain']:g} m^3/s, rho_0 = {prm['influence']:g} m")
    else:
        ax.set_title(f"Navigation field ({scenario.name}): {field.n_panels} panels, "
                     f"cond = {field.condition_number:.3g}")
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=9, framealpha=1.0)
    return fig


# -- figure 4 --------------------------------------------------------------------------------

def _draw_formation(ax: Any, poses: list[np.ndarray], k: int, colors: list[Any], size: float) -> None:
    """Robots at tick k: oriented triangles, and a thin line from each follower to its leader."""
    xy = np.array([p[k, :2] for p in poses])
    ax.plot(*xy.T, color="0.35", lw=0.8, zorder=4)
    for i, p in enumerate(poses):
        ax.plot(p[k, 0], p[k, 1], ls="none", marker=_heading_marker(p[k, 2]), ms=size,
                mfc=colors[i], mec="black", mew=0.5, zorder=5)


def _formation_figure(rec: Recording, scenario: Scenario) -> Any:
    import matplotlib.pyplot as plt

    n = scenario.n_robots
    poses = _poses(rec, n)
    t = np.array([m["t"] for m in rec.messages.get(topics.pose(1), [])])[: len(poses[0])]
    colors = _robot_colors(n)
    count = len(t)
    snaps = np.unique(np.linspace(0, count - 1, SNAPSHOTS).round().astype(int)) if count else np.zeros(0, int)

    fig = plt.figure(figsize=(13, 9.5))
    grid = fig.add_gridspec(2, len(snaps) or 1, height_ratios=[2.6, 1.0], hspace=0.25, wspace=0.35)
    top = grid[0, :].subgridspec(1, 2, width_ratios=[1.7, 1.0], wspace=0.2)
    ax, zoom = fig.add_subplot(top[0]), fig.add_subplot(top[1])

    moving = set(topics.moving_obstacles(rec.scenario))
    for ob in scenario.obstacles():
        if moving & set(ob.members):  # drawn where it is at each snapshot, below
            continue
        for a in (ax, zoom):
            _draw_outlines(a, ob, fc="#bbbbbb", ec="0.3", open_color="0.4", zorder=1)
    _draw_moving(ax, rec, scenario, snaps)
    if count:
        _draw_moving(zoom, rec, scenario, np.array([count - 1]))
    line_width = 1.4 if n <= 5 else 0.9
    for i, p in enumerate(poses):
        ax.plot(p[:, 0], p[:, 1], color=colors[i], lw=line_width, zorder=2, label=f"R{i + 1}")
    for k in snaps:
        _draw_formation(ax, poses, k, colors, size=9)
        ax.annotate(f"t={t[k]:.0f} s", poses[0][k, :2], textcoords="offset points", xytext=(8, -12),
                    fontsize=8, zorder=6, bbox={"fc": "white", "ec": "none", "alpha": 0.7, "pad": 1})
    ax.plot(*scenario.leader["goal"], "*", ms=12, mfc="gold", mec="black", zorder=3)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("Trajectories (markers: pose and heading at the times shown)")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8, ncol=1 if n <= 5 else 2, framealpha=0.9)

    # Zoom: the last ZOOM_SECONDS of the run, with the formation at five times.
    if count:
        last = t >= t[-1] - ZOOM_SECONDS
        for i, p in enumerate(poses):
            zoom.plot(p[last, 0], p[last, 1], color=colors[i], lw=1.4, zorder=2)
        ticks = np.flatnonzero(last)
        for k in ticks[np.linspace(0, len(ticks) - 1, 5).round().astype(int)]:
            _draw_formation(zoom, poses, k, colors, size=11)
        recent = np.vstack([p[last, :2] for p in poses])
        (zx0, zx1), (zy0, zy1) = _padded_limits(recent, 0.12, 2.0, square=True)
        zoom.set_xlim(zx0, zx1)
        zoom.set_ylim(zy0, zy1)
        zoom.set_title(f"End of the run: t = {t[ticks[0]]:.1f} to {t[-1]:.1f} s")
    zoom.set_aspect("equal", adjustable="box")
    zoom.set_xlabel("x [m]")
    zoom.set_ylabel("y [m]")
    zoom.grid(alpha=0.3)

    # Close-ups of the formation at the snapshot times (the main panel's scale hides it).
    for col, k in enumerate(snaps):
        sub = fig.add_subplot(grid[1, col])
        _draw_formation(sub, poses, k, colors, size=10)
        (sx0, sx1), (sy0, sy1) = _padded_limits(np.array([p[k, :2] for p in poses]), 0.35, 2.0, square=True)
        sub.set_xlim(sx0, sx1)
        sub.set_ylim(sy0, sy1)
        sub.set_aspect("equal", adjustable="box")
        sub.set_title(f"formation at t = {t[k]:.1f} s", fontsize=9)
        sub.tick_params(labelsize=7)
        sub.set_xlabel("x [m]", fontsize=8)
        if col == 0:
            sub.set_ylabel("y [m]", fontsize=8)
        sub.grid(alpha=0.3)
    fig.suptitle(f"Formation ({scenario.name}, {n} robots; each follower Ri follows R(i-1))", y=0.95)
    return fig


def _transformation_figure(rec: Recording, scenario: Scenario) -> Any:
    """The first formation change: the formation before, during and after it, in the leader's
    frame (robots as triangles, each follower's reference slot as a ring), and every
    follower's true rho and phi against the reference over time."""
    import matplotlib.pyplot as plt

    n = scenario.n_robots
    poses = _poses(rec, n)
    count = len(poses[0])
    change = rec.messages[topics.FORMATION][0]
    k0, tc = change["tick"], scenario.tc
    span = round(change["transition"] / tc)
    snaps = [k for k in (max(k0 - 1, 0), k0 + span // 2, k0 + span, k0 + span + round(15.0 / tc)) if k < count]
    run = run_record(rec.messages, rec.scenario)
    references = desired_references(scenario, run)
    colors = _robot_colors(n)
    fig = plt.figure(figsize=(3.2 * max(len(snaps), 2), 8.0))
    grid = fig.add_gridspec(2, max(len(snaps), 1), height_ratios=[1.3, 1.0], hspace=0.35)
    for col, k in enumerate(snaps):
        ax = fig.add_subplot(grid[0, col])
        lead = poses[0][k]
        c, si = np.cos(-lead[2]), np.sin(-lead[2])
        local = [np.array([[c, -si], [si, c]]) @ (p[k, :2] - lead[:2]) for p in poses]
        # slots: robot i-1's true position minus the reference (rho_d, phi_d) seen from robot i
        for i in range(2, n + 1):
            rho_d, phi_d = references[i][k]
            sight = poses[i - 1][k, 2] + np.pi / 2 + phi_d - lead[2]
            slot = local[i - 2] - rho_d * np.array([np.cos(sight), np.sin(sight)])
            ax.plot(*slot, "o", ms=13, mfc="none", mec=colors[i - 1], mew=1.2, zorder=3)
        xy = np.array(local)
        ax.plot(*xy.T, color="0.35", lw=0.8, zorder=4)
        for i, p in enumerate(poses):
            ax.plot(*local[i], ls="none", marker=_heading_marker(p[k, 2] - lead[2]), ms=10, mfc=colors[i],
                    mec="black", mew=0.5, zorder=5)
        (x0, x1), (y0, y1) = _padded_limits(xy, 0.4, 2.0, square=True)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal", adjustable="box")
        phase = "before" if k < k0 else ("during" if k < k0 + span else "after")
        ax.set_title(f"{phase}: t = {k * tc:.1f} s", fontsize=9)
        ax.set_xlabel("along R1's heading [m]", fontsize=8)
        if col == 0:
            ax.set_ylabel("left of R1 [m]", fontsize=8)
        ax.grid(alpha=0.3)
    truth = {i: true_relative_states(rec.messages, i) for i in range(2, n + 1)}
    for col, (which, unit) in enumerate((("rho", "m"), ("phi", "rad"))):
        half = max(len(snaps) // 2, 1)
        ax = fig.add_subplot(grid[1, col * half:(col + 1) * half])
        for i in range(2, n + 1):
            m = min(len(truth[i]), len(references[i]))
            t = np.arange(m) * tc
            j = 0 if which == "rho" else 1
            value, ref = truth[i][:m, j], references[i][:m, j]  # angles wrapped to [-pi, pi)
            ax.plot(t, value, color=colors[i - 1], lw=1.0, label=f"R{i}")
            ax.plot(t, ref, color=colors[i - 1], lw=1.0, ls="--")
        for m in rec.messages[topics.FORMATION]:
            ax.axvline(m["t"], color="0.5", lw=0.8, ls=":")
            ax.axvspan(m["t"], m["t"] + m["transition"], color="0.9", zorder=0)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"{which} [{unit}]")
        ax.set_title(f"true {which} (solid) and its reference (dashed)", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
    separation = min_separation(poses, scenario.robot_radius)
    fig.suptitle(f"Formation transformation at t = {k0 * tc:.1f} s ({scenario.name}; rings: reference slots; "
                 f"closest two robots' discs {separation:.2f} m)", y=0.98, fontsize=10)
    return fig


# -- figures 5 and 6 -------------------------------------------------------------------------

def _estimation_errors(rec: Recording, scenario: Scenario, i: int, which: str
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, error, 1-sigma of the filter) of follower i for ``which`` = 'rho' or 'phi'."""
    truth = true_relative_states(rec.messages, i)
    est = [m for m in rec.messages.get(topics.estimate(i), []) if m["tick"] < len(truth)]
    ticks = np.array([m["tick"] for m in est], dtype=int)
    col = 0 if which == "rho" else 1
    value = np.array([m[which] for m in est])
    sigma = np.sqrt(np.array([m["covariance"][4 * col] for m in est]))
    error = value - truth[ticks, col] if len(ticks) else np.zeros(0)
    if which == "phi":
        error = wrap(error)
    return ticks * scenario.tc, np.asarray(error, dtype=float), sigma


def _estimation_error_figure(rec: Recording, scenario: Scenario, which: str) -> Any:
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    label, unit = ("bearing", "rad") if which == "phi" else ("distance", "m")
    symbol = r"\mathrm{wrap}(\hat\phi - \phi)" if which == "phi" else r"\hat\rho - \rho"
    followers = list(range(2, scenario.n_robots + 1))
    colors = _robot_colors(scenario.n_robots)
    title = f"{label.capitalize()} estimation error ({scenario.name})"

    if not followers:
        fig, ax = plt.subplots(figsize=(9, 3))
        ax.text(0.5, 0.5, "no followers in this run", ha="center", va="center", transform=ax.transAxes)
        ax.set_axis_off()
        ax.set_title(title)
        return fig

    if len(followers) <= SUBPLOT_LIMIT:
        fig, axes = plt.subplots(len(followers), 1, figsize=(9, 1.2 + 2.3 * len(followers)), sharex=True,
                                 squeeze=False)
        for ax, i in zip(axes[:, 0], followers, strict=True):
            t, err, sigma = _estimation_errors(rec, scenario, i, which)
            ax.fill_between(t, -2 * sigma, 2 * sigma, color=colors[i - 1], alpha=0.15, lw=0)
            ax.plot(t, err, color=colors[i - 1], lw=0.8)
            ax.axhline(0.0, color="black", lw=0.6)
            ax.set_ylabel(f"R{i}: ${symbol}$ [{unit}]", fontsize=9)
            ax.grid(alpha=0.3)
            _limit_to_errors(ax, err)
        axes[-1, 0].set_xlabel("time [s]")
        axes[0, 0].set_title(title, loc="left")
        proxies = [Patch(color="0.5", alpha=0.3, lw=0), Line2D([], [], color="0.3", lw=0.8)]
        axes[0, 0].legend(proxies, [r"$\pm 2\sigma$ (filter covariance)", "estimate - truth"],
                          loc="lower right", bbox_to_anchor=(1.0, 1.0), ncol=2, fontsize=8, frameon=False)
    else:
        fig, ax = plt.subplots(figsize=(10, 4.8))
        errors = []
        for i in followers:
            t, err, _ = _estimation_errors(rec, scenario, i, which)
            ax.plot(t, err, color=colors[i - 1], lw=0.6, label=f"R{i}")
            errors.append(err)
        ax.axhline(0.0, color="black", lw=0.6)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(f"${symbol}$ [{unit}]")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        _limit_to_errors(ax, np.concatenate(errors))
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, title="follower")
    return fig


def _limit_to_errors(ax: Any, err: np.ndarray) -> None:
    """Y limits from the errors alone (the 2-sigma band, wide at the start, is clipped)."""
    err = err[np.isfinite(err)]
    if not len(err):
        return
    lo, hi = min(float(err.min()), 0.0), max(float(err.max()), 0.0)
    pad = 0.08 * max(hi - lo, 1e-3)
    ax.set_ylim(lo - pad, hi + pad)
