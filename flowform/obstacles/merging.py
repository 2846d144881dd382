"""Clutter: obstacles whose safety boundaries overlap become one body.

Two overlapping boundaries would put panels inside another body, where the field means
nothing and a streamline can run between them straight through an obstacle.  So overlapping
obstacles are grouped (the connected components of the overlap graph: transitively), and each
group is fitted and panelled as one body from the union of its outlines, by its first member's
model, with the sum of its members' panel counts.  A merged body is larger than its members
(the circle model's enclosing N-gon especially) and may reach a further obstacle, so grouping
repeats on the merged boundaries until no two boundaries overlap.

The bodies keep every member's true outline, index and name (:class:`Obstacle` ``parts``,
``members``, ``names``); the world's collision checks use the true outlines, not the bodies.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

from flowform.geometry import polygons_overlap
from flowform.obstacles.base import Obstacle, Outline


@dataclass(frozen=True)
class ObstacleSpec:
    """One scenario obstacle: its outline, name, panel count and model name."""

    outline: Outline
    name: str
    panels: int
    model: str
    moving: bool = False  # a moving obstacle stays a body of its own (flowform/motion.py)


#: Builds one body from its members' outlines: ``(model, parts, n_panels, clearance)``.
BodyBuilder = Callable[[str, Sequence[Outline], int, float], Obstacle]


def merge_bodies(specs: Sequence[ObstacleSpec], clearance: float, build: BodyBuilder) -> list[Obstacle]:
    """Bodies of the obstacles ``specs``, overlapping ones merged, ordered by first member.

    Raises:
        FitError: from ``build``, for a body whose points cannot be fitted.
    """
    def body(group: list[int]) -> Obstacle:
        first = specs[group[0]]
        made = build(first.model, [specs[k].outline for k in group], sum(specs[k].panels for k in group),
                     clearance)
        return replace(made, members=tuple(group), names=tuple(specs[k].name for k in group))

    def mergeable(a: Obstacle, b: Obstacle) -> bool:
        # a body that moves cannot share panels with one that does not (nor with another
        # moving one: they part again), so moving obstacles are never merged
        still = not any(specs[k].moving for k in a.members + b.members)
        return still and _overlap(a, b)

    singles = [body([k]) for k in range(len(specs))]
    groups = _components(len(specs), lambda i, j: mergeable(singles[i], singles[j]))
    bodies = [singles[g[0]] if len(g) == 1 else body(g) for g in groups]
    while True:
        pairs = {(i, j) for i in range(len(bodies)) for j in range(i) if mergeable(bodies[i], bodies[j])}
        if not pairs:
            return bodies
        joined = _components(len(bodies), lambda i, j, found=pairs: (i, j) in found)
        groups = [sorted(k for b in comp for k in groups[b]) for comp in joined]
        bodies = [body(g) for g in groups]


def _overlap(a: Obstacle, b: Obstacle) -> bool:
    return polygons_overlap(a.boundary[:-1], b.boundary[:-1])


def _components(n: int, linked: Callable[[int, int], bool]) -> list[list[int]]:
    """Connected components of the graph on 0..n-1 with edges ``linked(i, j)``, each sorted,
    ordered by their smallest member (union-find)."""
    parent = list(range(n))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i in range(n):
        for j in range(i):
            if linked(i, j):
                parent[max(root(i), root(j))] = min(root(i), root(j))
    comps: dict[int, list[int]] = {}
    for i in range(n):
        comps.setdefault(root(i), []).append(i)
    return sorted(comps.values(), key=lambda c: c[0])
