"""A sweep's store (``DIR``, see flowform_cli/sweep.py): row files written atomically by the
driver, and the CSV table rebuilt from them."""

from __future__ import annotations

import csv
import io
import json
import math
import os
from pathlib import Path
from typing import Any

from flowform_cli.campaign import RunSpec

TABLE = "results.csv"
#: the table's first columns; the axis columns, then the report's keys follow, sorted
LEAD_COLUMNS = ["run_id", "index", "field", "field_seed", "seed", "repeat", "planner", "obstacle_model",
                "followers", "status", "outcome", "outcome_message", "error"]


def write_row(out: Path, spec: RunSpec, result: dict[str, Any]) -> None:
    """The run's recording (if any), then its row file: both atomically."""
    if result.get("mcap") is not None:
        write_atomic(out / "recordings" / f"{spec.run_id}.mcap", result["mcap"])
    scenario = spec.scenario
    lead = scenario["leader"]
    row = {"run_id": spec.run_id, "index": spec.index, **spec.params,
           "planner": lead.get("planner", "panel"), "obstacle_model": scenario.get("obstacle_model", "circle"),
           "followers": len(scenario["formation"]["followers"]), **result["row"]}
    record = {"row": row, "extra": result.get("extra", {}), "timing": {"wall_time": result.get("wall_time")}}
    write_atomic(out / "rows" / f"{spec.run_id}.json", json.dumps(_finite(record), allow_nan=False).encode())


def _finite(value: Any) -> Any:
    """NaN and infinities (not JSON) as None, all the way down."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite(v) for v in value]
    return value


def write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def read_rows(out: Path, run_ids: list[str] | None = None) -> list[dict[str, Any]]:
    """The row files of ``out`` (all, or those of ``run_ids`` that exist), in expansion order."""
    rows_dir = out / "rows"
    if run_ids is None:
        files = sorted(rows_dir.glob("*.json"))
    else:
        files = [rows_dir / f"{r}.json" for r in run_ids if (rows_dir / f"{r}.json").exists()]
    records = [json.loads(f.read_text()) for f in files]
    return sorted(records, key=lambda rec: rec["row"]["index"])


def write_table(out: Path, runs: list[RunSpec]) -> dict[str, int]:
    """Rebuild ``results.csv`` from the row files of ``runs``; counts by status."""
    rows = [rec["row"] for rec in read_rows(out, [r.run_id for r in runs])]
    axis_columns = sorted({k for r in runs for k in r.params} - set(LEAD_COLUMNS))
    metric_columns = sorted({k for row in rows for k in row} - set(LEAD_COLUMNS) - set(axis_columns))
    columns = LEAD_COLUMNS[:9] + axis_columns + LEAD_COLUMNS[9:] + metric_columns
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([_cell(row.get(c)) for c in columns])
    write_atomic(out / TABLE, text.getvalue().encode())
    statuses = [row["status"] for row in rows]
    return {"ok": statuses.count("ok"), "failed": statuses.count("failed"), "crashed": statuses.count("crashed"),
            "missing": len(runs) - len(rows)}


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, dict)):
        return json.dumps(value, separators=(",", ":"))
    return str(value)
