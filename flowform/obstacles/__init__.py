"""Obstacle models: from an outline to the panel boundary the flow goes around.

Every model turns one outline, or the several of a merged body, into an :class:`Obstacle`
(a body), which gives

* ``parts``: the true outlines as given (:class:`Outline`: a polygon, or an open polyline =
  wall); ``members``, ``names``: the scenario indices and names of the obstacles it holds,
  ``name`` ("rock + ridge"), ``merged``;
* ``clearance``: robot radius + safety margin, the least distance from every outline point
  to the boundary's edges;
* ``boundary``: (N+1, 2) closed (first node = last), counter-clockwise nodes, N panels, handed
  to the panel method;
* ``fit``: the fitted :class:`Shape`, and through it ``fit_polyline()`` (K, 2) points to draw,
  ``label`` (a few words), ``describe()`` (a report line) and ``summary()`` (a JSON-ready dict).

Renderers use only these, never the model or the shape's type.

Models (:data:`MODELS`, chosen by name in :func:`build_obstacle`):

* ``circle`` (:mod:`flowform.obstacles.circle_fit`): the paper's least-squares circle, or arc
  or segment for a wall, inflated by the clearance (see there for the safety rule);
* ``outline`` (:mod:`flowform.obstacles.outline`): the outline itself offset outward by the
  clearance (shapely), cut into panels by arc length.

Obstacles whose boundaries overlap are merged into one body (:mod:`flowform.obstacles.merging`,
:func:`build_bodies`); a model builds a body from one outline or from several.

A new model is one module with a ``build(parts, n_panels, clearance) -> Obstacle``
function (see :class:`ObstacleModel`) and one entry in :data:`MODELS`; its shapes either come
from :mod:`flowform.obstacles.shapes` or are its own classes satisfying :class:`Shape`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from flowform.obstacles import circle_fit, outline
from flowform.obstacles.base import FIT_SEGMENTS, Obstacle, ObstacleModel, Outline, Shape
from flowform.obstacles.merging import ObstacleSpec, merge_bodies

__all__ = ["DEFAULT_MODEL", "FIT_SEGMENTS", "MODELS", "Obstacle", "ObstacleModel", "ObstacleSpec", "Outline", "Shape",
           "build_bodies", "build_body", "build_obstacle"]

#: Obstacle models by name.
MODELS: dict[str, ObstacleModel] = {
    circle_fit.MODEL: circle_fit.build,
    outline.MODEL: outline.build,
}
#: The model of an obstacle that names none (the paper's).
DEFAULT_MODEL = circle_fit.MODEL


def build_obstacle(points: np.ndarray, closed: bool, n_panels: int, clearance: float,
                   model: str = DEFAULT_MODEL) -> Obstacle:
    """Fit one outline with ``model`` and inflate it by ``clearance`` into ``n_panels`` panels.

    Raises:
        ValueError: ``model`` is not in :data:`MODELS`.
        FitError: the model cannot fit the points (e.g. a collinear closed outline).
    """
    return build_body(model, [Outline(np.asarray(points, dtype=float), closed)], n_panels, clearance)


def build_body(model: str, parts: Sequence[Outline], n_panels: int, clearance: float) -> Obstacle:
    """One body around one or several outlines (see :func:`build_obstacle` for the errors)."""
    try:
        build = MODELS[model]
    except KeyError:
        raise ValueError(f"unknown obstacle model {model!r}; known: {', '.join(sorted(MODELS))}") from None
    return build(parts, n_panels, clearance)


def build_bodies(specs: Sequence[ObstacleSpec], clearance: float) -> list[Obstacle]:
    """The bodies of a scenario's obstacles: each alone, or merged with those its safety
    boundary overlaps (:func:`flowform.obstacles.merging.merge_bodies`)."""
    return merge_bodies(specs, clearance, build_body)
