"""Lumped-vortex panel method for the navigation field (paper section 2.1, Eq. 1-11).

Each boundary is a polyline of nodes cut into panels.  Panel j carries one point vortex of
unknown strength ``gamma_j`` at 1/4 of its length and one collocation point at 3/4
(Katz & Plotkin's lumped-vortex element; signs in :mod:`flowform.conventions`).  The field is

    V(p) = V_inf + V_source(p) + V_sink(p) + sum_j gamma_j * q_j(p)                (Eq. 11)

where ``q_j`` is the velocity induced by a unit clockwise vortex at panel j (Eq. 4).  No flow
through the boundary at every collocation point ``c_i`` with normal ``n_i`` gives the N x N
system (Eq. 7-10)

    sum_j [q_j(c_i) . n_i] gamma_j = -(V_inf + V_source + V_sink)(c_i) . n_i

solved once for all obstacles together (flowform.linalg's LU: the same bits on every CPU).
For a flat plate this element gives the exact total circulation ``pi c U sin(a)`` for any
number of panels.

Velocity evaluation uses the complex form ``u - i v = (i / 2 pi) sum_j gamma_j / (z - z_j)``
in compiled loops (panel_kernels.py) that sum each point's terms in a fixed order (no BLAS:
its sums depend on the CPU), in blocks of points, so memory stays bounded for any number of
points.  A vortex, source or
sink evaluated exactly at its own position contributes zero instead of infinity; near them the
field is unbounded, and the navigation layer bounds what it takes from it.
"""

from __future__ import annotations

import copy
import functools
from collections.abc import Sequence
from types import ModuleType

import numpy as np

from flowform import fpmath, linalg

#: Terms of the far-field (Laurent) expansion of one boundary's vortices.  Used only at
#: distances over 2x the boundary's radius, where the truncation error is below 2^-48.
EXPANSION_TERMS = 48
#: Below this many point-singularity pairs the direct sum is cheaper than any expansion.
DIRECT_PAIRS = 1 << 14

Point = tuple[float, float]


#: Up to this many panels the condition number is the exact 1-norm one (from the inverse);
#: above, Higham's estimate of it (flowform.linalg.condition_1).
EXACT_CONDITION_PANELS = linalg.EXACT_CONDITION_ORDER


def _coordinates(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(M,) contiguous x and y of (M, 2) points (a (2,) point gives M = 1)."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    return np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1])


class _Poles:
    """Poles z_k = x_k + i y_k with complex weights c_k = wr_k + i wi_k, as contiguous real
    arrays (what the compiled sums take)."""

    def __init__(self, x: np.ndarray, y: np.ndarray, wr: np.ndarray, wi: np.ndarray) -> None:
        self.x, self.y = np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(y, dtype=float)
        self.wr, self.wi = np.ascontiguousarray(wr, dtype=float), np.ascontiguousarray(wi, dtype=float)

    def __len__(self) -> int:
        return len(self.x)

    def part(self, s: slice) -> _Poles:
        return _Poles(self.x[s], self.y[s], self.wr[s], self.wi[s])

    def join(self, other: _Poles) -> _Poles:
        return _Poles(*(np.concatenate([a, b]) for a, b in zip(self.arrays(), other.arrays(), strict=True)))

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return self.x, self.y, self.wr, self.wi


_compiled: ModuleType | None = None


def _kernels() -> ModuleType:
    """The compiled sums (panel_kernels), loaded on the first evaluation: importing this module
    loads no numba."""
    global _compiled
    if _compiled is None:
        from flowform import panel_kernels

        _compiled = panel_kernels
    return _compiled


def _direct_sum(x: np.ndarray, y: np.ndarray, poles: _Poles) -> tuple[np.ndarray, np.ndarray]:
    """(re, im) of sum_k c_k / (z - z_k) for every z = x + i y, a term at its own pole 0: each
    point's sum over the poles in their order (panel_kernels.pole_sum)."""
    if not len(poles) or not len(x):
        return np.zeros(len(x)), np.zeros(len(x))
    return _kernels().pole_sum(x, y, *poles.arrays())


class _FarField:
    """Laurent expansion of one group of poles about its centre:

    sum_k w_k / (z - z_k) = sum_m a_m / (z - c)^(m+1),  a_m = sum_k w_k (z_k - c)^m,
    valid for |z - c| > max_k |z_k - c| =: r; we use it only for |z - c| > 2 r.  c is the
    mean of the poles; (z_k - c)^m by repeated complex multiplication, the a_m summed over k
    in pole order (panel_kernels.moments).
    """

    def __init__(self, poles: _Poles) -> None:
        self.cx, self.cy = float(np.mean(poles.x)), float(np.mean(poles.y))
        ox, oy = poles.x - self.cx, poles.y - self.cy
        self.radius = float(np.sqrt(np.max(ox * ox + oy * oy)))
        self.moments = _kernels().moments(ox, oy, poles.wr, poles.wi, EXPANSION_TERMS)

    def is_far(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """|z - c| > 2 r."""
        dx, dy = x - self.cx, y - self.cy
        return np.sqrt(dx * dx + dy * dy) > 2.0 * self.radius

    def evaluate(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(re, im) of the expansion at z = x + i y (panel_kernels.laurent: Horner's rule in
        1 / (z - c))."""
        return _kernels().laurent(x, y, self.cx, self.cy, *self.moments)


class PanelField:
    """Potential-flow field of a free stream, sources, sinks and lumped-vortex panels.

    Args:
        boundaries: list of (K+1, 2) node arrays; a closed boundary repeats its first node last
            and is ordered counter-clockwise (see :mod:`flowform.conventions`).
        free_stream: uniform velocity (u, v), m/s.
        sources: ``[((x, y), sigma), ...]`` with ``sigma >= 0`` (volume flux, m^2/s).
        sinks: ``[((x, y), mu), ...]`` with ``mu >= 0``.
        body_velocities: per boundary, the velocity (u, v) of a rigidly translating body
            (default: all at rest); see :meth:`moved`.
        influence: the influence matrix of these boundaries, if already known (:meth:`moved`).

    Attributes:
        strengths: (N,) vortex strengths gamma_j, clockwise positive, in panel order
            (boundary by boundary).
        vortex_points, collocation_points, normals: (N, 2) arrays in the same order.
        panel_slices: one slice per boundary into the (N,) arrays.
        boundaries: the node arrays as given.
        condition_number: the 1-norm condition number ||A||_1 ||A^-1||_1 of the influence
            matrix A, computed on first use from the LU factors of the solve
            (:meth:`condition_estimate`): exact up to EXACT_CONDITION_PANELS panels, above that
            Higham's estimate (a lower bound, in practice exact or within a factor 3).  In the
            1-norm, not the 2-norm: kappa_1 / N <= kappa_2 <= N kappa_1.

    Every element is a pole of the complex velocity ``w = u - i v``:

        w(z) = (U - i V) + sum_k c_k / (z - z_k)
        c_k = sigma / (2 pi) for a source, -mu / (2 pi) for a sink, i gamma / (2 pi) for a vortex,

    so the field is one weighted sum, evaluated directly near a boundary and by each
    boundary's far-field expansion away from it.
    """

    def __init__(
        self,
        boundaries: Sequence[np.ndarray],
        free_stream: Point = (0.0, 0.0),
        sources: Sequence[tuple[Point, float]] = (),
        sinks: Sequence[tuple[Point, float]] = (),
        body_velocities: Sequence[Point] | None = None,
        influence: np.ndarray | None = None,
    ) -> None:
        starts, ends, slices = [], [], []
        count = 0
        for k, nodes in enumerate(boundaries):
            nodes = np.asarray(nodes, dtype=float)
            if nodes.ndim != 2 or nodes.shape[1] != 2 or len(nodes) < 2:
                raise ValueError(f"boundary {k}: need a (K+1, 2) node array, got {nodes.shape}")
            starts.append(nodes[:-1])
            ends.append(nodes[1:])
            slices.append(slice(count, count + len(nodes) - 1))
            count += len(nodes) - 1
        a = np.concatenate(starts) if starts else np.zeros((0, 2))
        b = np.concatenate(ends) if ends else np.zeros((0, 2))
        tangent = b - a
        length = fpmath.hypot(tangent[:, 0], tangent[:, 1])
        if np.any(length == 0.0):
            raise ValueError("a boundary has a zero-length panel (repeated node)")

        self.free_stream = np.asarray(free_stream, dtype=float)
        self.sources = [(np.asarray(p, dtype=float), float(s)) for p, s in sources]
        self.sinks = [(np.asarray(p, dtype=float), float(s)) for p, s in sinks]
        self.panel_slices = slices
        self.vortex_points = a + 0.25 * tangent
        self.collocation_points = a + 0.75 * tangent
        self.normals = np.column_stack([tangent[:, 1], -tangent[:, 0]]) / length[:, None]
        self.panel_lengths = length

        # Background poles (sources and sinks, real weights); the vortices' come with the solve.
        self._w_inf = complex(self.free_stream[0], -self.free_stream[1])
        background = self.sources + self.sinks
        self._bg = _Poles([p[0] for p, _ in background], [p[1] for p, _ in background],
                          [s / (2.0 * np.pi) for _, s in self.sources] + [-s / (2.0 * np.pi) for _, s in self.sinks],
                          np.zeros(len(background)))

        self.influence_matrix = _normal_influence(self.collocation_points, self.normals, self.vortex_points) \
            if influence is None else influence
        self.boundaries = [np.asarray(nodes, dtype=float) for nodes in boundaries]
        self._lu: tuple | None = None  # LU factors of the influence matrix, kept from the solve
        self._solve(body_velocities)

    def _solve(self, body_velocities: Sequence[Point] | None, lu: tuple | None = None) -> None:
        """Vortex strengths from the boundary condition (with ``lu``, the LU factors of an
        unchanged influence matrix; else the matrix is factorised and its factors kept, for
        :meth:`moved` and the condition number), and the poles the field sums.

        Raises:
            numpy.linalg.LinAlgError: the influence matrix is singular (flowform.linalg)."""
        background = self.background_velocity(self.collocation_points)
        rhs = -(background[:, 0] * self.normals[:, 0] + background[:, 1] * self.normals[:, 1])
        if body_velocities is not None:  # moving bodies: (V - V_b) . n = 0
            for s, (u, v) in zip(self.panel_slices, body_velocities, strict=True):
                rhs[s] += u * self.normals[s, 0] + v * self.normals[s, 1]
        if not len(rhs):
            self.strengths = np.zeros(0)
        else:
            if lu is None:
                lu = linalg.lu_factor(self.influence_matrix)
            self._lu = lu
            self.strengths = linalg.lu_solve(lu, rhs)
        # c_k = i gamma_k / (2 pi): real part 0
        self._vortex = _Poles(self.vortex_points[:, 0], self.vortex_points[:, 1], np.zeros(len(self.strengths)),
                              self.strengths * (0.5 / np.pi))
        self._all = self._bg.join(self._vortex)
        self._far_fields: list[_FarField] | None = None
        self._condition_number: float | None = None

    def moved(self, offsets: Sequence[Point], body_velocities: Sequence[Point]) -> PanelField:
        """This field with boundary b shifted rigidly by ``offsets[b]`` and moving with
        ``body_velocities[b]``: the boundary condition becomes (V - V_b) . n = 0 at every
        collocation point of body b.

        A translation changes neither a body's panels and normals relative to itself nor the
        free stream, sources and sinks, so these are shared with this field.  If no two bodies
        moved relative to each other (one body, or all shifted alike) the influence matrix is
        unchanged too, and its LU factors, computed once, are reused: a solve costs O(N^2).
        Otherwise the matrix is assembled again with the shifted points (at these sizes that
        costs less than the O(N^3) solve that follows it) and solved."""
        body_shift = np.asarray(offsets, dtype=float).reshape(-1, 2)
        shift = body_shift[self._panel_body]
        out = copy.copy(self)
        out.vortex_points = self.vortex_points + shift
        out.collocation_points = self.collocation_points + shift
        out.boundaries = [nodes + o for nodes, o in zip(self.boundaries, body_shift, strict=True)]
        if np.any(body_shift != body_shift[:1]):
            out.influence_matrix = _normal_influence(out.collocation_points, self.normals, out.vortex_points)
            out._lu = None
            out._solve(body_velocities)
        else:
            if self._lu is None:
                self._lu = linalg.lu_factor(self.influence_matrix)
            out._lu = self._lu
            out._solve(body_velocities, self._lu)
        return out

    @functools.cached_property
    def _panel_body(self) -> np.ndarray:
        """The body of each panel (built once; moved copies share it)."""
        return np.repeat(np.arange(len(self.panel_slices)), [s.stop - s.start for s in self.panel_slices])

    @property
    def _far(self) -> list[_FarField]:
        """Each boundary's far-field expansion, built on the first evaluation at many points."""
        if self._far_fields is None:
            self._far_fields = [_FarField(self._vortex.part(s)) for s in self.panel_slices]
        return self._far_fields

    @property
    def n_panels(self) -> int:
        return len(self.strengths)

    @property
    def condition_number(self) -> float:
        """:meth:`condition_estimate`, computed once."""
        if self._condition_number is None:
            self._condition_number = self.condition_estimate()
        return self._condition_number

    def condition_estimate(self) -> float:
        """The 1-norm condition number ||A||_1 ||A^-1||_1 of the influence matrix A from the LU
        factors of the solve (flowform.linalg.condition_1): exact up to EXACT_CONDITION_PANELS
        panels (A^-1 by N solves), above that Higham's estimate of ||A^-1||_1 (LAPACK dgecon's
        algorithm: O(N^2), a lower bound, in practice exact or within a factor 3); 1.0 for no
        panels, infinity for a singular matrix.  limits.MAX_CONDITION bounds this 1-norm value
        (kappa_1 / N <= kappa_2 <= N kappa_1)."""
        return linalg.condition_1(self.influence_matrix, self._lu)

    def circulations(self) -> np.ndarray:
        """Total clockwise circulation of each boundary (sum of its gamma_j)."""
        return np.array([self.strengths[s].sum() for s in self.panel_slices])

    def background_velocity(self, points: np.ndarray) -> np.ndarray:
        """Free stream + sources + sinks at (M, 2) points (Eq. 2-3), without the vortices."""
        x, y = _coordinates(points)
        re, im = _direct_sum(x, y, self._bg)
        return _from_w(self._w_inf.real + re, self._w_inf.imag + im)

    def velocity(self, points: np.ndarray) -> np.ndarray:
        """Field velocity (Eq. 11) at (M, 2) points -> (M, 2); a (2,) point gives (2,)."""
        pts = np.asarray(points, dtype=float)
        x, y = _coordinates(pts)
        if len(x) * len(self._all) <= DIRECT_PAIRS:
            re, im = _direct_sum(x, y, self._all)
            re, im = self._w_inf.real + re, self._w_inf.imag + im
        else:
            re, im = _direct_sum(x, y, self._bg)
            re, im = self._w_inf.real + re, self._w_inf.imag + im
            for s, far in zip(self.panel_slices, self._far, strict=True):
                is_far = far.is_far(x, y)
                near = ~is_far
                dr, di = far.evaluate(x[is_far], y[is_far])
                re[is_far] += dr
                im[is_far] += di
                dr, di = _direct_sum(x[near], y[near], self._vortex.part(s))
                re[near] += dr
                im[near] += di
        vel = _from_w(re, im)
        return vel[0] if pts.ndim == 1 else vel


def _normal_influence(collocation: np.ndarray, normals: np.ndarray, vortices: np.ndarray) -> np.ndarray:
    """Influence matrix block (Eq. 7-10): normal velocity at collocation point i of a unit
    clockwise vortex j, Re(w n) with w = i / (2 pi (c_i - z_j)) and n = n_x + i n_y.
    Expanded in reals: (n_x dy - n_y dx) / (2 pi r^2), with (dx, dy) = c_i - z_j."""
    dx = collocation[:, :1] - vortices[:, 0]
    dy = collocation[:, 1:] - vortices[:, 1]
    r2 = dx * dx
    r2 += dy * dy
    r2 *= 2.0 * np.pi
    dy *= normals[:, :1]
    dx *= normals[:, 1:]
    dy -= dx
    dy /= r2
    return dy


def _from_w(re: np.ndarray, im: np.ndarray) -> np.ndarray:
    """(u, v) from the complex velocity w = u - i v = re + i im."""
    return np.column_stack([re, -im])


def circle_nodes(center: Point, radius: float, n_panels: int) -> np.ndarray:
    """(N+1, 2) counter-clockwise nodes of a circle cut into N equal panels, closed."""
    angles = np.linspace(0.0, 2.0 * np.pi, n_panels + 1)
    nodes = np.asarray(center, dtype=float) + radius * np.column_stack([fpmath.cos(angles), fpmath.sin(angles)])
    nodes[-1] = nodes[0]
    return nodes
