"""Runs and recordings in the Rerun viewer: one layout for ``flowform view`` and the live view.

rerun-sdk is optional (``pip install 'flowform[viewer]'``, rerun-sdk 0.41); it is imported
inside the functions (:func:`import_rerun`), so everything else works without it.

* ``layout``  the default blueprint, colours, decoration rates;
* ``scene``   :class:`~flowform_rerun.scene.SceneLogger`, the static scene (obstacles, fits,
  panels, field, plan, goal, styles, the ``info`` document);
* ``ticks``   :class:`~flowform_rerun.ticks.RerunLogger`, per-tick logging on top of the scene;
* ``formation`` the formation view's geometry (leader frame, estimate ellipses) as columns;
* ``bulk``    a whole recording (or a window of a live run) as columns: ``convert``, ``send_bulk``;
* ``session`` the streams and their sinks: ``save_rrd``, ``open_viewer`` (spawn or serve),
  ``open_live``, ``screenshot`` (a headless viewer renders the layout to a PNG), and the
  checks made before a viewer is started.

Errors for the user are :class:`ViewerError`: one line, bad input (the CLI exits 2, a
service fails with it).

Timelines: ``tick`` (sequence) and ``sim_time`` (duration tick * tc, exactly the MCAP log time:
the recording's integer nanoseconds).  Static data has no time.

Entity tree (``<i>`` robot index 1..n, followers 2..n; ``<name>`` obstacle name, escaped)
    map                               static Transform3D scale (1, -1, 1): the viewer's 2D
                                      views draw +y downwards, this flips the map to y up
    map/obstacles/<name>/outline      true outline (closed polygon or open polyline)
    map/obstacles/<name>/name         the member names, just above each outline (the map's labels)
    map/obstacles/<name>/fit          least-squares circle, arc or segment (label on hover)
    map/obstacles/<name>/panels       inflated panel boundary, one strip per panel (label on hover)
    map/obstacles/<name>/vortices     lumped vortex points (1/4 panel), label = strength
    map/obstacles/<name>/collocation  collocation points (3/4 panel)
    map/field                         flow direction on a coarse grid (arrows, colour =
                                      speed), masked inside panel boundaries
    map/plan                          the leader's planned streamline (/leader/plan)
    map/start, map/goal, map/goal/name, map/goal/capture, map/source, map/sink
    map/robots/<i>/pose               Points2D per recorded pose (one sample per message; a
                                      marker of fixed screen size, label R<i> on hover)
    map/robots/<i>/body               oriented triangle per recorded pose (true size)
    map/robots/<i>/trail              the last TRAIL_POINTS decorated positions
    map/robots/<i>/path               whole recorded path (static, faint; logged once, when
                                      the whole run is known: at the end of a live run)
    formation                         static Transform3D scale (1, -1, 1), as map
    formation/...                     the formation view in the leader's frame (formation.py):
      robots/<i>/disc, robots/<i>/heading, robots/<i>/label   disc (true radius), heading, name
      slot/<i>                        ring of the robot's radius at follower i's slot
                                      p_{i-1} - rho_d (cos l, sin l), l = theta_i + pi/2 + phi_d
      bearing/<i>                     line follower i -> its leader i-1 (true positions)
      estimate/<i>                    where follower i's UKF puts its leader:
                                      p_i + rho_hat (cos(theta_i + pi/2 + phi_hat), sin(...))
      estimate/<i>/ellipse            its 2-sigma covariance ellipse
    series/<i>/bearing_error          wrap(phi_hat - phi), rad      (paper Fig. 5)
    series/<i>/bearing_2sigma         +-2 sigma of phi_hat (filter covariance), rad
    series/<i>/distance_error         rho_hat - rho, m              (paper Fig. 6)
    series/<i>/distance_2sigma        +-2 sigma of rho_hat, m
    series/<i>/formation/rho          rho - rho_d (true state), m
    series/<i>/formation/phi          wrap(phi - phi_d) (true state), rad
    series/<i>/observability          line-of-sight rate on the estimate, rad/s
    series/<i>/excitation             the bearing excitation's offset, rad (0 while it rests)
    series/<i>/cmd/v, series/<i>/cmd/omega   commands of every robot (m/s, rad/s)
    series/1/flow_speed               |V| of the field at the leader, m/s
    events                            TextLog of /events (level, "kind (source): message")
    info                              TextDocument: run, scenario, formation, report

The trails and the formation view are logged every ``decorate_every`` ticks (default 10 =
0.1 s of sim time at tc = 0.01 s); poses, bodies, series and events for every message; all
but the trails in bulk with ``send_columns``.  Every static row is logged once.  A new kind
of message finds its place as a series under ``series/<i>/...`` (styled in scene.py, listed
in layout.py), a line of the ``events`` log, or an entity of the map or the formation view.
"""

from __future__ import annotations

from typing import Any

NOT_INSTALLED = "rerun-sdk is not installed: pip install 'flowform[viewer]'"


class ViewerError(ValueError):
    """The viewer cannot do what was asked (missing SDK, no display, busy port, unwritable file)."""


def import_rerun() -> Any:
    """``rerun``, or :class:`ViewerError` with the install hint."""
    try:
        import rerun
        import rerun.blueprint
    except ImportError:
        raise ViewerError(NOT_INSTALLED) from None
    return rerun
