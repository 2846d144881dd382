"""Scenario files: parsing, defaults and validation.

A scenario is YAML (or the same structure as JSON).  Loading normalises it into a plain dict
with every default filled in (:meth:`Scenario.to_dict`), which is what recordings embed, so a
recording alone is enough to rebuild the run.  Every problem is reported as one
:class:`ScenarioError` line ``<file>: <key.path>: <what is wrong>``.

Angles may be written as numbers (radians) or as multiples of pi: ``7pi/4``, ``-pi/4``,
``3*pi/2``.

The free stream may be aimed instead of given as ``[u, v]``: ``{speed: S, toward: goal}``,
``{speed: S, toward: [x, y]}`` or ``{speed: S, heading: ANGLE}``.  Loading turns it into the
vector of length S from the leader's start towards the target (or along the heading), so the
normalised scenario (and every recording) holds ``[u, v]`` as before.
"""

from __future__ import annotations

import copy
import difflib
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from flowform import fpmath as fm
from flowform import limits, safe_yaml
from flowform.control import TransientParams
from flowform.conventions import BEARING_REFERENCE, wrap
from flowform.excitation import ExcitationParams
from flowform.fitting import FitError
from flowform.geometry import inside_polygon
from flowform.motion import Motion, build_motion
from flowform.obstacles import DEFAULT_MODEL, MODELS, Obstacle, ObstacleSpec, Outline, build_bodies, build_obstacle
from flowform.panel import PanelField
from flowform.safety import SafetyParams


class ScenarioError(ValueError):
    """A scenario file is invalid; the message is one line naming the file and key."""


# Defaults for every optional key; a key absent here is required or not allowed.
DEFAULTS: dict[str, Any] = {
    "name": "scenario",
    "seed": 0,
    "tc": 0.01,
    "duration": 300.0,
    "panels_per_obstacle": 10,
    "robot": {"radius": 0.2, "safety_margin": 1.0},
    "flow": {"free_stream": [0.0, 0.0]},
    "leader": {
        "max_speed": 1.0,
        "max_turn_rate": 1.5,
        "heading_gain": 3.0,
        "capture_radius": 1.0,
        "stagnation_speed": 0.02,
    },
    "formation": {
        "gains": [0.15, 0.25],
        "max_speed": 2.0,
        "max_turn_rate": 3.0,
        "min_bearing_sine": 0.1,
        "followers": [],
        # The smooth transient near the singular set (control.py); enabled: false is the paper's law.
        "transient": {"enabled": True, "enter_sine": 0.05, "exit_sine": 0.5, "turn_rate": 2.5,
                      "max_acceleration": 2.0, "max_angular_acceleration": 6.0, "knee": 0.8,
                      "reverse_speed": 0.15},
        # The observability-aware bearing excitation (excitation.py).
        "excitation": {"enabled": False, "amplitude": 0.25, "period": 6.0, "window": 10.0,
                       "sigma_on": 0.06, "sigma_off": 0.03},
        # Formation transformations (reference.py): [{t, followers: [{robot, distance, bearing}]}]
        "schedule": [],
        "transition_time": 10.0,  # s, of the smooth reference from one setpoint to the next
        "on_loss": "abort",  # a lost follower: "abort" the run, or "relink" the cascade around it
    },
    "estimator": {
        "bearing_noise_var": 0.03,
        "heading_noise_var": 0.03,
        "initial_distance": 1.0,
        "initial_std": [1.0, 0.3, 0.3],
        "process_std": [0.01, 0.01, 0.01],
        "observability_threshold": 0.02,
        "sigma_alpha": 0.5,
        "sigma_beta": 2.0,
        "sigma_kappa": 0.0,
        # who runs the followers' filters: "filterpy" (one UKF per follower, the reference) or
        # "batched" (flowform/batched_estimator.py: all at once; equal to rounding, not bits)
        "implementation": "batched",
    },
    # Every robot's safety layer (flowform/safety.py): a barrier-function filter on (v, omega)
    # that acts only near an obstacle (within sensing_range of the robot).
    "safety": {
        "enabled": True,
        "margin": 0.1,          # d, m kept beyond the robot's disc
        "lookahead": 0.1,       # l, m
        "lateral": 0.02,        # l_y, m
        "gamma": 5.0,           # 1/s
        "sensing_range": 3.0,   # m
    },
}
FOLLOWER_DEFAULTS: dict[str, Any] = {"heading": None, "initial_distance": None}
# `obstacle_model` and `obstacles[].model` are kept in the normalised dict only where they differ
# from the default (the paper's `circle`, resp. the top-level model), so a scenario that does not
# use them normalises, and records, exactly as before they existed.
OBSTACLE_DEFAULTS: dict[str, Any] = {"name": None, "closed": True, "panels": None, "model": None, "motion": None}
#: obstacles[].motion by type: (defaults, required keys).
MOTION_KEYS: dict[str, tuple[dict[str, Any], set[str]]] = {
    "velocity": ({}, {"velocity"}),
    "waypoints": ({"loop": False}, {"points", "speed"}),
}
#: leader.planner: the panel method (the paper) or the artificial potential field baseline.
PLANNERS = ("panel", "apf")
#: leader.apf, the potential field's parameters (flowform/apf.py): the conic pull d* k_att is
#: 1 m/s (the leader's max speed); a body's push equals it at rho = 1.1 m.
APF_DEFAULTS: dict[str, Any] = {
    "attractive_gain": 0.2,    # k_att, 1/s
    "attractive_range": 5.0,   # d*, m: quadratic within, conic beyond
    "repulsive_gain": 2.0,     # eta, m^3/s
    "influence": 4.0,          # rho_0, m: no push from a body farther than this
    "stall_time": 10.0,        # s: the stall detector's window
    "stall_distance": 0.5,     # m: less progress than this over the window is a stall
}
ALLOWED_TOP = {"name", "seed", "tc", "duration", "panels_per_obstacle", "robot", "flow",
               "obstacles", "obstacle_model", "leader", "formation", "estimator", "safety",
               "description"}

_PI_RE = re.compile(r"^\s*([+-]?\d*\.?\d*)\s*\*?\s*pi\s*(?:/\s*(\d+\.?\d*))?\s*$")


@dataclass(frozen=True)
class FollowerSpec:
    """Follower i (i >= 2) follows robot i-1.

    ``start_offset`` is its start position minus the leader R1's start (world frame);
    ``distance``/``bearing`` are the desired rho_d / phi_d (conventions.py).
    """

    index: int
    start_offset: np.ndarray
    heading: float
    distance: float
    bearing: float
    initial_distance: float


@dataclass(frozen=True)
class Scenario:
    """A validated scenario.  Build it with :func:`load_scenario` or :func:`scenario_from_dict`."""

    data: dict[str, Any]
    origin: str

    # -- convenience views of `data` (one source of truth) --------------------------------
    @property
    def name(self) -> str:
        return self.data["name"]

    @property
    def seed(self) -> int:
        return self.data["seed"]

    @property
    def tc(self) -> float:
        return self.data["tc"]

    @property
    def duration(self) -> float:
        return self.data["duration"]

    @property
    def max_ticks(self) -> int:
        return round(self.duration / self.tc)

    @property
    def robot_radius(self) -> float:
        return self.data["robot"]["radius"]

    @property
    def clearance(self) -> float:
        return self.data["robot"]["radius"] + self.data["robot"]["safety_margin"]

    @property
    def flow(self) -> dict[str, Any]:
        return self.data["flow"]

    @property
    def leader(self) -> dict[str, Any]:
        return self.data["leader"]

    @property
    def formation(self) -> dict[str, Any]:
        return self.data["formation"]

    @property
    def estimator(self) -> dict[str, Any]:
        return self.data["estimator"]

    @property
    def n_robots(self) -> int:
        return 1 + len(self.data["formation"]["followers"])

    @property
    def followers(self) -> list[FollowerSpec]:
        est = self.data["estimator"]
        out = []
        for k, f in enumerate(self.data["formation"]["followers"]):
            out.append(FollowerSpec(
                index=k + 2,
                start_offset=np.array(f["start_offset"], dtype=float),
                heading=f["heading"],
                distance=f["distance"],
                bearing=f["bearing"],
                initial_distance=f["initial_distance"] if f["initial_distance"] is not None
                else est["initial_distance"],
            ))
        return out

    def start_poses(self) -> np.ndarray:
        """(n, 3) initial poses of robots 1..n."""
        lead = np.array(self.leader["start"], dtype=float)
        poses = [lead]
        for f in self.followers:
            poses.append(np.array([lead[0] + f.start_offset[0], lead[1] + f.start_offset[1], f.heading]))
        return np.array(poses)

    def obstacle_model(self, k: int) -> str:
        """The model of obstacles[k]: its own ``model``, else ``obstacle_model``, else circle."""
        return self.data["obstacles"][k].get("model", self.data.get("obstacle_model", DEFAULT_MODEL))

    def obstacle_specs(self) -> list[ObstacleSpec]:
        """Every obstacle's outline, name, panel count and model, in scenario order."""
        return [ObstacleSpec(Outline(np.array(o["points"], dtype=float), o["closed"]), o["name"],
                             o["panels"] or self.data["panels_per_obstacle"], self.obstacle_model(k),
                             moving=bool(o.get("motion")))
                for k, o in enumerate(self.data["obstacles"])]

    def obstacles(self) -> list[Obstacle]:
        """The bodies the flow goes around: fitted and inflated obstacles, those with
        overlapping safety boundaries merged into one (see flowform.obstacles for the models,
        the safety rule and the merging)."""
        return build_bodies(self.obstacle_specs(), self.clearance)

    def safety(self, role: str) -> SafetyParams | None:
        """The safety layer's parameters for the leader or a follower (None when disabled)."""
        return safety_params(self.data["safety"], self.data, role) if self.data["safety"]["enabled"] else None

    def transient(self) -> TransientParams | None:
        """The smooth transient's parameters (None: the paper's law)."""
        tr = dict(self.data["formation"]["transient"])
        return TransientParams(**{k: v for k, v in tr.items() if k != "enabled"}) if tr.pop("enabled") else None

    def excitation(self) -> ExcitationParams:
        return ExcitationParams(**self.data["formation"]["excitation"])

    def motions(self) -> dict[int, Motion]:
        """The motion of every moving obstacle, by its index in ``obstacles``."""
        return {k: build_motion(o["motion"], np.array(o["points"]))
                for k, o in enumerate(self.data["obstacles"]) if o.get("motion")}

    def to_dict(self) -> dict[str, Any]:
        """The normalised scenario (all defaults filled in), safe to serialise as JSON."""
        return copy.deepcopy(self.data)

    def with_overrides(self, seed: int | None = None, followers: int | None = None,
                       duration: float | None = None, late_join: int | None = None) -> Scenario:
        """A copy with another seed, duration, formation size and/or number of late-join slots.

        Extra followers repeat the last follower spec; follower i starts at its desired slot
        (distance, bearing) behind robot i-1's start, at twice the desired distance, with
        robot i-1's start heading, so every added robot starts behind its own leader.
        """
        data = self.to_dict()
        if seed is not None:
            data["seed"] = seed
        if duration is not None:
            data["duration"] = duration
        if followers is not None:
            specs = data["formation"]["followers"]
            if followers < 0:
                raise ScenarioError(f"{self.origin}: --followers: must be >= 0, got {followers}")
            if followers > limits.MAX_FOLLOWERS:
                raise ScenarioError(f"{self.origin}: --followers: at most {limits.MAX_FOLLOWERS}, "
                                    f"got {_clip(followers)}")
            if followers > len(specs) and not specs:
                raise ScenarioError(f"{self.origin}: formation.followers: no follower to repeat")
            starts = [np.array(data["leader"]["start"], dtype=float)]
            for f in specs:
                starts.append(np.array([starts[0][0] + f["start_offset"][0], starts[0][1] + f["start_offset"][1],
                                        f["heading"]]))
            while len(specs) < followers:
                nxt = copy.deepcopy(specs[-1])
                lead = starts[-1]
                # the follower sees its leader at bearing phi_d: line of sight theta + pi/2 + phi_d
                sight = lead[2] + BEARING_REFERENCE + nxt["bearing"]
                gap = 2.0 * nxt["distance"]
                start = np.array([lead[0] - gap * fm.cos(sight), lead[1] - gap * fm.sin(sight), lead[2]])
                nxt["start_offset"] = [float(start[0] - starts[0][0]), float(start[1] - starts[0][1])]
                nxt["heading"] = float(lead[2])
                specs.append(nxt)
                starts.append(start)
            del specs[followers:]
        if late_join is not None:
            data["formation"]["late_join"] = late_join
        return scenario_from_dict(data, self.origin)


def setpoint_problem(formation: dict[str, Any], robot: int, bearing: float) -> str | None:
    """Why a desired bearing of follower ``robot`` cannot be set (None if it can): it puts the
    leader abeam (B(s) singular), or, as a transformation, it is on the other side of the
    abeam line than the follower's desired bearing at the start, so the reference would cross
    the singular set (a follower does not change sides at runtime)."""
    if abs(fm.sin(bearing)) < formation["min_bearing_sine"]:
        return (f"desired bearing {bearing:.4g} rad puts the leader abeam, where the controller is singular "
                "(|sin(phi)| < formation.min_bearing_sine)")
    start = formation["followers"][robot - 2]["bearing"]
    if fm.sin(start) * fm.sin(bearing) < 0.0:
        return (f"desired bearing {bearing:.4g} rad puts the leader {'behind' if fm.sin(bearing) > 0 else 'ahead'} "
                f"while follower {robot} starts with it {'behind' if fm.sin(start) > 0 else 'ahead'}: the "
                "transition would cross the abeam bearings, where the controller is singular")
    return None


def parse_setpoints(text: str, formation: dict[str, Any]) -> list[dict[str, Any]]:
    """The changes of a live formation command ``"3:0.9,3pi/2;2:1.2,7pi/4"`` (robot:distance,bearing
    separated by ';' or whitespace), checked against ``formation`` like schedule entries;
    ValueError with one line naming the part that is wrong."""
    parts = [p for p in re.split(r"[;\s]+", text.strip()) if p]
    if not parts:
        raise ValueError("--set: expected ROBOT:DISTANCE,BEARING (e.g. 3:0.9,3pi/2)")
    n = len(formation["followers"])
    changes = []
    for part in parts:
        match = re.fullmatch(r"(\d+):([^,]+),(.+)", part)
        if not match:
            raise ValueError(f"--set: '{part}': expected ROBOT:DISTANCE,BEARING (e.g. 3:0.9,3pi/2)")
        robot = int(match.group(1))
        if not 2 <= robot <= n + 1:
            raise ValueError(f"--set: '{part}': no follower {robot} (followers are 2..{n + 1})")
        try:
            distance = float(match.group(2))
        except ValueError:
            raise ValueError(f"--set: '{part}': cannot read distance '{match.group(2)}'") from None
        if not math.isfinite(distance) or distance <= 0:
            raise ValueError(f"--set: '{part}': distance must be > 0")
        bearing = _read_angle(match.group(3), f"--set: '{part}': cannot read bearing '{match.group(3)}' "
                              "(radians, or like 3pi/2)")
        if not math.isfinite(bearing):
            raise ValueError(f"--set: '{part}': bearing must be finite")
        bearing = float(wrap(bearing))
        problem = setpoint_problem(formation, robot, bearing)
        if problem:
            raise ValueError(f"--set: '{part}': {problem}")
        changes.append({"robot": robot, "distance": distance, "bearing": bearing})
    return changes


def safety_params(safe: dict[str, Any], data: dict[str, Any], role: str) -> SafetyParams:
    """SafetyParams of one role, with that role's command limits (ValueError if inconsistent)."""
    limits = data["leader"] if role == "leader" else data["formation"]
    return SafetyParams(radius=data["robot"]["radius"], margin=safe["margin"], lookahead=safe["lookahead"],
                        lateral=safe["lateral"], gamma=safe["gamma"], tc=data["tc"],
                        sensing_range=safe["sensing_range"], max_speed=limits["max_speed"],
                        max_turn_rate=limits["max_turn_rate"])


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file; raises :class:`ScenarioError` (one line)."""
    path = Path(path)
    try:
        text = safe_yaml.read_text(path)
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except safe_yaml.InputError as exc:
        raise ScenarioError(f"{path}: {exc}") from None
    try:
        raw = safe_yaml.load(text)  # bounded: depth, size, no duplicate keys (flowform/limits.py)
    except safe_yaml.InputError as exc:
        raise ScenarioError(f"{path}: {exc}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = " ".join(str(getattr(exc, "problem", None) or "invalid YAML").split())
        raise ScenarioError(f"{path}: not valid YAML{where}: {problem}") from None
    return scenario_from_dict(raw, str(path))


def scenario_from_dict(raw: Any, origin: str = "<scenario>") -> Scenario:
    """Validate a scenario given as a plain dict (as parsed from YAML or JSON)."""
    try:
        safe_yaml.check_size(raw)
    except safe_yaml.InputError as exc:
        raise ScenarioError(f"{origin}: {exc}") from None
    data = _Validator(origin).scenario(raw)
    scenario = Scenario(data=data, origin=origin)
    _check_geometry(scenario)
    return scenario


#: The followers' filter implementations (estimator.implementation); recordings name theirs.
ESTIMATOR_IMPLEMENTATIONS = ("filterpy", "batched")


class _Validator:
    def __init__(self, origin: str) -> None:
        self.origin = origin

    def fail(self, path: str, message: str) -> None:
        raise ScenarioError(f"{self.origin}: {path}: {message}")

    def mapping(self, path: str, value: Any, defaults: dict[str, Any], required: set[str],
                allowed: set[str] | None = None) -> dict[str, Any]:
        if not isinstance(value, dict):
            self.fail(path or "(top level)", f"expected a mapping, got {_kind(value)}")
        allowed = allowed if allowed is not None else set(defaults) | required
        for key in value:
            if key not in allowed:
                hint = _closest(_clip(key), allowed)
                self.fail(_join(path, _clip(key)), "unknown key" + (f" (did you mean '{hint}'?)" if hint else ""))
        for key in sorted(required):
            if key not in value:
                self.fail(_join(path, key), "missing required key")
        out = copy.deepcopy(defaults)
        for key, item in value.items():
            if isinstance(out.get(key), dict) and isinstance(item, dict):
                out[key].update(item)
            else:
                out[key] = item
        return out

    def number(self, path: str, value: Any, *, positive: bool = False, nonneg: bool = False,
               angle: bool = False, integer: bool = False, limit: float = limits.MAX_MAGNITUDE,
               minimum: float | None = None) -> float:
        """A finite number with |value| <= limit (flowform/limits.py), >= minimum if given."""
        if angle and isinstance(value, str):
            text = value
            value = _parse_pi(text, lambda: self.fail(path, f"cannot read angle '{_clip(text)}' (radians, or like "
                                                            "7pi/4)"))
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(path, f"expected a number, got {_kind(value)}")
        if isinstance(value, float) and not math.isfinite(value):
            self.fail(path, f"must be finite, got {value}")
        if abs(value) > limit:  # before any float(): a huge int would overflow
            bound = f"<= {limit:g}" if positive or nonneg else f"within +-{limit:g}"
            self.fail(path, f"must be {bound.replace(f'{limits.MAX_SEED:g}', str(limits.MAX_SEED))}, "
                      f"got {_kind(value)}")
        if minimum is not None and value < minimum:
            self.fail(path, f"must be >= {minimum:g}, got {value:g}")
        if angle:  # every angle the code holds is in [-pi, pi) (conventions.py)
            return float(wrap(float(value)))
        if integer and (not isinstance(value, int) and not float(value).is_integer()):
            self.fail(path, f"expected an integer, got {value}")
        if positive and value <= 0:
            self.fail(path, f"must be > 0, got {value}")
        if nonneg and value < 0:
            self.fail(path, f"must be >= 0, got {value}")
        return int(value) if integer else float(value)

    def vector(self, path: str, value: Any, size: int, **kw: bool) -> list[float]:
        if not isinstance(value, (list, tuple)) or len(value) != size:
            self.fail(path, f"expected a list of {size} numbers, got {_kind(value)}")
        return [self.number(f"{path}[{k}]", v, angle=(kw.get("angle_last", False) and k == size - 1))
                for k, v in enumerate(value)]

    def sized(self, path: str, value: Any, most: int) -> None:
        """A list of at most ``most`` items (flowform/limits.py)."""
        if not isinstance(value, list):
            self.fail(path, f"expected a list, got {_kind(value)}")
        if len(value) > most:
            self.fail(path, f"{len(value)} items: at most {most}")

    def text(self, path: str, value: Any) -> str:
        """One line of printable text, at most MAX_TEXT characters (it is printed in messages)."""
        if not isinstance(value, str):
            self.fail(path, f"expected a string, got {_kind(value)}")
        if len(value) > limits.MAX_TEXT or not value.isprintable():
            self.fail(path, f"must be one line of up to {limits.MAX_TEXT} printable characters")
        return value

    def scenario(self, raw: Any) -> dict[str, Any]:
        if raw is None:
            self.fail("(top level)", "file is empty")
        top = self.mapping("", raw, DEFAULTS, {"flow", "leader", "obstacles"}, ALLOWED_TOP)
        top.pop("description", None)
        if (not isinstance(top["name"], str) or len(top["name"]) > limits.MAX_TEXT
                or not re.fullmatch(r"[A-Za-z0-9_.-]+", top["name"])):
            self.fail("name", f"must be up to {limits.MAX_TEXT} letters, digits, '_', '.' or '-'")
        top["seed"] = self.number("seed", top["seed"], nonneg=True, integer=True, limit=limits.MAX_SEED)
        top["tc"] = self.number("tc", top["tc"], positive=True, minimum=limits.MIN_TC, limit=limits.MAX_TC)
        top["duration"] = self.number("duration", top["duration"], positive=True)
        if top["duration"] < top["tc"]:
            self.fail("duration", f"shorter than one tick ({top['tc']} s)")
        if top["duration"] / top["tc"] > limits.MAX_TICKS:
            self.fail("duration", f"{top['duration']:g} s at tc {top['tc']:g} s is more than {limits.MAX_TICKS} ticks")
        top["panels_per_obstacle"] = self.number("panels_per_obstacle", top["panels_per_obstacle"],
                                                 positive=True, integer=True, limit=limits.MAX_PANELS_PER_BODY)
        if top["panels_per_obstacle"] < 3:  # 1 panel has zero length, 2 give a singular system
            self.fail("panels_per_obstacle", f"need at least 3 panels, got {top['panels_per_obstacle']}")
        robot = self.mapping("robot", top["robot"], DEFAULTS["robot"], set())
        robot["radius"] = self.number("robot.radius", robot["radius"], positive=True)
        robot["safety_margin"] = self.number("robot.safety_margin", robot["safety_margin"], nonneg=True)
        top["robot"] = robot
        top["flow"] = self.flow(top["flow"])
        default_model = self.model("obstacle_model", top.pop("obstacle_model", DEFAULT_MODEL))
        if default_model != DEFAULT_MODEL:
            top["obstacle_model"] = default_model
        top["obstacles"] = self.obstacles(top["obstacles"], default_model, top["panels_per_obstacle"])
        top["leader"] = self.leader(top["leader"])
        top["formation"] = self.formation(top["formation"])
        for f in top["formation"]["followers"]:
            if f["heading"] is None:  # default: the leader's start heading
                f["heading"] = top["leader"]["start"][2]
        top["estimator"] = self.estimator(top["estimator"])
        top["flow"]["free_stream"] = self.aim(top["flow"]["free_stream"], top["leader"])
        top["safety"] = self.safety(top["safety"], top)
        return top

    def flow(self, raw: Any) -> dict[str, Any]:
        flow = self.mapping("flow", raw, DEFAULTS["flow"], {"source", "sink"})
        flow["free_stream"] = self.free_stream(flow["free_stream"])
        for key in ("source", "sink"):
            item = self.mapping(f"flow.{key}", flow[key], {}, {"position", "strength"})
            item["position"] = self.vector(f"flow.{key}.position", item["position"], 2)
            item["strength"] = self.number(f"flow.{key}.strength", item["strength"], nonneg=True)
            flow[key] = item
        return flow

    def free_stream(self, raw: Any) -> list[float] | dict[str, Any]:
        """``[u, v]``, or a checked aimed spec that :meth:`aim` resolves once the leader is read."""
        path = "flow.free_stream"
        if not isinstance(raw, dict):
            if not isinstance(raw, (list, tuple)):
                self.fail(path, f"expected [u, v] or {{speed: S, toward: goal}}, got {_kind(raw)}")
            return self.vector(path, raw, 2)
        spec = self.mapping(path, raw, {}, {"speed"}, {"speed", "toward", "heading"})
        spec["speed"] = self.number(f"{path}.speed", spec["speed"], positive=True)
        if "toward" in spec and "heading" in spec:
            self.fail(path, "give toward or heading, not both")
        if "toward" not in spec and "heading" not in spec:
            self.fail(path, "needs toward (goal or [x, y]) or heading")
        if "heading" in spec:
            spec["heading"] = self.number(f"{path}.heading", spec["heading"], angle=True)
        elif spec["toward"] != "goal":
            if not isinstance(spec["toward"], (list, tuple)):
                self.fail(f"{path}.toward", f"expected goal or an [x, y] point, got {_kind(spec['toward'])}")
            spec["toward"] = self.vector(f"{path}.toward", spec["toward"], 2)
        return spec

    def aim(self, spec: list[float] | dict[str, Any], leader: dict[str, Any]) -> list[float]:
        """The aimed free stream as ``[u, v]``: speed S along the unit vector from the
        leader's start to the target, (t - s) / |t - s|, or along (cos h, sin h)."""
        if isinstance(spec, list):
            return spec
        speed = spec["speed"]
        if "heading" in spec:
            return [speed * fm.cos(spec["heading"]), speed * fm.sin(spec["heading"])]
        target = leader["goal"] if spec["toward"] == "goal" else spec["toward"]
        dx, dy = target[0] - leader["start"][0], target[1] - leader["start"][1]
        gap = fm.hypot(dx, dy)
        if gap == 0.0:
            self.fail("flow.free_stream.toward", "the target is the leader's start: no direction to aim at")
        return [speed * dx / gap, speed * dy / gap]

    def model(self, path: str, value: Any) -> str:
        if not isinstance(value, str):
            self.fail(path, f"expected an obstacle model name ({', '.join(sorted(MODELS))}), got {_kind(value)}")
        if value not in MODELS:
            hint = _closest(value, set(MODELS))
            self.fail(path, f"unknown obstacle model '{value}'" + (f" (did you mean '{hint}'?)" if hint else "")
                      + f"; known: {', '.join(sorted(MODELS))}")
        return value

    def obstacles(self, raw: Any, default_model: str, top_panels: int) -> list[dict[str, Any]]:
        self.sized("obstacles", raw, limits.MAX_OBSTACLES)
        out = []
        for k, item in enumerate(raw):
            path = f"obstacles[{k}]"
            ob = self.mapping(path, item, OBSTACLE_DEFAULTS, {"points"})
            pts = ob["points"]
            if not isinstance(pts, list):
                self.fail(f"{path}.points", f"expected a list of [x, y] points, got {_kind(pts)}")
            if len(pts) < 3:
                self.fail(f"{path}.points", f"need at least 3 points, got {len(pts)}")
            self.sized(f"{path}.points", pts, limits.MAX_OUTLINE_POINTS)
            ob["points"] = [self.vector(f"{path}.points[{j}]", p, 2) for j, p in enumerate(pts)]
            if not isinstance(ob["closed"], bool):
                self.fail(f"{path}.closed", f"expected true or false, got {_kind(ob['closed'])}")
            if ob["panels"] is not None:
                ob["panels"] = self.number(f"{path}.panels", ob["panels"], positive=True, integer=True,
                                           limit=limits.MAX_PANELS_PER_BODY)
                if ob["panels"] < 3:
                    self.fail(f"{path}.panels", f"need at least 3 panels, got {ob['panels']}")
            if ob.get("motion") is not None:
                ob["motion"] = self.motion(f"{path}.motion", ob["motion"])
            else:
                ob.pop("motion", None)  # static: no key, so static scenarios normalise as before
            model = ob.pop("model")
            if model is not None and self.model(f"{path}.model", model) != default_model:
                ob["model"] = model
            if ob["name"] is None:
                ob["name"] = f"obstacle{k + 1}"
            else:
                self.text(f"{path}.name", ob["name"])
            for j, other in enumerate(out):  # the same outline twice: a singular panel system
                if other["points"] == ob["points"]:
                    self.fail(f"{path}.points", f"the same outline as obstacles[{j}]")
            out.append(ob)
        panels = sum(o["panels"] or top_panels for o in out)
        if panels > limits.MAX_PANELS:
            self.fail("obstacles", f"{panels} panels in all: at most {limits.MAX_PANELS} (lower panels_per_obstacle "
                      "or obstacles[].panels)")
        return out

    def motion(self, path: str, raw: Any) -> dict[str, Any]:
        """``obstacles[].motion`` (flowform/motion.py): constant velocity, or waypoints."""
        if not isinstance(raw, dict) or not isinstance(raw.get("type"), str) or raw["type"] not in MOTION_KEYS:
            self.fail(f"{path}.type", f"expected one of {', '.join(MOTION_KEYS)}, got "
                      f"{_kind(raw.get('type') if isinstance(raw, dict) else raw)}")
        kind = raw["type"]
        defaults, required = MOTION_KEYS[kind]
        motion = self.mapping(path, raw, {"type": kind, **defaults}, required)
        if kind == "velocity":
            motion["velocity"] = self.vector(f"{path}.velocity", motion["velocity"], 2)
            return motion
        points = motion["points"]
        if not isinstance(points, list) or not points:
            self.fail(f"{path}.points", f"expected a non-empty list of [x, y] waypoints, got {_kind(points)}")
        self.sized(f"{path}.points", points, limits.MAX_WAYPOINTS)
        motion["points"] = [self.vector(f"{path}.points[{j}]", p, 2) for j, p in enumerate(points)]
        for j in range(1, len(points)):
            if motion["points"][j] == motion["points"][j - 1]:
                self.fail(f"{path}.points[{j}]", "repeats the waypoint before it")
        motion["speed"] = self.number(f"{path}.speed", motion["speed"], positive=True)
        if not isinstance(motion["loop"], bool):
            self.fail(f"{path}.loop", f"expected true or false, got {_kind(motion['loop'])}")
        return motion

    def leader(self, raw: Any) -> dict[str, Any]:
        lead = self.mapping("leader", raw, DEFAULTS["leader"], {"start", "goal"},
                            set(DEFAULTS["leader"]) | {"start", "goal", "planner", "apf"})
        self.planner(lead)
        lead["start"] = self.vector("leader.start", lead["start"], 3, angle_last=True)
        lead["goal"] = self.vector("leader.goal", lead["goal"], 2)
        for key in ("max_speed", "max_turn_rate", "heading_gain", "capture_radius"):
            lead[key] = self.number(f"leader.{key}", lead[key], positive=True)
        lead["stagnation_speed"] = self.number("leader.stagnation_speed", lead["stagnation_speed"], nonneg=True)
        return lead

    def planner(self, lead: dict[str, Any]) -> None:
        """``leader.planner`` (panel | apf) and ``leader.apf`` (flowform/apf.py), kept in the
        normalised dict only for apf, so panel scenarios normalise (and record) as before."""
        planner = lead.pop("planner", "panel")
        if planner not in PLANNERS:
            hint = _closest(str(planner), set(PLANNERS))
            self.fail("leader.planner", f"unknown planner {planner!r}" + (f" (did you mean '{hint}'?)" if hint else "")
                      + f"; known: {', '.join(PLANNERS)}")
        apf = lead.pop("apf", None)
        if planner == "panel":
            if apf is not None:
                self.fail("leader.apf", "needs leader.planner: apf")
            return
        apf = self.mapping("leader.apf", {} if apf is None else apf, APF_DEFAULTS, set())
        for key in apf:
            apf[key] = self.number(f"leader.apf.{key}", apf[key], positive=True)
        lead["planner"], lead["apf"] = planner, apf

    def formation(self, raw: Any) -> dict[str, Any]:
        form = self.mapping("formation", raw, DEFAULTS["formation"], set(), set(DEFAULTS["formation"]) | {"late_join"})
        gains = self.vector("formation.gains", form["gains"], 2)
        for k, g in enumerate(gains):
            if g <= 0:
                self.fail(f"formation.gains[{k}]", f"must be > 0, got {g}")
        form["gains"] = gains
        form["max_speed"] = self.number("formation.max_speed", form["max_speed"], positive=True)
        form["max_turn_rate"] = self.number("formation.max_turn_rate", form["max_turn_rate"], positive=True)
        form["min_bearing_sine"] = self.number("formation.min_bearing_sine", form["min_bearing_sine"], positive=True)
        if form["min_bearing_sine"] >= 1.0:
            self.fail("formation.min_bearing_sine", "must be < 1")
        self.sized("formation.followers", form["followers"], limits.MAX_FOLLOWERS)
        followers = []
        for k, item in enumerate(form["followers"]):
            path = f"formation.followers[{k}]"
            f = self.mapping(path, item, FOLLOWER_DEFAULTS, {"start_offset", "distance", "bearing"})
            f["start_offset"] = self.vector(f"{path}.start_offset", f["start_offset"], 2)
            f["distance"] = self.number(f"{path}.distance", f["distance"], positive=True)
            f["bearing"] = self.number(f"{path}.bearing", f["bearing"], angle=True)
            # B(s) is singular when sin(phi) = 0: the leader abeam (conventions.py, control.py).
            if abs(fm.sin(f["bearing"])) < form["min_bearing_sine"]:
                self.fail(f"{path}.bearing", f"desired bearing {f['bearing']:.4g} rad puts the leader abeam, "
                          "where the controller is singular (|sin(phi)| < formation.min_bearing_sine)")
            if f["heading"] is not None:
                f["heading"] = self.number(f"{path}.heading", f["heading"], angle=True)
            if f["initial_distance"] is not None:
                f["initial_distance"] = self.number(f"{path}.initial_distance", f["initial_distance"], positive=True)
            followers.append(f)
        form["followers"] = followers
        self.transient(form)
        self.excitation(form)
        self.schedule(form)
        # kept only when > 0, so a scenario without late joiners normalises as before the key
        late = int(self.number("formation.late_join", form.pop("late_join", 0), integer=True, nonneg=True))
        if late > len(followers):
            self.fail("formation.late_join", f"{late} late-join slots, but only {len(followers)} followers")
        if late:
            form["late_join"] = late
        return form

    def transient(self, form: dict[str, Any]) -> None:
        path = "formation.transient"
        tr = self.mapping(path, form["transient"], DEFAULTS["formation"]["transient"], set())
        if not isinstance(tr["enabled"], bool):
            self.fail(f"{path}.enabled", f"expected true or false, got {_kind(tr['enabled'])}")
        for key in ("enter_sine", "exit_sine", "turn_rate", "max_acceleration", "max_angular_acceleration", "knee",
                    "reverse_speed"):
            tr[key] = self.number(f"{path}.{key}", tr[key], positive=True)
        if not tr["enter_sine"] < tr["exit_sine"] < 1.0:
            self.fail(f"{path}.exit_sine", f"need enter_sine < exit_sine < 1, got {tr['enter_sine']} and "
                      f"{tr['exit_sine']}")
        if tr["enter_sine"] >= form["min_bearing_sine"]:
            self.fail(f"{path}.enter_sine", f"must be < formation.min_bearing_sine ({form['min_bearing_sine']}), "
                      "so that every allowed desired bearing is in the tracking mode")
        if tr["turn_rate"] > form["max_turn_rate"]:
            self.fail(f"{path}.turn_rate", f"must be <= formation.max_turn_rate ({form['max_turn_rate']})")
        if tr["knee"] >= 1.0:
            self.fail(f"{path}.knee", "must be < 1")
        form["transient"] = tr

    def excitation(self, form: dict[str, Any]) -> None:
        path = "formation.excitation"
        ex = self.mapping(path, form["excitation"], DEFAULTS["formation"]["excitation"], set())
        if not isinstance(ex["enabled"], bool):
            self.fail(f"{path}.enabled", f"expected true or false, got {_kind(ex['enabled'])}")
        for key in ("amplitude", "period", "window", "sigma_on", "sigma_off"):
            ex[key] = self.number(f"{path}.{key}", ex[key], positive=True)
        if ex["sigma_off"] >= ex["sigma_on"]:
            self.fail(f"{path}.sigma_off", f"must be < sigma_on ({ex['sigma_on']})")
        if ex["amplitude"] >= 1.0:
            self.fail(f"{path}.amplitude", f"must be < 1 rad, got {ex['amplitude']}")
        form["excitation"] = ex

    def schedule(self, form: dict[str, Any]) -> None:
        if form["on_loss"] not in ("abort", "relink"):
            self.fail("formation.on_loss", f"expected abort or relink, got {form['on_loss']!r}")
        form["transition_time"] = self.number("formation.transition_time", form["transition_time"], positive=True)
        if not isinstance(form["schedule"], list):
            self.fail("formation.schedule", f"expected a list, got {_kind(form['schedule'])}")
        n = len(form["followers"])
        out, last = [], -math.inf
        for k, item in enumerate(form["schedule"]):
            path = f"formation.schedule[{k}]"
            entry = self.mapping(path, item, {}, {"t", "followers"})
            entry["t"] = self.number(f"{path}.t", entry["t"], nonneg=True)
            if entry["t"] < last:
                self.fail(f"{path}.t", f"entries must be in time order ({entry['t']} < {last})")
            last = entry["t"]
            if not isinstance(entry["followers"], list) or not entry["followers"]:
                self.fail(f"{path}.followers", "expected a non-empty list of {robot, distance, bearing}")
            changes = []
            for j, change in enumerate(entry["followers"]):
                cpath = f"{path}.followers[{j}]"
                c = self.mapping(cpath, change, {}, {"robot", "distance", "bearing"})
                c["robot"] = int(self.number(f"{cpath}.robot", c["robot"], integer=True))
                if not 2 <= c["robot"] <= n + 1:
                    self.fail(f"{cpath}.robot", f"no follower {c['robot']} (followers are 2..{n + 1})")
                c["distance"] = self.number(f"{cpath}.distance", c["distance"], positive=True)
                c["bearing"] = self.number(f"{cpath}.bearing", c["bearing"], angle=True)
                problem = setpoint_problem(form, c["robot"], c["bearing"])
                if problem:
                    self.fail(f"{cpath}.bearing", problem)
                changes.append({"robot": c["robot"], "distance": c["distance"], "bearing": c["bearing"]})
            out.append({"t": entry["t"], "followers": changes})
        form["schedule"] = out

    def safety(self, raw: Any, top: dict[str, Any]) -> dict[str, Any]:
        safe = self.mapping("safety", raw, DEFAULTS["safety"], set())
        if not isinstance(safe["enabled"], bool):
            self.fail("safety.enabled", f"expected true or false, got {_kind(safe['enabled'])}")
        for key in ("margin", "lateral"):
            safe[key] = self.number(f"safety.{key}", safe[key], nonneg=key == "margin")
        for key in ("lookahead", "gamma", "sensing_range"):
            safe[key] = self.number(f"safety.{key}", safe[key], positive=True)
        for who in ("leader", "follower"):
            try:
                safety_params(safe, top, who)
            except ValueError as exc:
                self.fail("safety", str(exc).replace("SafetyParams.", "safety."))
        return safe

    def estimator(self, raw: Any) -> dict[str, Any]:
        est = self.mapping("estimator", raw, DEFAULTS["estimator"], set())
        for key in ("bearing_noise_var", "heading_noise_var", "initial_distance", "sigma_alpha"):
            est[key] = self.number(f"estimator.{key}", est[key], positive=True)
        for key in ("observability_threshold", "sigma_beta"):
            est[key] = self.number(f"estimator.{key}", est[key], nonneg=True)
        est["sigma_kappa"] = self.number("estimator.sigma_kappa", est["sigma_kappa"])
        if est["implementation"] not in ESTIMATOR_IMPLEMENTATIONS:
            value = est["implementation"]
            self.fail("estimator.implementation", f"expected one of {', '.join(ESTIMATOR_IMPLEMENTATIONS)}, got "
                      + (f"'{value}'" if isinstance(value, str) else _kind(value)))
        for key in ("initial_std", "process_std"):
            vec = self.vector(f"estimator.{key}", est[key], 3)
            for k, v in enumerate(vec):
                if v <= 0:
                    self.fail(f"estimator.{key}[{k}]", f"must be > 0, got {v}")
            est[key] = vec
        return est


def _check_geometry(scenario: Scenario) -> None:
    """Start, goal, source, sink and robots must lie in free space, outside every boundary
    (merged boundaries included: a point enclosed by merged obstacles cannot be navigated)."""
    origin = scenario.origin
    try:
        obstacles = scenario.obstacles()
    except FitError as exc:
        k = _failing_obstacle(scenario)
        raise ScenarioError(f"{origin}: obstacles[{k}].points: {exc}") from None
    _check_panel_system(scenario, obstacles)
    checks = [("leader.start", scenario.leader["start"][:2]), ("leader.goal", scenario.leader["goal"]),
              ("flow.source.position", scenario.flow["source"]["position"]),
              ("flow.sink.position", scenario.flow["sink"]["position"])]
    poses = scenario.start_poses()
    checks += [(f"formation.followers[{k}].start_offset", poses[k + 1, :2]) for k in range(len(poses) - 1)]
    points = np.array([point for _, point in checks], dtype=float)
    inside = np.array([inside_polygon(points, ob.boundary[:-1]) for ob in obstacles], dtype=bool).reshape(
        len(obstacles), len(points))
    if inside.any():  # the first point inside, at its first body (all points at once: n = 1000 starts)
        c = int(np.argmax(inside.any(axis=0)))
        (path, point), ob = checks[c], obstacles[int(np.argmax(inside[:, c]))]
        where = (f"the merged safety boundary of {' + '.join(f'obstacles[{m}]' for m in ob.members)} "
                 f"('{ob.name}')" if ob.merged else f"obstacles[{ob.members[0]}] or its safety boundary")
        raise ScenarioError(f"{origin}: {path}: point ({point[0]:g}, {point[1]:g}) lies inside {where} "
                            "(outline + robot radius + safety margin)")
    for i in range(1, len(poses)):  # row by row, so the first overlap is named as before: (i, j) in order
        gaps = fm.hypot(poses[i, 0] - poses[:i, 0], poses[i, 1] - poses[:i, 1])
        if (gaps < 2.0 * scenario.robot_radius).any():
            j = int(np.argmax(gaps < 2.0 * scenario.robot_radius))
            raise ScenarioError(f"{origin}: formation.followers[{i - 1}].start_offset: robot {i + 1} "
                                f"starts overlapping robot {j + 1}")
    goal = np.array(scenario.leader["goal"])
    if fm.hypot(*(poses[0, :2] - goal)) <= scenario.leader["capture_radius"]:
        raise ScenarioError(f"{origin}: leader.goal: the leader starts within capture_radius of the goal")


def _check_panel_system(scenario: Scenario, obstacles: list[Obstacle]) -> None:
    """The panel system of these boundaries must be solvable in double precision: refuse
    boundaries that coincide or panels too short for it (estimated condition number above
    limits.MAX_CONDITION), before any field is built from them."""
    if not obstacles:
        return
    panels = sum(len(ob.boundary) - 1 for ob in obstacles)
    if panels > limits.MAX_PANELS:  # merging or the outline model may add panels
        raise ScenarioError(f"{scenario.origin}: obstacles: {panels} panels in all: at most {limits.MAX_PANELS}")
    try:
        condition = PanelField([ob.boundary for ob in obstacles]).condition_estimate()
    except np.linalg.LinAlgError:  # exactly singular: the solve itself failed
        condition = math.inf
    except ValueError as exc:
        raise ScenarioError(f"{scenario.origin}: obstacles: no panel system: {exc}") from None
    if not condition <= limits.MAX_CONDITION:
        raise ScenarioError(f"{scenario.origin}: obstacles: the panel system is singular (condition number "
                            f"{condition:.3g} > {limits.MAX_CONDITION:g}): boundaries on top of each other, or "
                            "panels too small")


def _failing_obstacle(scenario: Scenario) -> int:
    for k, spec in enumerate(scenario.obstacle_specs()):
        try:
            build_obstacle(spec.outline.points, spec.outline.closed, spec.panels, scenario.clearance, spec.model)
        except FitError:
            return k
    return -1


def _read_angle(text: str, error: str) -> float:
    """A number or a multiple of pi (``3pi/2``); ValueError(error) if it is neither."""
    try:
        return float(text)
    except ValueError:
        pass

    def fail() -> None:
        raise ValueError(error)

    return _parse_pi(text, fail)


def _parse_pi(text: str, fail: Any) -> float:
    match = _PI_RE.match(text)
    if not match:
        fail()
    coef = match.group(1)
    if coef in ("", "+", "-"):
        coef = -1.0 if coef == "-" else 1.0
    else:
        try:
            coef = float(coef)
        except ValueError:  # a lone "." matched by the pattern, as in ".pi"
            fail()
    den = float(match.group(2)) if match.group(2) else 1.0
    if den == 0:
        fail()
    return coef * math.pi / den


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _kind(value: Any) -> str:
    if value is None:
        return "nothing"
    if isinstance(value, bool):
        return f"boolean {value}"
    if isinstance(value, (int, float)):
        return f"number {_clip(value)}"
    if isinstance(value, str):
        return f"text '{_clip(value)}'"
    if isinstance(value, list):
        return f"a list of {len(value)}"
    if isinstance(value, dict):
        return "a mapping"
    return type(value).__name__


def _clip(value: Any, most: int = 40) -> str:
    """A value as one short line for a message (a huge integer is not even turned into digits)."""
    if isinstance(value, int) and value.bit_length() > 128:
        return f"{'-' if value < 0 else ''}an integer of {value.bit_length()} bits"
    text = repr(value)[1:-1] if isinstance(value, str) else str(value)
    text = text.replace("\n", " ")
    return text if len(text) <= most else text[:most - 3] + "..."


def _closest(key: str, allowed: set[str]) -> str | None:
    match = difflib.get_close_matches(key, sorted(allowed), n=1, cutoff=0.6)
    return match[0] if match else None
