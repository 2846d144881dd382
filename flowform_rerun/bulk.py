"""A recording (or a window of a live run) as columns: poses, bodies, series and events are
sent with ``send_columns``, a call per entity, instead of a row per message."""

from __future__ import annotations

from collections import defaultdict
from typing import TYPE_CHECKING, Any

import numpy as np

from flowform.conventions import wrap
from flowform.kinematics import relative_state
from flowform_protocol import topics
from flowform_protocol.recording import Recording
from flowform_protocol.tables import obstacle_offsets, pose_table
from flowform_rerun.formation import formation_columns
from flowform_rerun.layout import DECORATE_EVERY, LEVELS, TRAIL_POINTS
from flowform_rerun.scene import time_columns
from flowform_rerun.ticks import RerunLogger, body_outline, event_text

if TYPE_CHECKING:
    import rerun as rr


class _Columns:
    """send_columns with the two timelines, counting rows per entity."""

    def __init__(self, rr: Any, rec: rr.RecordingStream, tick_ns: int) -> None:
        self.rr, self.rec, self.tick_ns = rr, rec, tick_ns
        self.rows: dict[str, int] = {}

    def send(self, path: str, ticks: np.ndarray, columns: Any) -> None:
        if len(ticks) == 0:
            return
        self.rec.send_columns(path, indexes=time_columns(self.rr, ticks, self.tick_ns), columns=columns)
        self.rows[path] = self.rows.get(path, 0) + len(ticks)


def send_bulk(logger: RerunLogger, recording: Recording, rec: rr.RecordingStream) -> dict[str, int]:
    """Poses, bodies, series and events of a recording (or of a window of a live run: any
    object with ``messages``) as columns."""
    rr = logger.rr
    cols = _Columns(rr, rec, logger.tick_ns)
    n = logger.n
    horizon = 1 + max((m["tick"] for msgs in recording.messages.values() for m in msgs), default=-1)
    by_tick = np.full((n + 1, max(horizon, 0), 3), np.nan)
    for i in range(1, n + 1):
        ticks, poses = pose_table(recording.messages, i)
        by_tick[i, ticks] = poses
        cols.send(f"map/robots/{i}/pose", ticks, rr.Points2D.columns(positions=poses[:, :2]))
        bodies = body_outline(poses[:, 0], poses[:, 1], poses[:, 2], logger.radius)
        cols.send(f"map/robots/{i}/body", ticks, rr.LineStrips2D.columns(strips=bodies))

        cmd = recording.messages.get(topics.cmd(i), [])
        ticks = np.array([m["tick"] for m in cmd], dtype=np.int64)
        cols.send(f"series/{i}/cmd/v", ticks, rr.Scalars.columns(scalars=[m["v"] for m in cmd]))
        cols.send(f"series/{i}/cmd/omega", ticks, rr.Scalars.columns(scalars=[m["omega"] for m in cmd]))
        flow = [(m["tick"], m["flow_speed"]) for m in cmd if "flow_speed" in m]
        if flow:
            ft, fv = zip(*flow, strict=True)
            cols.send(f"series/{i}/flow_speed", np.array(ft), rr.Scalars.columns(scalars=list(fv)))

    est_by_tick: dict[int, dict[str, np.ndarray]] = {}
    for i, spec in logger.specs.items():
        lead, foll = by_tick[i - 1], by_tick[i]
        valid = np.flatnonzero(~np.isnan(lead[:, 0]) & ~np.isnan(foll[:, 0]))
        rho = np.full(len(lead), np.nan)
        phi = np.full(len(lead), np.nan)
        rho[valid], phi[valid], _ = relative_state(lead[valid], foll[valid])
        cols.send(f"series/{i}/formation/rho", valid, rr.Scalars.columns(scalars=rho[valid] - spec.distance))
        cols.send(f"series/{i}/formation/phi", valid,
                  rr.Scalars.columns(scalars=np.asarray(wrap(phi[valid] - spec.bearing), dtype=float)))

        est = recording.messages.get(topics.estimate(i), [])
        et = np.array([m["tick"] for m in est], dtype=np.int64)
        e_rho = np.array([m["rho"] for m in est], dtype=float)
        e_phi = np.array([m["phi"] for m in est], dtype=float)
        cov = np.array([m["covariance"] for m in est], dtype=float).reshape(-1, 9)
        table = {"rho": np.full(len(lead), np.nan), "phi": np.full(len(lead), np.nan),
                 "cov": np.full((len(lead), 9), np.nan)}
        inside = et < len(lead)
        table["rho"][et[inside]], table["phi"][et[inside]], table["cov"][et[inside]] = \
            e_rho[inside], e_phi[inside], cov[inside]
        est_by_tick[i] = table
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
        cols.send(f"series/{i}/excitation", et, rr.Scalars.columns(scalars=[m.get("excitation", 0.0) for m in est]))

    # trails: at each decorated tick, the robot's last TRAIL_POINTS decorated positions (the
    # logger keeps the tail of each trail, for the next window of a live run)
    for i in range(1, n + 1):
        at = np.flatnonzero(~np.isnan(by_tick[i, :, 0]))
        at = at[at % logger.decorate_every == 0]
        if len(at) == 0:
            continue
        before = np.array(logger._trail[i], dtype=float).reshape(-1, 2)
        points = np.vstack([before, by_tick[i, at, :2]])
        ends = len(before) + np.arange(1, len(at) + 1)
        strips = [points[max(0, e - TRAIL_POINTS):e] for e in ends]
        cols.send(f"map/robots/{i}/trail", at, rr.LineStrips2D.columns(strips=strips))
        logger._trail[i] = [tuple(p) for p in points[-TRAIL_POINTS:]]

    # the formation view, on decorated ticks where the leader's pose is known
    dec = np.flatnonzero(~np.isnan(by_tick[1, :, 0]))
    dec = dec[dec % logger.decorate_every == 0]
    for path, (ticks, columns) in formation_columns(
            rr, logger.scenario, dec, {i: by_tick[i, dec] for i in range(1, n + 1)},
            {i: {k: v[dec] for k, v in t.items()} for i, t in est_by_tick.items()}).items():
        cols.send(path, ticks, columns)

    for k, offsets in obstacle_offsets(recording.messages, logger.scenario.data).items():
        ticks = np.array([m["tick"] for m in recording.messages.get(topics.topic("obstacle_pose", k), [])],
                         dtype=np.int64)
        cols.send(logger.obstacle_paths[k], ticks,
                  rr.Transform3D.columns(translation=np.column_stack([offsets, np.zeros(len(offsets))])))

    events = recording.messages.get(topics.EVENTS, [])
    cols.send("events", np.array([e["tick"] for e in events], dtype=np.int64),
              rr.TextLog.columns(text=[event_text(e) for e in events],
                                 level=[LEVELS.get(e["level"], "INFO") for e in events]))
    logger.entities.update(cols.rows)
    return cols.rows


def _messages_by_tick(recording: Recording) -> dict[int, list[tuple[str, dict]]]:
    out: dict[int, list[tuple[str, dict]]] = defaultdict(list)
    for topic, msgs in recording.messages.items():
        for m in msgs:
            out[m["tick"]].append((topic, m))
    return out


def convert(recording: Recording, rec: rr.RecordingStream, *, bulk: bool = True,
            decorate_every: int = DECORATE_EVERY, report: str | None = None) -> dict[str, Any]:
    """Log a recording into ``rec`` (``report``: text for the ``info`` document); return
    counts: ``pose_samples`` per robot (one per recorded pose message), ``rows`` per temporal
    entity, ``entities`` (every path logged), ``ticks``, ``decorated_ticks``.
    ``bulk=False`` logs row by row as a live bridge would."""
    logger = RerunLogger(rec, decorate_every=decorate_every, bulk=bulk)
    plans = recording.messages.get(topics.PLAN, [])
    logger.log_static(recording.scenario, plans[0] if plans else None, report=report)
    rows: dict[str, int] = {}
    if bulk:
        rows.update(send_bulk(logger, recording, rec))
    else:
        ticks = _messages_by_tick(recording)
        for tick in sorted(ticks):
            logger.log_tick(tick, ticks[tick])
    for i in range(1, logger.n + 1):
        logger.log_path(i, pose_table(recording.messages, i)[1][:, :2])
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


