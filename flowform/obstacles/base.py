"""What every obstacle model gives: the :class:`Obstacle` record and the :class:`Shape` of its fit.

Kept apart from ``__init__`` so that model modules can import it while the package's registry
imports them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import numpy as np

#: Straight pieces per full turn when a curved fit is drawn.
FIT_SEGMENTS = 200


class Shape(Protocol):
    """A fitted shape, drawable and reportable without knowing which model made it."""

    #: The shape's name in reports ("circle", "arc", "segment", ...).
    kind: ClassVar[str]

    def polyline(self, segments: int = FIT_SEGMENTS) -> np.ndarray:
        """(K, 2) points along the shape, for drawing; ``segments`` pieces per full turn of a
        curve (straight shapes need fewer)."""
        ...

    @property
    def label(self) -> str:
        """A few words for a map legend, e.g. ``"circle r=2.31 m"``."""
        ...

    def describe(self) -> str:
        """One line for a text report."""
        ...

    def summary(self) -> dict[str, Any]:
        """JSON-ready numbers of the fit (finite floats and lists only), with ``kind``."""
        ...


@dataclass(frozen=True)
class Outline:
    """One true outline: a polygon (``closed``) or an open polyline (a wall), (K, 2) points."""

    points: np.ndarray
    closed: bool = True


@dataclass(frozen=True)
class Obstacle:
    """One body the flow goes around: its true outlines, the fitted shape, the panel boundary.

    A body is one obstacle, or several whose safety boundaries overlapped and were merged
    (:mod:`flowform.obstacles.merging`); ``parts`` are the true outlines it contains, in
    scenario order.  ``boundary`` is the (N+1, 2) closed (first node = last), counter-clockwise
    node array handed to the panel method; every outline point lies at least ``clearance``
    inside it.  ``model`` names the registry entry that built it.  ``members`` and ``names``
    are the scenario indices and names of the obstacles it contains (empty when built outside
    a scenario).
    """

    parts: tuple[Outline, ...]
    clearance: float
    boundary: np.ndarray
    fit: Shape
    model: str
    members: tuple[int, ...] = ()
    names: tuple[str, ...] = ()

    @property
    def outline(self) -> np.ndarray:
        """(M, 2) the points of every part, stacked (what the model fitted)."""
        return np.vstack([part.points for part in self.parts])

    @property
    def closed(self) -> bool:
        """Every part is a closed outline."""
        return all(part.closed for part in self.parts)

    @property
    def merged(self) -> bool:
        """The body holds more than one scenario obstacle."""
        return len(self.parts) > 1

    @property
    def name(self) -> str:
        """The body's name: its obstacles' names joined, e.g. ``"rock + ridge"``."""
        return " + ".join(self.names)

    def fit_polyline(self, segments: int = FIT_SEGMENTS) -> np.ndarray:
        """(K, 2) points along the fitted shape."""
        return self.fit.polyline(segments)

    @property
    def label(self) -> str:
        return self.fit.label

    def describe(self) -> str:
        return self.fit.describe()

    def summary(self) -> dict[str, Any]:
        """The fit's numbers and the model's name, ready for ``json.dumps(allow_nan=False)``."""
        return {"model": self.model, **self.fit.summary()}


class ObstacleModel(Protocol):
    """A registry entry: fits an outline and inflates it into a panel boundary."""

    def __call__(self, parts: Sequence[Outline], n_panels: int, clearance: float) -> Obstacle:
        """Fit ``parts`` (one outline, or several merged into one body) and inflate the fit by
        ``clearance`` into a boundary of ``n_panels`` panels."""
        ...
