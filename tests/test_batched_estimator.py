"""The batched UKF (batched_estimator.py) against filterpy's, and its independence of grouping."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest
from conftest import paper_scenario

from flowform.batched_estimator import BatchedEstimator, cholesky3, merwe_weights
from flowform.conventions import wrap
from flowform.estimator import RelativeStateEstimator
from flowform.kinematics import relative_state, step_pose
from flowform.scenario import DEFAULTS, ScenarioError, scenario_from_dict

PARAMS = dict(DEFAULTS["estimator"])
TC = 0.01


def angle_gap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a - b| with the angle columns (1, 2) compared on the circle."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    d[..., 1:] = (d[..., 1:] + np.pi) % (2 * np.pi) - np.pi
    return np.abs(d)


class RandomPairs:
    """F leader-follower pairs driven by random inputs that change every 50 ticks (turning
    hard, so bearings cross +-pi), measured with the paper's noise."""

    def __init__(self, followers: int, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.leaders = np.column_stack([self.rng.uniform(-3, 3, (followers, 2)), self.rng.uniform(-3, 3, followers)])
        self.followers = np.column_stack([self.rng.uniform(-3, 3, (followers, 2)),
                                          self.rng.uniform(-3, 3, followers)])
        self.u_l = np.zeros((followers, 2))
        self.u_f = np.zeros((followers, 2))

    def measure(self) -> np.ndarray:
        noise = self.rng.normal(0.0, np.sqrt(PARAMS["bearing_noise_var"]), (len(self.u_l), 2))
        out = []
        for (lead, foll), n in zip(zip(self.leaders, self.followers, strict=True), noise, strict=True):
            _, phi, alpha = relative_state(lead, foll)
            out.append((wrap(phi + n[0]), wrap(alpha + n[1])))
        return np.array(out)

    def advance(self, tick: int) -> tuple[np.ndarray, np.ndarray]:
        """Pick (every 50 ticks) and apply the inputs of this tick; returns them."""
        if tick % 50 == 0:
            self.u_l = self.rng.uniform([0.0, -1.5], [1.5, 1.5], self.u_l.shape)
            self.u_f = self.rng.uniform([0.0, -1.5], [1.5, 1.5], self.u_f.shape)
        self.leaders = np.array([step_pose(p, v, w, TC) for p, (v, w) in zip(self.leaders, self.u_l, strict=True)])
        self.followers = np.array([step_pose(p, v, w, TC) for p, (v, w) in zip(self.followers, self.u_f, strict=True)])
        return self.u_l.copy(), self.u_f.copy()


def test_cholesky3_is_numpys():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(50, 3, 3))
    m = a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(3)
    np.testing.assert_allclose(cholesky3(m), np.linalg.cholesky(m), rtol=0, atol=1e-12)
    with pytest.raises(np.linalg.LinAlgError):
        cholesky3(-m[:2])


@pytest.mark.slow
def test_batched_equals_filterpy_for_10000_ticks_of_random_inputs_with_a_restart():
    followers, ticks = 2, 10_000
    pairs = RandomPairs(followers, seed=4)
    y = pairs.measure()
    guesses = [1.5, 4.0]
    reference = [RelativeStateEstimator(TC, y[j], guesses[j], PARAMS) for j in range(followers)]
    batch = BatchedEstimator(TC, PARAMS, followers)
    for j in range(followers):
        batch.start(j, y[j], guesses[j])
    worst_x = worst_p = 0.0
    crossings = 0
    for k in range(1, ticks):
        u_l, u_f = pairs.advance(k - 1)
        y = pairs.measure()
        if k == ticks // 2:  # follower 0 changes leader: both filters restart from this measurement
            reference[0] = RelativeStateEstimator(TC, y[0], 2.0, PARAMS)
            batch.start(0, y[0], 2.0)
            batch.step(np.array([1]), u_l[1:], u_f[1:], y[1:])
            reference[1].predict(tuple(u_l[1]), tuple(u_f[1]))
            reference[1].update(tuple(y[1]))
        else:
            previous = batch.x[:, 1].copy()
            batch.step(np.arange(followers), u_l, u_f, y)
            crossings += int(np.sum(np.abs(batch.x[:, 1] - previous) > np.pi))
            for j in range(followers):
                reference[j].predict(tuple(u_l[j]), tuple(u_f[j]))
                reference[j].update(tuple(y[j]))
        want_x = np.array([r.x for r in reference])
        want_p = np.array([r.P for r in reference])
        worst_x = max(worst_x, float(angle_gap(batch.x, want_x).max()))
        worst_p = max(worst_p, float(np.abs(batch.P - want_p).max()))
    assert worst_x <= 1e-9 and worst_p <= 1e-9, (worst_x, worst_p)
    assert crossings > 10  # the estimated bearings did cross +-pi: the wrapped arithmetic was exercised


@pytest.mark.slow
def test_batched_equals_filterpy_on_10000_ticks_of_the_paper_scenario(tmp_path):
    """The paper scenario run with filterpy; the batched filter fed the same recorded inputs
    (bearing of k, the leader's and the follower's own commands of k-1) agrees with every
    recorded estimate and covariance."""
    from flowform_cli.runner import run_in_process
    from flowform_protocol import topics
    from flowform_protocol.recording import read_recording

    data = paper_scenario(duration=100.0).to_dict()
    data["estimator"]["implementation"] = "filterpy"
    scenario = scenario_from_dict(data, "paper-filterpy")
    out = tmp_path / "paper.mcap"
    run_in_process(scenario, out)
    recording = read_recording(out)
    followers = list(range(2, recording.n_robots + 1))
    ticks = recording.ticks
    assert ticks >= 10_000
    msgs = recording.messages

    def series(topic: str, *fields: str) -> np.ndarray:
        return np.array([[m[f] for f in fields] for m in msgs[topic]])

    bearings = np.stack([series(topics.bearing(i), "phi", "alpha") for i in followers], axis=1)
    commands = {i: series(topics.cmd(i), "v", "omega") for i in range(1, recording.n_robots + 1)}
    est_x = np.stack([series(topics.estimate(i), "rho", "phi", "alpha") for i in followers], axis=1)
    est_p = np.stack([np.array([m["covariance"] for m in msgs[topics.estimate(i)]]) for i in followers],
                     axis=1).reshape(ticks, len(followers), 3, 3)
    batch = BatchedEstimator(scenario.tc, scenario.estimator, len(followers))
    for j, i in enumerate(followers):
        batch.start(j, bearings[0, j], scenario.followers[i - 2].initial_distance)
    rows = np.arange(len(followers))
    worst_x = worst_p = 0.0
    for k in range(1, ticks):
        u_l = np.array([commands[i - 1][k - 1] for i in followers])
        u_f = np.array([commands[i][k - 1] for i in followers])
        batch.step(rows, u_l, u_f, bearings[k])
        worst_x = max(worst_x, float(angle_gap(batch.x, est_x[k]).max()))
        worst_p = max(worst_p, float(np.abs(batch.P - est_p[k]).max()))
    assert worst_x <= 1e-9 and worst_p <= 1e-9, (worst_x, worst_p)


def test_results_do_not_depend_on_grouping_or_order():
    """30 filters in one batch, in three uneven groups, one by one, and in reverse order:
    the same bits."""
    followers, ticks = 30, 150
    pairs = RandomPairs(followers, seed=9)
    y0 = pairs.measure()
    layouts = {"one batch": [list(range(followers))],
               "groups": [list(range(0, 7)), list(range(7, 19)), list(range(19, 30))],
               "one by one": [[j] for j in range(followers)],
               "reversed": [list(range(followers))[::-1]]}
    batches = {name: [BatchedEstimator(TC, PARAMS, len(g)) for g in groups] for name, groups in layouts.items()}
    for name, groups in layouts.items():
        for batch, group in zip(batches[name], groups, strict=True):
            for slot, j in enumerate(group):
                batch.start(slot, y0[j], 1.0 + 0.1 * j)
    for k in range(1, ticks):
        u_l, u_f = pairs.advance(k - 1)
        y = pairs.measure()
        for name, groups in layouts.items():
            for batch, group in zip(batches[name], groups, strict=True):
                batch.step(np.arange(len(group)), u_l[group], u_f[group], y[group])

    def gathered(name: str) -> tuple[np.ndarray, np.ndarray]:
        x, p = np.empty((followers, 3)), np.empty((followers, 3, 3))
        for batch, group in zip(batches[name], layouts[name], strict=True):
            x[group], p[group] = batch.x, batch.P
        return x, p

    want_x, want_p = gathered("one batch")
    for name in layouts:
        x, p = gathered(name)
        assert np.array_equal(x, want_x) and np.array_equal(p, want_p), name


def test_a_step_of_many_filters_at_once_is_each_ones_bit_for_bit():
    """advance() over 30 000 states at once gives each one's bits as stepping it alone: sizes
    far beyond any group's leave no mark on the arithmetic (no size-dependent reduction or
    SIMD path)."""
    rng = np.random.default_rng(4)
    m = 30_000
    x = np.column_stack([rng.uniform(0.2, 5.0, m), rng.uniform(-np.pi, np.pi, m), rng.uniform(-np.pi, np.pi, m)])
    root = rng.normal(0.0, 0.3, (m, 3, 3))
    cov = root @ root.transpose(0, 2, 1) + 1e-3 * np.eye(3)
    lead, own = rng.uniform([0.0, -1.5], [1.5, 1.5], (m, 2)), rng.uniform([0.0, -1.5], [1.5, 1.5], (m, 2))
    measured = wrap(x[:, 1:] + rng.normal(0.0, 0.05, (m, 2)))
    filters = BatchedEstimator(TC, PARAMS, 1)
    x_all, p_all = filters.advance(x, cov, lead, own, measured)
    for r in rng.choice(m, 300, replace=False).tolist():
        x_one, p_one = filters.advance(x[r:r + 1], cov[r:r + 1], lead[r:r + 1], own[r:r + 1], measured[r:r + 1])
        assert np.array_equal(x_one[0].view(np.int64), x_all[r].view(np.int64)), r
        assert np.array_equal(p_one[0].view(np.int64), p_all[r].view(np.int64)), r
    chunks = [filters.advance(*(a[i:i + 4097] for a in (x, cov, lead, own, measured))) for i in range(0, m, 4097)]
    assert np.array_equal(np.concatenate([c[0] for c in chunks]), x_all)
    assert np.array_equal(np.concatenate([c[1] for c in chunks]), p_all)


def test_stepping_some_slots_leaves_the_others_untouched():
    pairs = RandomPairs(3, seed=2)
    batch = BatchedEstimator(TC, PARAMS, 3)
    for j, y in enumerate(pairs.measure()):
        batch.start(j, y, 2.0)
    before = batch.x.copy(), batch.P.copy()
    u_l, u_f = pairs.advance(0)
    batch.step(np.array([0, 2]), u_l[[0, 2]], u_f[[0, 2]], pairs.measure()[[0, 2]])
    assert np.array_equal(batch.x[1], before[0][1]) and np.array_equal(batch.P[1], before[1][1])
    assert not np.array_equal(batch.P[0], before[1][0])


def test_estimator_implementation_is_validated():
    data = paper_scenario().to_dict()
    assert data["estimator"]["implementation"] == "batched"
    data["estimator"]["implementation"] = "kalman"
    with pytest.raises(ScenarioError,
                       match=r"estimator\.implementation: expected one of filterpy, batched, got 'kalman'"):
        scenario_from_dict(data, "bad")
    data["estimator"]["implementation"] = 3
    with pytest.raises(ScenarioError, match=r"estimator\.implementation: expected one of filterpy, batched, got "):
        scenario_from_dict(data, "bad")


@pytest.mark.parametrize(("alpha", "beta", "kappa"),
                         [(0.5, 2.0, 0.0), (1e-3, 2.0, 0.0), (1.0, 0.0, 3.0), (0.3, 1.5, -1.0)])
def test_the_sigma_point_weights_are_filterpys_bit_for_bit(alpha, beta, kappa):
    """merwe_weights (so that the batched filter needs no filterpy) equals filterpy's
    MerweScaledSigmaPoints weights exactly."""
    from filterpy.kalman import MerweScaledSigmaPoints

    points = MerweScaledSigmaPoints(3, alpha=alpha, beta=beta, kappa=kappa)
    wm, wc = merwe_weights(3, alpha, beta, kappa)
    assert np.array_equal(wm, points.Wm) and np.array_equal(wc, points.Wc)


def test_the_command_line_starts_without_importing_filterpy_or_numba():
    """filterpy (with scipy.stats) takes about a second to import, numba (with LLVM) a fifth
    of one and 140 MB: a process imports them only when it runs a filterpy filter or a batch."""
    import subprocess
    import sys

    code = ("import sys, flowform_cli.main, flowform_services.world, flowform_services.follower; "
            "from flowform.follower_batch import FollowerBatch; print('filterpy' in sys.modules, "
            "'numba' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() \
        == "False False"
    data = paper_scenario().to_dict()
    data["estimator"]["implementation"] = "filterpy"
    scenario = scenario_from_dict(data, "filterpy")
    assert RelativeStateEstimator(scenario.tc, (0.1, 0.2), 1.0, scenario.estimator).x[0] == 1.0


def test_the_kernels_cache_is_keyed_by_every_core_source(tmp_path):
    """numba checks a cached kernel against its own file only; compiled.cache_dir names the
    cache after all of the core's sources, so that editing a function compiled into a kernel
    from another module (kinematics.relative_rates_of) cannot leave a stale kernel."""
    import os
    import shutil
    import time

    from flowform import compiled

    core, fallback = tmp_path / "flowform", tmp_path / "fallback"
    shutil.copytree(compiled.CORE, core, ignore=shutil.ignore_patterns("__pycache__"))
    first = compiled.cache_dir(core, fallback)
    assert first.parent == core / "__pycache__" and first.name.startswith("numba-") and first.is_dir()
    assert compiled.cache_dir(core, fallback) == first  # the same sources: the same cache
    kinematics = core / "kinematics.py"
    kinematics.write_text(kinematics.read_text().replace("w_l - w_f", "w_l - w_f + 0.0"))
    second = compiled.cache_dir(core, fallback)
    assert second.parent == first.parent and second != first
    assert first.exists()  # another digest's folder, recently used: kept (a process may still write there)
    hour_ago = time.time() - 7200
    os.utime(first, (hour_ago, hour_ago))
    assert compiled.cache_dir(core, fallback) == second and not first.exists()  # left for hours: removed
    shutil.rmtree(core / "__pycache__")
    (core / "__pycache__").write_text("")  # a package folder where no cache can go
    assert compiled.cache_dir(core, fallback) == fallback / second.name
    shutil.rmtree(fallback)
    fallback.write_text("")  # nor in the fallback: a private folder of its own, new each time
    private, again = compiled.cache_dir(core, fallback), compiled.cache_dir(core, fallback)
    try:
        assert private.is_dir() and private.parent == Path(tempfile.gettempdir()) and private != again
    finally:
        shutil.rmtree(private)
        shutil.rmtree(again)
