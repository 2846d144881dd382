"""Per-tick logging: robot poses and bodies, the map's decorations (trail, bearing, slot,
estimate) and, in live mode, the series and events of each tick."""

from __future__ import annotations

import math
from collections import defaultdict
from typing import TYPE_CHECKING, Any

import numpy as np

from flowform.conventions import wrap
from flowform.kinematics import relative_state
from flowform_protocol import topics
from flowform_rerun.formation import formation_columns
from flowform_rerun.layout import DECORATE_EVERY, LEVELS, TRAIL_POINTS
from flowform_rerun.scene import SceneLogger

if TYPE_CHECKING:
    import rerun as rr


def body_outline(x: np.ndarray, y: np.ndarray, theta: np.ndarray, radius: float) -> np.ndarray:
    """(K, 4, 2) closed triangles pointing along theta, sized by the robot radius."""
    local = radius * np.array([[1.8, 0.0], [-1.0, 0.9], [-1.0, -0.9], [1.8, 0.0]])
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    px = x[:, None] + c * local[:, 0] - s * local[:, 1]
    py = y[:, None] + s * local[:, 0] + c * local[:, 1]
    return np.stack([px, py], axis=-1)


def event_text(ev: dict[str, Any]) -> str:
    """An /events message as one line of the ``events`` log."""
    return f"{ev['kind']} ({ev.get('source', '?')}): {ev['message']}"


class RerunLogger(SceneLogger):
    """Logs a run into a :class:`rerun.RecordingStream`, message by message.

    Call :meth:`log_static` once (scenario, and the plan if known), then :meth:`log_tick`
    for every tick with that tick's ``(topic, payload)`` messages in any order.

    ``bulk=False`` (row by row): :meth:`log_tick` logs everything: poses, bodies, series,
    events, trails and the formation view.  ``bulk=True``: it logs only a plan that comes
    late, and the caller sends the rest as columns (:func:`~flowform_rerun.bulk.send_bulk`,
    a whole recording or a window of a live run); both give the same data.  Trails and the
    formation view are logged on ticks that are multiples of ``decorate_every``.
    """

    def __init__(self, rec: rr.RecordingStream, *, decorate_every: int = DECORATE_EVERY,
                 bulk: bool = False) -> None:
        super().__init__(rec, decorate_every=decorate_every)
        self.bulk = bulk
        self._trail: dict[int, list[tuple[float, float]]] = defaultdict(list)

    def _set_time(self, tick: int) -> None:
        self.rec.set_time("tick", sequence=tick)
        self.rec.set_time("sim_time", duration=np.timedelta64(tick * self.tick_ns, "ns"))

    def decorates(self, tick: int) -> bool:
        """Whether trails and the formation view are drawn at this tick."""
        return tick % self.decorate_every == 0

    # -- per tick --------------------------------------------------------------------------
    def log_tick(self, tick: int, messages: list[tuple[str, dict[str, Any]]]) -> None:
        """One tick's messages (``bulk=False``): poses, bodies, series, events and, every
        ``decorate_every`` ticks, trails and the formation view; ``bulk=True``: a late plan only."""
        if self.scenario is None:
            raise RuntimeError("RerunLogger.log_static must be called before log_tick")
        rr = self.rr
        poses: dict[int, np.ndarray] = {}
        estimates: dict[int, dict[str, Any]] = {}
        cmds: dict[int, dict[str, Any]] = {}
        events: list[dict[str, Any]] = []
        obstacles: dict[int, dict[str, Any]] = {}
        for topic, payload in messages:
            kind = topics.kind_of(topic)
            if kind == "obstacle_pose":
                obstacles[topics.robot_of(topic)] = payload
            elif kind == "pose":
                poses[topics.robot_of(topic)] = np.array([payload["x"], payload["y"], payload["theta"]])
            elif kind == "estimate":
                estimates[topics.robot_of(topic)] = payload
            elif kind == "cmd":
                cmds[topics.robot_of(topic)] = payload
            elif kind == "event":
                events.append(payload)
            elif kind == "plan":
                self.log_plan(payload)
        if self.bulk:
            return
        self._set_time(tick)
        self._log_series_tick(poses, estimates, cmds, events)
        for k, payload in obstacles.items():
            ref = self.obstacle_references[k]
            self._log(self.obstacle_paths[k], rr.Transform3D(
                translation=[payload["x"] - ref[0], payload["y"] - ref[1], 0.0]))
        if not self.decorates(tick):
            return
        for i in sorted(poses):
            trail = self._trail[i]
            trail.append((float(poses[i][0]), float(poses[i][1])))
            del trail[:-TRAIL_POINTS]
            self._log(f"map/robots/{i}/trail", rr.LineStrips2D.from_fields(strips=[np.array(trail)]))
        if 1 in poses:
            nan = np.full(3, np.nan)
            table = {i: {"rho": np.array([float(e["rho"])]), "phi": np.array([float(e["phi"])]),
                         "cov": np.array([e["covariance"]], dtype=float)} for i, e in estimates.items()}
            for path, (ticks, columns) in formation_columns(
                    rr, self.scenario, np.array([tick]), {i: poses.get(i, nan)[None, :] for i in range(1, self.n + 1)},
                    table).items():
                self._send(path, ticks, columns)

    def _log_series_tick(self, poses: dict[int, np.ndarray], estimates: dict[int, dict[str, Any]],
                         cmds: dict[int, dict[str, Any]], events: list[dict[str, Any]]) -> None:
        """Live mode: the rows :func:`send_bulk` sends as columns, for one tick."""
        rr = self.rr
        for i in sorted(poses):
            p = poses[i]
            self._log(f"map/robots/{i}/pose", rr.Points2D.from_fields(positions=[p[:2]]))
            body = body_outline(p[0:1], p[1:2], p[2:3], self.radius)[0]
            self._log(f"map/robots/{i}/body", rr.LineStrips2D.from_fields(strips=[body]))
        for i in sorted(cmds):
            self._log(f"series/{i}/cmd/v", rr.Scalars(cmds[i]["v"]))
            self._log(f"series/{i}/cmd/omega", rr.Scalars(cmds[i]["omega"]))
            if "flow_speed" in cmds[i]:
                self._log(f"series/{i}/flow_speed", rr.Scalars(cmds[i]["flow_speed"]))
        for i, spec in self.specs.items():
            if i in poses and i - 1 in poses:
                rho, phi, _ = relative_state(poses[i - 1][None, :], poses[i][None, :])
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
                self._log(f"series/{i}/excitation", rr.Scalars(est.get("excitation", 0.0)))
        for ev in events:
            self._log("events", rr.TextLog(event_text(ev), level=LEVELS.get(ev["level"], "INFO")))
