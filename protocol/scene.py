"""The scene: a run drawn in Foxglove's own schemas, so that tools that know them draw it.

A recording (and the live Foxglove server, services/foxglove_live.py) carries, beside the
flowform messages and derived from them alone (the scenario, the leader's plan, the poses):

==========================  ============================  =====================================
topic                       schema                        what, when
==========================  ============================  =====================================
``/scene/map``              ``foxglove.SceneUpdate``      tick 0: obstacles' true outlines,
                                                          fitted circles or arcs, panels,
                                                          the planned streamline, flow arrows,
                                                          goal and capture circle, start; each
                                                          robot's disc and name in its frame
``/scene/map_points``       ``foxglove.PointCloud``       tick 0: the same lines as points
``/tf``                     ``foxglove.FrameTransforms``  10 Hz: ``map`` -> ``robot<i>``, and
                                                          ``map`` -> ``obstacle<k>`` (moving)
``/scene/robots``           ``foxglove.PosesInFrame``     10 Hz: every robot's pose in ``map``
``/scene/robot_points``     ``foxglove.PointCloud``       10 Hz: every robot's position and
                                                          colour
==========================  ============================  =====================================

Foxglove's and Lichtblick's 3D panel draws the SceneUpdate, the frames and the poses (the
layout in docs/ gives the point clouds a decay time: the trails).  Rerun 0.41's MCAP import
decodes all five and draws the point clouds (``Points3D``); it turns the transforms into
``Transform3D`` and the poses into ``InstancePoses3D``, and keeps the SceneUpdate as a decoded
struct it does not draw (protocol/README.md, Open data).

The 10 Hz messages are written against the wire format (fixed-size records filled from numpy
arrays: protocol/packed.py) so that they cost well under a microsecond per robot at n = 1000;
the static ones with the ``foxglove-schemas-protobuf`` classes.  Everything here is a function
of what is recorded, with the portable math (flowform/fpmath.py), so the bytes are the same on
any machine.
"""

from __future__ import annotations

import functools
import itertools
from typing import Any

import numpy as np

from flowform import fpmath as fm
from flowform_protocol import codec, packed

MAP = "map"
SCENE_TOPICS = {"/scene/map": "foxglove.SceneUpdate", "/scene/map_points": "foxglove.PointCloud",
                "/tf": "foxglove.FrameTransforms", "/scene/robots": "foxglove.PosesInFrame",
                "/scene/robot_points": "foxglove.PointCloud", "/scene/errors": "flowform.Errors"}
#: Sim time between two robot updates of the scene, s.
PERIOD = 0.1
FIELD_GRID = 28  # flow arrows along the longer side of the map
CIRCLE_SEGMENTS = 96
PLAN, TEXT = (241, 196, 15), (230, 230, 230)

# the robots' colours, here and in the Rerun view (flowform_rerun/layout.py): tab10, as the figures
PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
           (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]


def robot_frame(i: int) -> str:
    return f"robot{i}"


def obstacle_frame(k: int) -> str:
    return f"obstacle{k}"


def robot_color(i: int, n: int) -> tuple[int, int, int]:
    """Colour of robot i (1-based) of n: tab10 for up to 10 robots, else a hue ramp."""
    if n <= len(PALETTE):
        return PALETTE[(i - 1) % len(PALETTE)]
    import colorsys

    r, g, b = colorsys.hsv_to_rgb(0.75 * (i - 1) / max(n - 1, 1), 0.75, 0.85)
    return round(255 * r), round(255 * g), round(255 * b)


@functools.cache
def _pb2() -> dict[str, Any]:
    """The foxglove-schemas-protobuf modules used here, by message name (imported on first use)."""
    import importlib

    names = ["ArrowPrimitive", "Color", "CylinderPrimitive", "FrameTransforms", "LinePrimitive", "PackedElementField",
             "Point3", "PointCloud", "Pose", "PosesInFrame", "Quaternion", "SceneEntity", "SceneUpdate",
             "TextPrimitive", "Vector3"]
    return {name: importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2") for name in names}


@functools.cache
def schema_data(name: str) -> bytes:
    """The FileDescriptorSet of Foxglove schema ``name`` (``foxglove.SceneUpdate``) and every
    file it depends on, dependencies first."""
    from google.protobuf import descriptor_pb2

    modules = _pb2()
    message = getattr(modules[name.removeprefix("foxglove.")], name.removeprefix("foxglove."))
    out = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(file: Any) -> None:
        if file.name in seen:
            return
        seen.add(file.name)
        for dependency in file.dependencies:
            add(dependency)
        file.CopyToProto(out.file.add())

    add(message.DESCRIPTOR.file)
    return out.SerializeToString(deterministic=True)


# -- the wire, for the 10 Hz messages ----------------------------------------------------------

def _timestamp(number: int, ns: int) -> bytes:
    """A google.protobuf.Timestamp field of ``ns`` nanoseconds."""
    seconds, nanos = divmod(ns, 1_000_000_000)
    body = (packed.tag(1, 0) + packed.varint(seconds) if seconds else b"") + \
        (packed.tag(2, 0) + packed.varint(nanos) if nanos else b"")
    return packed.length_delimited(number, body)


def _doubles_block(values: np.ndarray, prefix: bytes) -> np.ndarray:
    """(m, len(prefix) + 9k) bytes: ``prefix``, then for each of the k columns of ``values`` a
    fixed64 field (numbers 1..k, as Vector3's x, y, z and Quaternion's x, y, z, w)."""
    m, k = values.shape
    out = np.zeros((m, len(prefix) + 9 * k), dtype=np.uint8)
    out[:, :len(prefix)] = np.frombuffer(prefix, dtype=np.uint8)
    doubles = np.ascontiguousarray(values, dtype="<f8").view(np.uint8).reshape(m, k, 8)
    for j in range(k):
        at = len(prefix) + 9 * j
        out[:, at] = (j + 1) << 3 | 1
        out[:, at + 1:at + 9] = doubles[:, j]
    return out


def _pose_block(xy: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """(m, 67) bytes: each row a foxglove.Pose (position x, y, 0; orientation a yaw), without
    its own tag and length."""
    m = len(theta)
    half = 0.5 * theta
    position = _doubles_block(np.column_stack([xy, np.zeros(m)]), packed.tag(1, 2) + bytes([27]))
    quaternion = np.column_stack([np.zeros((m, 2)), fm.sin(half), fm.cos(half)])
    orientation = _doubles_block(quaternion, packed.tag(2, 2) + bytes([36]))
    return np.hstack([position, orientation])


def poses_in_frame(ns: int, xy: np.ndarray, theta: np.ndarray) -> bytes:
    """A foxglove.PosesInFrame of every robot's pose, in ``map``."""
    poses = _pose_block(xy, theta)
    head = np.zeros((len(theta), 2), dtype=np.uint8)
    head[:, 0], head[:, 1] = packed.tag(3, 2)[0], 67
    return b"".join([_timestamp(1, ns), packed.length_delimited(2, MAP.encode()), np.hstack([head, poses]).tobytes()])


def frame_transforms(ns: int, children: list[str], xy: np.ndarray, theta: np.ndarray) -> bytes:
    """A foxglove.FrameTransforms: ``map`` -> each child at (xy, theta)."""
    pose = _pose_block(xy, theta)  # a Pose's position and orientation are a transform's 4 and 5
    pose[:, 0], pose[:, 29] = packed.tag(4, 2)[0], packed.tag(5, 2)[0]  # (position: 2 + 27 bytes)
    common = _timestamp(1, ns) + packed.length_delimited(2, MAP.encode())
    out = []
    start = 0
    while start < len(children):  # runs of children of one name length: fixed-size records
        size = len(children[start])
        stop = start
        while stop < len(children) and len(children[stop]) == size:
            stop += 1
        names = np.frombuffer("".join(children[start:stop]).encode(), dtype=np.uint8).reshape(stop - start, size)
        head = common + packed.tag(3, 2) + packed.varint(size)
        body = len(head) + size + pose.shape[1]
        prefix = packed.tag(1, 2) + packed.varint(body) + head
        block = np.zeros((stop - start, len(prefix) + size + pose.shape[1]), dtype=np.uint8)
        block[:, :len(prefix)] = np.frombuffer(prefix, dtype=np.uint8)
        block[:, len(prefix):len(prefix) + size] = names
        block[:, len(prefix) + size:] = pose[start:stop]
        out.append(block.tobytes())
        start = stop
    return b"".join(out)


_FLOAT32, _UINT8 = 7, 1


@functools.cache
def _cloud_fields(color: bool) -> bytes:
    names = [("x", 0, _FLOAT32), ("y", 4, _FLOAT32), ("z", 8, _FLOAT32)]
    if color:
        names += [("red", 12, _UINT8), ("green", 13, _UINT8), ("blue", 14, _UINT8), ("alpha", 15, _UINT8)]
    out = []
    for name, offset, kind in names:
        body = packed.length_delimited(1, name.encode())
        body += (packed.tag(2, 5) + offset.to_bytes(4, "little") if offset else b"")  # (fixed32)
        body += packed.tag(3, 0) + packed.varint(kind)
        out.append(packed.length_delimited(5, body))
    return b"".join(out)


def point_cloud(ns: int, xy: np.ndarray, rgba: np.ndarray) -> bytes:
    """A foxglove.PointCloud of points ``xy`` (z = 0) with colours ``rgba`` ((m, 4) uint8), in
    ``map``: float32 x, y, z and uint8 red, green, blue, alpha, 16 bytes a point."""
    m = len(xy)
    points = np.zeros(m, dtype=[("xyz", "<f4", 3), ("rgba", "u1", 4)])
    points["xyz"][:, :2] = xy
    points["rgba"] = rgba
    return b"".join([_timestamp(1, ns), packed.length_delimited(2, MAP.encode()), packed.tag(4, 5),
                     (16).to_bytes(4, "little"), _cloud_fields(True), packed.length_delimited(6, points.tobytes())])


# -- the static scene ------------------------------------------------------------------------

def _rgba(color: tuple[int, int, int], alpha: float = 1.0) -> Any:
    return _pb2()["Color"].Color(r=color[0] / 255, g=color[1] / 255, b=color[2] / 255, a=alpha)


def _line(points: np.ndarray, color: tuple[int, int, int], thickness: float, alpha: float = 1.0,
          offset: np.ndarray | None = None) -> Any:
    pb = _pb2()
    pts = points - (0.0 if offset is None else offset)
    return pb["LinePrimitive"].LinePrimitive(
        type=pb["LinePrimitive"].LinePrimitive.LINE_STRIP, thickness=thickness, scale_invariant=True,
        points=[pb["Point3"].Point3(x=float(x), y=float(y), z=0.0) for x, y in pts], color=_rgba(color, alpha))


def _dense(points: np.ndarray, step: float = 0.25) -> np.ndarray:
    """A polyline with points at most ``step`` m apart (a point cloud that reads as its line)."""
    out = [points[:1]]
    for a, b in itertools.pairwise(points):
        count = max(1, int(np.ceil(float(fm.hypot(*(b - a))) / step)))
        out.append(a + (b - a) * (np.arange(1, count + 1) / count)[:, None])
    return np.vstack(out)


def _circle(center: np.ndarray, radius: float) -> np.ndarray:
    angles = np.linspace(0.0, 2.0 * np.pi, CIRCLE_SEGMENTS + 1)
    return np.column_stack([center[0] + radius * fm.cos(angles), center[1] + radius * fm.sin(angles)])


def static_scene(scenario_dict: dict[str, Any], plan: dict[str, Any] | None) -> tuple[bytes, bytes]:
    """(the tick-0 foxglove.SceneUpdate, the foxglove.PointCloud of its lines) of a run."""
    from flowform.navigation import build_field
    from flowform.scenario import scenario_from_dict

    pb = _pb2()
    scenario = scenario_from_dict(scenario_dict, "<recording>")
    obstacles = scenario.obstacles()
    moving = {k: m.origin for k, m in scenario.motions().items()}
    streamline = np.array(plan["streamline"], dtype=float).reshape(-1, 2) if plan else np.zeros((0, 2))
    entities, cloud = [], []
    Entity = pb["SceneEntity"].SceneEntity

    def entity(frame: str, name: str, **primitives: Any) -> None:
        entities.append(Entity(frame_id=frame, id=name, **primitives))

    # colours that read on the dark backgrounds of Foxglove's 3D panel and of Rerun
    outline, fit, panel_a, panel_b = (170, 170, 170), (52, 152, 219), (231, 76, 60), (241, 148, 138)
    for ob in obstacles:
        k = ob.members[0] if ob.members else -1
        frame, origin = (obstacle_frame(k), moving[k]) if k in moving else (MAP, None)
        parts = [np.vstack([p.points, p.points[:1]]) if p.closed else p.points for p in ob.parts]
        lines = [_line(p, outline, 2.0, offset=origin) for p in parts]
        lines.append(_line(ob.fit_polyline(CIRCLE_SEGMENTS), fit, 1.0, offset=origin))
        nodes = ob.boundary
        lines += [_line(nodes[j:j + 2], panel_a if j % 2 == 0 else panel_b, 1.5, offset=origin)
                  for j in range(len(nodes) - 1)]
        entity(frame, f"obstacle/{ob.name}", lines=lines,
               texts=[pb["TextPrimitive"].TextPrimitive(
                   pose=pb["Pose"].Pose(position=pb["Vector3"].Vector3(
                       x=float(np.mean(parts[0][:, 0]) - (origin[0] if origin is not None else 0.0)),
                       y=float(parts[0][:, 1].max() - (origin[1] if origin is not None else 0.0)))),
                   billboard=True, font_size=14.0, scale_invariant=True, text=ob.name, color=_rgba(TEXT))])
        if k not in moving:
            cloud += [(_dense(p), outline) for p in parts] + [(ob.fit_polyline(CIRCLE_SEGMENTS), fit),
                                                               (_dense(nodes), panel_a)]
    if len(streamline) > 1:
        entity(MAP, "plan", lines=[_line(streamline, PLAN, 1.5)])
        cloud.append((streamline, PLAN))
    if scenario.data["leader"].get("planner", "panel") == "panel" and plan and plan.get("strengths"):
        entity(MAP, "field", arrows=_arrows(scenario, build_field(scenario, obstacles), obstacles, streamline))
    lead = scenario.leader
    goal = np.array(lead["goal"], dtype=float)
    capture = _circle(goal, lead["capture_radius"])
    entity(MAP, "goal", lines=[_line(capture, (190, 140, 0), 2.0)])
    cloud.append((capture, (190, 140, 0)))
    n, radius = scenario.n_robots, scenario.robot_radius
    for i in range(1, n + 1):
        color = robot_color(i, n)
        entity(robot_frame(i), f"robot/{i}", frame_locked=True,
               cylinders=[pb["CylinderPrimitive"].CylinderPrimitive(
                   size=pb["Vector3"].Vector3(x=2 * radius, y=2 * radius, z=0.05), bottom_scale=1.0, top_scale=1.0,
                   color=_rgba(color, 0.8))],
               arrows=[pb["ArrowPrimitive"].ArrowPrimitive(
                   shaft_length=radius, shaft_diameter=0.2 * radius, head_length=0.6 * radius,
                   head_diameter=0.5 * radius, color=_rgba(color))],
               texts=[pb["TextPrimitive"].TextPrimitive(
                   pose=pb["Pose"].Pose(position=pb["Vector3"].Vector3(x=0.0, y=2 * radius)), billboard=True,
                   font_size=12.0, scale_invariant=True, text=f"R{i}", color=_rgba(TEXT))])
    update = pb["SceneUpdate"].SceneUpdate(entities=entities).SerializeToString(deterministic=True)
    xy = np.vstack([pts for pts, _ in cloud]) if cloud else np.zeros((0, 2))
    rgba = np.vstack([np.tile([*color, 255], (len(pts), 1)) for pts, color in cloud]).astype(np.uint8) if cloud \
        else np.zeros((0, 4), dtype=np.uint8)
    return update, point_cloud(0, xy, rgba)


def map_extent(scenario: Any, plan: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) corners of the map: start, goal, flow elements, boundaries, plan, padded."""
    pts = [scenario.start_poses()[:, :2], np.array([scenario.leader["goal"]]),
           np.array([scenario.flow["source"]["position"], scenario.flow["sink"]["position"]])]
    pts += [ob.boundary for ob in scenario.obstacles()]
    if plan is not None:
        pts.append(plan)
    allp = np.vstack([p for p in pts if len(p)])
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    pad = 0.08 * np.maximum(hi - lo, 1.0)
    return lo - pad, hi + pad


def field_samples(scenario: Any, field: Any, obstacles: list, plan: np.ndarray | None,
                  grid: int) -> tuple[np.ndarray, np.ndarray, float]:
    """(points, velocities, spacing) of the flow on a ``grid``-wide lattice over the map,
    outside every boundary: where the map's arrows go (here and in the Rerun view)."""
    from flowform.geometry import inside_polygon

    lo, hi = map_extent(scenario, plan)
    step = float(max(hi - lo)) / grid
    gx, gy = np.meshgrid(np.arange(lo[0] + 0.5 * step, hi[0], step), np.arange(lo[1] + 0.5 * step, hi[1], step))
    points = np.column_stack([gx.ravel(), gy.ravel()])
    keep = np.ones(len(points), dtype=bool)
    for ob in obstacles:
        keep &= ~inside_polygon(points, ob.boundary[:-1])
    points = points[keep]
    return points, field.velocity(points), step


def _arrows(scenario: Any, field: Any, obstacles: list, streamline: np.ndarray) -> list[Any]:
    """Flow arrows on a grid over the map, outside the bodies; darker where faster."""
    pb = _pb2()
    grid, velocity, step = field_samples(scenario, field, obstacles, streamline if len(streamline) else None,
                                         FIELD_GRID)
    speed = fm.hypot(velocity[:, 0], velocity[:, 1])
    heading = fm.arctan2(velocity[:, 1], velocity[:, 0])
    ref = 2.0 * float(scenario.leader["max_speed"])
    out = []
    for (x, y), s, h in zip(grid, speed, heading, strict=True):
        t = min(float(s) / ref, 1.0)
        color = tuple(round(a + t * (b - a)) for a, b in zip((190, 210, 230), (30, 70, 140), strict=True))
        half = 0.5 * float(h)
        out.append(pb["ArrowPrimitive"].ArrowPrimitive(
            pose=pb["Pose"].Pose(position=pb["Vector3"].Vector3(x=float(x) - 0.35 * step, y=float(y)),
                                 orientation=pb["Quaternion"].Quaternion(z=float(fm.sin(half)), w=float(fm.cos(half)))),
            shaft_length=0.5 * step, shaft_diameter=0.06 * step, head_length=0.2 * step, head_diameter=0.15 * step,
            color=_rgba(color)))
    return out


class SceneWriter:
    """Writes the scene's channels of a recording (mcap Writer ``writer``) tick by tick, from
    the packed poses and the plan the recording holds: registered after the flowform channels."""

    def __init__(self, writer: Any, scenario_dict: dict[str, Any], tick_ns: int) -> None:
        self.writer = writer
        self.scenario = scenario_dict
        self.tick_ns = tick_ns
        self.n = 1 + len(scenario_dict["formation"]["followers"])
        self.every = max(1, round(PERIOD / scenario_dict["tc"]))
        schemas = {name: writer.register_schema(name, packed.ENCODING, packed.file_descriptor_set()
                                                if name.startswith("flowform.") else schema_data(name))
                   for name in dict.fromkeys(SCENE_TOPICS.values())}
        self.channels = {topic: writer.register_channel(topic, packed.ENCODING, schemas[name])
                         for topic, name in SCENE_TOPICS.items()}
        self.children = [robot_frame(i) for i in range(1, self.n + 1)]
        colors = np.array([[*robot_color(i, self.n), 255] for i in range(1, self.n + 1)], dtype=np.uint8)
        self.colors = colors
        self.started = False
        self.run_id = ""
        # each follower's setpoint (rho_d, phi_d): the scenario's, then the /formation messages'
        self.setpoints = {k + 2: (f["distance"], f["bearing"]) for k, f in enumerate(scenario_dict["formation"]
                                                                                   ["followers"])}

    def write(self, tick: int, poses: bytes | None, plan: list[bytes] | None, obstacles: bytes | None,
              bearings: bytes | None = None, estimates: bytes | None = None,
              formation: list[bytes] | None = None) -> None:
        """Tick ``tick``'s scene messages: the static scene at its first tick, the robots' (and
        moving obstacles') frames and poses, and the followers' errors, every PERIOD."""
        for data in formation or ():
            for entry in codec.decode(data)["followers"]:
                self.setpoints[entry["robot"]] = (entry["distance"], entry["bearing"])
        ns = tick * self.tick_ns
        add = self.writer.add_message
        if not self.started:
            self.started = True
            plan_payload = codec.decode(plan[0]) if plan else None
            update, cloud = static_scene(self.scenario, plan_payload)
            add(self.channels["/scene/map"], ns, update, ns, tick)
            add(self.channels["/scene/map_points"], ns, cloud, ns, tick)
        if poses is None or tick % self.every:
            return
        table = packed.decode_table(poses, "pose", range(1, self.n + 1))
        xy = np.column_stack([table.column("x"), table.column("y")])
        theta = np.asarray(table.column("theta"))
        children = [robot_frame(i) for i in table.robots]
        colors = self.colors[np.asarray(table.robots, dtype=np.intp) - 1]
        transforms = frame_transforms(ns, children, xy, theta)
        if obstacles is not None:  # a moving obstacle's frame: its reference point, not turning
            moving = packed.decode_table(obstacles, "obstacle_pose", range(len(self.scenario["obstacles"])))
            at = np.column_stack([moving.column("x"), moving.column("y")])
            transforms += frame_transforms(ns, [obstacle_frame(k) for k in moving.robots], at, np.zeros(len(at)))
        add(self.channels["/tf"], ns, transforms, ns, tick)
        add(self.channels["/scene/robots"], ns, poses_in_frame(ns, xy, theta), ns, tick)
        add(self.channels["/scene/robot_points"], ns, point_cloud(ns, xy, colors), ns, tick)
        if bearings is not None and estimates is not None:
            errors = self._errors(table, bearings, estimates)
            if errors is not None:
                add(self.channels["/scene/errors"], ns, packed.encode_errors(table.common["run_id"], tick, errors),
                    ns, tick)

    def _errors(self, poses: Any, bearings: bytes, estimates: bytes) -> dict[str, np.ndarray] | None:
        """Per follower with an estimate and a bearing this tick: its leader, true (rho, phi), the
        estimation errors and the formation errors (flowform.Errors's fields)."""
        from flowform.conventions import wrap
        from flowform.kinematics import relative_state

        every = range(1, self.n + 1)
        seen = packed.decode_table(bearings, "bearing", every)
        est = packed.decode_table(estimates, "estimate", every)
        row_of_pose = {robot: r for r, robot in enumerate(poses.robots)}
        row_of_est = {robot: r for r, robot in enumerate(est.robots)}
        relinked = seen.flags("leader") if any(name == "leader" for name, _ in seen.fields) else {}
        robots, leaders = [], []
        for r, robot in enumerate(seen.robots):
            leader = relinked.get(r, robot - 1)
            if robot in row_of_est and robot in row_of_pose and leader in row_of_pose:
                robots.append(robot)
                leaders.append(leader)
        if not robots:
            return None
        pose = np.column_stack([poses.column("x"), poses.column("y"), poses.column("theta")])
        follower = pose[[row_of_pose[i] for i in robots]]
        leader = pose[[row_of_pose[j] for j in leaders]]
        rho, phi, _ = relative_state(leader, follower)
        rows = [row_of_est[i] for i in robots]
        rho_hat, phi_hat = np.asarray(est.column("rho"))[rows], np.asarray(est.column("phi"))[rows]
        desired = np.array([self.setpoints.get(i, (np.nan, np.nan)) for i in robots], dtype=float)
        return {"robot": np.array(robots), "leader": np.array(leaders), "rho": rho, "phi": phi,
                "rho_error": rho_hat - rho, "phi_error": wrap(phi_hat - phi),
                "distance_error": rho - desired[:, 0], "bearing_error": wrap(phi - desired[:, 1])}
