"""The in-process runner end to end, and the paper reproduction."""

from __future__ import annotations

import filecmp

import numpy as np
import pytest
from conftest import PAPER, paper_scenario

from flowform.navigation import Status
from flowform.scenario import load_scenario
from flowform_cli.runner import run_in_process
from flowform_protocol import codec, topics
from flowform_protocol.recording import read_recording
from flowform_protocol.tables import recording_metrics, true_relative_states

# Bounds we reach on the paper scenario as shipped (README "Results"): formation errors of the
# true state after the 20 s transient.  The bearing excitation (on in paper.yaml) weaves phi_d
# by up to 0.25 rad on purpose, which costs 0.12-0.14 rad rms on seeds 1-7; without it the
# paper's method holds 0.012-0.022 rad.
RMS_DISTANCE_BOUND = 0.2  # m   (desired distance 0.9 m)
RMS_BEARING_BOUND = 0.18  # rad


@pytest.mark.slow
def test_paper_scenario_reaches_the_goal_in_formation(paper_run):
    result, path = paper_run
    assert result.outcome.status == Status.ARRIVED
    rec = read_recording(path)
    assert not rec.truncated
    m = recording_metrics(rec.scenario, rec.messages)
    assert m["goal_reached"] and m["time_to_goal"] == pytest.approx(result.outcome.tick * 0.01)
    assert m["collisions"] == 0 and m["min_clearance"] > 0.0
    assert set(m["followers"]) == {"2", "3"}
    for fm in m["followers"].values():
        assert fm["rms_distance_error"] < RMS_DISTANCE_BOUND
        assert fm["rms_bearing_error"] < RMS_BEARING_BOUND
        assert 0.0 <= fm["unobservable_fraction"] <= 1.0
    # the geometry the paper's numbers mean: R1 45 deg front-left of R2, R2 straight ahead of R3
    late = slice(-1000, None)
    s2, s3 = true_relative_states(rec.messages, 2)[late], true_relative_states(rec.messages, 3)[late]
    assert np.median(s2[:, 1]) == pytest.approx(-np.pi / 4, abs=0.1)
    assert np.median(s3[:, 1]) == pytest.approx(-np.pi / 2, abs=0.1)


@pytest.mark.slow
def test_same_seed_gives_an_identical_recording(paper_run, tmp_path):
    _, first = paper_run
    second = tmp_path / "again.mcap"
    run_in_process(load_scenario(PAPER), second)
    assert filecmp.cmp(first, second, shallow=False)


def test_another_seed_gives_other_noise(tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    run_in_process(paper_scenario(duration=1.0), a)
    run_in_process(paper_scenario(duration=1.0, seed=8), b)
    bear_a = read_recording(a).messages[topics.bearing(2)]
    bear_b = read_recording(b).messages[topics.bearing(2)]
    assert bear_a[5]["phi"] != bear_b[5]["phi"]


@pytest.mark.slow
def test_ten_robot_cascade_completes_without_collisions(tmp_path):
    scenario = load_scenario(PAPER).with_overrides(followers=9)
    result = run_in_process(scenario, tmp_path / "ten.mcap")
    assert result.outcome.status == Status.ARRIVED
    rec = read_recording(tmp_path / "ten.mcap")
    m = recording_metrics(rec.scenario, rec.messages)
    assert m["collisions"] == 0 and m["min_clearance"] > 0.0
    assert len(m["followers"]) == 9
    for fm in m["followers"].values():
        assert fm["rms_distance_error"] < 0.5


def test_every_message_matches_its_schema(tmp_path):
    path = tmp_path / "short.mcap"
    run_in_process(paper_scenario(duration=2.0), path)
    rec = read_recording(path)
    assert rec.ticks == 201
    for topic, payloads in rec.messages.items():
        kind = topics.kind_of(topic)
        for payload in payloads:
            codec.validate(kind, payload)
            assert payload["run_id"] == "paper-7"
    # one message per robot and tick on every robot channel, ticks in order
    for i in (1, 2, 3):
        assert [m["tick"] for m in rec.messages[topics.pose(i)]] == list(range(201))
    assert [e["kind"] for e in rec.messages[topics.EVENTS]] == ["start", "timeout"]
    assert rec.scenario == paper_scenario(duration=2.0).to_dict()


def test_follower_override_adds_robots_with_their_channels(tmp_path):
    path = tmp_path / "five.mcap"
    scenario = paper_scenario(duration=0.5).with_overrides(followers=4)
    run_in_process(scenario, path)
    rec = read_recording(path)
    assert rec.n_robots == 5
    assert len(rec.messages[topics.estimate(5)]) == rec.ticks


def test_adding_followers_leaves_the_first_ones_unchanged(tmp_path):
    """Each follower's noise has its own stream: R2 and R3 are the same in a 5-robot run."""
    small, big = tmp_path / "3.mcap", tmp_path / "5.mcap"
    run_in_process(paper_scenario(duration=3.0), small)
    run_in_process(paper_scenario(duration=3.0).with_overrides(followers=4), big)
    a, b = read_recording(small).messages, read_recording(big).messages
    for i in (1, 2, 3):
        for topic in (topics.pose(i), topics.cmd(i)) + ((topics.bearing(i), topics.estimate(i)) if i > 1 else ()):
            assert a[topic] == b[topic], topic
