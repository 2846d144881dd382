"""Obstacle models: from an outline to the panel boundary the flow goes around.

Every model turns outline points into an :class:`Obstacle`, which gives

* ``outline``, ``closed``: the true outline as given (a polygon, or an open polyline = wall);
* ``clearance``: robot radius + safety margin, the least distance from every outline point
  to the boundary's edges;
* ``boundary``: (N+1, 2) closed (first node = last), counter-clockwise nodes, N panels, handed
  to the panel method;
* ``fit``: the fitted :class:`Shape`, and through it ``fit_polyline()`` (K, 2) points to draw,
  ``label`` (a few words), ``describe()`` (a report line) and ``summary()`` (a JSON-ready dict).

Renderers use only these, never the model or the shape's type.

Models (:data:`MODELS`, chosen by name in :func:`build_obstacle`):

* ``circle`` (:mod:`flowform.obstacles.circle_fit`): the paper's least-squares circle, or arc
  or segment for a wall, inflated by the clearance (see there for the safety rule).

A new model is one module with a ``build(points, closed, n_panels, clearance) -> Obstacle``
function (see :class:`ObstacleModel`) and one entry in :data:`MODELS`; its shapes either come
from :mod:`flowform.obstacles.shapes` or are its own classes satisfying :class:`Shape`.
"""

from __future__ import annotations

import numpy as np

from flowform.obstacles import circle_fit
from flowform.obstacles.base import FIT_SEGMENTS, Obstacle, ObstacleModel, Shape

__all__ = ["FIT_SEGMENTS", "MODELS", "Obstacle", "ObstacleModel", "Shape", "build_obstacle"]

#: Obstacle models by name.
MODELS: dict[str, ObstacleModel] = {
    circle_fit.MODEL: circle_fit.build,
}


def build_obstacle(points: np.ndarray, closed: bool, n_panels: int, clearance: float,
                   model: str = "circle") -> Obstacle:
    """Fit an outline with ``model`` and inflate it by ``clearance`` into ``n_panels`` panels.

    Raises:
        ValueError: ``model`` is not in :data:`MODELS`.
        FitError: the model cannot fit the points (e.g. a collinear closed outline).
    """
    try:
        build = MODELS[model]
    except KeyError:
        raise ValueError(f"unknown obstacle model {model!r}; known: {', '.join(sorted(MODELS))}") from None
    return build(points, closed, n_panels, clearance)
