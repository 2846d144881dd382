"""``flowform sweep CAMPAIGN.yaml --out DIR``: a campaign's runs on Dask, one row per run.

The driver expands the campaign (campaign.py), skips the runs whose row is already in
``DIR/rows/``, submits the rest to a Dask cluster (an embedded ``LocalCluster``, one worker
process per core, or ``--scheduler tcp://HOST:PORT``) and writes each result as it arrives.

Store (``DIR``):

* ``rows/<run_id>.json``: one file per finished run, written by the driver only, atomically
  (a temporary file renamed into place), after its recording.  A row is there whole or not at
  all, and a run id names one file, so a sweep killed at any moment and started again neither
  loses nor duplicates a row; a worker that dies mid-run only makes Dask run that task again
  elsewhere (the driver writes a result once, when its future completes).
* ``recordings/<run_id>.mcap`` with ``--keep-recordings`` (the worker sends the bytes back,
  so a remote cluster needs no shared disk); open one with ``flowform view``.
* ``results.csv``: the table (sweep_rows.py), rebuilt from the rows after every sweep in expansion order.
  CSV rather than Parquet: it needs nothing beyond the standard library (Parquet would need
  pyarrow, only in the viewer extra), every tool reads it, and with floats written as their
  shortest round-trip repr it is byte-identical whenever the rows are, which is how
  "the same campaign gives the same table" is checked.  Timing (wall time per run) is kept
  in the row files only, never in the table.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import sys
import time
import warnings
from pathlib import Path
from typing import Any

from flowform_cli.campaign import Campaign, RunSpec, crashed_row, execute_run, load_campaign
from flowform_cli.errors import EXIT_FAILED, EXIT_OK, UsageError
from flowform_cli.sweep_rows import TABLE, write_atomic, write_row, write_table


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("campaign", help="campaign YAML file (or `report`, then DIR)")
    p.add_argument("dir", nargs="?", type=Path, help="with `report`: the sweep's output directory")
    p.add_argument("--out", type=Path, help="output directory (rows, table, recordings)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="use this Dask scheduler instead of a LocalCluster")
    p.add_argument("--workers", type=int, help="LocalCluster worker processes (default: one per core)")
    p.add_argument("--keep-recordings", action="store_true", help="keep each run's MCAP in DIR/recordings/")
    p.add_argument("--limit", type=int, help="only the first N runs of the campaign")
    p.add_argument("--retry-crashed", action="store_true", help="run again the runs whose row says crashed")
    p.add_argument("--quiet", action="store_true", help="no progress output")


def run(args: argparse.Namespace) -> int:
    if args.campaign == "report" and args.dir is not None:
        from flowform_cli.sweep_report import write_report

        return write_report(args.dir)
    if args.dir is not None:
        raise UsageError(f"unexpected argument {args.dir} (the output directory is --out DIR)")
    if args.out is None:
        raise UsageError("--out DIR is required")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    if args.workers is not None and args.scheduler:
        raise UsageError("--workers sizes the LocalCluster; with --scheduler the cluster has its own workers")
    if args.limit is not None and args.limit < 1:
        raise UsageError(f"--limit must be >= 1, got {args.limit}")
    if args.scheduler and not args.scheduler.startswith(("tcp://", "tls://", "inproc://", "ws://", "wss://")):
        raise UsageError(f"--scheduler must be an address like tcp://HOST:8786, got '{args.scheduler}'")
    campaign = load_campaign(args.campaign)
    result = sweep(campaign, args.out, scheduler=args.scheduler, workers=args.workers,
                   keep_recordings=args.keep_recordings, limit=args.limit, retry_crashed=args.retry_crashed,
                   quiet=args.quiet)
    return EXIT_OK if result["crashed"] == 0 else EXIT_FAILED


def sweep(campaign: Campaign, out: Path, *, scheduler: str | None = None, workers: int | None = None,
          keep_recordings: bool = False, limit: int | None = None, retry_crashed: bool = False,
          quiet: bool = False) -> dict[str, Any]:
    """Run what is missing of ``campaign`` into ``out``; returns counts and rates."""
    runs = campaign.runs[:limit] if limit else campaign.runs
    rows_dir = out / "rows"
    rows_dir.mkdir(parents=True, exist_ok=True)
    if keep_recordings:
        (out / "recordings").mkdir(exist_ok=True)
    write_atomic(out / "campaign.json", json.dumps(
        {"name": campaign.name, "seed": campaign.seed, "campaign": str(campaign.path), "axes": campaign.axes,
         "runs": [r.run_id for r in runs]}, indent=1).encode())
    todo = [r for r in runs if _needs_run(rows_dir / f"{r.run_id}.json", retry_crashed)
            or (keep_recordings and not (out / "recordings" / f"{r.run_id}.mcap").exists())]
    progress = SweepProgress(len(runs), len(runs) - len(todo), enabled=not quiet)
    start = time.perf_counter()
    crashed = 0
    if todo:
        with _client(scheduler, workers) as (client, n_workers):
            progress.workers = n_workers
            crashed = _execute(client, todo, out, keep_recordings, progress)
    elapsed = time.perf_counter() - start
    counts = write_table(out, runs)
    rate = 60.0 * len(todo) / elapsed if todo and elapsed > 0 else 0.0
    summary = {"runs": len(runs), "executed": len(todo), "skipped": len(runs) - len(todo), "crashed": crashed,
               "elapsed": elapsed, "runs_per_minute": rate, **counts}
    progress.close()
    if not quiet:
        workers_text = f" on {progress.workers} workers" if todo else ""
        print(f"sweep {campaign.name}: {len(runs)} runs ({len(runs) - len(todo)} already done), {len(todo)} run in "
              f"{elapsed / 60.0:.1f} min{workers_text}: {rate:.1f} runs/min; {counts['ok']} reached the goal, "
              f"{counts['failed']} failed, {counts['crashed']} crashed; table {out / TABLE}")
    return summary


def _needs_run(row_file: Path, retry_crashed: bool) -> bool:
    if not row_file.exists():
        return True
    if not retry_crashed:
        return False
    return json.loads(row_file.read_text())["row"].get("status") == "crashed"


@contextlib.contextmanager
def _client(scheduler: str | None, workers: int | None):
    """A Dask client on the given scheduler, or on a LocalCluster it owns; (client, workers)."""
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout="15s")
        except (OSError, TimeoutError) as exc:
            raise UsageError(f"--scheduler {scheduler}: cannot connect: {exc}") from None
        try:
            n = len(client.scheduler_info().get("workers", {}))
            yield client, n
        finally:
            client.close()
        return
    n = workers or os.cpu_count() or 1
    with warnings.catch_warnings():  # its HTTP server moves to a free port when 8787 is taken: fine
        warnings.filterwarnings("ignore", message="Port .* is already in use", category=UserWarning)
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=logging.ERROR)
    client = Client(cluster)
    try:
        yield client, n
    finally:
        client.close()
        cluster.close()


def _execute(client: Any, todo: list[RunSpec], out: Path, keep: bool, progress: SweepProgress) -> int:
    """Submit every run, write each row as its future completes; the number that crashed."""
    from distributed import as_completed

    futures = {client.submit(execute_run, spec, keep, key=f"flowform-run-{spec.run_id}", pure=False): spec
               for spec in todo}
    crashed = 0
    for future in as_completed(list(futures)):
        spec = futures.pop(future)
        try:
            result = future.result()
        except Exception as exc:  # the task itself failed on the cluster (e.g. its workers kept dying)
            result = {"run_id": spec.run_id, "wall_time": None, "mcap": None, "extra": {"scenario": spec.scenario},
                      "row": crashed_row(exc)}
        future.release()
        crashed += result["row"]["status"] == "crashed"
        write_row(out, spec, result)
        progress.advance(result["row"]["status"])
    return crashed


class SweepProgress:
    """A bar with runs done, failures, runs per minute and ETA: rewritten in place on a
    terminal (at most 4 times a second), a plain line every 5 % (or 30 s) otherwise."""

    def __init__(self, total: int, done: int, enabled: bool = True, stream: Any = None) -> None:
        self.stream = stream or sys.stderr
        self.total, self.done, self.skipped = total, done, done
        self.failed = self.crashed = 0
        self.enabled = enabled
        self.tty = self.enabled and self.stream.isatty() and not os.environ.get("CI")
        self.start = time.monotonic()
        self._last = 0.0
        self._last_line = -1
        self._shown = False
        self.workers = 0

    def advance(self, status: str) -> None:
        self.done += 1
        self.failed += status == "failed"
        self.crashed += status == "crashed"
        if not self.enabled:
            return
        now = time.monotonic()
        fresh = self.done - self.skipped
        elapsed = now - self.start
        rate = fresh / elapsed * 60.0 if elapsed > 0 else 0.0
        left = self.total - self.done
        eta = left / (rate / 60.0) if rate > 0 else float("inf")
        text = (f"{self.done}/{self.total} runs  {self.failed} failed  {self.crashed} crashed  "
                f"{rate:.1f} runs/min  ETA {_duration(eta)}")
        if self.tty:
            if now - self._last < 0.25 and self.done < self.total:
                return
            self._last = now
            width = 24
            filled = round(width * self.done / max(self.total, 1))
            self.stream.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {text} ")
            self._shown = True
        else:
            step = max(1, self.total // 20)
            if self.done // step == self._last_line and now - self._last < 30.0 and self.done < self.total:
                return
            self._last, self._last_line = now, self.done // step
            self.stream.write(f"sweep: {text}\n")
        self.stream.flush()

    def close(self) -> None:
        if self._shown:
            self.stream.write("\n")
            self.stream.flush()


def _duration(seconds: float) -> str:
    if seconds == float("inf"):
        return "?"
    seconds = round(seconds)
    return f"{seconds // 60}m{seconds % 60:02d}s" if seconds >= 60 else f"{seconds}s"




def bench_scaling(campaign_path: Path, runs: int = 24, repeats: int = 2) -> dict[str, float]:
    """``flowform bench sweep``: the first ``runs`` runs of the campaign on a LocalCluster of 1
    and of 2 workers, alternating, each pass into a fresh directory; prints runs/min of each
    pass and the ratio of the medians (cluster start-up included, as a user sees it), and
    checks that both give the same table."""
    import statistics
    import tempfile

    campaign = load_campaign(campaign_path)
    rates: dict[int, list[float]] = {1: [], 2: []}
    tables: dict[int, bytes] = {}
    print(f"sweep scaling: first {runs} runs of {campaign_path}, {repeats} alternating passes per worker count")
    for k in range(repeats):
        for workers in (1, 2):
            with tempfile.TemporaryDirectory(prefix="flowform-bench-sweep-") as tmp:
                result = sweep(campaign, Path(tmp), workers=workers, limit=runs, quiet=True)
                tables[workers] = (Path(tmp) / TABLE).read_bytes()
            rates[workers].append(result["runs_per_minute"])
            print(f"  pass {k + 1}, {workers} worker{'s' if workers > 1 else ' '}: {result['elapsed']:6.1f} s, "
                  f"{result['runs_per_minute']:6.1f} runs/min")
    one, two = statistics.median(rates[1]), statistics.median(rates[2])
    print(f"  median runs/min: 1 worker {one:.1f}, 2 workers {two:.1f}: scaling {two / one:.2f}x; "
          f"tables {'identical' if tables[1] == tables[2] else 'DIFFER'}")
    return {"one": one, "two": two, "ratio": two / one}
