"""``flowform bench``: figures for the speed and memory targets (medians over repeats).

Measured side by side in one process; absolute times vary with the machine's load, ratios
much less.  Nothing here asserts: the numbers are printed for the README and the notes.
"""

from __future__ import annotations

import statistics
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import numpy as np

from flowform import estimator, panel
from flowform.navigation import LeaderController, build_field
from flowform.panel import PanelField, circle_nodes
from flowform.preflight import preflight
from flowform.randomness import make_rng
from flowform.scenario import Scenario, load_scenario, scenario_from_dict

PAPER = Path(__file__).resolve().parent.parent / "scenarios" / "paper.yaml"


def _median_time(fn: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _peak_memory(fn: Callable[[], object]) -> float:
    """Peak traced allocation (MB) while ``fn`` runs (numpy reports its buffers to tracemalloc)."""
    tracemalloc.start()
    tracemalloc.reset_peak()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 1e6


def _obstacle_field(n_panels: int, n_obstacles: int = 4) -> PanelField:
    """``n_obstacles`` circles across a 100 m field sharing ``n_panels`` panels."""
    per = n_panels // n_obstacles
    centers = [(20.0 + 20.0 * k, 15.0 + 22.0 * (k % 2)) for k in range(n_obstacles)]
    boundaries = [circle_nodes(c, 6.0, per) for c in centers]
    return PanelField(boundaries, (0.75, 0.66), [((-40.0, -10.0), 20.0)], [((60.0, 60.0), 40.0)])


def bench_panel(repeats: int) -> None:
    print(f"panel method (median of {repeats})")
    print("  solve (assemble + LU) of the N x N system:")
    for n in (100, 500, 2000):
        nodes = _obstacle_field(n).collocation_points  # warm-up and geometry
        del nodes
        t = _median_time(lambda n=n: _obstacle_field(n), repeats)
        print(f"    N = {n:>5}: {t * 1e3:8.1f} ms   (target for 2000: <= 1 s, own LU: the same bits on every CPU)")

    rng = make_rng(0, "bench")
    cases = [
        ("4 obstacles x 500 panels, points over the 100 m field", _obstacle_field(2000),
         rng.uniform([-30.0, -20.0], [70.0, 70.0], (100_000, 2))),
        ("1 circle x 2000 panels, points within 5 radii", PanelField([circle_nodes((0.0, 0.0), 1.0, 2000)], (1.0, 0.0)),
         rng.uniform(-5.0, 5.0, (100_000, 2))),
    ]
    print("  velocity at 10^5 points x 2000 panels (target <= 1 s, peak < 300 MB):")
    for label, field, pts in cases:
        field.velocity(pts[:1000])
        fast = _median_time(lambda f=field, p=pts: f.velocity(p), repeats)
        mem = _peak_memory(lambda f=field, p=pts: f.velocity(p))
        saved = panel.DIRECT_PAIRS
        panel.DIRECT_PAIRS = 1 << 62  # force the plain blocked direct sum
        try:
            direct = _median_time(lambda f=field, p=pts: f.velocity(p), max(1, repeats // 2))
            ref = field.velocity(pts)
        finally:
            panel.DIRECT_PAIRS = saved
        err = float(np.max(np.abs(field.velocity(pts) - ref)) / np.max(np.abs(ref)))
        print(f"    {label}:\n      {fast:6.3f} s, peak {mem:5.1f} MB; blocked direct sum {direct:6.3f} s "
              f"(expansion is {direct / fast:4.1f}x faster, max rel. difference {err:.1e})")

    scenario = load_scenario(PAPER)
    controller = LeaderController(scenario, build_field(scenario))
    pose = np.array(scenario.leader["start"])
    per_tick = _median_time(lambda: [controller.command(pose) for _ in range(1000)], repeats) / 1000
    print(f"  leader field evaluation + tracking law, paper scenario "
          f"({controller.field.n_panels} panels): {per_tick * 1e6:6.1f} us per tick")

    # Moving obstacles: every tick the leader re-solves the field around the bodies where they
    # are (PanelField.moved) and evaluates it at its position.
    base = _obstacle_field(160)
    point = np.array([40.0, 30.0])
    print("  moving field update (re-solve + evaluation at the leader), 4 obstacles x 40 panels "
          "(target <= 1 ms per tick):")
    for label, moving, field in (("4 moving", 4, base), ("1 moving, 3 at rest", 1, base),
                                 ("1 body of 160 panels, moving (LU reused)", 1, _obstacle_field(160, 1))):
        bodies = len(field.panel_slices)
        shifts = np.zeros((50, bodies, 2))
        shifts[:, :moving] = rng.uniform(-1.0, 1.0, (50, moving, 2))
        moved = _median_time(lambda s=shifts, f=field: [f.moved(o, o).velocity(point) for o in s], repeats) / 50
        fresh = _median_time(lambda s=shifts, f=field: [PanelField(
            [b + d for b, d in zip(f.boundaries, o, strict=True)], (0.75, 0.66), [((-40.0, -10.0), 20.0)],
            [((60.0, 60.0), 40.0)], body_velocities=o).velocity(point) for o in s], repeats) / 50
        print(f"    {label}: {moved * 1e3:6.3f} ms per tick (assembled anew: {fresh * 1e3:6.3f} ms)")


def goal_due_east(scenario: Scenario) -> Scenario:
    """The scenario with its goal (and the sink on it) due east of the leader's start, 80 m
    away, the free stream unchanged: with the paper's stream (0.75, 0.66) the streamline
    misses the goal, and the pre-flight check refuses it."""
    data = scenario.to_dict()
    start = data["leader"]["start"]
    data["leader"]["goal"] = data["flow"]["sink"]["position"] = [start[0] + 80.0, start[1]]
    return scenario_from_dict(data, f"{scenario.origin} (goal due east)")


def bench_preflight(repeats: int) -> None:
    """The pre-flight check (field, streamline trace, diagnosis) as ``flowform run`` makes it."""
    paper = load_scenario(PAPER)
    print(f"pre-flight check: build the field, trace the leader's streamline, diagnose (median of {repeats})")
    for label, scenario in (("paper scenario", paper), ("goal due east, refused", goal_due_east(paper))):
        check = preflight(scenario)
        t = _median_time(lambda s=scenario: preflight(s), repeats)
        print(f"  {label:<24} {t:7.3f} s   {check.cause}, streamline {check.streamline.length:.0f} m   "
              "(target <= 2 s)")


def bench_runner(repeats: int, seconds: float = 5.0) -> None:
    """Per-tick cost of the in-process runner, and the share spent in the UKF."""
    from flowform_cli.runner import robot_nodes, step_tick
    from flowform_protocol.nodes import WorldNode

    ukf_time = [0.0]
    original = (estimator.RelativeStateEstimator.predict, estimator.RelativeStateEstimator.update)

    def timed(fn):
        def wrapper(*args, **kwargs):
            start = time.perf_counter()
            fn(*args, **kwargs)
            ukf_time[0] += time.perf_counter() - start
        return wrapper

    print(f"in-process runner, {seconds:g} s of the paper scenario (median of {repeats}); recording excluded; "
          "estimator.implementation: filterpy (see bench scale for both)")
    print("  robots  us/tick  us/follower/tick  UKF share   (target <= 400 us per follower)")
    estimator.RelativeStateEstimator.predict = timed(original[0])
    estimator.RelativeStateEstimator.update = timed(original[1])
    try:
        for n in (3, 10, 30):
            scenario = _scaled(n, seconds, "filterpy")  # the UKF share of the reference filter
            per_tick, shares = [], []
            for _ in range(repeats):
                world, robots = WorldNode(scenario, "bench"), robot_nodes(scenario, "bench")
                previous: dict[str, dict] = {}
                ukf_time[0] = 0.0
                start = time.perf_counter()
                while not world.done:
                    _, previous = step_tick(world, robots, previous)
                elapsed = time.perf_counter() - start
                ticks = world.tick + 1
                per_tick.append(elapsed / ticks)
                shares.append(ukf_time[0] / elapsed)
            t = statistics.median(per_tick)
            print(f"  {n:>6} {t * 1e6:8.0f} {t / (n - 1) * 1e6:17.0f} {statistics.median(shares) * 100:9.0f} %")
    finally:
        estimator.RelativeStateEstimator.predict, estimator.RelativeStateEstimator.update = original


def pacing_lateness(tc: float, ticks: int) -> list[float]:
    """Lateness of the world's --realtime pacing loop with no work and no bus: what the machine
    itself adds (timer wake-up, vCPU scheduling).  A floor for the co-simulation's figures."""
    start = time.perf_counter()
    late = []
    for k in range(ticks):
        due = start + k * tc
        now = time.perf_counter()
        if now < due:
            time.sleep(due - now)
        late.append(max(0.0, time.perf_counter() - due))
    return late


def bench_bus(repeats: int, seconds: float = 20.0, realtime_seconds: float = 10.0) -> None:
    """Co-simulation over Zenoh against the in-process runner, same scenario, side by side."""
    import json
    import tempfile

    from flowform_cli.cosim import free_port, run_cosim, service_commands
    from flowform_cli.runner import run_in_process

    print(f"bus overhead: {seconds:g} s of the paper scenario, median of {repeats} "
          "(tick loop only; process start-up excluded and shown apart)")
    print("  robots  in-process s  zenoh s  ratio  zenoh ticks/s  start-up s")
    with tempfile.TemporaryDirectory() as tmp:
        for n in (3, 10):
            scenario = load_scenario(PAPER).with_overrides(followers=n - 1, duration=seconds)
            path = Path(tmp) / f"s{n}.json"
            path.write_text(json.dumps(scenario.to_dict()))
            local, bus, startup = [], [], []
            for r in range(repeats):
                local.append(run_in_process(scenario, Path(tmp) / "local.mcap", "bench").wall_time)
                cmds = service_commands(path, scenario, Path(tmp) / f"bus{n}-{r}.mcap", f"bench{n}-{r}",
                                        f"tcp/127.0.0.1:{free_port()}", None, None, False, 20.0)
                result = run_cosim(cmds)
                if not result.ok:
                    print(f"  n={n}: co-simulation failed: {result.errors[:1]}")
                    return
                bus.append(result.summary["wall"])
                startup.append(result.wall_time - result.summary["wall"])
            ticks = scenario.max_ticks + 1
            lm, bm = statistics.median(local), statistics.median(bus)
            print(f"  {n:>6} {lm:13.2f} {bm:8.2f} {bm / lm:6.2f} {ticks / bm:14.0f} {statistics.median(startup):11.2f}")

        try:
            import rerun  # noqa: F401

            has_rerun = True
        except ImportError:
            has_rerun = False
        if has_rerun:  # the live view must not slow the run down
            scenario = load_scenario(PAPER).with_overrides(duration=seconds)
            path = Path(tmp) / "view.json"
            path.write_text(json.dumps(scenario.to_dict()))
            plain, viewed = [], []
            for r in range(repeats):
                for view, sink in ((None, plain), (str(Path(tmp) / "live.rrd"), viewed)):
                    name = f"view{r}{view is None}"
                    cmds = service_commands(path, scenario, Path(tmp) / f"{name}.mcap", name,
                                            f"tcp/127.0.0.1:{free_port()}", None, None, False, 20.0, view=view)
                    result = run_cosim(cmds)
                    if result.ok:
                        sink.append(result.summary["wall"])
            if plain and viewed:
                p, v = statistics.median(plain), statistics.median(viewed)
                print(f"live view (--view-save), 3 robots: tick loop {p:.2f} s without, {v:.2f} s with "
                      f"the live view in the logger ({(v / p - 1) * 100:+.1f} %)")

        tc = load_scenario(PAPER).tc
        print(f"realtime (--realtime, tc = {tc * 1e3:g} ms): {realtime_seconds:g} s of sim time")
        print("  robots  ticks  wall s  ticks/s  median lateness ms  worst ms  ticks > 2 ms late")
        t0 = time.perf_counter()
        late = sorted(pacing_lateness(tc, round(realtime_seconds / tc) + 1))
        wall = time.perf_counter() - t0
        print(f"  {'none':>6} {len(late):6d} {wall:7.2f} {len(late) / wall:8.1f} {late[len(late) // 2] * 1e3:19.2f} "
              f"{late[-1] * 1e3:9.1f} {sum(x > 0.002 for x in late):18d}   <- the bare pacing loop: no work, no bus")
        for n in (3, 10):
            scenario = load_scenario(PAPER).with_overrides(followers=n - 1, duration=realtime_seconds)
            path = Path(tmp) / f"rt{n}.json"
            path.write_text(json.dumps(scenario.to_dict()))
            cmds = service_commands(path, scenario, Path(tmp) / f"rt{n}.mcap", f"rt{n}",
                                    f"tcp/127.0.0.1:{free_port()}", None, None, True, 20.0)
            result = run_cosim(cmds)
            s = result.summary
            if not result.ok or not s:
                print(f"  n={n}: realtime run failed: {result.errors[:1]}")
                continue
            print(f"  {n:>6} {s['ticks']:6d} {s['wall']:7.2f} {s['ticks'] / s['wall']:8.1f} "
                  f"{s['median_lateness'] * 1e3:19.2f} {s['max_lateness'] * 1e3:9.1f} {s['late_ticks']:18d}")


def run(what: str, repeats: int) -> int:
    if what == "panel":
        bench_panel(repeats)
    elif what == "runner":
        bench_runner(repeats)
    elif what == "bus":
        bench_bus(repeats)
    elif what == "preflight":
        bench_preflight(repeats)
    elif what == "sweep":
        from flowform_cli.sweep import bench_scaling

        bench_scaling(Path(__file__).resolve().parent.parent / "campaigns" / "panel-vs-apf.yaml", repeats=repeats)
    elif what == "scale":
        bench_scale(repeats)
    elif what == "scale-in-process":
        bench_scale_in_process(repeats)
    elif what == "recording":
        bench_recording()
    return 0


def _scaled(n: int, seconds: float, implementation: str) -> Scenario:
    """The paper scenario with n robots, ``seconds`` long, filters by ``implementation``."""
    data = load_scenario(PAPER).with_overrides(followers=n - 1, duration=seconds).to_dict()
    data["estimator"]["implementation"] = implementation
    return scenario_from_dict(data, f"bench n={n} {implementation}")


def _tick_loop_cpu(scenario: Scenario, record_to: Path | None = None) -> tuple[float, float]:
    """(wall, CPU) seconds per tick of the in-process runner's tick loop (start-up excluded),
    on the tables path run_in_process takes (its columns messages made); with ``record_to``
    the loop also writes every tick there, as run_in_process does (the writer's close
    included).  On a shared machine the CPU time is the steadier figure: it
    leaves out the time other work takes the core."""
    from flowform_cli.runner import robot_nodes, step_tick
    from flowform_protocol.nodes import WorldNode
    from flowform_protocol.recording import RecordingWriter

    world, robots = WorldNode(scenario, "bench"), robot_nodes(scenario, "bench")
    writer = None if record_to is None else RecordingWriter(record_to, scenario.to_dict(), "bench")
    previous: dict = {}
    start, cpu = time.perf_counter(), time.process_time()
    while not world.done:
        tick = world.tick
        packed: dict[str, bytes] = {}  # the tables path, as run_in_process (the bytes made, not written)
        sent, previous = step_tick(world, robots, previous, packed)
        if writer is not None:
            writer.write_tick(tick, sent, packed)
    if writer is not None:
        writer.close()
    ticks = world.tick + 1
    return (time.perf_counter() - start) / ticks, (time.process_time() - cpu) / ticks


def children_cpu() -> float:
    """CPU seconds of this process's waited-for children (the services of a bus run)."""
    import resource

    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def write_json_per_topic(path: Path, scenario_dict: dict, run_id: str, ticks: list[list[tuple[str, dict]]]) -> None:
    """The recording layout before columns, for comparison: one JSON channel per topic, one
    MCAP message per message, in canonical order (as RecordingWriter wrote them then)."""
    from mcap.writer import CompressionType, Writer

    from flowform_protocol import codec, topics
    from flowform_protocol.recording import CHUNK_SIZE, INDEX_TYPES, LIBRARY, scenario_json

    n = 1 + len(scenario_dict["formation"]["followers"])
    moving = topics.moving_obstacles(scenario_dict)
    rank, tick_ns = topics.topic_rank(n, moving), round(scenario_dict["tc"] * 1e9)
    flush_every = max(1, round(1.0 / scenario_dict["tc"]))
    with open(path, "wb") as stream:
        writer = Writer(stream, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD, index_types=INDEX_TYPES,
                        enable_data_crcs=True)
        writer.start(profile="", library=LIBRARY)
        channel_list = topics.channel_topics(n, moving)
        schemas = {kind: writer.register_schema(f"flowform.{kind}", codec.SCHEMA_ENCODING, codec.schema_bytes(kind))
                   for kind in topics.KINDS if kind in {k for _, k in channel_list}}
        channels = {topic: writer.register_channel(topic, codec.MESSAGE_ENCODING, schemas[kind])
                    for topic, kind in channel_list}
        text = scenario_json(scenario_dict)
        writer.add_metadata("scenario", {"json": text})
        writer.add_metadata("run", {"run_id": run_id, "n_robots": str(n), "tc": repr(scenario_dict["tc"])})
        writer.add_attachment(0, 0, "scenario.json", "application/json", text.encode())
        for tick, messages in enumerate(ticks):
            for topic, payload in sorted(messages, key=lambda m: rank[m[0]]):
                writer.add_message(channels[topic], tick * tick_ns, codec.encode(payload), tick * tick_ns, tick)
            if (tick + 1) % flush_every == 0:
                writer.flush()
        writer.finish()


class _ColumnsWriter:
    """The recording layout before 0.3.0, for comparison: the per-robot kinds as
    ``flowform.columns`` messages (columns.Table.encode_legacy), the rest JSON, no scene."""

    def __init__(self, path: Path, scenario_dict: dict, run_id: str) -> None:
        from mcap.writer import CompressionType, Writer

        from flowform_protocol import codec, topics
        from flowform_protocol.recording import CHUNK_SIZE, COLUMNS_ENCODING, INDEX_TYPES, LIBRARY, scenario_json

        n = 1 + len(scenario_dict["formation"]["followers"])
        moving = topics.moving_obstacles(scenario_dict)
        self.stream = open(path, "wb")  # noqa: SIM115 - closed in close()
        self.writer = Writer(self.stream, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD,
                             index_types=INDEX_TYPES, enable_data_crcs=True)
        self.writer.start(profile="", library=LIBRARY)
        channels = topics.recorded_channels(n, moving)
        schemas = {kind: self.writer.register_schema(f"flowform.{kind}", codec.SCHEMA_ENCODING,
                                                     codec.schema_bytes(kind)) for _, kind, _ in channels}
        self.channels = {name: self.writer.register_channel(name, COLUMNS_ENCODING if packed else
                                                            codec.MESSAGE_ENCODING, schemas[kind])
                         for name, kind, packed in channels}
        self.writer.add_metadata("scenario", {"json": scenario_json(scenario_dict)})
        self.writer.add_metadata("run", {"run_id": run_id, "n_robots": str(n), "tc": repr(scenario_dict["tc"])})
        self.tick_ns, self.flush_every = round(scenario_dict["tc"] * 1e9), max(1, round(1.0 / scenario_dict["tc"]))

    def write(self, tick: int, sent: list, tables: dict) -> None:
        from flowform_protocol import codec

        t = tick * self.tick_ns
        for topic, table in tables.items():
            self.writer.add_message(self.channels[topic], t, table.encode_legacy(), t, tick)
        for topic, payload in sent:
            self.writer.add_message(self.channels[topic], t, codec.encode(payload), t, tick)
        if (tick + 1) % self.flush_every == 0:
            self.writer.flush()

    def close(self) -> None:
        self.writer.finish()
        self.stream.close()


class _PerRobotWriter:
    """The per-robot kinds as one protobuf message per robot and tick on per-robot topics
    (``/robot/2/pose``): the layout the packed arrays were chosen against (write cost only)."""

    def __init__(self, path: Path, n: int) -> None:
        from mcap.writer import CompressionType, Writer

        from flowform_protocol import packed, topics
        from flowform_protocol.recording import CHUNK_SIZE, INDEX_TYPES

        self.stream = open(path, "wb")  # noqa: SIM115 - closed in close()
        self.writer = Writer(self.stream, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD,
                             index_types=INDEX_TYPES)
        self.writer.start()
        schema = {kind: self.writer.register_schema(packed.schema_name(kind), packed.ENCODING,
                                                    packed.file_descriptor_set()) for kind in packed.MESSAGE_OF}
        self.channels = {(kind, i): self.writer.register_channel(topics.topic(kind, i), packed.ENCODING, schema[kind])
                         for kind in ("pose", "bearing", "cmd", "estimate") for i in range(1, n + 1)}

    def write(self, tick: int, tables: dict) -> None:
        from flowform_protocol import packed

        for table in tables.values():
            for r, robot in enumerate(table.robots):
                self.writer.add_message(self.channels[(table.kind, robot)], tick, packed.encode(table.take([r])),
                                        tick, tick)

    def close(self) -> None:
        self.writer.finish()
        self.stream.close()


def bench_recording(tmp: str | None = None, sizes: tuple[tuple[int, float], ...] = (
        (3, 10.0), (10, 10.0), (100, 120.0), (1000, 2.0))) -> None:
    """The recording as written today (protobuf packed arrays and the Foxglove scene) side by
    side with the columns layout before it, on the same ticks: bytes per sim second, and the CPU
    of recording a tick (encoding its tables and writing; the scene included) per robot and tick;
    at n = 1000 also per-robot topics.  Then replay --check against the run (n = 100) and against
    the co-simulation over the bus that made it (the paper run); the logger's memory."""
    import tempfile

    from flowform_cli.cosim import run_cosim
    from flowform_cli.runner import robot_nodes, step_tick
    from flowform_protocol import packed, topics
    from flowform_protocol.nodes import WorldNode
    from flowform_protocol.recording import RecordingWriter, read_raw, read_recording

    with tempfile.TemporaryDirectory() as own:
        work = Path(tmp or own)
        print("recording: the same ticks written today (packed protobuf + Foxglove scene) and in the columns layout "
              "before it; CPU of recording alone (the tables encoded and written), per robot and tick")
        print("  robots  sim s   today MB   us/robot-tick (scene)  after tick 0  tick 0 ms   columns MB   "
              "us/robot-tick   bytes ratio   CPU ratio   per-robot topics us/robot-tick")
        for n, seconds in sizes:
            scenario = _scaled(n, seconds, "batched")
            world, robots = WorldNode(scenario, "bench"), robot_nodes(scenario, "bench")
            new, old, each = work / f"today{n}.mcap", work / f"columns{n}.mcap", work / f"each{n}.mcap"
            today = RecordingWriter(new, scenario.to_dict(), "bench")
            before = _ColumnsWriter(old, scenario.to_dict(), "bench")
            per_robot = _PerRobotWriter(each, n) if n >= 1000 else None
            cpu = {"today": 0.0, "scene": 0.0, "columns": 0.0, "each": 0.0, "first": 0.0}
            previous: dict = {}
            ticks = 0
            scene_write = today.scene.write

            def timed_scene(*args, _write=scene_write, _cpu=cpu):
                start = time.process_time()
                _write(*args)
                _cpu["scene"] += time.process_time() - start
            today.scene.write = timed_scene
            while not world.done:
                tick = world.tick
                encoded: dict[str, bytes] = {}
                sent, previous = step_tick(world, robots, previous, encoded)
                tables = {topic: packed.decode_table(data, topics.COLUMNS[topic], range(1, n + 1))
                          for topic, data in encoded.items()}
                start = time.process_time()
                today.write_tick(tick, sent, {topic: packed.encode(table) for topic, table in tables.items()})
                cpu["today" if tick else "first"] += time.process_time() - start
                start = time.process_time()
                before.write(tick, sent, tables)
                cpu["columns"] += time.process_time() - start
                if per_robot is not None:
                    start = time.process_time()
                    per_robot.write(tick, tables)
                    cpu["each"] += time.process_time() - start
                ticks += 1
            for writer in (today, before, per_robot):
                if writer is not None:
                    start = time.process_time()
                    writer.close()
                    cpu["today" if writer is today else "columns" if writer is before else "each"] += \
                        time.process_time() - start
            if n <= 100:
                assert read_recording(new).messages == read_recording(old).messages
            a, b = new.stat().st_size, old.stat().st_size
            per = 1e6 / (ticks * n)
            each_text = f"{cpu['each'] * per:.2f}" if per_robot is not None else "-"
            total = cpu["today"] + cpu["first"]
            print(f"  {n:>6} {seconds:6g} {a / 1e6:10.1f} {total * per:10.2f} ({cpu['scene'] * per:.2f}) "
                  f"{cpu['today'] * 1e6 / ((ticks - 1) * n):10.2f} {cpu['first'] * 1e3:10.0f}"
                  f" {b / 1e6:12.1f} {cpu['columns'] * per:15.2f} {a / b:13.2f} {total / cpu['columns']:11.2f}"
                  f"   {each_text}")
            if n == 100:
                raw = read_raw(new)
                share = {t: sum(map(len, d)) for t, d in raw.raw.items()}
                print(f"         n = 100 uncompressed message bytes: packed kinds "
                      f"{sum(v for t, v in share.items() if t in topics.COLUMNS) / 1e6:.0f} MB, JSON "
                      f"{sum(v for t, v in share.items() if t not in topics.COLUMNS) / 1e6:.0f} MB")
            for path in (old, each):
                path.unlink(missing_ok=True)
        src = work / "today100.mcap"
        path = work / "columns100.mcap"
        short = _scaled(100, 5.0, "batched")
        from flowform_cli.runner import run_in_process

        run_in_process(short, path, "bench")
        src.unlink(missing_ok=True)

        # replay --check of the n = 100 recording against the in-process run that made it
        path = work / "columns100.mcap"
        start = time.process_time()
        rec = read_recording(path)
        read_cpu = time.process_time() - start
        diff, compared, replay_cpu, _ = _timed_replay(path)
        _, _, ticks_cpu, _ = _timed_replay(path, 1, by_steps=False)
        scenario = _scaled(100, 5.0, "batched")
        _, loop_cpu = _tick_loop_cpu(scenario)
        print(f"replay --check, n = 100, 5 s: {replay_cpu:.2f} s CPU by steps, reading included (tick by tick "
              f"{ticks_cpu:.2f} s; read_recording alone {read_cpu:.2f} s), {'ok' if diff is None else diff}, "
              f"{compared} comparisons; the in-process tick loop {loop_cpu * rec.ticks:.2f} s CPU "
              f"({loop_cpu * rec.ticks / replay_cpu:.2f}x)")

        # replay --check of the paper run against the co-simulation over the bus that made it
        cmds = _scale_commands(work, "paper", load_scenario(PAPER))
        before = children_cpu()
        result = run_cosim(cmds)
        cosim_cpu = children_cpu() - before
        if result.ok:
            paper = work / "paper.mcap"
            diff, _, replay_cpu, replay = _timed_replay(paper)
            _, _, ticks_cpu, ticks_wall = _timed_replay(paper, 1, by_steps=False)
            command = _timed_replay_command(paper)
            print(f"replay --check of the paper run over the bus ({result.summary['ticks']} ticks, 3 robots), "
                  f"reading included: {replay_cpu:.2f} s CPU ({replay:.2f} s wall), "
                  f"{'ok' if diff is None else diff}; tick by tick {ticks_cpu:.2f} s CPU ({ticks_wall:.2f} s "
                  f"wall, {ticks_wall / replay:.1f}x the steps); the command as a new process {command:.2f} s wall; "
                  f"the co-simulation {cosim_cpu:.2f} s CPU in its processes ({result.wall_time:.2f} s wall): "
                  f"{cosim_cpu / replay_cpu:.1f}x by CPU, {result.wall_time / replay:.1f}x by wall time "
                  f"({result.wall_time / command:.1f}x against the command)")
        else:
            print(f"paper co-simulation failed: {result.errors[:1]}")

        # the logger's resident memory over a bus run at n = 100 (as fast as possible)
        mem_seconds = 20.0
        samples: list[tuple[float, float]] = []
        cmds = _scale_commands(work, "mem", _scaled(100, mem_seconds, "batched"), groups=4)
        stop = _rss_sampler("scale-mem", "logger", samples)
        result = run_cosim(cmds)
        stop.set()
        if samples:
            state = "ok" if result.ok else "failed"
            series = ", ".join(f"{samples[round(q * (len(samples) - 1))][1]:.0f}" for q in np.linspace(0, 1, 11))
            print(f"logger resident memory, n = 100, {mem_seconds:g} s over the bus ({state}), MB at every tenth of "
                  f"the {samples[-1][0]:.0f} s from its start: {series}; recording "
                  f"{(work / 'mem.mcap').stat().st_size / 1e6:.1f} MB")


def _scale_commands(tmp: Path, name: str, scenario: Scenario, realtime: bool = False,
                    groups: int | None = None) -> dict[str, list[str]]:
    """The services of a bus run ``scale-<name>`` of ``scenario``, recording to tmp/<name>.mcap."""
    import json

    from flowform_cli.cosim import free_port, service_commands

    path = tmp / f"{name}.json"
    path.write_text(json.dumps(scenario.to_dict()))
    return service_commands(path, scenario, tmp / f"{name}.mcap", f"scale-{name}", f"tcp/127.0.0.1:{free_port()}",
                            None, None, realtime, 60.0, groups=groups)


def _timed_replay(path: Path, rounds: int = 2, by_steps: bool = True) -> tuple[object, int, float, float]:
    """``replay --check`` of the recording at ``path`` in process (reading included), the best
    of ``rounds``: (first difference or None, comparisons, CPU s, wall s).  ``by_steps``: as the
    command line does it (replay.check_file: by steps where they cover the recording), else
    tick by tick (replay.check_in_process)."""
    from flowform_cli.replay import check_file, check_in_process
    from flowform_protocol.recording import read_recording

    best = (np.inf, np.inf)
    for _ in range(rounds):
        start, cpu = time.perf_counter(), time.process_time()
        diff, compared = check_file(path)[:2] if by_steps else check_in_process(read_recording(path))
        best = min(best, (time.process_time() - cpu, time.perf_counter() - start))
    return diff, compared, best[0], best[1]


def _timed_replay_command(path: Path) -> float:
    """Wall seconds of ``flowform replay PATH --check`` as a new process (its start included)."""
    import subprocess
    import sys

    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "flowform_cli.main", "replay", str(path), "--check"], check=True,
                   capture_output=True)
    return time.perf_counter() - start


def _rss_sampler(run_id: str, service: str, samples: list[tuple[float, float]]):
    """A thread recording (wall s, resident MB) of the process of ``service`` in run ``run_id``."""
    import threading

    stop = threading.Event()

    def find() -> int | None:
        for entry in Path("/proc").iterdir():
            if entry.name.isdigit():
                try:
                    cmd = (entry / "cmdline").read_bytes().split(b"\0")
                except OSError:
                    continue
                if f"flowform_services.{service}".encode() in cmd and run_id.encode() in cmd:
                    return int(entry.name)
        return None

    def loop() -> None:
        start, pid = time.perf_counter(), None
        while not stop.is_set():
            pid = pid or find()
            if pid is not None:
                try:
                    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                        if line.startswith("VmRSS:"):
                            samples.append((time.perf_counter() - start, int(line.split()[1]) / 1024))
                except OSError:
                    return
            stop.wait(0.5)

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    return stop


def bench_scale_in_process(repeats: int, seconds: float = 2.0) -> None:
    """The in-process half of bench scale: per-tick CPU cost against the number of robots,
    stepping only (both filter implementations) beside stepping + recording, all cells of a
    row measured one after the other in one run (repeats alternate)."""
    import tempfile

    tc = load_scenario(PAPER).tc
    print(f"scale, in process: CPU us per tick, {seconds:g} s of the paper scenario per run (median of {repeats}); "
          "start-up excluded; stepping = world, leader, followers and their messages (as tables, encoded); "
          "recording = the same loop writing the MCAP file")
    print("  robots  filterpy  batched  us/follower  x real time   batched+recording  us/follower  x real time  "
          "recording share")
    with tempfile.TemporaryDirectory() as tmp:
        for n in (3, 10, 30, 100, 300):
            fp, bt, rec = [], [], []
            for r in range(repeats):
                fp.append(_tick_loop_cpu(_scaled(n, seconds, "filterpy"))[1])
                bt.append(_tick_loop_cpu(_scaled(n, seconds, "batched"))[1])
                rec.append(_tick_loop_cpu(_scaled(n, seconds, "batched"), Path(tmp) / f"r{n}-{r}.mcap")[1])
            f, b, w = statistics.median(fp), statistics.median(bt), statistics.median(rec)
            print(f"  {n:>6} {f * 1e6:9.0f} {b * 1e6:8.0f} {b / (n - 1) * 1e6:12.1f} {tc / b:12.1f}   "
                  f"{w * 1e6:17.0f} {w / (n - 1) * 1e6:12.1f} {tc / w:12.1f}  {(w - b) / w:15.0%}")


def bench_scale(repeats: int, seconds: float = 1.0, plot: Path | None = Path("out/bench-scale.png")) -> None:
    """Per-tick cost against the number of robots: in process with both filter
    implementations (stepping, and stepping + recording), and over the bus with the followers
    in 4 group processes; then the realtime pace at n = 100, the recording, replay --check and
    the logger's memory."""
    import json
    import tempfile

    from flowform_cli.cosim import free_port, run_cosim, service_commands

    sizes = (3, 10, 30, 100, 300)
    print(f"scale: per-tick cost, {seconds:g} s of the paper scenario per run (median of {repeats}); in process: "
          "tick loop, recording excluded; bus: followers in min(4, n-1) group processes, as fast as possible, "
          "tick loop (start-up excluded); CPU: this process's (in process), all service processes' (bus, "
          "start-up included)")
    print("                 in process, wall us/tick         in process, CPU us/tick           bus, us/tick"
          "                 in process, batched + recording")
    print("  robots  filterpy  batched  ratio  us/fol.   filterpy  batched  ratio  us/fol.    wall  wall/batched"
          "    CPU    CPU us/tick  us/fol.  recording share")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            fps = [_tick_loop_cpu(_scaled(n, seconds, "filterpy")) for _ in range(repeats)]
            bts = [_tick_loop_cpu(_scaled(n, seconds, "batched")) for _ in range(repeats)]
            fp, fc = statistics.median(f[0] for f in fps), statistics.median(f[1] for f in fps)
            bt, bc = statistics.median(b[0] for b in bts), statistics.median(b[1] for b in bts)
            rc = statistics.median(_tick_loop_cpu(_scaled(n, seconds, "batched"), Path(tmp) / f"rec{n}-{r}.mcap")[1]
                                   for r in range(repeats))
            scenario = _scaled(n, seconds, "batched")
            path = Path(tmp) / f"s{n}.json"
            path.write_text(json.dumps(scenario.to_dict()))
            bus, bus_cpu = [], []
            for r in range(repeats):
                before = children_cpu()
                cmds = service_commands(path, scenario, Path(tmp) / f"bus{n}-{r}.mcap", f"scale{n}-{r}",
                                        f"tcp/127.0.0.1:{free_port()}", None, None, False, 60.0,
                                        groups=min(4, n - 1))
                result = run_cosim(cmds)
                if not result.ok:
                    print(f"  n={n}: co-simulation failed: {result.errors[:1]}")
                    break
                bus.append(result.summary["wall"] / result.summary["ticks"])
                bus_cpu.append((children_cpu() - before) / result.summary["ticks"])
            bs = statistics.median(bus) if bus else float("nan")
            bsc = statistics.median(bus_cpu) if bus_cpu else float("nan")
            rows.append((n, fp, bt, bs, fc, bc))
            print(f"  {n:>6} {fp * 1e6:9.0f} {bt * 1e6:8.0f} {fp / bt:6.1f} {bt / (n - 1) * 1e6:8.1f}   "
                  f"{fc * 1e6:8.0f} {bc * 1e6:8.0f} {fc / bc:6.1f} {bc / (n - 1) * 1e6:8.1f} "
                  f"{bs * 1e6:7.0f} {bs / bt:13.2f} {bsc * 1e6:6.0f} {rc * 1e6:14.0f} {rc / (n - 1) * 1e6:8.1f} "
                  f"{(rc - bc) / rc:16.0%}")
        tc = load_scenario(PAPER).tc
        at100 = next(r for r in rows if r[0] == 100)
        print(f"  n = 100: batched in process is {tc / at100[2]:.1f}x faster than real time by wall time, "
              f"{tc / at100[5]:.1f}x by CPU time (tc = {tc * 1e3:g} ms), {at100[5] / 99 * 1e6:.1f} us CPU per "
              f"follower; filterpy {tc / at100[1]:.2f}x / {tc / at100[4]:.2f}x")

        # realtime over the bus, n = 100 in 4 groups, against the bare pacing loop, one run
        rt_seconds = 10.0
        late = sorted(pacing_lateness(tc, round(rt_seconds / tc) + 1))
        cmds = _scale_commands(Path(tmp), "rt", _scaled(100, rt_seconds, "batched"), realtime=True, groups=4)
        result = run_cosim(cmds)
        print(f"realtime (--realtime, tc = {tc * 1e3:g} ms), {rt_seconds:g} s, n = 100 in 4 follower groups:")
        print("                 ticks  median lateness ms  worst ms  ticks > 2 ms late")
        print(f"  bare loop     {len(late):6d} {late[len(late) // 2] * 1e3:19.2f} {late[-1] * 1e3:9.1f} "
              f"{sum(x > 0.002 for x in late):18d}")
        s = result.summary
        if result.ok and s:
            print(f"  co-simulation {s['ticks']:6d} {s['median_lateness'] * 1e3:19.2f} {s['max_lateness'] * 1e3:9.1f} "
                  f"{s['late_ticks']:18d}   (wall {s['wall']:.2f} s; {s['late_ticks_after_1s']} late after the first "
                  "second)")
        else:
            print(f"  co-simulation failed: {result.errors[:1]}")

        bench_recording(tmp)

    if plot is not None and rows:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        plot.parent.mkdir(parents=True, exist_ok=True)
        fig, ax = plt.subplots(figsize=(7, 4.5))
        ns = [r[0] for r in rows]
        for col, label, style in ((1, "in process, filterpy, wall", "o-C0"), (4, "in process, filterpy, CPU", "o--C0"),
                                  (2, "in process, batched, wall", "o-C1"), (5, "in process, batched, CPU", "o--C1"),
                                  (3, "bus, 4 follower groups, wall", "o-C2")):
            ax.plot(ns, [r[col] * 1e3 for r in rows], style, label=label)
        ax.axhline(tc * 1e3, color="grey", ls="--", label=f"real time (tc = {tc * 1e3:g} ms)")
        ax.axhline(tc * 1e2, color="grey", ls=":", label="10x faster than real time")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("robots n")
        ax.set_ylabel("time per tick, ms")
        ax.set_title("flowform: per-tick cost against the number of robots")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(plot, dpi=120)
        print(f"plot: {plot}")
