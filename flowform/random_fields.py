"""Seeded random obstacle fields: a cluttered scenario between a start and a goal.

``random_field(seed)`` draws, from ``make_rng(seed, "random-field")``:

* a direction h uniform in [-pi, pi); start s = (0, 0) heading h, goal g = s + L (cos h, sin h);
* a cluster centre m = s + t (g - s) + w n (t ~ U(0.35, 0.65), w ~ U(-3, 3) m, n the unit
  normal of the line), and 1-4 obstacles around it, centres c_k = m + rho (cos b, sin b)
  with rho ~ U(0, spread), b ~ U(-pi, pi), so that their safety boundaries often overlap
  (and merge);
* each a random **star-shaped** polygon: K ~ {8..12} points at sorted angles a_j ~ U(0, 2 pi)
  and radii r_j = size * U(0.6, 1.3) about c_k, size ~ U(2, 5) m.

The flow is the paper's: a free stream of speed ``speed`` aimed at the goal, a source of
strength 20 m^2/s at s - 20 (cos h, sin h) behind the start, a sink of 40 m^2/s at the goal.
The team (robot, leader limits, formation, estimator) is the paper's (:data:`PAPER_TEAM`),
its follower start offsets turned with the start heading.  A draw that leaves the start, the
goal, the source, the sink or a robot inside a safety boundary is redrawn from the same
stream, so every seed gives one valid scenario, the same on every machine.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np

from flowform import fpmath as fm
from flowform.randomness import make_rng
from flowform.scenario import ScenarioError, scenario_from_dict

#: The paper scenario's team (scenarios/paper.yaml): robot, leader limits, formation with the
#: follower offsets as given for the start heading pi/5, and the estimator.
PAPER_TEAM: dict[str, Any] = {
    "seed": 7,
    "tc": 0.01,
    "panels_per_obstacle": 10,
    "robot": {"radius": 0.2, "safety_margin": 2.0},
    "leader": {"max_speed": 1.0, "max_turn_rate": 1.5, "heading_gain": 3.0, "capture_radius": 1.0},
    "formation": {
        "gains": [0.15, 0.25], "max_speed": 2.0, "max_turn_rate": 3.0,
        "followers": [{"start_offset": [0.0, -2.0], "distance": 0.9, "bearing": 7 * math.pi / 4},
                      {"start_offset": [0.0, 2.0], "distance": 0.9, "bearing": 3 * math.pi / 2}],
    },
    "estimator": {"bearing_noise_var": 0.03, "heading_noise_var": 0.03, "initial_distance": 1.0},
}
#: The start heading the team's follower offsets are given for (the paper's pi/5).
TEAM_HEADING = math.pi / 5
#: Draws per seed before giving up (a few are rejected, most seeds take the first).
MAX_DRAWS = 200


def star_polygon(rng: np.random.Generator, center: np.ndarray, size: float,
                 n_points: tuple[int, int] = (8, 12)) -> np.ndarray:
    """(K, 2) star-shaped polygon about ``center``: K in [n_points] points at sorted uniform
    angles, radii ``size * U(0.6, 1.3)``; counter-clockwise."""
    k = int(rng.integers(n_points[0], n_points[1] + 1))
    angles = np.sort(rng.uniform(0.0, 2.0 * np.pi, k))
    radii = size * rng.uniform(0.6, 1.3, k)
    return np.asarray(center, dtype=float) + radii[:, None] * np.column_stack([fm.cos(angles), fm.sin(angles)])


def random_field(seed: int, n_obstacles: tuple[int, int] = (1, 4), model: str = "circle", *,
                 length: float = 60.0, spread: float = 6.0, size: tuple[float, float] = (2.0, 5.0),
                 speed: float = 1.0, duration: float = 300.0) -> dict[str, Any]:
    """A valid scenario dict (see the module docstring) for ``seed``, obstacles of ``model``.

    Raises:
        ValueError: no valid field in :data:`MAX_DRAWS` draws (only for extreme arguments).
    """
    rng = make_rng(seed, "random-field")
    for _ in range(MAX_DRAWS):
        heading = float(rng.uniform(-np.pi, np.pi))
        along = np.array([fm.cos(heading), fm.sin(heading)])
        normal = np.array([-along[1], along[0]])
        goal = length * along
        middle = rng.uniform(0.35, 0.65) * goal + rng.uniform(-3.0, 3.0) * normal
        obstacles = []
        for j in range(int(rng.integers(n_obstacles[0], n_obstacles[1] + 1))):
            rho, bearing = rng.uniform(0.0, spread), rng.uniform(-np.pi, np.pi)
            center = middle + rho * np.array([fm.cos(bearing), fm.sin(bearing)])
            points = star_polygon(rng, center, float(rng.uniform(*size)))
            obstacles.append({"name": f"rock{j + 1}", "points": np.round(points, 3).tolist()})
        raw = _scenario(seed, heading, goal, speed, duration, obstacles, model)
        try:
            scenario_from_dict(raw, f"random-field-{seed}")
        except ScenarioError:
            continue
        return raw
    raise ValueError(f"random_field({seed}): no valid field in {MAX_DRAWS} draws")


def _scenario(seed: int, heading: float, goal: np.ndarray, speed: float, duration: float,
              obstacles: list[dict[str, Any]], model: str) -> dict[str, Any]:
    team = copy.deepcopy(PAPER_TEAM)
    along = np.array([fm.cos(heading), fm.sin(heading)])
    turn = heading - TEAM_HEADING
    c, s = fm.cos(turn), fm.sin(turn)
    for f in team["formation"]["followers"]:
        x, y = f["start_offset"]
        f["start_offset"] = [c * x - s * y, s * x + c * y]
    team["leader"].update(start=[0.0, 0.0, heading], goal=[float(v) for v in goal])
    return {
        **team, "name": f"random-{seed}", "duration": duration, "obstacle_model": model,
        "flow": {"free_stream": [float(v) for v in speed * along],
                 "source": {"position": [float(v) for v in -20.0 * along], "strength": 20.0},
                 "sink": {"position": [float(v) for v in goal], "strength": 40.0}},
        "obstacles": obstacles,
    }
