"""The vectorised command half (batched_control.py) against the per-agent law
(FollowerAgent.command), and the batch's independence of grouping."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import PAPER

from flowform.agents import FollowerAgent
from flowform.batched_control import BatchedFormationControl
from flowform.follower_batch import FollowerBatch
from flowform.scenario import load_scenario, scenario_from_dict
from flowform_protocol.messages import Bearing, Command, Estimate
from flowform_protocol.nodes import WorldNode, output_frames

TOL = 1e-12


def scenario(followers: int, transient: bool = True, excitation: bool = True, implementation: str = "batched"):
    data = load_scenario(PAPER).with_overrides(followers=followers).to_dict()
    data["formation"]["transient"]["enabled"] = transient
    data["formation"]["excitation"]["enabled"] = excitation
    data["estimator"]["implementation"] = implementation
    return scenario_from_dict(data, "batched-control-test")


class RandomTicks:
    """Per-tick inputs of the command half for F followers: estimates that drift slowly (so
    the excitation starts: the line of sight stays still) or jump (so the transient turns
    round), random leader commands, obstacle points near some followers (some with
    velocities), lost ticks, setpoint changes and restarts."""

    def __init__(self, followers: int, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.f = followers
        self.x = np.column_stack([self.rng.uniform(0.3, 4.0, followers),
                                  self.rng.uniform(-np.pi, np.pi, (followers, 2))])
        self.jumpy = self.rng.random(followers) < 0.3

    def tick(self, k: int):
        rng, f = self.rng, self.f
        step = np.where(self.jumpy[:, None], 0.3, 0.002) * rng.normal(size=(f, 3))
        self.x = self.x + step
        self.x[:, 0] = np.abs(self.x[:, 0]) + 0.01
        self.x[:, 1:] = (self.x[:, 1:] + np.pi) % (2 * np.pi) - np.pi
        leader = rng.uniform([-0.3, -1.0], [1.5, 1.0], (f, 2))
        proximity = []
        for _ in range(f):
            if rng.random() < 0.2:
                m = rng.integers(1, 5)
                points = rng.uniform(-1.0, 1.5, (m, 2))
                proximity.append((points, None if rng.random() < 0.3 else rng.uniform(-1, 1, (m, 2))))
            else:
                proximity.append(None)
        present = rng.random(f) > 0.05
        changes = [(j, rng.uniform(0.5, 2.0), rng.uniform(-np.pi, np.pi)) for j in range(f) if rng.random() < 0.004]
        restarts = [j for j in range(f) if rng.random() < 0.004 and k > 0]
        return self.x.copy(), leader, proximity, present, changes, restarts


def _outputs_of_agent(out) -> tuple:
    return (out.v, out.omega, out.observability, np.nan if out.excitation is None else out.excitation,
            float(out.safety), *out.desired)


@pytest.mark.parametrize(("transient", "excitation"), [(True, True), (False, True), (True, False)])
def test_vectorised_law_equals_the_per_agent_law_on_random_inputs(transient, excitation):
    f, ticks = 10, 1000
    sc = scenario(f, transient=transient, excitation=excitation)
    reference = [FollowerAgent(sc, i) for i in range(2, f + 2)]
    agents = [FollowerAgent(sc, i) for i in range(2, f + 2)]
    batch = BatchedFormationControl(agents)
    inputs = RandomTicks(f, seed=3 if transient else 4)
    worst, seen = 0.0, {"excitation": 0, "safety": 0, "turn": 0, "lost": 0, "changes": 0, "restarts": 0}
    for k in range(ticks):
        x, leader, proximity, present, changes, restarts = inputs.tick(k)
        for j, d, b in changes:
            reference[j].set_setpoint(k, d, b)
            agents[j].set_setpoint(k, d, b)  # through the agent: its reference is the batch's row
            seen["changes"] += 1
        for j in restarts:
            reference[j].relink(k)
            batch.restart(j, k)
            seen["restarts"] += 1
        rows = np.flatnonzero(present)
        seen["lost"] += f - len(rows)
        got = batch.command(rows, x[rows], leader[rows], [proximity[j] for j in rows], k)
        for r, j in enumerate(rows):
            want = _outputs_of_agent(reference[j].command(x[j], np.eye(3), tuple(leader[j]), proximity[j], k))
            have = (got.v[r], got.omega[r], got.observability[r], got.excitation[r], float(got.safety[r]),
                    *got.desired[r])
            np.testing.assert_array_equal(np.isnan(want), np.isnan(have))
            worst = max(worst, float(np.nanmax(np.abs(np.subtract(want, have)))))
            seen["excitation"] += not np.isnan(want[3])
            seen["safety"] += bool(want[4])
            seen["turn"] += reference[j].smooth is not None and reference[j].smooth.mode == "turn"
    print(f"worst difference {worst:.1e}")
    assert worst <= TOL, worst
    # the inputs reached every part of the law
    assert (seen["excitation"] > 100) == excitation
    assert seen["safety"] > 100 and seen["lost"] > 100
    assert seen["changes"] > 5 and seen["restarts"] > 5
    assert seen["turn"] > 100 or not transient


def test_set_setpoint_reaches_the_batch():
    """A formation change on an agent of a batch moves that row's reference (and no other)."""
    sc = scenario(3)
    agents = [FollowerAgent(sc, i) for i in range(2, 5)]
    batch = BatchedFormationControl(agents)
    alone = FollowerAgent(sc, 3)
    agents[1].set_setpoint(100, 1.7, -2.0)
    alone.set_setpoint(100, 1.7, -2.0)
    x = np.tile([1.0, 0.5, 0.0], (3, 1))
    got = batch.command(np.arange(3), x, np.zeros((3, 2)), [None] * 3, tick=200).desired
    np.testing.assert_array_equal(got[1], alone.reference.at(200 * sc.tc)[:2])
    np.testing.assert_array_equal(got[0], FollowerAgent(sc, 2).reference.at(200 * sc.tc)[:2])
    assert not np.array_equal(got[0], got[1])


def _run_layout(sc, groups: list[list[int]], ticks: int, seed: int) -> dict[int, list[tuple]]:
    """Step the followers in batches ``groups`` (lists of follower slots 0..F-1) through
    ``ticks`` ticks of random inputs with lost ticks, setpoint changes and re-links."""
    f = sc.n_robots - 1
    agents = [FollowerAgent(sc, i) for i in range(2, f + 2)]
    batches = [(g, FollowerBatch([agents[j] for j in g], sc.estimator["implementation"])) for g in groups]
    inputs = RandomTicks(f, seed)
    rng = np.random.default_rng(seed + 1)
    out: dict[int, list[tuple]] = {j: [] for j in range(f)}
    for k in range(ticks):
        _, leader, proximity, present, changes, restarts = inputs.tick(k)
        measured = rng.uniform(-np.pi, np.pi, (f, 2))
        for j, d, b in changes:
            agents[j].set_setpoint(k, d, b)
        for j in restarts:
            agents[j].relink(k)
        for g, batch in batches:
            items = [((float(measured[j, 0]), float(measured[j, 1])), tuple(leader[j].tolist()), proximity[j])
                     if present[j] else None for j in g]
            res = batch.step_arrays(items, k)
            for r, slot in enumerate(res.rows):
                out[g[slot]].append((k, res.v[r], res.omega[r], *res.estimate[r], *res.covariance[r].ravel(),
                                     res.observability[r], res.excitation[r], res.safety[r], *res.desired[r]))
    return out


@pytest.mark.parametrize("implementation", ["batched", "filterpy"])
def test_outputs_do_not_depend_on_grouping(implementation):
    f = 9
    sc = scenario(f, implementation=implementation)
    layouts = {
        "one batch": [list(range(f))],
        "uneven groups": [[0, 1, 2], [3], list(range(4, f))],
        "one by one": [[j] for j in range(f)],
        "reversed": [list(range(f))[::-1]],
    }
    runs = {name: _run_layout(sc, groups, 250, seed=9) for name, groups in layouts.items()}
    base = runs["one batch"]
    assert sum(len(v) for v in base.values()) > 0.9 * f * 250
    for name, run in runs.items():
        for j in range(f):
            np.testing.assert_array_equal(np.array(run[j], dtype=float), np.array(base[j], dtype=float),
                                          err_msg=f"{name}, follower slot {j}")


def test_batch_with_filterpy_equals_agent_step_one_by_one():
    """FollowerBatch (filterpy filters, vectorised commands) against each agent's own step
    (filterpy, the per-agent law), re-links and formation changes included."""
    f, ticks = 5, 300
    sc = scenario(f, implementation="filterpy")
    reference = [FollowerAgent(sc, i) for i in range(2, f + 2)]
    agents = [FollowerAgent(sc, i) for i in range(2, f + 2)]
    batch = FollowerBatch(agents, "filterpy")
    inputs = RandomTicks(f, seed=12)
    rng = np.random.default_rng(13)
    worst = 0.0
    for k in range(ticks):
        _, leader, proximity, present, changes, restarts = inputs.tick(k)
        measured = rng.normal(0.0, 0.2, (f, 2)) + np.array([-2.3, 0.1])  # a leader ahead-left
        for j, d, b in changes:
            reference[j].set_setpoint(k, d, b)
            agents[j].set_setpoint(k, d, b)
        for j in restarts:
            reference[j].relink(k)
            agents[j].relink(k)
        items = [((float(measured[j, 0]), float(measured[j, 1])), tuple(leader[j].tolist()), proximity[j])
                 if present[j] else None for j in range(f)]
        got = batch.step(items, k)
        for j in range(f):
            if items[j] is None:
                assert got[j] is None
                continue
            want = reference[j].step(*items[j], tick=k)
            worst = max(worst, abs(want.v - got[j].v), abs(want.omega - got[j].omega),
                        float(np.max(np.abs(want.estimate - got[j].estimate))),
                        float(np.max(np.abs(want.covariance - got[j].covariance))))
            assert (want.excitation is None) == (got[j].excitation is None)
            assert want.safety == got[j].safety
    print(f"worst difference {worst:.1e}")
    assert worst <= TOL, worst


def test_vectorised_law_equals_the_per_agent_law_on_the_paper_scenario(monkeypatch):
    """The paper scenario with 10 robots for 10 s in process; every tick's command-half inputs
    of the batch are fed to per-agent laws, which must give the same commands."""
    from flowform_cli.runner import robot_nodes, step_tick

    sc = load_scenario(PAPER).with_overrides(followers=9, duration=10.0)
    calls = []
    original = BatchedFormationControl.command

    def spy(self, rows, x, leader, proximity, tick=None):
        result = original(self, rows, x, leader, proximity, tick)
        calls.append((np.array(rows), np.array(x), np.array(leader), list(proximity), tick, result))
        return result

    monkeypatch.setattr(BatchedFormationControl, "command", spy)
    world, robots = WorldNode(sc, "t"), robot_nodes(sc, "t")
    previous: dict = {}
    while not world.done:
        _, previous = step_tick(world, robots, previous)
    monkeypatch.undo()
    reference = {i: FollowerAgent(sc, i) for i in range(2, 11)}
    worst, excited = 0.0, 0
    for rows, x, leader, proximity, tick, result in calls:
        for r, j in enumerate(rows.tolist()):
            want = reference[j + 2].command(x[r], np.eye(3), tuple(leader[r]), proximity[r], tick)
            worst = max(worst, abs(want.v - result.v[r]), abs(want.omega - result.omega[r]),
                        abs(want.observability - result.observability[r]))
            assert (want.excitation is None) == bool(np.isnan(result.excitation[r]))
            excited += want.excitation is not None
    assert len(calls) == 1001
    print(f"worst difference {worst:.1e}")
    assert worst <= TOL, worst
    assert excited > 0


def test_output_frames_are_the_typed_messages():
    """The follower messages built from arrays are the typed messages' records, optional
    fields (safety, excitation) included."""
    from flowform.follower_batch import BatchOutput

    rng = np.random.default_rng(2)
    m = 4
    out = BatchOutput([0, 1, 2, 3], rng.normal(size=m), rng.normal(size=m), rng.normal(size=(m, 3)),
                      rng.normal(size=(m, 3, 3)), rng.random(m), np.array([True, False, False, True]),
                      np.array([np.nan, 0.1, np.nan, -0.2]), rng.normal(size=(m, 2)))
    frames = output_frames(out, [2, 5, 6, 9], "run", 7)
    for r, (robot, frame) in enumerate(zip([2, 5, 6, 9], frames, strict=True)):
        exc = None if np.isnan(out.excitation[r]) else float(out.excitation[r])
        assert frame == [Command(robot, "run", 7, float(out.v[r]), float(out.omega[r]),
                                 safety=True if out.safety[r] else None).record(),
                         Estimate(robot, "run", 7, *out.estimate[r].tolist(), out.covariance[r].ravel().tolist(),
                                  float(out.observability[r]), exc).record()]
        assert list(frame[0][1]) == [k for k in Command._FIELDS if k in frame[0][1]]  # field order


def test_bearings_after_a_relink_name_the_new_leader():
    sc = load_scenario(PAPER).with_overrides(followers=4)
    node = WorldNode(sc, "run")
    node.lose(3, "test")
    bearings = [(t, p) for t, p in node.start_tick() if t.endswith("/bearing")]
    measured = {i: (phi, alpha) for i, phi, alpha in WorldNode(sc, "run").world.measure()}
    assert [t for t, _ in bearings] == ["/robot/2/bearing", "/robot/4/bearing", "/robot/5/bearing"]
    assert bearings[1] == Bearing(4, "run", 0, bearings[1][1]["phi"], bearings[1][1]["alpha"], 2).record()
    assert bearings[0] == Bearing(2, "run", 0, *measured[2]).record()
    assert "leader" not in bearings[2][1]


@pytest.mark.parametrize("implementation", ["batched", "filterpy"])
def test_warming_a_batch_compiles_its_kernels_and_changes_nothing(implementation):
    """FollowerBatch.warm (run by a follower process before it says it is alive) steps a copy:
    the batch then gives the bits of one never warmed, and its own first ticks meet kernels
    already compiled for the types they pass (no compilation during the run)."""
    from flowform import control_kernel, ukf_kernel

    sc = scenario(6, implementation=implementation)
    warmed = FollowerBatch([FollowerAgent(sc, i) for i in range(2, 8)], implementation)
    cold = FollowerBatch([FollowerAgent(sc, i) for i in range(2, 8)], implementation)
    warmed.warm()
    kernels = [control_kernel.command_rows] + ([ukf_kernel.advance_all] if implementation == "batched" else [])
    compiled = [len(k.signatures) for k in kernels]
    assert all(compiled)
    inputs = RandomTicks(6, seed=11)
    for k in range(60):
        x, leader, proximity, present, _, _ = inputs.tick(k)
        rows = np.flatnonzero(present).tolist()
        measured = x[rows, 1:]
        outs = [b.step_rows(rows, measured, leader[rows], [proximity[j] for j in rows], k) for b in (warmed, cold)]
        for name in ("v", "omega", "estimate", "covariance", "excitation", "desired"):
            assert np.array_equal(getattr(outs[0], name), getattr(outs[1], name), equal_nan=True), (k, name)
    assert [len(k.signatures) for k in kernels] == compiled
