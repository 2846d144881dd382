"""Fitted shapes: small typed records that draw, label and summarise themselves.

* :class:`Circle` ``(x - c)^2 = r^2``, the fit of a closed outline;
* :class:`Arc` the points ``c + r (cos a, sin a)`` for a from ``start_angle`` to ``end_angle``
  (radians; ``end < start`` for a clockwise arc, ``|end - start|`` may exceed pi);
* :class:`Segment` the straight piece from ``start`` to ``end``, the fit of collinear points;
* :class:`OffsetPolygon` an outline offset outward, the fit of the ``outline`` model.

Each satisfies :class:`flowform.obstacles.base.Shape`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from flowform import fpmath as fm
from flowform.geometry import signed_area
from flowform.obstacles.base import FIT_SEGMENTS


def _xy(p: np.ndarray) -> str:
    return f"({p[0]:.3f}, {p[1]:.3f})"


def _ring(center: np.ndarray, radius: float, start: float, end: float, segments: int) -> np.ndarray:
    angles = np.linspace(start, end, segments + 1)
    return center + radius * np.column_stack([fm.cos(angles), fm.sin(angles)])


@dataclass(frozen=True)
class Circle:
    center: np.ndarray
    radius: float
    kind: ClassVar[str] = "circle"

    def polyline(self, segments: int = FIT_SEGMENTS) -> np.ndarray:
        return _ring(self.center, self.radius, 0.0, 2.0 * np.pi, segments)

    @property
    def label(self) -> str:
        return f"circle r={self.radius:.2f} m"

    def describe(self) -> str:
        return f"least-squares circle: centre {_xy(self.center)}, radius {self.radius:.3f} m"

    def summary(self) -> dict[str, Any]:
        return {"kind": self.kind, "center": [float(c) for c in self.center], "fitted_radius": float(self.radius)}


@dataclass(frozen=True)
class Arc:
    center: np.ndarray
    radius: float
    start_angle: float
    end_angle: float
    kind: ClassVar[str] = "arc"

    def polyline(self, segments: int = FIT_SEGMENTS) -> np.ndarray:
        return _ring(self.center, self.radius, self.start_angle, self.end_angle, segments)

    @property
    def label(self) -> str:
        return f"arc r={self.radius:.2f} m"

    def describe(self) -> str:
        return (f"least-squares arc: centre {_xy(self.center)}, radius {self.radius:.3f} m, "
                f"from {np.degrees(self.start_angle):.1f} to {np.degrees(self.end_angle):.1f} deg")

    def summary(self) -> dict[str, Any]:
        return {"kind": self.kind, "center": [float(c) for c in self.center], "fitted_radius": float(self.radius),
                "start_angle": float(self.start_angle), "end_angle": float(self.end_angle)}


@dataclass(frozen=True)
class Segment:
    start: np.ndarray
    end: np.ndarray
    kind: ClassVar[str] = "segment"

    @property
    def length(self) -> float:
        return float(fm.hypot(*(self.end - self.start)))

    def polyline(self, segments: int = FIT_SEGMENTS) -> np.ndarray:
        return np.array([self.start, self.end], dtype=float)

    @property
    def label(self) -> str:
        return f"segment {self.length:.2f} m"

    def describe(self) -> str:
        return (f"least-squares segment (collinear points): from {_xy(self.start)} to {_xy(self.end)}, "
                f"length {self.length:.3f} m")

    def summary(self) -> dict[str, Any]:
        return {"kind": self.kind, "start": [float(c) for c in self.start], "end": [float(c) for c in self.end]}


@dataclass(frozen=True)
class OffsetPolygon:
    """The closed ring ``ring`` (K, 2), counter-clockwise, first point not repeated: the
    outline(s) offset outward by ``offset`` (the ``outline`` model's fit).  ``panel_offset``
    is the (larger) offset whose ring was cut into the panels."""

    ring: np.ndarray
    offset: float
    panel_offset: float = float("nan")
    kind: ClassVar[str] = "offset"

    @property
    def area(self) -> float:
        return signed_area(self.ring)

    @property
    def perimeter(self) -> float:
        return float(np.sum(np.linalg.norm(self.ring - np.roll(self.ring, -1, axis=0), axis=1)))

    def polyline(self, segments: int = FIT_SEGMENTS) -> np.ndarray:
        # already a polygon: drawn as computed, closed
        return np.vstack([self.ring, self.ring[:1]])

    @property
    def label(self) -> str:
        return f"offset +{self.offset:.2f} m"

    def describe(self) -> str:
        return (f"outline offset by {self.offset:.3f} m: {len(self.ring)} vertices, "
                f"area {self.area:.2f} m^2, perimeter {self.perimeter:.2f} m; "
                f"panels along its offset by {self.panel_offset:.3f} m")

    def summary(self) -> dict[str, Any]:
        return {"kind": self.kind, "offset": float(self.offset), "panel_offset": float(self.panel_offset),
                "area": self.area, "perimeter": self.perimeter, "vertices": len(self.ring)}
