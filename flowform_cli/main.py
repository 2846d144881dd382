"""``flowform``: one entry point, one subcommand per job.

Exit codes (flowform_cli/errors.py): 0 ok, 1 the run failed or a check found a difference,
2 bad input.  Errors are one line on stderr.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import textwrap
from pathlib import Path
from typing import Any

from flowform import limits
from flowform.scenario import ScenarioError, load_scenario
from flowform_cli.errors import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, UsageError, one_line
from flowform_protocol.codec import MessageError
from flowform_protocol.recording import RecordingError
from flowform_rerun import ViewerError
from flowform_services.args import OneLineParser, count, positive, seconds
from flowform_services.security import SecurityError, check_endpoints


def _parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="flowform",
        description="Panel-method navigation and bearing-only cascade formation control: "
                    "run, record, replay and inspect.",
        epilog="exit codes: 0 ok, 1 run failed or check found a difference, 2 bad input",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    def add(name: str, help_: str, examples: str) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=help_, description=help_,
                              epilog="examples:\n" + textwrap.indent(examples.strip(), "  "),
                              formatter_class=argparse.RawDescriptionHelpFormatter)

    p = add("run", "run a scenario and record it to MCAP",
            "flowform run scenarios/paper.yaml --out out/paper.mcap\n"
            "flowform run scenarios/paper.yaml --bus none --out out/paper.mcap\n"
            "flowform run scenarios/paper.yaml --followers 9 --realtime --out out/ten.mcap\n"
            "flowform run scenarios/paper.yaml --followers 99 --follower-groups 4 --realtime --out out/hundred.mcap\n"
            "flowform run scenarios/paper.yaml --bus none --followers 9 --seed 3 --out out/ten.mcap\n"
            "flowform run scenarios/paper.yaml --followers 3 --late-join 1 --listen tcp/127.0.0.1:7447 --run-id demo\n"
            "  # then, any time: python -m flowform_services.follower --connect tcp/127.0.0.1:7447 --run-id demo")
    p.add_argument("scenario", type=Path, help="scenario YAML file")
    p.add_argument("--out", type=Path, help="recording to write (default: out/<run_id>.mcap)")
    p.add_argument("--bus", choices=["zenoh", "none"], default="zenoh",
                   help="'zenoh': one process per service over a Zenoh bus on loopback (default); "
                        "'none': all nodes in this process")
    p.add_argument("--realtime", action="store_true",
                   help="zenoh bus: pace one tick per tc of wall time (the world, leader and followers under "
                        "real-time scheduling where permitted)")
    view = p.add_mutually_exclusive_group()
    view.add_argument("--view", action="store_true",
                      help="zenoh bus: stream the run live into a spawned Rerun viewer (needs flowform[viewer])")
    view.add_argument("--view-save", type=Path, metavar="FILE.rrd",
                      help="zenoh bus: stream the run live into an .rrd file (no display needed)")
    p.add_argument("--foxglove", metavar="[HOST:]PORT",
                   help="serve the run live over the Foxglove WebSocket protocol (Foxglove, Lichtblick: open "
                        "connection ws://HOST:PORT); HOST defaults to 127.0.0.1 (needs flowform[foxglove])")
    p.add_argument("--tick-timeout", type=seconds, default=10.0,
                   help="zenoh bus: seconds without progress before the run is declared stalled "
                        f"(<= {limits.MAX_TICK_TIMEOUT:g})")
    p.add_argument("--followers", type=count(0, limits.MAX_FOLLOWERS),
                   help=f"number of followers, <= {limits.MAX_FOLLOWERS} (repeats the last follower spec)")
    p.add_argument("--follower-groups", type=count(1, limits.MAX_FOLLOWERS), metavar="G",
                   help="zenoh bus: host the followers in G processes (consecutive ranges) instead of one each")
    p.add_argument("--late-join", type=count(0, limits.MAX_FOLLOWERS), metavar="K",
                   help="zenoh bus: start without the last K followers' processes; a follower process started "
                        "later joins behind the tail (formation.late_join)")
    p.add_argument("--seed", type=count(0, limits.MAX_SEED), help="override the scenario's seed")
    p.add_argument("--duration", type=positive, help="override the scenario's time limit, s")
    p.add_argument("--force", action="store_true", help="overwrite the recording if it exists (else refused)")
    p.add_argument("--run-id", help="run id (default: <name>-<seed>)")
    p.add_argument("--listen", metavar="ENDPOINT",
                   help="zenoh bus: the world's endpoint (default: a free port on loopback); "
                        "give it to reach the run with `flowform formation --connect`")
    p.add_argument("--secure", action="store_true",
                   help="zenoh bus: TLS with mutual authentication and access control on every link, with "
                        "certificates made for the run (or those of --certs)")
    p.add_argument("--certs", type=Path, metavar="DIR", help="--secure with the certificates of `flowform certs DIR`")
    p.add_argument("--quiet", action="store_true", help="no progress, no summary")
    p.add_argument("--json", action="store_true", help="print the report as JSON")

    p = add("certs", "make a local CA and one certificate per participant of a run (for --secure / --certs)",
            "flowform certs out/certs                     # world, logger, leader, follower-2, follower-3, ...\n"
            "flowform certs out/certs --followers 9 --follower-groups 3\n"
            "flowform certs out/certs --any-follower      # also `follower`: compose's scaled replicas\n"
            "flowform certs out/certs --host 10.0.0.5 --host sim1.lan   # names the world's host has")
    p.add_argument("directory", type=Path, help="folder to write (refused if it already holds a CA)")
    p.add_argument("--followers", type=count(0, limits.MAX_FOLLOWERS), default=2,
                   help="followers of the run (default 2): one certificate each, follower-<i>")
    p.add_argument("--follower-groups", type=count(1, limits.MAX_FOLLOWERS), metavar="G",
                   help="one certificate per group instead (followers-<a>-<b>, as `run --follower-groups G`)")
    p.add_argument("--any-follower", action="store_true",
                   help="also a certificate 'follower' valid for any follower's keys (compose replicas claim "
                        "their index)")
    p.add_argument("--host", action="append", default=[], metavar="NAME|ADDRESS",
                   help="a host name or address the world is reached by (besides world, localhost, 127.0.0.1); "
                        "repeatable")
    p.add_argument("--days", type=count(1, 3650), default=365, help="validity in days (default 365)")

    p = add("up", "run the services of compose.yaml as local processes (no container engine)",
            "flowform up\n"
            "flowform up --scale follower=4 --out out/compose\n"
            "FLOWFORM_SCENARIO=scenarios/walls.yaml FLOWFORM_RUN_ID=walls flowform up -f compose.yaml")
    p.add_argument("-f", "--file", type=Path, action="append", dest="files", metavar="FILE",
                   help="compose file (default: ./compose.yaml); repeat to merge overrides")
    p.add_argument("--scale", action="append", default=[], metavar="SERVICE=N",
                   help="replicas of a service (follower=N also sets FLOWFORM_FOLLOWERS for the world)")
    p.add_argument("--out", type=Path,
                   help="host folder for the recordings (default: the compose file's bind mount, ./out)")
    p.add_argument("--dry-run", action="store_true", help="print the local commands, run nothing")
    p.add_argument("--force", action="store_true", help="overwrite the recording if it exists (else refused)")
    p.add_argument("--quiet", action="store_true", help="no progress, no summary")
    p.add_argument("--json", action="store_true", help="print the report as JSON")

    p = add("replay", "re-run the algorithms on a recording's inputs and compare outputs bit for bit",
            "flowform replay recordings/paper-5s.mcap --check\n"
            "flowform replay recordings/paper-5s.mcap --check --service follower --index 3")
    p.add_argument("recording", type=Path)
    p.add_argument("--check", action="store_true", required=True,
                   help="compare every replayed output with the recorded one (exit 1 on a difference)")
    p.add_argument("--service", choices=["leader", "follower"],
                   help="replay one real service process over Zenoh instead of all nodes in process")
    p.add_argument("--index", type=count(2, limits.MAX_FOLLOWERS + 1), help="follower index for --service follower")

    def add_with_json(name: str, help_: str, examples: str, operand: str) -> None:
        p = add(name, help_, examples)
        p.add_argument(operand, type=Path)
        p.add_argument("--json", action="store_true", help="machine-readable output")

    add_with_json("report", "print a recording's metrics (computed from the recording alone)",
                  "flowform report out/paper.mcap\nflowform report out/paper.mcap --json", "recording")
    add_with_json("info", "summarise a recording: scenario, ticks, topics, message counts, truncation",
                  "flowform info out/paper.mcap", "recording")
    p = add("migrate", "write a recording of an older layout (flowform.columns) in today's, which other tools read",
            "flowform migrate old/paper.mcap out/paper.mcap")
    p.add_argument("old", type=Path)
    p.add_argument("new", type=Path)
    p.add_argument("--force", action="store_true", help="overwrite NEW if it exists")
    add_with_json("panels", "fit the obstacles, solve the panel system, print circles and strengths",
                  "flowform panels scenarios/paper.yaml", "scenario")

    p = add("plot", "write the paper's figures (PNG) from a recording",
            "flowform plot out/paper.mcap --out out/figures")
    p.add_argument("recording", type=Path)
    p.add_argument("--out", type=Path, default=Path("out/figures"), help="output folder")

    p = add("view", "show a recording in the Rerun viewer (map, estimation/formation errors, events)",
            "flowform view out/paper.mcap                       # spawn a local viewer\n"
            "flowform view out/paper.mcap --save out/paper.rrd  # write an .rrd, no viewer\n"
            "rerun out/paper.rrd                                # open it later (layout included)\n"
            "flowform view out/paper.mcap --serve               # serve for a viewer elsewhere; Ctrl-C stops\n"
            "rerun --connect rerun+http://HOST:9876/proxy       # ... connect to it from that machine\n"
            "flowform view out/paper.mcap --screenshot out/view.png --time 40  # render the layout to a PNG\n"
            "(needs rerun-sdk: pip install 'flowform[viewer]')")
    p.add_argument("recording", type=Path)
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--save", type=Path, metavar="FILE.rrd",
                      help="write the converted recording and its layout to an .rrd file instead of viewing it")
    mode.add_argument("--serve", action="store_true",
                      help="host a gRPC server for a remote viewer, print its URL, run until Ctrl-C")
    mode.add_argument("--screenshot", type=Path, metavar="OUT.png",
                      help="render the viewer with the default layout to a PNG (headless: no display, "
                           "but a Vulkan driver, e.g. Mesa's llvmpipe)")
    p.add_argument("--time", type=float, metavar="T",
                   help="--screenshot: the time cursor, s of sim time (default: the end of the recording)")
    p.add_argument("--window-size", metavar="WxH", default="1600x1000",
                   help="--screenshot: the viewer's size in points (default 1600x1000)")
    p.add_argument("--port", type=count(1, 65535), help="viewer (spawn) or gRPC server (--serve) port (default 9876)")

    p = add("sweep", "a campaign of runs on Dask, one table row per run; `sweep report DIR` summarises it",
            "flowform sweep campaigns/panel-vs-apf.yaml --out out/panel-vs-apf\n"
            "flowform sweep campaigns/panel-vs-apf.yaml --out out/pva --scheduler tcp://10.0.0.5:8786\n"
            "flowform sweep campaigns/panel-vs-apf.yaml --out out/pva --limit 40 --workers 1 --keep-recordings\n"
            "flowform sweep report out/panel-vs-apf")
    from flowform_cli.sweep import add_arguments as add_sweep_arguments

    add_sweep_arguments(p)

    p = add("formation", "change desired formation setpoints of a running world (live)",
            "flowform formation --run-id paper-7 --set 3:0.9,3pi/2\n"
            "flowform formation --run-id paper-7 --set 2:1.2,7pi/4 --set 3:1.2,5pi/4 --connect tcp/127.0.0.1:7447")
    p.add_argument("--set", action="append", required=True, metavar="ROBOT:DISTANCE,BEARING",
                   help="new rho_d (m) and phi_d (rad, or like 3pi/2) of a follower; repeatable")
    p.add_argument("--run-id", required=True, help="the run's id")
    p.add_argument("--connect", default=os.environ.get("FLOWFORM_CONNECT", "tcp/127.0.0.1:7447"),
                   help="endpoint of the world (env FLOWFORM_CONNECT)")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the world's answer")
    p.add_argument("--certs", type=Path, metavar="DIR", default=os.environ.get("FLOWFORM_CERTS") or None,
                   help="a --secure run: connect over tls/ as 'operator' with these certificates (env FLOWFORM_CERTS)")

    p = add("bench", "benchmarks; print medians and ratios",
            "flowform bench panel\nflowform bench runner\nflowform bench bus --repeats 3\n"
            "flowform bench preflight\nflowform bench sweep --repeats 2\nflowform bench scale\n"
            "flowform bench scale-in-process --repeats 3\n"
            "flowform bench recording")
    p.add_argument("what", choices=["panel", "runner", "bus", "preflight", "sweep", "scale", "scale-in-process",
                                    "recording"])
    p.add_argument("--repeats", type=count(1, limits.MAX_REPEATS), default=5)
    return parser


def _interrupt(*_: object) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    signal.signal(signal.SIGTERM, _interrupt)  # `kill` stops a run as cleanly as Ctrl-C
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:  # started in the background by a shell
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if args.command is None:
        parser.print_help()
        return EXIT_BAD_INPUT
    try:
        return _dispatch(args)
    except (ScenarioError, RecordingError, MessageError, UsageError, ViewerError, SecurityError) as exc:
        print(f"flowform {args.command}: error: {one_line(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (RecursionError, MemoryError) as exc:  # input nested or sized past what a check caught
        print(f"flowform {args.command}: error: input too large or nested too deeply ({type(exc).__name__})",
              file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"flowform {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `flowform ... | head`: the reader left; not an error
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - silence the interpreter's flush at exit
        return EXIT_OK
    except OSError as exc:
        print(one_line(f"flowform {args.command}: error: {exc.strerror or exc}: {exc.filename or ''}".rstrip(": ")),
              file=sys.stderr)
        return EXIT_BAD_INPUT
    except Exception as exc:  # a bug, not bad input: still one line (FLOWFORM_DEBUG=1 re-raises)
        if os.environ.get("FLOWFORM_DEBUG"):
            raise
        print(f"flowform {args.command}: internal error: {type(exc).__name__}: {one_line(exc)} "
              "(FLOWFORM_DEBUG=1 shows the traceback)", file=sys.stderr)
        return EXIT_FAILED


def _dispatch(args: argparse.Namespace) -> int:
    if args.command == "run":
        return _cmd_run(args)
    if args.command == "up":
        from flowform_cli.up import run_up

        return run_up(args.files, args.scale, args.out, quiet=args.quiet, as_json=args.json,
                      dry_run=args.dry_run, force=args.force)
    if args.command == "report":
        return _cmd_report(args)
    if args.command == "replay":
        return _cmd_replay(args)
    if args.command == "info":
        return _cmd_info(args)
    if args.command == "migrate":
        from flowform_cli.migrate import migrate

        return migrate(args.old, args.new, force=args.force)
    if args.command == "panels":
        from flowform_cli.panels import print_panels

        return print_panels(load_scenario(args.scenario), as_json=args.json)
    if args.command == "plot":
        from flowform_cli.plot import write_figures

        for path in write_figures(args.recording, args.out):
            print(path)
        return EXIT_OK
    if args.command == "view":
        return _cmd_view(args)
    if args.command == "sweep":
        from flowform_cli.sweep import run as run_sweep

        return run_sweep(args)
    if args.command == "formation":
        from flowform_cli.formation import send_formation

        return send_formation(args.run_id, args.connect, args.set, args.timeout, args.certs)
    if args.command == "certs":
        from flowform_cli.certs import make_certs

        return make_certs(args.directory, args.followers, args.follower_groups, args.any_follower, args.host,
                          args.days)
    if args.command == "bench":
        from flowform_cli import bench

        return bench.run(args.what, args.repeats)
    raise UsageError(f"unknown command {args.command}")


def _cmd_view(args: argparse.Namespace) -> int:
    from flowform_cli import view

    if args.screenshot is None and (args.time is not None or args.window_size != "1600x1000"):
        raise UsageError("--time and --window-size need --screenshot")
    if args.screenshot is not None:
        if args.port is not None:
            raise UsageError("--port needs a viewer or --serve, not --screenshot")
        size = args.window_size.lower().split("x")
        if len(size) != 2 or not all(v.isdigit() and 200 <= int(v) <= 8000 for v in size):
            raise UsageError(f"--window-size must be WxH, each 200..8000, got '{args.window_size}'")
        counts = view.screenshot(args.recording, args.screenshot, at=args.time, size=(int(size[0]), int(size[1])))
        print(f"{args.screenshot}: the viewer at t = {counts['time']:.2f} s of sim time, "
              f"{size[0]}x{size[1]}, {counts['ticks']} ticks")
        return EXIT_OK
    if args.save is not None:
        if args.port is not None:
            raise UsageError("--port needs a viewer or --serve, not --save")
        counts = view.save_rrd(args.recording, args.save)
        print(f"{args.save}: {counts['ticks']} ticks, {sum(counts['pose_samples'].values())} pose samples, "
              f"{len(counts['entities'])} entities, {counts['bytes'] / 1e6:.2f} MB")
        return EXIT_OK
    view.open_viewer(args.recording, serve=args.serve, port=args.port)
    return EXIT_OK


def _cmd_run(args: argparse.Namespace) -> int:
    from flowform.preflight import require_reachable
    from flowform_cli.progress import Progress
    from flowform_cli.runner import default_run_id, run_in_process

    scenario = load_scenario(args.scenario).with_overrides(seed=args.seed, followers=args.followers,
                                                           duration=args.duration, late_join=args.late_join)
    if args.follower_groups is not None and not 1 <= args.follower_groups <= max(1, scenario.n_robots - 1):
        raise UsageError(f"--follower-groups must be in 1..{max(1, scenario.n_robots - 1)} (the number of "
                         f"followers), got {args.follower_groups}")
    run_id = args.run_id or default_run_id(scenario)
    if not all(c.isalnum() or c in "_.-" for c in run_id) or len(run_id) > limits.MAX_TEXT:
        raise UsageError(f"--run-id may hold up to {limits.MAX_TEXT} letters, digits, '_', '.', '-' only, "
                         f"got '{run_id[:40]}'")
    if args.foxglove:  # the address, before anything starts
        _foxglove_address(args, args.bus != "none" and (args.secure or args.certs is not None))
    out = args.out or Path("out") / f"{run_id}.mcap"
    if out.exists() and not args.force:  # a recording is never lost
        raise UsageError(f"{out} exists: give --force to overwrite it, or --out / --run-id for another file")
    processes = args.follower_groups or scenario.n_robots - 1  # follower processes over the bus
    if args.bus != "none" and processes > limits.MAX_FOLLOWER_PROCESSES:
        raise UsageError(f"--bus zenoh runs one process per follower: at most {limits.MAX_FOLLOWER_PROCESSES}, "
                         f"got {scenario.n_robots - 1} (use --follower-groups G or --bus none)")
    # Refused before any process starts (PreflightError is a ScenarioError: one line, exit 2).
    check = require_reachable(scenario)
    if not check.ok and not args.quiet:  # too slow for `duration`: it will end by time-out
        print(f"flowform run: warning: {check.message}", file=sys.stderr)
    out.parent.mkdir(parents=True, exist_ok=True)
    progress = Progress(scenario.tc, scenario.max_ticks, enabled=not args.quiet)
    if args.bus == "none":
        bus_only = (args.realtime, args.view, args.view_save, args.follower_groups, args.late_join,
                    args.secure, args.certs)
        if any(flag not in (None, False) for flag in bus_only):
            raise UsageError("--realtime, --view, --view-save, --follower-groups, --late-join, --secure, --certs "
                             "need --bus zenoh")
        live = _foxglove(args, run_id)
        try:
            result = run_in_process(scenario, out, run_id, progress=progress.update, plan=check.plan, live=live)
        finally:
            if live is not None:
                live.close()
        progress.close()
        arrived = result.outcome.status.value == "arrived"
    else:
        from flowform_cli.certs import run_certs
        from flowform_cli.cosim import free_port, run_cosim, service_commands, service_names

        secure = args.secure or args.certs is not None
        if secure and args.listen:
            check_endpoints(args.listen.split(","), "--listen")
        endpoint = args.listen or f"{'tls' if secure else 'tcp'}/127.0.0.1:{free_port()}"
        names = service_names(scenario.n_robots, args.follower_groups)
        with run_certs(args.certs, names) if secure else contextlib.nullcontext() as certs:
            commands = service_commands(args.scenario, scenario, out, run_id, endpoint,
                                        args.seed, args.followers, args.realtime, args.tick_timeout,
                                        duration=args.duration, view=_view_target(args),
                                        groups=args.follower_groups, late_join=args.late_join, certs=certs)
            commands["logger"].append("--force")  # checked above, before any process started
            if args.foxglove:
                _foxglove_address(args, certs is not None)
                commands["logger"] += ["--foxglove", args.foxglove]
                if not args.quiet:
                    print(f"flowform run: Foxglove WebSocket on {_foxglove_url(args, certs is not None)}",
                          file=sys.stderr)
            if args.late_join and not args.quiet:
                join = f"python -m flowform_services.follower --connect {endpoint} --run-id {run_id}"
                join += f" --certs {certs}" if certs else ""
                print(f"flowform run: robots {scenario.n_robots - args.late_join + 1}..{scenario.n_robots} "
                      f"may join late: {join}", file=sys.stderr)
            followers = frozenset(name for name in commands if name.startswith(("follower-", "followers-")))
            cosim = run_cosim(commands, progress=progress.update, stall=args.tick_timeout,
                              expendable=followers if scenario.formation["on_loss"] == "relink" else frozenset())
        progress.close()
        if not cosim.ok:
            for line in cosim.errors[:1]:
                print(f"flowform run: error: {line}", file=sys.stderr)
            if cosim.errors:  # a logger that died could not record the end: the launcher does
                from flowform_cli.salvage import record_fault

                try:
                    done = record_fault(out, scenario.to_dict(), run_id, cosim.errors[0])
                except OSError as exc:  # e.g. the --out the logger could not write either
                    done = f"no recording: cannot write {out}: {exc.strerror or exc}"
                if done and not args.quiet:
                    print(f"flowform run: {done}", file=sys.stderr)
            if not args.quiet and out.exists():
                print(f"flowform run: the recording so far is in {out}", file=sys.stderr)
            return EXIT_FAILED
        arrived = cosim.summary.get("done") == "arrived"
        if args.realtime and not args.quiet:
            s = cosim.summary
            print(f"realtime: {s['ticks']} ticks, worst lateness {s['max_lateness'] * 1e3:.2f} ms, "
                  f"{s['late_ticks']} ticks later than 2 ms; the world under {s.get('scheduling', 'normal')} "
                  "scheduling", file=sys.stderr)
    if not args.quiet:
        from flowform_cli.report import print_report

        print_report(out, as_json=args.json)
    return EXIT_OK if arrived else EXIT_FAILED


def _foxglove_address(args: argparse.Namespace, secure: bool) -> tuple[str, int]:
    """The --foxglove address, checked before any process starts (one line)."""
    from flowform_services.bus import ServiceError
    from flowform_services.foxglove_live import is_loopback, parse_address

    try:
        host, port = parse_address(args.foxglove)
    except ServiceError as exc:
        raise UsageError(str(exc)) from None
    if secure and not is_loopback(host):
        raise UsageError(f"--foxglove {args.foxglove}: under --certs the Foxglove server listens on loopback only "
                         "(its clients cannot be authenticated: foxglove-sdk asks them for no certificate)")
    return host, port


def _foxglove_url(args: argparse.Namespace, secure: bool) -> str:
    host, port = _foxglove_address(args, secure)
    return f"{'wss' if secure else 'ws'}://{host}:{port}"


def _foxglove(args: argparse.Namespace, run_id: str) -> Any:
    """The live Foxglove server of an in-process run, or None."""
    if not args.foxglove:
        return None
    from flowform_services.bus import ServiceError
    from flowform_services.foxglove_live import FoxgloveLive

    _foxglove_address(args, False)
    try:
        live = FoxgloveLive(args.foxglove, f"flowform {run_id}")
    except ServiceError as exc:
        raise UsageError(str(exc)) from None
    if not args.quiet:
        print(f"flowform run: Foxglove WebSocket on {live.url}", file=sys.stderr)
    return live


def _view_target(args: argparse.Namespace) -> str | None:
    """None, "spawn" or the .rrd path of the live view; checked before any process starts."""
    if not (args.view or args.view_save):
        return None
    from flowform_rerun import import_rerun

    import_rerun()  # the install hint before any process starts
    if args.view:
        from flowform_rerun.session import check_display

        check_display()
        return "spawn"
    args.view_save.parent.mkdir(parents=True, exist_ok=True)
    return str(args.view_save)


def _cmd_replay(args: argparse.Namespace) -> int:
    from flowform_cli.replay import check_file, check_service, environment_note
    from flowform_protocol.recording import read_recording

    if args.service is None:
        if args.index is not None:
            raise UsageError("--index needs --service follower")
        diff, compared, rec, how = check_file(args.recording)
        where = f"all nodes in process, {how},"
    else:
        rec = read_recording(args.recording)
        try:
            diff, compared = check_service(rec, args.service, args.index)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        except RuntimeError as exc:
            print(f"flowform replay: error: {exc}", file=sys.stderr)
            return EXIT_FAILED
        where = f"service {args.service}" + (f" {args.index}" if args.index else "")
    if not compared:  # nothing compared is no evidence of a match
        raise RecordingError(f"{args.recording}: no ticks to replay ({rec.ticks} ticks, 0 topic-ticks compared)")
    note = " (truncated recording: checked the ticks it holds)" if rec.truncated else ""
    if diff is not None:
        # what the difference may come from: the recording's environment against this machine's
        print(one_line(f"flowform replay: {args.recording}: {diff}; {environment_note(rec)}", 1000), file=sys.stderr)
        return EXIT_FAILED
    print(f"{args.recording}: replay of {where} matches the recording bit for bit "
          f"({rec.ticks} ticks, {compared} topic-ticks compared){note}")
    return EXIT_OK


def _cmd_report(args: argparse.Namespace) -> int:
    from flowform_cli.report import print_report

    return EXIT_OK if print_report(args.recording, as_json=args.json) else EXIT_FAILED


def _cmd_info(args: argparse.Namespace) -> int:
    from flowform_cli.replay import describe_environment
    from flowform_protocol.recording import COLUMNS_ENCODING, read_recording

    rec = read_recording(args.recording)
    info = {
        "path": str(rec.path), "run_id": rec.run_id, "scenario": rec.scenario["name"],
        "seed": rec.scenario["seed"], "tc": rec.scenario["tc"], "n_robots": rec.n_robots,
        "ticks": rec.ticks, "complete": rec.complete, "incomplete_reason": rec.incomplete_reason,
        "truncated": rec.truncated, "truncation_reason": rec.truncation_reason,
        "topics": rec.counts(), "environment": rec.environment,  # {}: recorded before the record
        "encodings": sorted(set(rec.encodings.values())),
    }
    if args.json:
        print(json.dumps(info, indent=2))
        return EXIT_OK
    print(f"{info['path']}: run {info['run_id']}, scenario {info['scenario']} (seed {info['seed']}), "
          f"{info['n_robots']} robots, tc {info['tc']} s")
    print(f"  {info['ticks']} ticks ({info['ticks'] * info['tc']:.2f} s of sim time), "
          + ("complete" if rec.complete else f"INCOMPLETE: {rec.incomplete_reason}"))
    print("  environment: " + (describe_environment(rec.environment) if rec.environment
                               else "not recorded (recorded before flowform named its environment)"))
    if COLUMNS_ENCODING in info["encodings"]:
        print(f"  layout: {COLUMNS_ENCODING} (before 0.3.0; other tools cannot decode it: flowform migrate "
              "writes it in today's)")
    for topic, messages in info["topics"].items():
        print(f"  {topic:<24} {messages:>8} {'message' if messages == 1 else 'messages'}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
