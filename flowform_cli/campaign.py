"""Campaign files: a base scenario and the axes to vary, expanded into runs; and one run.

A campaign is YAML::

    name: panel-vs-apf            # letters, digits, '_', '.', '-'
    seed: 2026                    # the campaign seed: every field's and every run's seed comes from it
    base: ../scenarios/paper.yaml # optional with `fields`: a scenario file, relative to this file
    fields:                       # optional: random obstacle fields (flowform/random_fields.py)
      count: 200                  # fields 0..count-1 (or `seeds: [...]`: those random_field seeds)
      obstacles: [1, 4]           # least and most obstacles per field
      size: [2, 5]                # obstacle size range, m
      spread: 6                   # obstacle centres within this of the cluster's, m
      length: 60                  # start-goal distance, m
      speed: 1.0                  # free-stream speed, m/s
    set:                          # scenario keys for every run (dotted paths)
      tc: 0.02
    axes:                         # dotted key -> values; every combination for every field
      leader.planner: [panel, apf]
      field.obstacles: [[1, 4], [5, 8]]
    repeats: 1                    # noise seeds per field and combination

Keys in ``set`` and ``axes`` are scenario keys (``duration``, ``obstacle_model``,
``estimator.bearing_noise_var``, ``leader.planner``, ``leader.apf.influence``, ...), or
``followers`` (the formation size, as ``flowform run --followers``), or ``field.<key>`` (a
``fields`` parameter).  Every run is validated while the campaign is expanded, so a bad key
stops the sweep before any run, with one line naming it.

Seeds.  Field f uses ``random_field`` seed ``derive_seed(seed, "campaign-field", f)`` (or
``fields.seeds[f]``); its run seed (measurement noise) is ``derive_seed(seed, "campaign-run",
f, repeat)``, the same for every axis value, so the planners meet the same fields *and* the
same noise (common random numbers: paired differences have less variance).

A run's id is a hash of its normalised scenario and parameters: the same run has the same id
in every expansion, which is what makes a sweep resumable.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import itertools
import json
import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from flowform import safe_yaml
from flowform.random_fields import random_field
from flowform.randomness import derive_seed
from flowform.scenario import ScenarioError, load_scenario, scenario_from_dict

TOP_KEYS = {"name", "seed", "base", "fields", "set", "axes", "repeats", "description"}
FIELD_DEFAULTS: dict[str, Any] = {"count": None, "seeds": None, "obstacles": [1, 4], "size": [2.0, 5.0],
                                  "spread": 6.0, "length": 60.0, "speed": 1.0, "model": "circle"}
#: leader path kept in each row file (for the failure gallery): one point per this many seconds
PATH_SAMPLE = 0.5


class CampaignError(ScenarioError):
    """A bad campaign file: one line naming the file and the key (exit 2)."""


@dataclass(frozen=True)
class RunSpec:
    """One run of a campaign: its place in the expansion, id, parameters and scenario."""

    index: int
    run_id: str
    params: dict[str, Any]
    scenario: dict[str, Any]


@dataclass(frozen=True)
class Campaign:
    name: str
    seed: int
    path: Path
    axes: dict[str, list[Any]]
    runs: list[RunSpec]


def load_campaign(path: str | Path) -> Campaign:
    """Read, validate and expand a campaign file (raises :class:`CampaignError`)."""
    path = Path(path)
    try:
        raw = safe_yaml.load(safe_yaml.read_text(path))  # bounded, no duplicate keys (flowform/limits.py)
    except OSError as exc:
        raise CampaignError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except safe_yaml.InputError as exc:
        raise CampaignError(f"{path}: {exc}") from None
    except yaml.YAMLError as exc:
        raise CampaignError(f"{path}: not valid YAML: {getattr(exc, 'problem', None) or exc}") from None
    return expand(raw, path)


def expand(raw: Any, path: Path) -> Campaign:
    """The campaign's runs in a fixed order: field by field, then axis combination, then repeat."""
    def fail(key: str, message: str) -> None:
        raise CampaignError(f"{path}: {key}: {message}")

    if not isinstance(raw, dict):
        fail("(top level)", "expected a mapping")
    for key in raw:
        if key not in TOP_KEYS:
            fail(str(key), f"unknown key; known: {', '.join(sorted(TOP_KEYS))}")
    name = raw.get("name", path.stem)
    if not isinstance(name, str) or not name or not all(c.isalnum() or c in "_.-" for c in name):
        fail("name", "must be letters, digits, '_', '.' or '-'")
    seed = raw.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        fail("seed", f"expected an integer >= 0, got {seed!r}")
    repeats = raw.get("repeats", 1)
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        fail("repeats", f"expected an integer >= 1, got {repeats!r}")
    settings = raw.get("set") or {}
    axes = raw.get("axes") or {}
    for key, value in (("set", settings), ("axes", axes)):
        if not isinstance(value, dict):
            fail(key, "expected a mapping of dotted keys")
    for key, values in axes.items():
        if not isinstance(values, list) or not values:
            fail(f"axes.{key}", "expected a non-empty list of values")
        if key in settings:
            fail(f"axes.{key}", "is also in `set`")
    for key in list(settings) + list(axes):
        if key in ("seed", "name") or key.startswith("field.count") or key.startswith("field.seeds"):
            fail(key, "is set by the campaign, not per run")

    base = None
    if raw.get("base") is not None:
        if not isinstance(raw["base"], str):
            fail("base", "expected a scenario file path")
        base = load_scenario(path.parent / raw["base"]).to_dict()
    fields = raw.get("fields")
    if fields is None and base is None:
        fail("base", "a campaign needs a base scenario, random `fields`, or both")
    field_seeds: list[int | None] = [None]
    field_params: dict[str, Any] = {}
    if fields is not None:
        if not isinstance(fields, dict):
            fail("fields", "expected a mapping")
        for key in fields:
            if key not in FIELD_DEFAULTS:
                fail(f"fields.{key}", f"unknown key; known: {', '.join(FIELD_DEFAULTS)}")
        field_params = {**FIELD_DEFAULTS, **fields}
        if (field_params["count"] is None) == (field_params["seeds"] is None):
            fail("fields", "give exactly one of `count` and `seeds`")
        if field_params["seeds"] is not None:
            seeds = field_params["seeds"]
            if not isinstance(seeds, list) or not all(isinstance(s, int) and s >= 0 for s in seeds):
                fail("fields.seeds", "expected a list of integers >= 0")
            field_seeds = list(seeds)
        else:
            count = field_params["count"]
            if isinstance(count, bool) or not isinstance(count, int) or count < 1:
                fail("fields.count", f"expected an integer >= 1, got {count!r}")
            field_seeds = [derive_seed(seed, "campaign-field", f) for f in range(count)]
        del field_params["count"], field_params["seeds"]

    names = list(axes)
    runs: list[RunSpec] = []
    ids: dict[str, int] = {}
    for f, field_seed in enumerate(field_seeds):
        for combo in itertools.product(*(axes[k] for k in names)):
            chosen = {**settings, **dict(zip(names, combo, strict=True))}
            for repeat in range(repeats):
                run_seed = derive_seed(seed, "campaign-run", f, repeat)
                where = ", ".join(f"{k}={show(v)}" for k, v in zip(names, combo, strict=True))
                origin = f"{path}: run {len(runs)} (field {f}" + (f", {where}" if where else "") + ")"
                scenario = _scenario(base, field_seed, field_params, chosen, run_seed, origin)
                params: dict[str, Any] = {"field": f if fields is not None else None, "field_seed": field_seed,
                                          "seed": run_seed, "repeat": repeat}
                params.update({k: v for k, v in zip(names, combo, strict=True)})
                run_id = _run_id(scenario, params)
                if run_id in ids:
                    fail("axes", f"runs {ids[run_id]} and {len(runs)} are the same run ({origin})")
                ids[run_id] = len(runs)
                runs.append(RunSpec(len(runs), run_id, params, scenario))
    return Campaign(name, seed, path, {k: list(v) for k, v in axes.items()}, runs)


def _scenario(base: dict[str, Any] | None, field_seed: int | None, field_params: dict[str, Any],
              chosen: dict[str, Any], run_seed: int, origin: str) -> dict[str, Any]:
    """The normalised scenario of one run."""
    fp = dict(field_params)
    for key, value in chosen.items():
        if key.startswith("field."):
            sub = key[len("field."):]
            if sub not in fp:
                raise CampaignError(f"{origin}: {key}: unknown field key; known: {', '.join(sorted(fp))}")
            fp[sub] = value
    if field_seed is not None:
        try:
            field = _field(field_seed, json.dumps(fp, sort_keys=True))
        except (TypeError, ValueError) as exc:
            raise CampaignError(f"{origin}: fields: {exc}") from None
        raw = copy.deepcopy(field) if base is None else _on_field(base, field)
    else:
        raw = copy.deepcopy(base)
    followers = None
    for key, value in chosen.items():
        if key == "followers":
            followers = value
        elif not key.startswith("field."):
            _assign(raw, key, value, origin)
    raw["seed"] = run_seed
    try:
        scenario = scenario_from_dict(raw, origin)
        if followers is not None:
            if isinstance(followers, bool) or not isinstance(followers, int):
                raise CampaignError(f"{origin}: followers: expected an integer, got {followers!r}")
            scenario = scenario.with_overrides(followers=followers)
    except CampaignError:
        raise
    except ScenarioError as exc:
        raise CampaignError(str(exc)) from None
    return scenario.to_dict()


@functools.lru_cache(maxsize=64)
def _field(seed: int, params: str) -> dict[str, Any]:
    """random_field for a seed and the fields parameters (JSON), drawn once for all the axis
    values that share it (callers copy it before changing it)."""
    fp = json.loads(params)
    return random_field(seed, tuple(fp["obstacles"]), model=fp["model"], length=float(fp["length"]),
                        spread=float(fp["spread"]), size=tuple(fp["size"]), speed=float(fp["speed"]))


def _on_field(base: dict[str, Any], field: dict[str, Any]) -> dict[str, Any]:
    """The base scenario on a generated field: the field's obstacles, flow, start and goal;
    the base's follower start offsets turned with the start heading."""
    raw = copy.deepcopy(base)
    raw["obstacles"], raw["flow"] = copy.deepcopy(field["obstacles"]), copy.deepcopy(field["flow"])
    turn = field["leader"]["start"][2] - raw["leader"]["start"][2]
    c, s = math.cos(turn), math.sin(turn)
    for f in raw["formation"]["followers"]:
        x, y = f["start_offset"]
        f["start_offset"] = [c * x - s * y, s * x + c * y]
        f["heading"] = None
    raw["leader"]["start"], raw["leader"]["goal"] = field["leader"]["start"], field["leader"]["goal"]
    return raw


def _assign(raw: dict[str, Any], key: str, value: Any, origin: str) -> None:
    """raw[a][b][c] = value for the dotted key "a.b.c" (missing mappings are created; the
    scenario's validation then names a key that does not exist)."""
    parts = key.split(".")
    node = raw
    for part in parts[:-1]:
        nxt = node.setdefault(part, {})
        if not isinstance(nxt, dict):
            raise CampaignError(f"{origin}: {key}: '{part}' is not a mapping")
        node = nxt
    node[parts[-1]] = copy.deepcopy(value)


def _run_id(scenario: dict[str, Any], params: dict[str, Any]) -> str:
    text = json.dumps({"scenario": scenario, "params": params}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def show(value: Any) -> str:
    """An axis value as text: strings as they are, anything else as JSON."""
    return json.dumps(value) if not isinstance(value, str) else value


# --- one run (on a Dask worker) -------------------------------------------------------------------

def execute_run(spec: RunSpec, keep_recording: bool = False) -> dict[str, Any]:
    """Run one campaign run in process and return its result (never raises): ``row`` (the
    report's keys, flattened, plus ``status``, ``error`` and path figures), ``extra`` (the
    scenario and a sampled leader path, for the report's gallery), ``wall_time`` and, with
    ``keep_recording``, the MCAP bytes.  ``status``: ``ok`` (reached the goal, no collision),
    ``failed`` (the run ended otherwise) or ``crashed`` (an exception; ``error`` says which)."""
    from flowform_cli.report import report_metrics
    from flowform_cli.runner import run_in_process
    from flowform_protocol.recording import read_recording
    from flowform_protocol.tables import pose_array

    start = time.perf_counter()
    extra: dict[str, Any] = {"scenario": spec.scenario}
    mcap = None
    try:
        scenario = scenario_from_dict(spec.scenario, f"run {spec.run_id}")
        with tempfile.TemporaryDirectory(prefix="flowform-sweep-") as tmp:
            out = Path(tmp) / "run.mcap"
            run_in_process(scenario, out, run_id=f"run-{spec.run_id}")
            rec = read_recording(out)
            if keep_recording:
                mcap = out.read_bytes()
        metrics = report_metrics(rec)
        xy = pose_array(rec.messages, 1)[:, :2]
        row = flatten(metrics)
        row["recording_run_id"], row["scenario_name"] = row.pop("run_id"), row.pop("scenario")
        lead = scenario.leader
        straight = float(np.hypot(lead["goal"][0] - lead["start"][0], lead["goal"][1] - lead["start"][1]))
        length = float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1)))
        row.update({"path_length": length, "straight_line": straight,
                    "path_ratio": length / straight if metrics["goal_reached"] else None,
                    "final_x": float(xy[-1, 0]), "final_y": float(xy[-1, 1]),
                    "final_goal_distance": float(np.hypot(xy[-1, 0] - lead["goal"][0], xy[-1, 1] - lead["goal"][1]))})
        for key in ("max_bearing_estimation_error", "max_distance_estimation_error", "rms_distance_error",
                    "rms_bearing_error"):
            values = [fm[key] for fm in metrics["followers"].values() if fm[key] is not None]
            row[f"worst.{key}"] = max(values) if values else None
        ok = metrics["goal_reached"] and metrics["collisions"] == 0
        row.update(status="ok" if ok else "failed", error=None)
        step = max(1, round(PATH_SAMPLE / scenario.tc))
        extra["leader_path"] = np.round(np.vstack([xy[::step], xy[-1:]]), 3).tolist()
    except Exception as exc:  # a crashed run is a row, never the end of the sweep
        row = crashed_row(exc)
    return {"run_id": spec.run_id, "row": row, "extra": extra, "wall_time": time.perf_counter() - start,
            "mcap": mcap}


def crashed_row(exc: BaseException) -> dict[str, Any]:
    """The table row of a run that raised ``exc``: its status and the error's first line."""
    return {"status": "crashed", "outcome": "crashed", "error": f"{type(exc).__name__}: {exc}".splitlines()[0]}


def flatten(metrics: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """{"followers": {"2": {"x": 1}}} -> {"followers.2.x": 1}."""
    out: dict[str, Any] = {}
    for key, value in metrics.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, f"{name}."))
        else:
            out[name] = value
    return out
