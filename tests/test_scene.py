"""The scene in Foxglove's schemas (protocol/scene.py), read back with the foxglove-schemas-protobuf
classes and the mcap Python reader (by its indexes): what Foxglove's 3D panel and Rerun's MCAP
import are given is the run that was recorded."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import ROOT
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.reader import make_reader

from flowform.scenario import load_scenario
from flowform_cli.runner import run_in_process
from flowform_protocol import packed, scene, topics
from flowform_protocol.recording import read_recording
from flowform_protocol.tables import true_relative_states


def _errors_class():
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for file in descriptor_pb2.FileDescriptorSet.FromString(packed.file_descriptor_set()).file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("flowform.Errors"))


CLASSES = {"foxglove.SceneUpdate": SceneUpdate, "foxglove.PointCloud": PointCloud,
           "foxglove.FrameTransforms": FrameTransforms, "foxglove.PosesInFrame": PosesInFrame,
           "flowform.Errors": _errors_class()}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("scene") / "paper.mcap"
    scenario = load_scenario(ROOT / "scenarios" / "paper.yaml").with_overrides(duration=1.5)
    run_in_process(scenario, out)
    messages: dict[str, list] = {}
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes  # read by its indexes
        for schema, channel, message in reader.iter_messages(topics=list(scene.SCENE_TOPICS)):
            assert channel.message_encoding == "protobuf" and schema.encoding == "protobuf"
            assert schema.name == scene.SCENE_TOPICS[channel.topic]
            messages.setdefault(channel.topic, []).append((message.log_time, CLASSES[schema.name].FromString(
                message.data)))
    return read_recording(out), messages


def test_the_robots_poses_frames_and_points_are_the_recorded_poses_every_tenth_of_a_second(recorded):
    rec, messages = recorded
    n, every = rec.n_robots, round(scene.PERIOD / rec.scenario["tc"])
    ticks = list(range(0, rec.ticks, every))
    for topic in ("/tf", "/scene/robots", "/scene/robot_points"):
        assert [t for t, _ in messages[topic]] == [k * round(rec.scenario["tc"] * 1e9) for k in ticks]
    for (_, poses), (_, tf), (_, cloud), k in zip(messages["/scene/robots"], messages["/tf"],
                                                  messages["/scene/robot_points"], ticks, strict=True):
        truth = np.array([[rec.messages[topics.pose(i)][k][c] for c in ("x", "y", "theta")] for i in range(1, n + 1)])
        assert poses.frame_id == "map" and len(poses.poses) == n
        xy = np.array([[p.position.x, p.position.y] for p in poses.poses])
        yaw = np.array([2 * np.arctan2(p.orientation.z, p.orientation.w) for p in poses.poses])
        assert np.array_equal(xy, truth[:, :2])
        assert np.allclose(np.angle(np.exp(1j * (yaw - truth[:, 2]))), 0.0, atol=1e-12)
        assert [t.child_frame_id for t in tf.transforms] == [f"robot{i}" for i in range(1, n + 1)]
        assert all(t.parent_frame_id == "map" for t in tf.transforms)
        assert np.array_equal([[t.translation.x, t.translation.y] for t in tf.transforms], truth[:, :2])
        points = np.frombuffer(cloud.data, dtype=[("xyz", "<f4", 3), ("rgba", "u1", 4)])
        assert cloud.point_stride == 16 and [f.name for f in cloud.fields][:3] == ["x", "y", "z"]
        assert np.array_equal(points["xyz"][:, :2], truth[:, :2].astype(np.float32))


def test_the_map_holds_every_obstacle_the_plan_the_field_and_a_disc_in_each_robots_frame(recorded):
    rec, messages = recorded
    (t0, update), = messages["/scene/map"]
    assert t0 == 0
    by_id = {e.id: e for e in update.entities}
    names = [o["name"] for o in rec.scenario["obstacles"]]
    assert {f"obstacle/{name}" for name in names} <= set(by_id)
    plan = np.array(rec.messages[topics.PLAN][0]["streamline"])
    line = by_id["plan"].lines[0]
    assert np.array_equal([[p.x, p.y] for p in line.points], plan)
    arrows = by_id["field"].arrows
    assert len(arrows) > 100
    for i in range(1, rec.n_robots + 1):
        robot = by_id[f"robot/{i}"]
        assert robot.frame_id == f"robot{i}" and robot.frame_locked and robot.cylinders[0].size.x == pytest.approx(
            2 * rec.scenario["robot"]["radius"])
    (_, cloud), = messages["/scene/map_points"]
    assert len(cloud.data) // cloud.point_stride > len(plan)


def test_the_errors_are_the_estimates_and_setpoints_against_the_true_relative_state(recorded):
    """/scene/errors (the paper's Figs. 5-6 and the formation errors, for any plot panel): the
    same numbers as the relative state computed from the recorded poses (protocol/tables.py)."""
    rec, messages = recorded
    every = round(scene.PERIOD / rec.scenario["tc"])
    followers = rec.scenario["formation"]["followers"]
    for (_, errors), k in zip(messages["/scene/errors"], range(0, rec.ticks, every), strict=True):
        assert list(errors.robot) == list(range(2, rec.n_robots + 1)) and list(errors.leader) == \
            list(range(1, rec.n_robots))
        for r, i in enumerate(errors.robot):
            rho, phi, _ = true_relative_states(rec.messages, i)[k]
            estimate = rec.messages[topics.estimate(i)][k]
            assert errors.rho[r] == rho and errors.phi[r] == phi
            assert errors.rho_error[r] == estimate["rho"] - rho
            assert errors.phi_error[r] == pytest.approx(np.angle(np.exp(1j * (estimate["phi"] - phi))), abs=1e-12)
            assert errors.distance_error[r] == rho - followers[i - 2]["distance"]


@pytest.mark.parametrize("robots", [[1, 2, 9, 10, 11, 99, 100, 101, 1000], list(range(1, 140))])
def test_frame_transforms_of_names_of_every_length_decode(robots):
    rng = np.random.default_rng(len(robots))
    xy, theta = rng.normal(size=(len(robots), 2)), rng.uniform(-np.pi, np.pi, len(robots))
    data = scene.frame_transforms(123_456_789_000, [scene.robot_frame(i) for i in robots], xy, theta)
    got = FrameTransforms.FromString(data).transforms
    assert [t.child_frame_id for t in got] == [f"robot{i}" for i in robots]
    assert all(t.timestamp.seconds == 123 and t.timestamp.nanos == 456_789_000 for t in got)
    assert np.array_equal([[t.translation.x, t.translation.y] for t in got], xy)
    assert np.allclose([2 * np.arctan2(t.rotation.z, t.rotation.w) for t in got], theta, atol=1e-12)


def _panels(node) -> list[str]:
    return [node] if isinstance(node, str) else _panels(node["first"]) + _panels(node["second"])


def test_the_foxglove_layout_plots_fields_the_paper_recording_has():
    """docs/foxglove-layout.json (map, Figs. 5-6, formation errors, commands) names only topics
    and fields of a paper recording, each index a robot it holds."""
    import json

    from mcap_protobuf.decoder import DecoderFactory

    layout = json.loads((ROOT / "docs" / "foxglove-layout.json").read_text())
    assert sorted(_panels(layout["layout"])) == sorted(layout["configById"])
    first: dict = {}
    with open(ROOT / "recordings" / "paper-5s.mcap", "rb") as f:
        for _, channel, _, decoded in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=[topics.COMMANDS, "/scene/errors"]):
            first.setdefault(channel.topic, decoded)
    paths = [p["value"] for c in layout["configById"].values() for p in c.get("paths", [])]
    assert len(paths) == 14
    for path in paths:
        topic, _, rest = path.partition(".")
        field, index = rest.rstrip("]").split("[")
        assert int(index) < len(getattr(first[topic], field)), path
    (map_panel,) = [c for name, c in layout["configById"].items() if name.startswith("3D!")]
    assert set(map_panel["topics"]) <= set(scene.SCENE_TOPICS) and map_panel["followTf"] == scene.MAP
